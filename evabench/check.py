"""`evabench check-policy`: a conformance report for a policy plugin, on real LIBERO observations.

Like Gymnasium's env checker, for policies: it loads the submission, runs the
policy for a few steps in a real scene and reports what it observes, the shape,
range and finiteness of its actions, the time per call, whether several
different episodes batched together act as each does alone, and whether the
same seed and observations give the same actions. Anything that
would break a benchmark run is a failure.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from evabench import suites
from evabench.episode import call_with_timeout, describe, run_episode, run_episodes_batched
from evabench.errors import UserError
from evabench.policy import OLD_ACT_BATCH, PolicyLoadError, act_batch_takes_tasks, as_action_chunk, task_context
from evabench.scene import LiberoScene
from evabench.submission import Submission

PASS, WARN, FAIL = "ok", "warn", "FAIL"
BATCH_STEPS = 6
"""Steps of the longer episodes of the batch check (the first runs half as many)."""
ROUNDING = 1e-4
"""Batched actions this close to the lone ones differ by rounding (a batched forward pass), not by state."""


@dataclass(frozen=True)
class Finding:
    status: str
    check: str
    detail: str


class Report:
    def __init__(self) -> None:
        self.findings: list[Finding] = []

    def add(self, status: str, check: str, detail: str) -> None:
        self.findings.append(Finding(status, check, detail))

    @property
    def failed(self) -> bool:
        return any(f.status == FAIL for f in self.findings)

    def lines(self) -> list[str]:
        width = max(len(f.check) for f in self.findings)
        return [f"  {f.status:4s}  {f.check:{width}s}  {f.detail}" for f in self.findings]


def check_policy(
    submission: Submission, *, suite: str = "libero_spatial", task: int = 0, steps: int = 5, init: int = 0
) -> Report:
    report = Report()
    try:
        loaded = submission.load_policy()
    except PolicyLoadError as exc:
        report.add(FAIL, "load", str(exc))
        return report
    policy = loaded.policy
    interface = policy.interface
    report.add(PASS, "load", f"{loaded.entry} ({loaded.how})")
    cams = ", ".join(f"{c.name} {c.height}x{c.width}" for c in interface.cameras) or "no camera"
    report.add(
        PASS,
        "observes",
        f"{cams}; proprio {'yes' if interface.proprio else 'no'}; privileged state "
        f"{'YES' if interface.privileged else 'no'}; chunks executed "
        f"{interface.execute_steps or 'whole'}; declared "
        f"{'deterministic' if interface.deterministic else 'stochastic'}",
    )
    with LiberoScene(suite, task, cameras=interface.cameras) as scene:
        ctx = task_context(suite, task, seed=0)
        first = _rollout(scene, policy, ctx, init, steps, submission.call_timeout, report)
        if first is None:
            return report
        actions, seconds, observations = first
        _report_actions(actions, report)
        median = statistics.median(seconds)
        report.add(PASS, "time per call", f"median {median * 1e3:.1f} ms, max {max(seconds) * 1e3:.1f} ms")
        if max(seconds) > 0.5 * submission.call_timeout:
            report.add(WARN, "timeout margin", f"a call took over half the {submission.call_timeout:g} s timeout")
        _check_batch(policy, scene, suite, task, init, steps, submission.call_timeout, report)
        second = _rollout(scene, policy, ctx, init, steps, submission.call_timeout, Report())
        same = second is not None and all(np.array_equal(a, b) for a, b in zip(actions, second[0], strict=True))
        if same:
            report.add(PASS, "determinism", "two episodes with the same seed gave identical actions")
        elif interface.deterministic:
            report.add(FAIL, "determinism", "declared deterministic, but the same seed gave different actions")
        else:
            report.add(
                WARN, "determinism", "actions differ between runs (declared stochastic: verify compares outcomes)"
            )
    return report


def _rollout(scene, policy, ctx, init, steps, timeout, report) -> tuple[list, list, list] | None:
    scene.reset(init)
    try:
        call_with_timeout(lambda: policy.reset(ctx), timeout)
    except Exception as exc:
        report.add(FAIL, "reset", describe(exc))
        return None
    actions, seconds, observations = [], [], []
    for _ in range(steps):
        observation = scene.observe(privileged=policy.interface.privileged)
        observations.append(observation)
        t0 = time.perf_counter()
        try:
            raw = call_with_timeout(lambda obs=observation: policy.act(obs), timeout)
        except Exception as exc:
            report.add(FAIL, "act", describe(exc))
            return None
        seconds.append(time.perf_counter() - t0)
        try:
            chunk = as_action_chunk(raw)
        except ValueError as exc:
            report.add(FAIL, "action", str(exc))
            return None
        actions.append(chunk)
        scene.step(chunk[0])
    return actions, seconds, observations


def _report_actions(actions: list[np.ndarray], report: Report) -> None:
    lengths = sorted({len(a) for a in actions})
    shape = "(7,)" if lengths == [1] else f"chunks of {', '.join(map(str, lengths))} x 7"
    report.add(PASS, "action shape", shape)
    report.add(PASS, "finite", "no NaN or infinity")
    stacked = np.concatenate(actions)
    low, high = stacked.min(axis=0), stacked.max(axis=0)
    if (low < -1).any() or (high > 1).any():
        report.add(
            WARN, "range", f"values outside [-1, 1] (robosuite clips them): min {low.min():.2f}, max {high.max():.2f}"
        )
    else:
        report.add(PASS, "range", f"within [-1, 1]: min {low.min():.2f}, max {high.max():.2f}")
    gripper = stacked[:, 6]
    if not np.isin(np.sign(gripper), (-1, 1)).all():
        report.add(WARN, "gripper", "some gripper commands are 0 (robosuite then keeps the last command)")


def _check_batch(policy, scene, suite, task, init, steps, timeout, report) -> None:
    """Different episodes batched together against each run alone: the same actions, or their states mix."""
    if not hasattr(policy, "act_batch"):
        report.add(PASS, "batch", "no act_batch (episodes run one at a time)")
        return
    takes_tasks = act_batch_takes_tasks(policy)
    other = (task + 1) % len(suites.suite_tasks(suite))
    length = max(steps, BATCH_STEPS)
    # another init state, another task, each its own seed; the first ends early, so later calls serve a subset
    plan = [
        (task, init, 1, length // 2),
        (task, (init + 1) % scene.num_init_states, 2, length),
        (other, init % suites.num_init_states(suite, other), 3, length),
    ]
    contexts = [
        task_context(suite, t, seed, episode=f"check-policy/batch/{i}") for i, (t, _, seed, _) in enumerate(plan)
    ]
    extra = [LiberoScene(suite, t, cameras=policy.interface.cameras) for t, *_ in plan[1:]]
    scenes = [scene, *extra]
    try:
        alone = [
            run_episode(sc, policy, ctx, i, max_steps=n, call_timeout=timeout)
            for sc, ctx, (_, i, _, n) in zip(scenes, contexts, plan, strict=True)
        ]
        together = run_episodes_batched(
            scenes, policy if takes_tasks else _WithoutTasks(policy),
            [(ctx, i, None, None) for ctx, (_, i, _, _) in zip(contexts, plan, strict=True)],
            max_steps=[n for *_, n in plan], call_timeout=timeout,
        )  # fmt: skip
    finally:
        for sc in extra:
            sc.close()
    described = [f"{suite} task {t}, init {i}, seed {seed}" for t, i, seed, _ in plan]
    for k, (one, batched) in enumerate(zip(alone, together, strict=True)):
        if one.error or batched.error:
            how = "alone" if one.error else "batched"
            report.add(FAIL, "batch", f"episode {k + 1} ({described[k]}) {how}: {one.error or batched.error}")
            return
    pairs = enumerate(zip(alone, together, strict=True))
    differing = [k for k, (a, b) in pairs if not np.array_equal(a.actions, b.actions)]
    n = len(plan)
    if not differing:
        if takes_tasks:
            report.add(PASS, "batch", f"{n} different episodes batched together acted as each did alone")
        else:
            report.add(WARN, "batch", f"act_batch agrees here, but the batched executor refuses it: {OLD_ACT_BATCH}")
        return
    k = differing[0]
    a, b = alone[k].actions, together[k].actions
    common = min(len(a), len(b))
    unequal = np.flatnonzero((a[:common] != b[:common]).any(axis=1))
    step = int(unequal[0]) if len(unequal) else common
    gap = float(np.abs(a[:common] - b[:common]).max()) if common else float("inf")
    what = (
        f"{len(differing)} of {n} episodes batched acted otherwise than alone; episode {k + 1} ({described[k]}) "
        f"from step {step} (largest difference {gap:.2g})"
    )
    if not takes_tasks:
        report.add(FAIL, "batch", f"{what}: {OLD_ACT_BATCH}")
    elif len(a) == len(b) and gap <= ROUNDING:
        report.add(
            WARN, "batch", f"{what}: batched inference rounds otherwise than one at a time, so a batched run's "
            "action hashes will not match a re-run (evabench verify runs episodes one at a time)"
        )  # fmt: skip
    elif policy.interface.deterministic:
        report.add(
            FAIL, "batch", f"{what}: each episode's state must be its own (kept by tasks[i].slot, not by its "
            "place in the batch), and act_batch must agree with act"
        )  # fmt: skip
    else:
        report.add(WARN, "batch", f"{what} (declared stochastic)")


class _WithoutTasks:
    """An act_batch(observations) policy put through the lockstep runner, to show what it would do."""

    def __init__(self, policy: Any):
        self.policy, self.interface = policy, policy.interface

    def reset(self, task):
        self.policy.reset(task)

    def act_batch(self, observations, tasks):
        return self.policy.act_batch(observations)


def run_check(submission: Submission, **kwargs: Any) -> int:
    report = check_policy(submission, **kwargs)
    print(f"check-policy {submission.name} ({submission.display_name})")
    for line in report.lines():
        print(line)
    if report.failed:
        print("FAILED: this policy would break a benchmark run")
        return 1
    print("passed")
    return 0


__all__ = ["Report", "UserError", "check_policy", "run_check"]
