"""Toy policies for the remote-policy tests: small, deterministic, and sensitive to what travels."""

from __future__ import annotations

import numpy as np

from evabench.policy import PolicyInterface
from evabench.sim.render import Camera


class ToyCameraPolicy:
    """Looks at agentview and wrist (64x64) and the proprio; remembers its episode.

    Every action depends on each image's mean colour and its left-right and
    top-bottom contrast (so a mirrored or flipped image changes it), on eef_pos,
    eef_quat and gripper_qpos, on the instruction, and on how many calls the
    episode has had (so a missed reset changes it). Chunks of 3, 2 executed.
    """

    interface = PolicyInterface(
        cameras=(Camera("agentview", 64, 64), Camera("wrist", 64, 64)),
        proprio=True,
        execute_steps=2,
    )

    def __init__(self, gain: float = 3.0):
        self.gain = gain
        self.calls = 0
        self.bias = 0.0
        self.resets = 0

    def reset(self, task):
        self.calls = 0
        self.bias = (sum(task.instruction.encode()) % 11) / 20.0
        self.resets += 1

    @staticmethod
    def features(image: np.ndarray) -> np.ndarray:
        x = image.astype(np.float64) / 255.0
        h, w = x.shape[:2]
        left_right = x[:, : w // 2].mean() - x[:, w // 2 :].mean()
        top_bottom = x[: h // 2].mean() - x[h // 2 :].mean()
        return np.concatenate([x.mean(axis=(0, 1)), [left_right, top_bottom]])

    def act(self, observation):
        agent = self.features(observation.images["agentview"])
        wrist = self.features(observation.images["wrist"])
        proprio = observation.proprio
        target = np.array([-0.1, 0.1, 1.05]) + 0.05 * (agent[:3] - wrist[:3])
        delta = np.clip(self.gain * (target - proprio["eef_pos"]), -1, 1)
        rotation = 0.5 * np.array([agent[3], agent[4] + wrist[3], wrist[4]]) + 0.01 * proprio["eef_quat"][:3]
        gripper = np.clip(-1.0 + 0.2 * self.calls + self.bias + proprio["gripper_qpos"].sum(), -1, 1)
        self.calls += 1
        rows = [np.concatenate([delta * (1 - 0.2 * i), np.clip(rotation, -1, 1), [gripper]]) for i in range(3)]
        return np.stack(rows)
