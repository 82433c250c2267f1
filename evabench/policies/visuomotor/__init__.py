"""The reference policy `visuomotor`: a small vision-and-language network trained here.

Unlike the oracle it sees what a VLA sees: the agent-view and wrist cameras,
the proprioception and the instruction, never the simulator's object state. It
is trained by behaviour cloning on the oracle's demonstrations and DAgger
rounds labelled by the oracle (`evabench demos`, `evabench train`; the whole
recipe is `scripts/train_visuomotor.sh`). On this CPU a step costs a few
milliseconds, so it can be attacked along all three variation axes in CI.

    policy = VisuomotorPolicy("submissions/visuomotor/policy.pt")
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from evabench.policy import PolicyInterface, TaskContext
from evabench.sim.render import Camera
from evabench.sim.scene import Observation


def proprio_vector(proprio) -> np.ndarray:
    """eef_pos (3), eef_quat (4, its sign fixed so x >= 0: the hand points down in LIBERO), gripper_qpos (2)."""
    quat = np.asarray(proprio["eef_quat"], dtype=np.float32)
    if quat[0] < 0:
        quat = -quat
    return np.concatenate(
        [np.asarray(proprio["eef_pos"], dtype=np.float32), quat, np.asarray(proprio["gripper_qpos"], dtype=np.float32)]
    )


def downsample(images: np.ndarray, factor: int) -> np.ndarray:
    """(..., H, W, 3) uint8 -> (..., H/f, W/f, 3) uint8: each f x f block's mean, rounded (integer arithmetic)."""
    if factor == 1:
        return images
    *lead, h, w, c = images.shape
    if h % factor or w % factor:
        raise ValueError(f"images of {h}x{w} cannot be downsampled by {factor}")
    blocks = images.reshape(*lead, h // factor, factor, w // factor, factor, c).astype(np.uint32)
    return ((blocks.sum(axis=(-4, -2)) + factor * factor // 2) // (factor * factor)).astype(np.uint8)


class VisuomotorPolicy:
    """Loads the weights file `weights`; `threads` caps torch's CPU threads (1 keeps workers from contending)."""

    def __init__(self, weights: str | Path, threads: int = 1):
        import torch

        from evabench.policies.visuomotor.model import ModelConfig, VisuomotorNet

        torch.set_num_threads(int(threads))
        saved = torch.load(Path(weights), map_location="cpu", weights_only=True)
        self.net = VisuomotorNet(ModelConfig.from_json(saved["config"]))
        self.net.load_state_dict(saved["state_dict"])
        self.net.eval()
        config = self.net.config
        self.interface = PolicyInterface(
            cameras=tuple(Camera(name, config.camera_size, config.camera_size) for name in config.cameras),
            proprio=True,
            execute_steps=1,
        )
        self.factor = config.camera_size // config.image_size
        self.current: TaskContext | None = None
        self.language: dict[int, torch.Tensor] = {}
        """Each running episode's instruction embedding, by its slot (the only per-episode state)."""

    def reset(self, task: TaskContext) -> None:
        import torch

        with torch.no_grad():
            self.language[task.slot] = self.net.embed([self.net.tokens(task.instruction)])
        self.current = task

    def act(self, observation: Observation) -> np.ndarray:
        if self.current is None:
            raise RuntimeError("act() before reset()")
        return self.act_batch([observation], [self.current])[0]

    def act_batch(self, observations: Sequence[Observation], tasks: Sequence[TaskContext]) -> list[np.ndarray]:
        """Several episodes' actions, each with its own instruction, each from a forward pass of its own.

        One pass over the whole batch computed other numbers than the same rows one at a time (torch picks
        its kernels by batch size: the first action differed by about 5e-7), so the batched executor gave
        this policy other episodes than every other executor and verify. Row by row, the actions are `act`'s
        bit for bit; what that costs is the batch's saving, about 2 ms of an episode step that spends 60 to
        160 ms drawing (`python -m bench --only batch`: 10 calls 50 ms, one batch of 10 27 ms, 2026-12-20).
        """
        if any(t.slot not in self.language for t in tasks):
            raise RuntimeError("act() before reset()")
        return [self._forward(observation, task) for observation, task in zip(observations, tasks, strict=True)]

    def _forward(self, observation: Observation, task: TaskContext) -> np.ndarray:
        import torch

        from evabench.policies.visuomotor.model import pixels, to_action

        images = {
            name: pixels(downsample(observation.images[name][None], self.factor)) for name in self.net.config.cameras
        }
        proprio = torch.from_numpy(proprio_vector(observation.proprio)[None])
        with torch.no_grad():
            return to_action(self.net(images, proprio, self.language[task.slot]))[0].numpy().astype(np.float64)
