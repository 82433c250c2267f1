"""scripts/visuomotor_diagnostics.py: the label distances and the instruction test, on files made here whose
answers are known."""

from __future__ import annotations

import io
import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from evabench.data.demos import IMAGE_KEYS
from tests.helpers import REPO

sys.path.insert(0, str(REPO / "scripts"))
import visuomotor_diagnostics as diagnostics  # noqa: E402

SIZE = 16


def write_task_file(path, task: int, instruction: str, episodes: list[dict]) -> None:
    """A per-task file in LIBERO's layout (as `evabench demos` merges them): each episode a dict of its
    `actions` (labels), optional `executed`, `images` (camera -> (n, SIZE, SIZE, 3) uint8) and `success`."""
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["problem_info"] = json.dumps(
            {"problem_name": path.stem, "language_instruction": instruction, "suite": "libero_object"}
        )
        for i, episode in enumerate(episodes):
            demo = data.create_group(f"demo_{i}")
            labels = np.asarray(episode["actions"], dtype=np.float64)
            n = len(labels)
            demo.create_dataset("actions", data=labels)
            if "executed" in episode:
                demo.create_dataset("executed_actions", data=np.asarray(episode["executed"], dtype=np.float64))
            obs = demo.create_group("obs")
            for camera, key in IMAGE_KEYS.items():
                obs.create_dataset(key, data=episode["images"][camera])
            obs.create_dataset("ee_pos", data=np.zeros((n, 3)))
            obs.create_dataset("ee_quat", data=np.tile([1.0, 0, 0, 0], (n, 1)))
            obs.create_dataset("gripper_states", data=np.zeros((n, 2)))
            demo.attrs.update({"num_samples": n, "success": episode["success"], "task": task, "init": 10 + i})


def images(n: int, rng) -> dict[str, np.ndarray]:
    return {camera: rng.integers(0, 256, (n, SIZE, SIZE, 3), dtype=np.uint8) for camera in IMAGE_KEYS}


def test_label_distances_separate_finished_and_failed_episodes(tmp_path):
    rng = np.random.default_rng(0)
    labels = np.zeros((8, 7))
    labels[:, 6] = 1.0
    executed = labels.copy()
    executed[:, :6] += 0.5  # every arm command off by 0.5: a mean squared difference of 0.25
    executed[:4, 6] = -1.0  # the gripper opposite on half the steps
    write_task_file(tmp_path / "a_demo.hdf5", 3, "pick up the soup", [
        {"actions": labels, "images": images(8, rng), "success": True},  # the expert's own: labels executed
        {"actions": labels, "executed": executed, "images": images(8, rng), "success": False},
        {"actions": labels, "executed": labels, "images": images(8, rng), "success": False},
    ])  # fmt: skip
    t = diagnostics.label_distances(tmp_path / "a_demo.hdf5")
    assert (t.task, t.episodes, t.finished, t.steps) == (3, 3, 1, 24)
    assert t.arm_mse == pytest.approx((0.0, 0.125))  # failed: the mean of 0.25 and 0
    assert t.gripper_differs == pytest.approx((0.0, 0.25))
    out = subprocess.run([sys.executable, str(REPO / "scripts" / "visuomotor_diagnostics.py"), "labels",
                          str(tmp_path)], capture_output=True, text=True, check=True).stdout  # fmt: skip
    assert "task 3, 1 of 3 finished, 24 steps" in out
    assert "arm MSE 0.000 finished, 0.125 failed; gripper differs 0% finished, 25% failed" in out
    write_task_file(tmp_path / "b_demo.hdf5", 4, "pick up the milk",
                    [{"actions": labels, "images": images(8, rng), "success": True}])  # fmt: skip
    out = subprocess.run([sys.executable, str(REPO / "scripts" / "visuomotor_diagnostics.py"), "labels",
                          str(tmp_path)], capture_output=True, text=True, check=True).stdout  # fmt: skip
    assert "task 4, 1 of 1 finished, 8 steps; label - executed arm MSE 0.000 finished, - failed" in out


def test_an_empty_folder_is_an_error_naming_it(tmp_path):
    run = subprocess.run([sys.executable, str(REPO / "scripts" / "visuomotor_diagnostics.py"), "demos",
                          str(tmp_path)], capture_output=True, text=True)  # fmt: skip
    assert run.returncode != 0 and f"no *_demo.hdf5 files in {tmp_path}" in run.stderr


def test_a_network_that_reads_its_instruction_shows_it_on_the_diagonal(tmp_path):
    """Two tasks with the same images and proprioception whose labels differ only by the instruction: a network
    trained on them fits each task given its own instruction and misses it given the other's."""
    from evabench.policies.visuomotor.train import TrainConfig, train

    rng = np.random.default_rng(1)
    shared = images(24, rng)
    for task, (name, sign) in enumerate([("left", 1.0), ("right", -1.0)]):
        labels = np.zeros((24, 7))
        labels[:, :6] = 0.6 * sign
        labels[:, 6] = -1.0
        write_task_file(tmp_path / f"{name}_demo.hdf5", task, f"move the arm {name}",
                        [{"actions": labels, "images": shared, "success": True}])  # fmt: skip
    config = TrainConfig(epochs=16, lr=3e-3, image_size=SIZE, batch_size=16, channels=8, hidden=32, threads=1, shift=0)
    weights = train([tmp_path], tmp_path / "net", config, stream=io.StringIO())
    errors, texts = diagnostics.instruction_errors(weights, tmp_path, rows=10)
    assert texts == ["move the arm left", "move the arm right"]
    assert errors[0, 0] < 0.1 and errors[1, 1] < 0.1, errors
    assert errors[0, 1] > 0.5 and errors[1, 0] > 0.5, errors  # given the other's, it moves the other way
