"""Frames of each search's worst episode and of its clean pair, for the site.

After a run, the worst episode of every (task, variation) search (the first
of the summary's worst configurations) and the clean episode from the same init
state are run again with an agentview camera, and a strip of frames of each is
saved under `frames/`. The re-run must reproduce its record (same action hash);
when it does not (a stochastic policy), the strip says so in the summary.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from evabench import records as rec
from evabench.episode import run_episode
from evabench.policy import task_context
from evabench.render import Camera, SceneRenderer
from evabench.work import job_from

FRAME_CAMERA = Camera("agentview", 128, 128)
FRAMES_PER_STRIP = 8


def film(worker, record: dict[str, Any], spec) -> tuple[np.ndarray, bool]:
    """A strip of frames of one recorded episode, and whether the re-run reproduced it."""
    job = job_from(record, spec)
    scene = worker.scene(job.suite, job.task)
    camera = SceneRenderer(scene.model, [FRAME_CAMERA], antialias=spec.render.antialias, added_light=scene.added_light)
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
    spec,
    worker,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict]:
    """Film each search's worst episode (the summary's first 'worst') and its clean pair; returns the index.

    `progress(filmed, total)` is called before the first episode and after each.
    """
    by_key = {r["key"]: r for r in records}
    clean = {(r["suite"], r["task"], r["init"]): r for r in records if r["phase"] == "clean"}
    folder = out / "frames"
    folder.mkdir(exist_ok=True)
    index = []
    searches = [search for search in summary["searches"] if search["worst"]]
    total, filmed = 2 * len(searches), 0
    if progress:
        progress(filmed, total)
    for search in searches:
        worst = by_key[search["worst"][0]["key"]]
        suite, task, variation = search["suite"], search["task"], search["variation"]
        entry: dict[str, Any] = {"suite": suite, "task": task, "variation": variation}
        for role, record in (("worst", worst), ("clean", clean[(suite, task, worst["init"])])):
            strip, reproduced = film(worker, record, spec)
            name = f"{suite}-{task:02d}-{variation}-{role}.png"
            Image.fromarray(strip).save(folder / name, optimize=True)
            entry[role] = {"key": record["key"], "file": f"frames/{name}", "reproduced": reproduced}
            filmed += 1
            if progress:
                progress(filmed, total)
        index.append(entry)
    return index
