"""Wall time per step of the same episodes in two runs: `python bench/paired_steps.py RUN_A RUN_B`.

Clean and random episodes pair one for one between runs of specs with the same seed, suites and
variations (the same init states and parameters), so their per-step wall times compare a change that
leaves the episodes alike, such as a render profile. Search episodes are left out: the searches of two
runs go their own ways. The episodes' own wall times are used, so how busy the machine was in each
run counts too.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path


def episodes(run: Path) -> dict[str, dict]:
    with (run / "episodes.jsonl").open() as lines:
        return {record["key"]: record for record in map(json.loads, lines)}


def main() -> None:
    a, b = (episodes(Path(arg)) for arg in sys.argv[1:3])
    groups: dict[tuple, list[float]] = defaultdict(lambda: [0, 0.0, 0.0, 0, 0])
    for key, first in a.items():
        second = b.get(key)
        if second is None or first["phase"] not in ("clean", "random"):
            continue
        group = groups[(first["phase"], first["variation"] or "-")]
        group[0] += 1
        group[1] += first["wall_seconds"]
        group[2] += second["wall_seconds"]
        group[3] += first["steps"]
        group[4] += second["steps"]
    print(f"{'phase':8s} {'variation':13s} {'n':>4s} {'A ms/step':>10s} {'B ms/step':>10s}  B/A")
    for (phase, variation), (n, wall_a, wall_b, steps_a, steps_b) in sorted(groups.items()):
        per_a, per_b = wall_a / steps_a * 1e3, wall_b / steps_b * 1e3
        print(f"{phase:8s} {variation:13s} {n:4d} {per_a:10.1f} {per_b:10.1f}  x{per_b / per_a:.2f}")


if __name__ == "__main__":
    main()
