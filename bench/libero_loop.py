"""LIBERO's own step loop in a process of its own, one step per line read: the other side of `bench step`.

robosuite's renderer draws in whichever GL context is current and never makes its own current, so beside an
evabench scene in one process it draws in evabench's context (measured: its images came out as evabench's
last ones, in 18.9 ms a step instead of about 170). A process of its own is what LIBERO's users have.
"""

from __future__ import annotations

import itertools
import sys

import evabench  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from bench.__main__ import actions, stock_env


def main() -> None:
    env = stock_env()
    stream = itertools.cycle(actions(50))  # the actions evabench's side takes, in the same order
    print("ready", flush=True)
    for _ in sys.stdin:
        env.step(next(stream))
        print("done", flush=True)
    env.close()


if __name__ == "__main__":
    main()
