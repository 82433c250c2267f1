"""The episode loop: faults of a policy end its episode as an error, and the caller goes on."""

import numpy as np
import pytest

from evabench.harness.episode import run_episode
from evabench.policy import task_context
from evabench.sim.scene import LiberoScene
from tests.plugins import faulty

CTX = task_context("libero_spatial", 0, seed=11)


@pytest.fixture(scope="module")
def scene():
    with LiberoScene("libero_spatial", 0) as s:
        yield s


def test_a_good_policy_runs_to_the_step_limit(scene):
    result = run_episode(scene, faulty.GoodPolicy(), CTX, 0, max_steps=8)
    assert result.error is None and not result.success
    assert result.steps == 8 and result.actions.shape == (8, 7) and result.eef.shape == (9, 3)
    assert result.act_calls == 8
    # it moved towards its target above the table
    target = np.array([0.0, 0.0, 1.1])
    assert np.linalg.norm(result.eef[-1] - target) < np.linalg.norm(result.eef[0] - target)


def test_chunks_are_executed_as_declared(scene):
    result = run_episode(scene, faulty.ChunkPolicy(), CTX, 0, max_steps=6)
    assert result.steps == 6 and result.act_calls == 3
    assert np.allclose(result.actions[1], 0.9 * result.actions[0])


@pytest.mark.parametrize(
    "policy, message",
    [
        (faulty.RaisingPolicy(), "policy raised RuntimeError: model exploded"),
        (faulty.NaNPolicy(after=2), "policy returned a bad action: action contains NaN or infinity"),
        (faulty.WrongShapePolicy(), "policy returned a bad action: action must have shape (7,) or (k, 7), got (6,)"),
        (faulty.SlowPolicy(seconds=5), "policy timed out: no answer within 0.3 s"),
    ],
)
def test_faults_end_the_episode_as_an_error(scene, policy, message):
    result = run_episode(scene, policy, CTX, 0, max_steps=5, call_timeout=0.3)
    assert result.error == message
    assert not result.success
    # and the scene serves the next episode as usual
    after = run_episode(scene, faulty.GoodPolicy(), CTX, 0, max_steps=2)
    assert after.error is None and after.steps == 2


def test_nan_after_some_steps_keeps_the_steps_taken(scene):
    result = run_episode(scene, faulty.NaNPolicy(after=3), CTX, 0, max_steps=10)
    assert result.steps == 3 and result.error is not None


def test_timeout_works_off_the_main_thread(scene):
    import threading

    box = {}
    worker = threading.Thread(
        target=lambda: box.update(r=run_episode(scene, faulty.SlowPolicy(2), CTX, 0, max_steps=3, call_timeout=0.2))
    )
    worker.start()
    worker.join(10)
    assert box["r"].error == "policy timed out: no answer within 0.2 s"


def test_the_policy_is_told_the_task(scene):
    policy = faulty.GoodPolicy()
    run_episode(scene, policy, CTX, 0, max_steps=1)
    assert policy.seed == 11
    assert CTX.instruction.startswith("pick up the black bowl between the plate and the ramekin")
    assert CTX.goal == (("on", "akita_black_bowl_1", "plate_1"),)
