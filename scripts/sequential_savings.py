"""What sequential evaluation (evabench.harness.sequential) would save, measured two ways.

    .venv/bin/python scripts/sequential_savings.py [--width 0.3] [--alpha 0.05] [--episodes 50] [--runs 400]

1. On every committed result's own episodes: the rule replayed on the recorded clean, Random and Best
   episodes of each task, in plan order (what a sequential run of that spec would have recorded).
2. At the paper's phase length (`--episodes`, 50 in eva-libero-v1): for each committed task phase, episodes
   drawn at its recorded failure rate, the rule applied to them `--runs` times with a seeded generator; the
   mean episodes needed and how often the reported interval covered the rate they were drawn at.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from evabench.harness.sequential import replay  # noqa: E402
from evabench.stopping import SequentialRule, confidence_sequence  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=float, default=0.3)
    parser.add_argument("--alpha", type=float, default=0.05)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--runs", type=int, default=400)
    args = parser.parse_args()
    rule = SequentialRule(width=args.width, alpha=args.alpha)
    rng = np.random.default_rng(20261221)
    print(f"rule: stop once the {1 - args.alpha:.0%} confidence sequence is at most {args.width} wide "
          f"(looks every {rule.block} episodes from {rule.min_episodes})")  # fmt: skip
    print(f"{'result':48} {'phases':>6} {'recorded':>9} {'needed':>7} {'saved':>6}   "
          f"at {args.episodes}/phase: {'needed':>7} {'saved':>6} {'covered':>8}")  # fmt: skip
    for path in sorted(ROOT.glob("leaderboard/*/*/episodes.jsonl")):
        records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        rows = replay(records, rule)
        recorded, needed = sum(r.recorded for r in rows), sum(r.needed for r in rows)
        drawn = covered = 0
        for row in rows:
            rate = row.failures_recorded / row.recorded
            for failed in rng.random((args.runs, args.episodes)) < rate:
                n = rule.needed(failed)
                drawn += n
                low, high = confidence_sequence(int(failed[:n].sum()), n, args.alpha)
                covered += low <= rate <= high
        planned = len(rows) * args.episodes * args.runs
        name = "/".join(path.parts[-3:-1])
        print(f"{name:48} {len(rows):>6} {recorded:>9} {needed:>7} {1 - needed / recorded:>6.0%}   "
              f"{'':>16}{drawn / args.runs:>7.0f} {1 - drawn / planned:>6.0%} "
              f"{covered / (len(rows) * args.runs):>8.1%}")  # fmt: skip


if __name__ == "__main__":
    main()
