"""The in-process route: a policy evabench imports and calls directly.

A template rather than a model: it lowers the gripper 10 cm from wherever it
starts, closes it, and drifts towards the brighter half of the agent-view
image; it solves nothing. What it shows is the shape of a plugin that keeps
per-episode state the way every executor can run it: state is keyed by
`task.slot`, which `reset` gives, so the batched executor, whose `act_batch`
carries several episodes at once, gets the same episodes as one at a time.
"""

from __future__ import annotations

import numpy as np

from evabench import Camera, PolicyInterface


class ExamplePolicy:
    interface = PolicyInterface(
        cameras=(Camera("agentview", 128, 128),),
        proprio=True,
        privileged=False,
        deterministic=True,
    )

    def __init__(self, drop: float = 0.10, speed: float = 0.5):
        self.drop = drop
        self.speed = speed
        self.episodes: dict[int, dict] = {}

    def reset(self, task) -> None:
        self.episodes[task.slot] = {"start_z": None, "instruction": task.instruction}

    def act(self, observation) -> np.ndarray:
        return self._act(self.episodes[0], observation)

    def act_batch(self, observations, tasks) -> list[np.ndarray]:
        return [self._act(self.episodes[task.slot], obs) for obs, task in zip(observations, tasks, strict=True)]

    def _act(self, episode: dict, observation) -> np.ndarray:
        z = float(observation.proprio["eef_pos"][2])  # world frame: the start height differs by suite
        if episode["start_z"] is None:
            episode["start_z"] = z
        image = observation.images["agentview"].astype(np.float32)  # uint8 (128, 128, 3), row 0 at the top
        half = image.shape[1] // 2
        lean = (image[:, half:].mean() - image[:, :half].mean()) / 255.0
        lowering = episode["start_z"] - z < self.drop
        action = np.zeros(7)
        action[1] = np.clip(lean, -1.0, 1.0)
        action[2] = -self.speed if lowering else 0.0
        action[6] = -1.0 if lowering else 1.0  # gripper: -1 open, +1 closed
        return action
