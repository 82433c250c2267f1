"""The oracle, made to fail in named episodes: two of them, failing in different episodes, are two policies
whose outcomes differ episode by episode (the before-and-after comparison's tests)."""

from __future__ import annotations

import numpy as np

from evabench.policies.oracle import OraclePolicy

STILL = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])


class StallingOracle(OraclePolicy):
    """The oracle, except that it holds the arm still in the episodes named in `still_in` (run keys), so they
    fail, and raises in those named in `error_in`, so they end as errors."""

    def __init__(self, still_in: tuple[str, ...] = (), error_in: tuple[str, ...] = ()):
        super().__init__()
        self.still_in = frozenset(still_in)
        self.error_in = frozenset(error_in)
        self.episode = ""

    def reset(self, task):
        super().reset(task)
        self.episode = task.episode

    def act(self, observation):
        if self.episode in self.error_in:
            raise RuntimeError(f"told to fail in {self.episode}")
        if self.episode in self.still_in:
            return STILL.copy()
        return super().act(observation)
