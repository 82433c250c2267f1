"""Replay: a recorded episode's actions stepped again in its scene, with no policy and no rendering.

A record holds what its episode did (the actions, exact) and what came of it
(success, the step it ended at, the simulator state's digest after every step,
the end-effector path). Replaying rebuilds the episode's scene from the spec
(suite, task, init state, the variation's physical part, the settling) and
steps the recorded actions: whatever the outcome and the path are, they must
follow from the actions. That needs no model, so a result made on a GPU host
is checked on a CPU runner, every episode of it, and it catches what a
resealed record cannot hide: an outcome flipped, an action edited, a path
copied from another episode. What replay cannot tell is whether the policy
chose those actions; re-running the policy (`evabench verify --sample`) does.

On the platform class that recorded a run the replayed physics is identical
bit for bit. Elsewhere (another CPU model: robosuite's controller runs on
OpenBLAS kernels picked by CPU) the path drifts from the first steps: the
replay then reports how far (the largest distance between the recorded and the
replayed end-effector paths, and the first step whose state differs) and
whether the outcome agrees.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from evabench.harness import records as rec


@dataclass
class Replayed:
    """One record's replay: what its recorded actions give, against what the record says they gave."""

    key: str
    replayable: bool
    """False: the record keeps no actions (a non-clean episode recorded before 2026-12-21), so nothing is replayed."""
    note: str | None = None
    """Why a record was not replayed, or how its actions were read."""
    problems: list[str] = field(default_factory=list)
    """What in the record cannot be so on any machine: actions that are not the ones its hash names, an
    episode that stopped early with no error, an objective that is not its actions' and outcome's (and, under a
    feasibility check, its oracle's label's)."""
    success: bool | None = None
    """Whether the replayed actions reached the goal (at their last step; earlier is an outcome difference)."""
    steps: int | None = None
    """The step the replay ended at: the first success, else the recorded length."""
    outcome_same: bool = True
    """The replay's success and end step are the record's."""
    first_difference: int | None = None
    """The first step (0: after the reset and settling) whose simulator state differs from the record's digest;
    None where every digest matches or the record keeps none (before 2026-12-21)."""
    path_mm: float | None = None
    """The largest distance (mm) between the recorded end-effector path and the replayed one, at the recorded
    points (rounded to 0.1 mm as recorded)."""
    applied_same: bool = True
    """What the variation applied (a rotation's settled pose) is the record's."""

    @property
    def identical(self) -> bool:
        """Outcome, path, states and applied variation exactly as recorded."""
        return (
            self.replayable
            and not self.problems
            and self.outcome_same
            and self.first_difference is None
            and self.path_mm == 0.0
            and self.applied_same
        )


def recorded_actions(record: dict[str, Any]) -> tuple[np.ndarray | None, str | None]:
    """The record's actions as they were executed, and a note on how they were read (None: as written).

    Records written before 2026-12-21 kept clean episodes' actions to 12 decimals; where the policy acted in
    float32 those are its actions exactly once cast back (the record's action hash says so), else they are
    the executed ones only to 1e-12 and the note says so.
    """
    if "actions" not in record:
        return None, None
    actions = np.array(record["actions"], dtype=np.float64).reshape(-1, 7)
    if rec.actions_sha256(actions) == record["actions_sha256"]:
        return actions, None
    single = actions.astype(np.float32).astype(np.float64)
    if rec.actions_sha256(single) == record["actions_sha256"]:
        return single, "actions read as float32 (recorded to 12 decimals)"
    if "states" not in record and np.allclose(actions, np.round(actions, 12), rtol=0, atol=0):
        return actions, "actions recorded to 12 decimals, not exactly: replayed as written"
    return actions, None


def first_mismatch(a: Sequence[Any], b: Sequence[Any]) -> int | None:
    """The first index at which two sequences differ (one ending before the other included); None: equal."""
    n = min(len(a), len(b))
    first = next((i for i in range(n) if a[i] != b[i]), None)
    return first if first is not None or len(a) == len(b) else n


def _same_json(a: Any, b: Any) -> bool:
    return json.loads(rec.canonical_json(a)) == json.loads(rec.canonical_json(b))


