"""The visuomotor reference policy: training is reproducible and resumable, the policy acts from pixels."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the torch extra is part of the project's install")

from evabench.data import demos  # noqa: E402
from evabench.errors import UserError  # noqa: E402
from evabench.policies.visuomotor import VisuomotorPolicy, downsample  # noqa: E402
from evabench.policies.visuomotor import train as training  # noqa: E402
from evabench.sim.render import Camera, Drawing  # noqa: E402

CONFIG = training.TrainConfig(epochs=3, batch_size=16, image_size=16, threads=1, seed=3, channels=8, hidden=32)


@pytest.fixture(scope="module")
def demo_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("vm-demos")
    plan = demos.DemoPlan(
        suite="libero_object",
        tasks=(2,),
        inits=(5, 6),
        cameras=(Camera("agentview", 32, 32), Camera("wrist", 32, 32)),
        max_steps=10,
        wait_steps=1,
    )
    demos.collect(plan, folder)
    return folder


@pytest.fixture(scope="module")
def trained(demo_folder, tmp_path_factory):
    out = tmp_path_factory.mktemp("vm-train")
    return training.train([demo_folder], out, CONFIG), out


def weights_of(path):
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


def test_downsample_is_the_rounded_block_mean():
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (3, 8, 6, 3), dtype=np.uint8)
    small = downsample(images, 2)
    assert small.shape == (3, 4, 3, 3) and small.dtype == np.uint8
    expected = np.floor(images.reshape(3, 4, 2, 3, 2, 3).astype(float).mean(axis=(2, 4)) + 0.5)
    np.testing.assert_array_equal(small, expected)
    assert downsample(images, 1) is images
    with pytest.raises(ValueError, match="cannot be downsampled"):
        downsample(images, 4)


def test_training_writes_a_runnable_submission(trained, demo_folder):
    from evabench.submission import load_submission

    weights, out = trained
    for name in ("policy.pt", "checkpoint.pt", "train_log.csv", "loss.svg", "train.json", "submission.yaml"):
        assert (out / name).is_file(), name
    with open(out / "train_log.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]
    # the network fits its data: the training loss falls
    assert float(rows[-1]["train_loss"]) < float(rows[0]["train_loss"])
    import h5py

    demo_successes = 0
    for path in demo_folder.glob("*_demo.hdf5"):
        with h5py.File(path, "r") as f:
            demo_successes += sum(bool(f["data"][name].attrs["success"]) for name in f["data"])
    recorded = json.loads((out / "train.json").read_text())
    assert recorded["init_states"] == {"libero_object": [5, 6]}  # the demo plan's, for the hold-out check
    assert recorded["mix"] == {"clean": {"demos": 2, "steps": recorded["steps"], "failed": 2 - demo_successes}}
    submission = load_submission(out)  # checks the weights' sha256
    assert submission.cameras == (Camera("agentview", 32, 32), Camera("wrist", 32, 32))
    assert not submission.privileged
    assert submission.load_policy().policy.interface.cameras == submission.cameras


def test_same_seed_same_weights_and_resume_is_exact(demo_folder, trained, tmp_path, monkeypatch):
    weights, _ = trained
    reference = weights_of(weights)
    # Interrupt a second training after its first epoch, then run it again: it resumes.
    calls = {"n": 0}
    real = training.write_log

    def interrupted(log, out):
        real(log, out)
        calls["n"] += 1
        if calls["n"] == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(training, "write_log", interrupted)
    with pytest.raises(KeyboardInterrupt):
        training.train([demo_folder], tmp_path, CONFIG)
    monkeypatch.setattr(training, "write_log", real)
    resumed = weights_of(training.train([demo_folder], tmp_path, CONFIG))
    assert reference.keys() == resumed.keys()
    for key in reference:
        torch.testing.assert_close(resumed[key], reference[key], rtol=0, atol=0, msg=key)
    # A checkpoint of other options is not silently reused.
    with pytest.raises(UserError, match="belongs to another training"):
        training.train([demo_folder], tmp_path, dataclasses.replace(CONFIG, lr=5e-4))


def test_policy_acts_from_pixels_and_the_instruction(trained):
    from evabench.policy import task_context
    from evabench.sim.scene import LiberoScene

    weights, _ = trained
    policy = VisuomotorPolicy(weights)
    assert not policy.interface.privileged
    scene = LiberoScene("libero_object", 2, cameras=policy.interface.cameras, drawing=Drawing(antialias=False))
    try:
        scene.reset(0)
        observation = scene.observe()
        policy.reset(task_context("libero_object", 2, 0))
        action = policy.act(observation)
        assert action.shape == (7,) and np.all(np.abs(action[:6]) <= 1) and abs(action[6]) == 1
        np.testing.assert_array_equal(policy.act(observation), action)  # deterministic
        # batched, each episode acts on its own instruction: slot 1 holds another task's
        first, second = task_context("libero_object", 2, 0), task_context("libero_object", 7, 0, slot=1)
        policy.reset(first)
        policy.reset(second)
        batch = policy.act_batch([observation, observation], [first, second])
        np.testing.assert_array_equal(batch[0], action)  # act's own numbers, bit for bit
        assert not np.allclose(batch[1], action)
        # what it sees matters: a blacked-out camera changes the action
        dark = dataclasses.replace(observation, images={k: np.zeros_like(v) for k, v in observation.images.items()})
        assert not np.allclose(policy.act(dark), action)
        # and so does the instruction (another task's words)
        policy.reset(task_context("libero_object", 7, 0))
        assert not np.allclose(policy.act(observation), action)
    finally:
        scene.close()


@pytest.mark.slow
def test_check_policy_passes_on_the_trained_submission(trained, capsys):
    from evabench.cli import main as cli

    _, out = trained
    assert cli(["check-policy", str(out), "--suite", "libero_object", "--task", "2", "--steps", "3"]) == 0
    assert "privileged state no" in capsys.readouterr().out.lower()


def test_no_demonstrations_is_a_clear_error(tmp_path):
    with pytest.raises(UserError, match=r"no demonstration files \(\*_demo.hdf5\)"):
        training.train([tmp_path], tmp_path / "out", CONFIG)


def test_training_on_from_weights_keeps_their_normalization(demo_folder, trained, tmp_path):
    weights, _ = trained
    start = weights_of(weights)
    tuned = weights_of(training.train([demo_folder], tmp_path / "tuned", CONFIG, init=weights))
    for key in ("proprio_mean", "proprio_std"):
        torch.testing.assert_close(tuned[key], start[key], rtol=0, atol=0)
    assert any(not torch.equal(tuned[k], start[k]) for k in start if k.startswith("encoders"))
    with pytest.raises(UserError, match="model configuration differs"):
        training.train([demo_folder], tmp_path / "other", dataclasses.replace(CONFIG, channels=16), init=weights)


@pytest.mark.slow
def test_the_committed_policy_solves_an_unseen_clean_episode():
    """submissions/visuomotor: its weights match their sha256, and it finishes a task from an unseen init state."""
    from evabench.harness.episode import run_episode
    from evabench.policy import task_context
    from evabench.sim.scene import LiberoScene
    from evabench.submission import load_submission
    from tests.helpers import REPO

    submission = load_submission(REPO / "submissions" / "visuomotor")
    assert not submission.privileged and {c.name for c in submission.cameras} == {"agentview", "wrist"}
    policy = submission.load_policy().policy
    scene = LiberoScene("libero_object", 4, cameras=policy.interface.cameras, drawing=Drawing(antialias=False))
    try:
        result = run_episode(scene, policy, task_context("libero_object", 4, 0), 0, max_steps=280, wait_steps=10)
    finally:
        scene.close()
    assert result.error is None
    assert result.success, f"not finished in {result.steps} steps"
