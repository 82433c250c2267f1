"""Toy policies that keep per-episode state from `reset`, as real VLAs do, written the way plugin authors write.

Each episode draws a target offset from its seed and keeps a queue of planned
actions, served as float32 chunks of 3 of which 2 are executed, and every third
call a single (7,) action where a chunk is expected. `StatefulPolicy` batches by
the batch contract (its episodes' state kept by `task.slot`); `OldStatefulPolicy`
batches the way the README once told: `act_batch(observations)`, one shared state.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from evabench.policy import PolicyInterface

EXECUTE = 2


class _Episode:
    """One episode's state: its seed's offset, the planned actions and how often it was asked."""

    def __init__(self, seed: int):
        rng = np.random.default_rng(seed)
        self.target = np.array([0.0, 0.0, 1.1]) + rng.uniform(-0.2, 0.2, 3)
        self.queue: deque[np.ndarray] = deque()
        self.calls = 0

    def act(self, observation) -> np.ndarray:
        self.calls += 1
        if len(self.queue) < 3:
            delta = np.clip(4.0 * (self.target - observation.proprio["eef_pos"]), -1, 1)
            for i in range(4):
                self.queue.append(np.concatenate([delta * (1 - 0.2 * i), [0.0, 0.0, 0.1 * self.calls, -1.0]]))
        if self.calls % 3 == 0:
            return self.queue.popleft().astype(np.float32)  # one action where a chunk is expected
        chunk = np.stack(list(self.queue)[:3]).astype(np.float32)
        for _ in range(EXECUTE):
            self.queue.popleft()
        return chunk


class OldStatefulPolicy:
    """The state of the episode last reset; `act_batch(observations)` cannot tell episodes apart."""

    interface = PolicyInterface(proprio=True, execute_steps=EXECUTE)

    def reset(self, task):
        self.episode = _Episode(task.seed)

    def act(self, observation):
        return self.episode.act(observation)

    def act_batch(self, observations):
        return [self.act(o) for o in observations]


class StatefulPolicy:
    """One state per running episode, kept by `task.slot`; `act_batch` gets each observation's task."""

    interface = PolicyInterface(proprio=True, execute_steps=EXECUTE)

    def __init__(self):
        self.episodes: dict[int, _Episode] = {}
        self.current = None
        self.resets: list[tuple[str, int]] = []
        """(episode key, slot) of every reset, for the tests."""

    def reset(self, task):
        self.episodes[task.slot] = _Episode(task.seed)
        self.current = task
        self.resets.append((task.episode, task.slot))

    def act(self, observation):
        return self.act_batch([observation], [self.current])[0]

    def act_batch(self, observations, tasks):
        return [self.episodes[t.slot].act(o) for o, t in zip(observations, tasks, strict=True)]


class PositionalStatePolicy(StatefulPolicy):
    """Keeps state by position in the batch, not by slot: wrong once the batch's first episode has ended."""

    def act(self, observation):
        return self.episodes[self.current.slot].act(observation)

    def act_batch(self, observations, tasks):
        return [self.episodes[i].act(o) for i, o in enumerate(observations)]
