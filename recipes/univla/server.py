"""UniVLA's LIBERO policy as a vla-eval model server: what evabench's `VlaEvalPolicy` attacks.

No stack ships a server for UniVLA (OpenDriveLab/UniVLA), so this one wraps the
inference of UniVLA's own LIBERO evaluation (`experiments/robot/libero/run_libero_eval.py`),
importing its functions rather than restating them:

    image       the agent-view image turned 180 degrees (vla-eval's LIBERO observation already is), then
                UniVLA's `resize_image` (a JPEG round trip and a 224 x 224 Lanczos resize, as its datasets)
    prompt      the instruction, with the latent-action tokens of the previous step as history
    latent      `get_vla_latent_action` (sampling, temperature 0.75, top-p 0.9: the policy is stochastic)
    action      its `ActionDecoder` (a window of 12 predicted steps, ensembled over time), un-normalized
                with the checkpoint's q01 / q99 statistics of the suite, the gripper mapped from [0, 1] to
                {-1, +1} and inverted (`normalize_gripper_action`, `invert_gripper_action`)

The history (the previous latent actions and the decoder's window) is an
episode's: it is kept per connection and started afresh at every `episode_start`,
as UniVLA's evaluation does at each episode. The suite (hence the statistics'
key, `<suite>` or `<suite>_no_noops`) comes from the episode's task, falling
back to `--args.suite`; UniVLA has one fine-tuned checkpoint and action decoder
per LIBERO suite, so serve each with its own server.

Run it in UniVLA's LIBERO evaluation environment with vla-eval installed (see README.md):

    python recipes/univla/server.py --address 0.0.0.0:8000 --args.univla_root /path/to/UniVLA \\
        --args.checkpoint /path/to/univla-libero-goal --args.action_decoder /path/to/action_decoder.pt \\
        --args.suite libero_goal
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np
from vla_eval.model_servers.base import SessionContext
from vla_eval.model_servers.predict import PredictModelServer
from vla_eval.specs import GRIPPER_CLOSE_POS, IMAGE_RGB, LANGUAGE, POSITION_DELTA, ROTATION_AA, DimSpec
from vla_eval.types import Action, Observation

logger = logging.getLogger(__name__)

#: UniVLA's LIBERO evaluation: 224 x 224 inputs, 10 wait steps, LIBERO's environment seeded with 0.
IMAGE_SIZE = 224
NUM_STEPS_WAIT = 10
ENV_SEED = 0
#: Token ids of UniVLA's 32 latent-action tokens start after the LLaMA vocabulary.
FIRST_LATENT_TOKEN = 32001
SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")


def _load_decoder_weights(path: str) -> Any:
    import torch

    return torch.load(path, map_location="cpu")


@dataclass
class _Episode:
    """One connection's running episode: its statistics' key, its decoder (whose window is the episode's) and
    its latent-action history."""

    unnorm_key: str
    decoder: Any
    history: list[str] = field(default_factory=lambda: [""])


class UniVLALiberoServer(PredictModelServer):
    """UniVLA fine-tuned on one LIBERO suite, served over vla-eval's protocol; see the module docstring."""

    def __init__(
        self,
        checkpoint: str,
        action_decoder: str,
        suite: str = "libero_goal",
        univla_root: str = ".",
        window_size: int = 12,
        center_crop: bool = True,
        load_in_8bit: bool = False,
        load_in_4bit: bool = False,
    ) -> None:
        super().__init__()  # one action per observation: the decoder ensembles its window itself
        if suite not in SUITES:
            raise ValueError(f"unknown LIBERO suite '{suite}' (choose {', '.join(SUITES)})")
        if univla_root not in sys.path:
            sys.path.insert(0, univla_root)  # UniVLA's `experiments` package is not installed, only its checkout
        from experiments.robot.libero.libero_utils import resize_image
        from experiments.robot.libero.run_libero_eval import ActionDecoder
        from experiments.robot.openvla_utils import get_processor, get_vla, get_vla_latent_action
        from experiments.robot.robot_utils import invert_gripper_action, normalize_gripper_action

        self._resize_image = resize_image
        self._latent_action = get_vla_latent_action
        self._normalize_gripper = normalize_gripper_action
        self._invert_gripper = invert_gripper_action
        self._action_decoder = ActionDecoder
        self.checkpoint, self.suite, self.window_size, self.center_crop = checkpoint, suite, window_size, center_crop

        # the settings UniVLA's get_vla / get_processor read from their evaluation config
        cfg = SimpleNamespace(pretrained_checkpoint=checkpoint, load_in_8bit=load_in_8bit, load_in_4bit=load_in_4bit,
                              task_suite_name=suite, center_crop=center_crop)  # fmt: skip
        self.vla = get_vla(cfg)
        self.processor = get_processor(cfg)
        first = ActionDecoder(window_size)
        first.net.load_state_dict(_load_decoder_weights(action_decoder))
        self._decoder_net = first.net.to(self._device()).eval()
        self._decoders: dict[str, Any] = {}
        """Per connection: a decoder sharing the weights, its window reset at each episode_start."""
        self._episodes: dict[str, _Episode] = {}
        logger.info("UniVLA %s (%s) ready, decoder %s", checkpoint, suite, action_decoder)

    def _device(self) -> Any:
        import torch

        return torch.device("cuda:0" if torch.cuda.is_available() else "cpu")

    # -- what it asks for and gives

    def get_observation_params(self) -> dict[str, Any]:
        # agent-view only (UniVLA takes no wrist image and no proprio), UniVLA's waits and environment seed
        return {"num_steps_wait": NUM_STEPS_WAIT, "env_seed": ENV_SEED}

    def get_action_spec(self) -> dict[str, DimSpec]:
        return {"position": POSITION_DELTA, "rotation": ROTATION_AA, "gripper": GRIPPER_CLOSE_POS}

    def get_observation_spec(self) -> dict[str, DimSpec]:
        return {"agentview": IMAGE_RGB, "language": LANGUAGE}

    # -- episodes

    def _unnorm_key(self, suite: str) -> str:
        stats = getattr(self.vla, "norm_stats", {}) or {}
        for key in (suite, f"{suite}_no_noops"):
            if key in stats:
                return key
        raise ValueError(
            f"checkpoint {self.checkpoint} has no action statistics for {suite} (it has {', '.join(sorted(stats))}); "
            "serve that suite's UniVLA checkpoint"
        )

    async def on_episode_start(self, config: dict[str, Any], ctx: SessionContext) -> None:
        await super().on_episode_start(config, ctx)
        task = config.get("task") or {}
        key = self._unnorm_key(str(task.get("suite") or self.suite))
        decoder = self._decoders.get(ctx.session_id)
        if decoder is None:
            decoder = self._decoders[ctx.session_id] = self._action_decoder(self.window_size)
            decoder.net = self._decoder_net  # the weights are shared by every connection
        decoder.reset()
        self._episodes[ctx.session_id] = _Episode(unnorm_key=key, decoder=decoder)

    async def on_episode_end(self, result: dict[str, Any], ctx: SessionContext) -> None:
        await super().on_episode_end(result, ctx)
        self._episodes.pop(ctx.session_id, None)

    def predict(self, obs: Observation, ctx: SessionContext) -> Action:
        episode = self._episodes.get(ctx.session_id)
        if episode is None:
            raise RuntimeError("an observation before episode_start: the episode's history is undefined")
        image = np.asarray(obs["images"]["agentview"], dtype=np.uint8)  # already turned 180 degrees by vla-eval
        image = self._resize_image(image, (IMAGE_SIZE, IMAGE_SIZE))
        latent, visual, generated = self._latent_action(
            self.vla,
            self.processor,
            self.checkpoint,
            {"full_image": image},
            obs["task_description"],
            episode.unnorm_key,
            center_crop=self.center_crop,
            hist_action=episode.history[-1],
        )
        episode.history.append("".join(f"<ACT_{int(t) - FIRST_LATENT_TOKEN}>" for t in generated[0]))
        stats = self.vla.get_action_stats(episode.unnorm_key)
        low, high = np.asarray(stats["q01"]), np.asarray(stats["q99"])
        mask = stats.get("mask", np.ones_like(low, dtype=bool))
        action = episode.decoder(latent, visual, mask, low, high)
        action = self._invert_gripper(self._normalize_gripper(np.asarray(action, dtype=np.float64), binarize=True))
        return {"actions": np.asarray(action, dtype=np.float32)}


if __name__ == "__main__":
    from vla_eval.model_servers.serve import run_server

    run_server(UniVLALiberoServer)
