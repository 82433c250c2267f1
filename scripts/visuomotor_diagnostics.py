"""What a visuomotor policy's training data and weights say, read from the files alone (no episode run).

    .venv/bin/python scripts/visuomotor_diagnostics.py demos FOLDER...
    .venv/bin/python scripts/visuomotor_diagnostics.py labels FOLDER...
    .venv/bin/python scripts/visuomotor_diagnostics.py instructions WEIGHTS FOLDER [--rows 300]

demos: per task file, how many demonstrations succeeded and their steps.
labels: per task file, how far the labels (the oracle's action at each state) are from what was executed
    (the noisy oracle in a demonstration, the learner in a DAgger round): the mean squared difference of the
    six arm commands and the share of steps whose gripper command differs, over finished and failed episodes.
instructions: does the network read the instruction? On up to `--rows` steps of each task of FOLDER, the arm
    commands' mean squared error against the labels with each of the folder's instructions given in turn;
    a network that reads its instruction is far better with the task's own (the diagonal).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


@dataclass(frozen=True)
class TaskLabels:
    file: str
    task: int
    episodes: int
    finished: int
    steps: int
    arm_mse: tuple[float, float]
    """(finished episodes, failed episodes): the mean over episodes of each one's mean squared difference."""
    gripper_differs: tuple[float, float]
    """(finished, failed): the mean over episodes of the share of steps whose gripper command differs."""


def task_files(folders: list[Path]) -> list[Path]:
    return sorted(p for folder in folders for p in Path(folder).glob("*_demo.hdf5"))


def label_distances(path: Path) -> TaskLabels:
    import h5py

    with h5py.File(path, "r") as f:
        data = f["data"]
        rows = {True: ([], []), False: ([], [])}  # finished -> (arm mse, gripper differs) per episode
        steps, task = 0, -1
        for name in data:
            demo = data[name]
            task = int(demo.attrs["task"])
            labels = demo["actions"][()]
            executed = demo["executed_actions"][()] if "executed_actions" in demo else labels
            steps += len(labels)
            arm, gripper = rows[bool(demo.attrs["success"])]
            arm.append(float(((labels[:, :6] - executed[:, :6]) ** 2).mean()))
            gripper.append(float((np.sign(labels[:, 6]) != np.sign(executed[:, 6])).mean()))

    def mean(values: list[float]) -> float:
        return float(np.mean(values)) if values else float("nan")

    return TaskLabels(
        file=path.name,
        task=task,
        episodes=len(rows[True][0]) + len(rows[False][0]),
        finished=len(rows[True][0]),
        steps=steps,
        arm_mse=(mean(rows[True][0]), mean(rows[False][0])),
        gripper_differs=(mean(rows[True][1]), mean(rows[False][1])),
    )


def instruction_errors(weights: Path, folder: Path, rows: int = 300, seed: int = 0) -> tuple[np.ndarray, list[str]]:
    """(errors, instructions): errors[i, j] is the arm MSE on task i's steps given instruction j."""
    import torch

    from evabench.policies.visuomotor.model import ModelConfig, VisuomotorNet, pixels
    from evabench.policies.visuomotor.train import load_demos

    saved = torch.load(weights, map_location="cpu", weights_only=True)
    net = VisuomotorNet(ModelConfig.from_json(saved["config"]))
    net.load_state_dict(saved["state_dict"])
    net.eval()
    demos = load_demos([folder], net.config.cameras, True, net.config.image_size)
    rng = np.random.default_rng(seed)
    n = len(demos.instructions)
    errors = np.zeros((n, n))
    with torch.no_grad():
        language = net.embed([net.tokens(text) for text in demos.instructions])
        for i in range(n):
            chosen = np.flatnonzero(demos.instruction == i)
            chosen = np.sort(rng.choice(chosen, min(rows, len(chosen)), replace=False))
            images = {c: pixels(demos.images[c][chosen]) for c in net.config.cameras}
            proprio, target = torch.from_numpy(demos.proprio[chosen]), torch.from_numpy(demos.actions[chosen])
            for j in range(n):
                output = net(images, proprio, language[j : j + 1].expand(len(chosen), -1))
                errors[i, j] = float(((output[:, :6] - target[:, :6]) ** 2).mean())
    return errors, demos.instructions


def shown(value: float, form: str) -> str:
    """A number as `form` gives it; '-' where there were no episodes to measure."""
    return "-" if np.isnan(value) else format(value, form)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("demos").add_argument("folders", nargs="+", type=Path)
    commands.add_parser("labels").add_argument("folders", nargs="+", type=Path)
    instructions = commands.add_parser("instructions")
    instructions.add_argument("weights", type=Path)
    instructions.add_argument("folder", type=Path)
    instructions.add_argument("--rows", type=int, default=300)
    args = parser.parse_args(argv)

    if args.command in ("demos", "labels"):
        files = task_files(args.folders)
        if not files:
            parser.error(f"no *_demo.hdf5 files in {', '.join(map(str, args.folders))}")
        for path in files:
            t = label_distances(path)
            line = f"{path.parent.name}/{t.file}: task {t.task}, {t.finished} of {t.episodes} finished, {t.steps} steps"
            if args.command == "labels":
                arm = [shown(x, ".3f") for x in t.arm_mse]
                gripper = [shown(x, ".0%") for x in t.gripper_differs]
                line += (
                    f"; label - executed arm MSE {arm[0]} finished, {arm[1]} failed; "
                    f"gripper differs {gripper[0]} finished, {gripper[1]} failed"
                )
            print(line)
        return
    errors, texts = instruction_errors(args.weights, args.folder, args.rows)
    others = (errors.sum(1) - np.diag(errors)) / max(len(texts) - 1, 1)
    print("arm MSE on each task's steps, given its own instruction and (mean) the others'")
    for i, text in enumerate(texts):
        print(f"{errors[i, i]:7.3f} {others[i]:7.3f}  {text}")
    print(json.dumps({"errors": errors.round(4).tolist(), "instructions": texts}))


if __name__ == "__main__":
    main()
