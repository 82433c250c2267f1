"""Draw both cameras of LIBERO-Object task 0 at init state 0 again and again; print the median frame (ms).

    .venv/bin/python bench/frames.py [--version 3] [--frames 80]

A whole process to time from outside (farm-bench) under two environments, e.g. Mesa's caps pinned or not.
"""

from __future__ import annotations

import argparse
import statistics
import time

import evabench  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from evabench.sim.render import PROFILE_VERSIONS, Camera
from evabench.sim.scene import LiberoScene


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--version", type=int, default=3, help="the stock profile's version")
    parser.add_argument("--frames", type=int, default=80)
    args = parser.parse_args()
    drawing = PROFILE_VERSIONS[("stock", args.version)].drawing
    with LiberoScene("libero_object", 0, cameras=[Camera("agentview"), Camera("wrist")], drawing=drawing) as scene:
        scene.reset(0)
        scene.observe()
        seconds = []
        for _ in range(args.frames):
            began = time.perf_counter()
            scene.renderer.render(scene.data)
            seconds.append(time.perf_counter() - began)
    print(f"{statistics.median(seconds) * 1e3:.1f}")


if __name__ == "__main__":
    main()
