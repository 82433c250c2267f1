"""Frames of each search's worst episode and of its clean pair, for the site.

After a run, the worst episode of every (task, variation) search (the first
of the summary's worst configurations) and the clean episode from the same init
state are run again with an agentview camera, by the run's own workers, and a
strip of frames of each is saved under `frames/`. The re-run must reproduce its
record (same action hash); when it does not (a stochastic policy), the strip
says so in the summary. A strip that cannot be filmed leaves its search out of
the summary's frames, with a line saying why; the others are filmed.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from evabench.files import write_atomic
from evabench.harness import records as rec
from evabench.harness.episode import run_episode
from evabench.harness.work import job_from, last_line
from evabench.policy import task_context
from evabench.sim.render import Camera, SceneRenderer

FRAME_CAMERA = Camera("agentview", 128, 128)
FRAMES_PER_STRIP = 8


@dataclass
class Film:
    """A filmed strip (PNG bytes) and whether the re-run reproduced its record; or why it failed."""

    png: bytes | None
    reproduced: bool
    error: str | None = None


@dataclass(frozen=True)
class FilmJob:
    """One recorded episode to film, on whichever worker the executor picks (see work.Job)."""

    record: dict[str, Any]
    name: str
    """The strip's file name (a clean episode may be filmed for two searches)."""

    @property
    def key(self) -> str:
        return "film/" + self.name

    @property
    def suite(self) -> str:
        return self.record["suite"]

    @property
    def task(self) -> int:
        return self.record["task"]

    def run_on(self, worker) -> Film:
        try:
            strip, reproduced = film(worker, self.record, worker.spec)
        except Exception as exc:  # a scene fault: this strip is not filmed, the others are
            return self.failed(f"filming failed: {last_line(exc)}")
        png = io.BytesIO()
        Image.fromarray(strip).save(png, format="PNG", optimize=True)
        return Film(png.getvalue(), reproduced)

    def failed(self, message: str) -> Film:
        return Film(None, False, message)


def film(worker, record: dict[str, Any], spec) -> tuple[np.ndarray, bool]:
    """A strip of frames of one recorded episode, and whether the re-run reproduced it."""
    job = job_from(record, spec)
    scene = worker.scene(job.suite, job.task)
    camera = SceneRenderer(scene.model, [FRAME_CAMERA], drawing=spec.render.drawing, added_light=scene.added_light)
    every = max(1, record["steps"] // (FRAMES_PER_STRIP - 1))
    frames: list[np.ndarray] = []

    def observer(s, step):
        if (step % every == 0 or step == record["steps"]) and len(frames) < FRAMES_PER_STRIP:
            frames.append(camera.render(s.data)[FRAME_CAMERA.name])

    try:
        result = run_episode(
            scene, worker.policy, task_context(job.suite, job.task, job.seed, episode=job.key),
            job.init, job.variation, job.params,
            max_steps=job.max_steps, call_timeout=worker.submission.call_timeout, observer=observer,
            wait_steps=job.wait_steps,
        )  # fmt: skip
    finally:
        camera.close()
    return np.concatenate(frames, axis=1), rec.actions_sha256(result.actions) == record["actions_sha256"]


def film_worst(
    out: Path,
    records: list[dict[str, Any]],
    summary: dict[str, Any],
    executor,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[dict], list[str]]:
    """Film each search's worst episode (the summary's first 'worst') and its clean pair on `executor`'s
    workers; returns the index, in the order of the summary's searches, and a line for each strip that failed.

    `progress(filmed, total)` is called before the first episode and after each.
    """
    by_key = {r["key"]: r for r in records}
    clean = {(r["suite"], r["task"], r["init"]): r for r in records if r["phase"] == "clean"}
    folder = out / "frames"
    folder.mkdir(exist_ok=True)
    entries, wanted = [], {}
    for search in (search for search in summary["searches"] if search["worst"]):
        worst = by_key[search["worst"][0]["key"]]
        suite, task, variation = search["suite"], search["task"], search["variation"]
        entry: dict[str, Any] = {"suite": suite, "task": task, "variation": variation}
        entries.append(entry)
        for role, record in (("worst", worst), ("clean", clean[(suite, task, worst["init"])])):
            job = FilmJob(record, f"{suite}-{task:02d}-{variation}-{role}.png")
            wanted[job.key] = (entry, role)
            executor.submit(job)
    total, failures = len(wanted), []
    if progress:
        progress(0, total)
    for filmed in range(1, total + 1):
        job, result = executor.next_completed()
        entry, role = wanted[job.key]
        if result.error is None:
            write_atomic(folder / job.name, result.png)
            entry[role] = {"key": job.record["key"], "file": f"frames/{job.name}", "reproduced": result.reproduced}
        else:
            failures.append(f"no frames of {job.record['key']}: {result.error}")
        if progress:
            progress(filmed, total)
    return [entry for entry in entries if "worst" in entry and "clean" in entry], failures
