"""Behaviour cloning of the visuomotor policy from demonstration folders.

`evabench train DEMOS... --out FOLDER --seed S` reads every per-task file
(`*_demo.hdf5`, LIBERO's layout, as `evabench demos` writes them) of the given
folders, holds out every 20th demo for validation (none with fewer than 20), and trains with AdamW and a
cosine learning rate: mean squared error on the six arm commands plus binary
cross-entropy on the gripper (closed or open). Images are shifted by up to
`shift` pixels at random (replicate padding), each camera on its own.

The folder gets `policy.pt` (weights, model configuration, normalization)
after every epoch, `checkpoint.pt` (optimizer and epoch, to resume a killed
training exactly), `train_log.csv` and `loss.svg` (the loss curves) and
`train.json` (the options, the data's sha256, the init states and the mix of
variations trained on, the time taken). The same data,
options and seed give the same weights on the same machine: every random draw
comes from the seed, and torch runs deterministic kernels on a fixed number of
threads.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from evabench.errors import UserError
from evabench.files import atomic_file, write_atomic
from evabench.seeding import derive_rng

WEIGHTS_FILE = "policy.pt"
CHECKPOINT_FILE = "checkpoint.pt"
LOG_FILE = "train_log.csv"
VALIDATION_EVERY = 20


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 20
    image_size: int = 64
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    shift: int = 4
    gripper_weight: float = 0.5
    seed: int = 0
    threads: int = 2
    channels: int = 16
    hidden: int = 256
    include_failures: bool = True


@dataclass
class Demos:
    """Every step of the demonstrations, in memory."""

    images: dict[str, np.ndarray]
    """camera -> (N, H, W, 3) uint8."""
    proprio: np.ndarray
    """(N, 9) float32."""
    actions: np.ndarray
    """(N, 7) float32 labels."""
    instruction: np.ndarray
    """(N,) index into `instructions`."""
    instructions: list[str]
    demo: np.ndarray
    """(N,) which demo each step belongs to (running count over all files)."""
    files: list[Path]
    camera_size: int
    """The size the images were rendered at."""
    episodes: list[dict] = field(default_factory=list)
    """Per demo loaded: its suite, task, init state, variation (None for a clean one), steps and success."""

    def __len__(self) -> int:
        return len(self.actions)

    def data_summary(self) -> dict:
        """What the weights were trained on: the init states seen per suite (for the hold-out check) and the
        mix, demos and steps per variation."""
        inits: dict[str, set[int]] = {}
        mix: dict[str, dict[str, int]] = {}
        for e in self.episodes:
            inits.setdefault(e["suite"], set()).add(e["init"])
            share = mix.setdefault(e["variation"] or "clean", {"demos": 0, "steps": 0, "failed": 0})
            share["demos"] += 1
            share["steps"] += e["steps"]
            share["failed"] += not e["success"]
        return {
            "init_states": {suite: sorted(v) for suite, v in sorted(inits.items())},
            "mix": dict(sorted(mix.items())),
        }


def load_demos(
    folders: Sequence[Path], cameras: Sequence[str], include_failures: bool = True, image_size: int | None = None
) -> Demos:
    """Every step of every per-task file in `folders`; images downsampled to `image_size` if given."""
    import h5py

    from evabench.data.demos import IMAGE_KEYS
    from evabench.policies.visuomotor import downsample, proprio_vector

    files = sorted(p for folder in folders for p in Path(folder).glob("*_demo.hdf5"))
    if not files:
        raise UserError(f"no demonstration files (*_demo.hdf5) in {', '.join(map(str, folders))}")
    images: dict[str, list[np.ndarray]] = {c: [] for c in cameras}
    proprio, actions, instruction, demo_index = [], [], [], []
    episodes: list[dict] = []
    instructions: list[str] = []
    sizes: set[int] = set()
    count = 0
    for path in files:
        with h5py.File(path, "r") as f:
            problem = json.loads(f["data"].attrs["problem_info"])
            text = problem["language_instruction"]
            if text not in instructions:
                instructions.append(text)
            for name in sorted(f["data"], key=lambda k: int(k.split("_")[1])):
                demo = f["data"][name]
                if not include_failures and not demo.attrs["success"]:
                    continue
                obs = demo["obs"]
                n = int(demo.attrs["num_samples"])
                for camera in cameras:
                    if IMAGE_KEYS[camera] not in obs:
                        raise UserError(f"{path}: {name} has no {IMAGE_KEYS[camera]} images")
                    raw = obs[IMAGE_KEYS[camera]][()]
                    camera_size = raw.shape[1]
                    factor = camera_size // image_size if image_size else 1
                    if factor < 1 or camera_size != factor * (image_size or camera_size):
                        raise UserError(f"{path}: {camera_size}-pixel images cannot be downsampled to {image_size}")
                    images[camera].append(downsample(raw, factor))
                    sizes.add(camera_size)
                columns = (obs["ee_pos"][()], obs["ee_quat"][()], obs["gripper_states"][()])
                vectors = [
                    proprio_vector({"eef_pos": p, "eef_quat": q, "gripper_qpos": g})
                    for p, q, g in zip(*columns, strict=True)
                ]
                proprio.append(np.stack(vectors))
                actions.append(demo["actions"][()].astype(np.float32))
                instruction.append(np.full(n, instructions.index(text)))
                demo_index.append(np.full(n, count))
                count += 1
                episodes.append({
                    "suite": problem.get("suite") or "unrecorded", "task": int(demo.attrs["task"]),
                    "init": int(demo.attrs["init"]), "variation": demo.attrs.get("variation") or None,
                    "steps": n, "success": bool(demo.attrs["success"]),
                })  # fmt: skip
    return Demos(
        images={c: np.concatenate(v) for c, v in images.items()},
        proprio=np.concatenate(proprio).astype(np.float32),
        actions=np.concatenate(actions),
        instruction=np.concatenate(instruction),
        instructions=instructions,
        demo=np.concatenate(demo_index),
        files=files,
        camera_size=sizes.pop() if len(sizes) == 1 else _mixed(sizes) if sizes else 0,  # 0: no camera
        episodes=episodes,
    )


def _mixed(sizes: set[int]) -> int:
    raise UserError(f"the demonstrations mix image sizes ({', '.join(map(str, sorted(sizes)))})")


def shifted(batch: np.ndarray, pad: int, rng: np.random.Generator) -> np.ndarray:
    """Each (H, W, 3) image moved by up to `pad` pixels, edges replicated."""
    if pad <= 0:
        return batch
    n, h, w, _ = batch.shape
    padded = np.pad(batch, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    dy, dx = rng.integers(0, 2 * pad + 1, n), rng.integers(0, 2 * pad + 1, n)
    return np.stack([padded[i, dy[i] : dy[i] + h, dx[i] : dx[i] + w] for i in range(n)])


def file_digest(paths: Sequence[Path]) -> str:
    digest = hashlib.sha256()
    for path in paths:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def train(
    folders: Sequence[Path],
    out: Path,
    config: TrainConfig = TrainConfig(),
    *,
    cameras: Sequence[str] = ("agentview", "wrist"),
    init: Path | None = None,
    stream=sys.stderr,
) -> Path:
    """Train (or resume training) and return the weights file."""
    import torch

    torch.set_num_threads(config.threads)
    torch.use_deterministic_algorithms(True)
    torch.manual_seed(config.seed)
    out.mkdir(parents=True, exist_ok=True)
    began = time.perf_counter()
    demos = load_demos(folders, cameras, config.include_failures, config.image_size)
    net, model_config = _network(demos, config, cameras, init)
    validation = demos.demo % VALIDATION_EVERY == VALIDATION_EVERY - 1
    train_rows, val_rows = np.flatnonzero(~validation), np.flatnonzero(validation)
    if len(train_rows) == 0:
        raise UserError("the demonstrations have no steps to train on")
    if init is None:  # a network trained on from `init` keeps the normalization it learned with
        net.proprio_mean.copy_(torch.from_numpy(demos.proprio[train_rows].mean(0)))
        net.proprio_std.copy_(torch.from_numpy(demos.proprio[train_rows].std(0) + 1e-3))
    fitting = _Fitting(net, demos, config, cameras, train_rows)
    data_sha = file_digest(demos.files)
    checkpoint_path = out / CHECKPOINT_FILE
    first_epoch, log = fitting.resume(checkpoint_path, data_sha, stream)
    stream.write(
        f"{len(demos)} steps from {int(demos.demo.max()) + 1} demos in {len(demos.files)} files "
        f"({len(train_rows)} train, {len(val_rows)} validation); {fitting.total_steps} gradient steps\n"
    )
    for epoch in range(first_epoch, config.epochs):
        log.append(fitting.epoch(epoch, val_rows, stream))
        row = log[-1]
        stream.write(
            f"\repoch {epoch + 1}/{config.epochs}: train {row['train_loss']:.4f} (arm {row['train_arm_mse']:.4f}, "
            f"gripper {row['train_gripper_bce']:.4f}), validation {row['val_loss']:.4f}, {row['seconds']:.0f} s\x1b[K\n"
        )
        _save_atomic(torch, {"config": model_config.to_json(), "state_dict": net.state_dict()}, out / WEIGHTS_FILE)
        _save_atomic(torch, {**fitting.state(), "epoch": epoch + 1, "log": log, "data_sha256": data_sha,
                             "train_config": asdict(config)}, checkpoint_path)  # fmt: skip
        write_log(log, out)
    _write_record(out, demos, data_sha, config, init, began, log)
    write_submission(out, model_config, config)
    return out / WEIGHTS_FILE


def _network(demos: Demos, config: TrainConfig, cameras: Sequence[str], init: Path | None):
    """The network for these demonstrations (its vocabulary their instructions' words), from `init`'s weights
    when given (whose model configuration must match); returns (network, model configuration)."""
    import torch

    from evabench.policies.visuomotor.model import UNKNOWN, ModelConfig, VisuomotorNet, words

    vocab = (UNKNOWN, *sorted({w for text in demos.instructions for w in words(text)}))
    model_config = ModelConfig(
        cameras=tuple(cameras),
        camera_size=demos.camera_size,
        image_size=config.image_size,
        vocab=vocab,
        channels=config.channels,
        hidden=config.hidden,
    )
    net = VisuomotorNet(model_config)
    if init is not None:
        saved = torch.load(init, map_location="cpu", weights_only=True)
        if ModelConfig.from_json(saved["config"]) != model_config:
            raise UserError(f"{init}: its model configuration differs from this training's")
        net.load_state_dict(saved["state_dict"])
    return net, model_config


class _Fitting:
    """The optimization of one training: AdamW on a cosine schedule over the training rows, an epoch at a time,
    each epoch's order and image shifts drawn from the seed and the epoch alone (so a resumed training is the
    uninterrupted one)."""

    def __init__(self, net, demos: Demos, config: TrainConfig, cameras: Sequence[str], train_rows: np.ndarray):
        import torch

        self.net, self.demos, self.config, self.cameras, self.train_rows = net, demos, config, cameras, train_rows
        self.tokens = [net.tokens(text) for text in demos.instructions]
        self.optimizer = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        self.batches = math.ceil(len(train_rows) / config.batch_size)
        self.total_steps = total = config.epochs * self.batches
        self.schedule = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda step: 0.5 * (1 + math.cos(math.pi * min(step, total) / total))
        )

    def state(self) -> dict:
        return {
            "state_dict": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "schedule": self.schedule.state_dict(),
        }

    def resume(self, path: Path, data_sha: str, stream) -> tuple[int, list[dict]]:
        """(the first epoch to train, the log so far): from the checkpoint at `path` when there is one, which
        must belong to this training (the same data and options)."""
        import torch

        if not path.exists():
            return 0, []
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
        if checkpoint["data_sha256"] != data_sha or checkpoint["train_config"] != asdict(self.config):
            raise UserError(f"{path} belongs to another training (data or options differ); remove it")
        self.net.load_state_dict(checkpoint["state_dict"])
        self.optimizer.load_state_dict(checkpoint["optimizer"])
        self.schedule.load_state_dict(checkpoint["schedule"])
        stream.write(f"resuming after epoch {int(checkpoint['epoch'])}\n")
        return int(checkpoint["epoch"]), list(checkpoint["log"])

    def losses(self, rows: np.ndarray, rng: np.random.Generator | None):
        """(arm MSE, gripper BCE) of the network on `rows`, their images shifted by `rng` when given."""
        import torch
        from torch.nn import functional as F

        from evabench.policies.visuomotor.model import pixels

        demos, images = self.demos, {}
        for camera in self.cameras:
            raw = demos.images[camera][rows]
            if rng is not None:
                raw = shifted(raw, self.config.shift, rng)
            images[camera] = pixels(raw)
        language = self.net.embed([self.tokens[i] for i in demos.instruction[rows]])
        target = torch.from_numpy(demos.actions[rows])
        output = self.net(images, torch.from_numpy(demos.proprio[rows]), language)
        arm = F.mse_loss(output[:, :6], target[:, :6])
        gripper = F.binary_cross_entropy_with_logits(output[:, 6], (target[:, 6] > 0).float())
        return arm, gripper

    def epoch(self, epoch: int, val_rows: np.ndarray, stream) -> dict:
        """Train one epoch, then validate; returns its log row."""
        config = self.config
        rng = derive_rng(config.seed, "train", epoch)
        order = rng.permutation(self.train_rows)
        self.net.train()
        sums = np.zeros(3)
        began = time.perf_counter()
        for b in range(self.batches):
            rows = order[b * config.batch_size : (b + 1) * config.batch_size]
            arm, gripper = self.losses(rows, rng)
            loss = arm + config.gripper_weight * gripper
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            self.schedule.step()
            sums += [loss.item() * len(rows), arm.item() * len(rows), gripper.item() * len(rows)]
            _progress(stream, epoch, config.epochs, b + 1, self.batches, sums[0] / ((b + 1) * config.batch_size),
                      time.perf_counter() - began)  # fmt: skip
        train_loss, train_arm, train_gripper = (float(x) for x in sums / len(self.train_rows))
        val_arm, val_gripper = _validate(self.net, val_rows, config.batch_size, self.losses)
        return {"epoch": epoch + 1, "lr": float(self.schedule.get_last_lr()[0]), "train_loss": train_loss,
                "train_arm_mse": train_arm, "train_gripper_bce": train_gripper,
                "val_loss": val_arm + config.gripper_weight * val_gripper, "val_arm_mse": val_arm,
                "val_gripper_bce": val_gripper, "seconds": time.perf_counter() - began}  # fmt: skip


def _write_record(out: Path, demos: Demos, data_sha: str, config: TrainConfig, init, began: float, log) -> None:
    """train.json: what the weights were trained on (files, steps, init states and mix) and how."""
    import torch

    record = {
        "data": [str(f) for f in demos.files],
        "data_sha256": data_sha,
        "steps": len(demos),
        "demos": int(demos.demo.max()) + 1,
        **demos.data_summary(),
        "train_config": asdict(config),
        "init": str(init) if init else None,
        "torch": torch.__version__,
        "seconds_this_call": round(time.perf_counter() - began, 1),
        "seconds_training": round(sum(row["seconds"] for row in log), 1),
        "weights_sha256": file_digest([out / WEIGHTS_FILE]),
    }
    write_atomic(out / "train.json", json.dumps(record, indent=2) + "\n")


SUBMISSION_NOTES = (
    "The learned reference: a CNN per camera (FiLM-conditioned on the instruction, spatial-softmax keypoints) "
    "and an MLP head, trained on this CPU by behaviour cloning of the oracle's demonstrations and DAgger rounds "
    "labelled by the oracle (scripts/train_visuomotor.sh). It sees the agent-view and wrist cameras, the "
    "proprioception and the instruction; never the simulator's object state."
)


def write_submission(out: Path, model_config, config: TrainConfig) -> Path:
    """A submission.yaml beside the weights, so the training folder can be run, served or submitted.

    Its name is the folder's (a submission's name matches its folder), made lower-case.
    """
    import re

    import yaml

    name = re.sub(r"[^a-z0-9._-]", "-", out.resolve().name.lower()).lstrip("._-") or "visuomotor"
    document = {
        "name": name,
        "display_name": "Visuomotor BC + DAgger (evabench reference)",
        "authors": ["evabench developers"],
        "license": "MIT",
        "policy": {
            "entry": "evabench.policies.visuomotor:VisuomotorPolicy",
            "kwargs": {"weights": WEIGHTS_FILE},
            "call_timeout": 10,
        },
        "observes": {
            "cameras": [
                {"name": c, "height": model_config.camera_size, "width": model_config.camera_size}
                for c in model_config.cameras
            ],
            "proprio": True,
        },
        "privileged": False,
        "weights": [{"path": WEIGHTS_FILE, "sha256": file_digest([out / WEIGHTS_FILE])}],
        "notes": f"{SUBMISSION_NOTES} Training seed {config.seed}.",
    }
    path = out / "submission.yaml"
    write_atomic(path, yaml.safe_dump(document, sort_keys=False, width=100))
    return path


def _validate(net, rows: np.ndarray, batch_size: int, losses) -> tuple[float, float]:
    import torch

    if len(rows) == 0:
        return math.nan, math.nan
    net.eval()
    sums = np.zeros(2)
    with torch.no_grad():
        for start in range(0, len(rows), batch_size):
            chunk = rows[start : start + batch_size]
            arm, gripper = losses(chunk, None)
            sums += [arm.item() * len(chunk), gripper.item() * len(chunk)]
    return float(sums[0] / len(rows)), float(sums[1] / len(rows))


def _progress(stream, epoch: int, epochs: int, batch: int, batches: int, loss: float, elapsed: float) -> None:
    if batch % 10 and batch != batches:
        return
    eta = elapsed / batch * (batches - batch)
    bar = "#" * int(20 * batch / batches)
    stream.write(
        f"\repoch {epoch + 1}/{epochs} [{bar:<20}] {batch}/{batches} loss {loss:.4f} "
        f"epoch ETA {time.strftime('%M:%S', time.gmtime(eta))}\x1b[K"
    )
    stream.flush()


def _save_atomic(torch, obj, path: Path) -> None:
    partial = path.with_suffix(".partial")
    torch.save(obj, partial)
    os.replace(partial, path)


def write_log(log: list[dict], out: Path) -> None:
    """The per-epoch losses as CSV, and as a plot beside the weights."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with atomic_file(out / LOG_FILE) as f:
        writer = csv.DictWriter(f, fieldnames=list(log[0]))
        writer.writeheader()
        writer.writerows(log)
    epochs = [row["epoch"] for row in log]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot(epochs, [row["train_loss"] for row in log], label="train", color="#1f6feb")
    ax.plot(epochs, [row["val_loss"] for row in log], label="validation", color="#d1242f")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (arm MSE + weighted gripper BCE)")
    ax.set_yscale("log")
    ax.legend(frameon=False)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    plt.rcParams["svg.hashsalt"] = "evabench"
    with atomic_file(out / "loss.svg", "wb") as f:
        fig.savefig(f, format="svg", metadata={"Date": None})
    plt.close(fig)