def replay_record(scene, record: dict[str, Any], spec, reference: np.ndarray | None) -> Replayed:
    """Replay one record in `scene` (its task's, built with the spec's variations and no cameras)."""
    from evabench.harness.work import job_from
    from evabench.search.objective import objective

    key = record["key"]
    actions, note = recorded_actions(record)
    if actions is None:
        return Replayed(key, replayable=False, note="no actions recorded (a non-clean episode before 2026-12-21)")
    out = Replayed(key, replayable=True, note=note)
    if rec.actions_sha256(actions) != record["actions_sha256"] and note is None:
        out.problems.append("its actions are not the ones actions_sha256 names")
    if len(actions) != record["steps"]:
        out.problems.append(f"{len(actions)} actions recorded for {record['steps']} steps")
    if not record["success"] and record["error"] is None and record["steps"] != record["max_steps"]:
        out.problems.append(f"failed at step {record['steps']} of {record['max_steps']} with no error")
    if record["success"] and record["error"] is not None:
        out.problems.append("succeeded with an error")
    states = record.get("states")
    if states is not None and len(states) != record["steps"] + 1:
        out.problems.append(f"{len(states)} state digests for {record['steps']} steps")
    if record["steps"] == 0 and not record["eef"]:  # never reset (its worker died first): nothing ran
        out.success, out.steps, out.path_mm = False, 0, 0.0
        out.outcome_same = not record["success"]
        return out

    job = job_from(record, spec)
    start = scene.reset(job.init, job.variation, job.params)
    out.applied_same = _same_json(start.applied, record["applied"])
    scene.settle(job.wait_steps)
    digests = [scene.state_digest()]
    eef = [scene.proprio()["eef_pos"]]
    succeeded_at = None
    for step, action in enumerate(actions, start=1):
        scene.step(action)
        digests.append(scene.state_digest())
        eef.append(scene.proprio()["eef_pos"])
        if scene.success():
            succeeded_at = step
            break
    out.success = succeeded_at is not None
    out.steps = succeeded_at if succeeded_at is not None else len(actions)
    out.outcome_same = out.success == record["success"] and out.steps == record["steps"]
    if states is not None:
        out.first_difference = first_mismatch(digests, states)
    path = rec.downsample(np.array(eef))
    if len(path) == len(record["eef"]):
        out.path_mm = round(float(np.abs(np.array(path) - np.array(record["eef"])).max(initial=0.0)) * 1000, 1)
    else:  # the replay ended elsewhere, so the points sample other steps
        out.path_mm = None
    if record["phase"] != "clean" and record["objective"] is not None and reference is not None:
        from evabench.harness.feasible import feasible

        suite = spec.suite(record["suite"])
        again = objective(reference, actions, not record["success"],
                          spec.protocol.failure_weight(suite.max_steps), suite.max_steps,
                          feasible(record))  # fmt: skip
        if not _same_json(again.as_dict(), record["objective"]):
            out.problems.append("its objective is not the one its actions and outcome give")
    return out


def references(records: Iterable[dict[str, Any]]) -> dict[tuple[str, int, int], np.ndarray]:
    """The clean episodes' actions by (suite, task, init), as the run's objective read them (run.Campaign)."""
    return {
        (r["suite"], r["task"], r["init"]): np.array(r["actions"], dtype=np.float64).reshape(-1, 7)
        for r in records
        if r["phase"] == "clean" and "actions" in r
    }


_scene_cache: dict[str, Any] = {}


def _replay_task(spec_path: str, records: list[dict[str, Any]], refs: dict) -> list[Replayed]:
    """A worker's share: every record of one task, in one scene (kept for the worker's next task if the same)."""
    from evabench.sim.scene import LiberoScene
    from evabench.spec import load_spec

    spec = load_spec(Path(spec_path))
    suite, task = records[0]["suite"], records[0]["task"]
    if _scene_cache.get("key") != (spec_path, suite, task):
        if "scene" in _scene_cache:
            _scene_cache.pop("scene").close()
        _scene_cache["scene"] = LiberoScene(
            suite, task, variations=spec.variations, cameras=(), observed_at=spec.render.observed_at
        )  # the recorded hand path was observed at the spec's instant
        _scene_cache["key"] = (spec_path, suite, task)
    scene = _scene_cache["scene"]
    out = []
    for record in records:
        reference = refs.get((record["suite"], record["task"], record["init"]))
        try:
            out.append(replay_record(scene, record, spec, reference))
        except Exception as exc:  # a record naming a scene it cannot have (init state out of range, ...)
            out.append(Replayed(record["key"], replayable=True, problems=[f"cannot be replayed: {exc}"],
                                outcome_same=False))  # fmt: skip
    return out


def replay_records(
    spec_path: Path,
    records: Sequence[dict[str, Any]],
    *,
    workers: int | None = None,
    on_done: Callable[[int, int], None] | None = None,
) -> list[Replayed]:
    """Replay every record, task by task, on `workers` processes (default: every CPU); in the records' order.

    `on_done(replayed, total)` is called as each task's records come back.
    """
    refs = references(records)
    by_task: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for r in records:
        by_task.setdefault((r["suite"], r["task"]), []).append(r)
    # The longest tasks first, so that the last to finish is a short one.
    groups = sorted(by_task.values(), key=lambda rs: -sum(r["steps"] + r["wait_steps"] for r in rs))
    workers = max(1, min(workers or os.cpu_count() or 1, len(groups)))
    done: dict[str, Replayed] = {}
    if workers == 1:
        for group in groups:
            for row in _replay_task(str(spec_path), group, refs):
                done[row.key] = row
            if on_done:
                on_done(len(done), len(records))
        _close_cache()
    else:
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(_replay_task, str(spec_path), group, refs) for group in groups]
            for future in as_completed(futures):
                for row in future.result():
                    done[row.key] = row
                if on_done:
                    on_done(len(done), len(records))
    return [done[r["key"]] for r in records]


def _close_cache() -> None:
    if "scene" in _scene_cache:
        _scene_cache.pop("scene").close()
        _scene_cache.pop("key", None)
