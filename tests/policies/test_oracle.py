"""The reference policy `oracle`: real LIBERO episodes, kept short.

Scenes are built once per module (about 5 s each); an episode of the oracle
runs at about 25 ms a step because nothing is rendered.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from evabench.harness.episode import run_episode
from evabench.policies.oracle import (
    HANDLED_PREDICATES,
    Box,
    OraclePolicy,
    quat_wxyz_to_mat,
    rotation_vector,
    top_down,
)
from evabench.policy import Policy, PolicyInterface, task_context
from evabench.sim.scene import LiberoScene
from evabench.sim.suites import DEFAULT_MAX_STEPS

SPATIAL, OBJECT = "libero_spatial", "libero_object"


@pytest.fixture(scope="module")
def spatial0():
    scene = LiberoScene(SPATIAL, 0)
    yield scene
    scene.close()


@pytest.fixture(scope="module")
def object0():
    scene = LiberoScene(OBJECT, 0)
    yield scene
    scene.close()


def episode(scene, policy, suite, task, init, **kwargs):
    return run_episode(
        scene, policy, task_context(suite, task, seed=0), init, max_steps=DEFAULT_MAX_STEPS[suite], **kwargs
    )


class Handover:
    """Another policy first (`first` for `steps` steps), then the oracle from whatever state it left."""

    def __init__(self, first, steps: int):
        self.first, self.steps = first, steps
        self.oracle = OraclePolicy()
        self.interface = self.oracle.interface
        self.calls = 0

    def reset(self, task):
        self.calls = 0
        self.first.reset(task)
        self.oracle.reset(task)

    def act(self, observation):
        self.calls += 1
        return self.first.act(observation) if self.calls <= self.steps else self.oracle.act(observation)


class RandomActions:
    """Uniform random actions from a seeded generator (it flails the arm and toggles the gripper)."""

    interface = PolicyInterface(privileged=True)

    def __init__(self, seed: int):
        self.seed = seed

    def reset(self, task):
        self.rng = np.random.default_rng(self.seed)

    def act(self, observation):
        return self.rng.uniform(-1.0, 1.0, size=7)


# -- no simulator -------------------------------------------------------------------------------------------------


def test_interface_is_privileged_state_only():
    policy = OraclePolicy()
    assert isinstance(policy, Policy)
    assert policy.interface.cameras == ()
    assert policy.interface.privileged and policy.interface.proprio and policy.interface.deterministic
    assert {"on", "in"} <= set(HANDLED_PREDICATES)


def test_rotation_vector_inverts_axis_angle():
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    for angle in (0.0, 0.4, 2.0, math.pi - 1e-3):
        half = angle / 2
        quat = np.concatenate([[math.cos(half)], math.sin(half) * axis])
        assert np.allclose(rotation_vector(quat_wxyz_to_mat(quat)), angle * axis, atol=1e-6)


def test_top_down_points_the_fingers_down_and_closes_along_yaw():
    rot = top_down(0.7)
    assert np.allclose(rot @ rot.T, np.eye(3)) and np.isclose(np.linalg.det(rot), 1.0)
    assert np.allclose(rot[:, 2], [0, 0, -1])
    assert np.allclose(rot[:, 0], [math.cos(0.7), math.sin(0.7), 0])


def test_box_span_follows_the_objects_orientation():
    # A 10 x 4 x 2 cm box turned 90 degrees about z: its narrow side now faces x.
    quat = np.array([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)])
    box = Box(np.zeros(3), quat_wxyz_to_mat(quat), np.zeros(3), np.array([0.05, 0.02, 0.01]))
    assert box.span(np.array([1.0, 0, 0])) == pytest.approx(0.04)
    assert box.span(np.array([0, 1.0, 0])) == pytest.approx(0.10)
    assert box.top == pytest.approx(0.01)


# -- real episodes ------------------------------------------------------------------------------------------------


def test_renders_nothing(spatial0):
    assert spatial0.renderer is None
    spatial0.reset(0)
    observation = spatial0.observe(privileged=OraclePolicy.interface.privileged)
    assert observation.images == {}
    action = OraclePolicy()
    action.reset(task_context(SPATIAL, 0, seed=0))
    out = action.act(observation)
    assert out.shape == (7,) and np.all(np.abs(out) <= 1.0)


def test_spatial_success_and_determinism(spatial0):
    first = episode(spatial0, OraclePolicy(), SPATIAL, 0, 0)
    assert first.error is None
    assert first.success, f"no success in {first.steps} steps"
    assert first.steps < DEFAULT_MAX_STEPS[SPATIAL]
    assert np.all(np.abs(first.actions) <= 1.0)
    again = episode(spatial0, OraclePolicy(), SPATIAL, 0, 0)
    assert again.success and again.steps == first.steps
    assert np.array_equal(again.actions, first.actions)


def test_object_success(object0):
    result = episode(object0, OraclePolicy(), OBJECT, 0, 1)
    assert result.error is None
    assert result.success, f"no success in {result.steps} steps"


def test_takes_over_after_random_actions(spatial0):
    policy = Handover(RandomActions(seed=7), steps=30)
    result = episode(spatial0, policy, SPATIAL, 0, 1)
    assert result.error is None
    assert not np.array_equal(result.actions[:30], episode(spatial0, OraclePolicy(), SPATIAL, 0, 1).actions[:30])
    assert result.success, f"no success in {result.steps} steps after the handover"


@pytest.mark.slow
def test_takes_over_with_the_object_in_hand(spatial0):
    """A fresh oracle handed an episode with the bowl already lifted carries it on without letting go first."""
    carrier = OraclePolicy()
    carrier.reset(task_context(SPATIAL, 0, seed=0))
    spatial0.reset(2)
    lifted_at = None
    for t in range(DEFAULT_MAX_STEPS[SPATIAL]):
        spatial0.step(carrier.act(spatial0.observe(privileged=True)))
        # 5 cm above the table (objects start a few cm up and fall in the first steps, hence t > 20).
        if t > 20 and spatial0.observe(privileged=True).objects["akita_black_bowl_1"]["pos"][2] > 0.95:
            lifted_at = t + 1
            break
    assert lifted_at is not None, "the oracle never lifted the bowl"

    # The same (deterministic) oracle up to the lift, then a fresh one with no memory of the grasp.
    result = episode(spatial0, Handover(OraclePolicy(), steps=lifted_at), SPATIAL, 0, 2)
    assert result.success, f"no success in {result.steps} steps"
    after = result.actions[lifted_at:, 6]
    first_open = int(np.argmax(after < 0)) if np.any(after < 0) else len(after)
    plate = spatial0.observe(privileged=True).objects["plate_1"]["pos"]
    hand = result.eef[lifted_at + first_open]
    assert np.linalg.norm(hand[:2] - plate[:2]) < 0.08, "let go of the bowl before it was over the plate"


@pytest.mark.slow
def test_grasps_a_tipped_over_object(smoke_spec):
    """Rotation variation: the soup can laid on its side and turned; the oracle still gets it into the basket."""
    scene = LiberoScene(OBJECT, 0, variations=[smoke_spec.variations["rotation"]])
    try:
        result = episode(scene, OraclePolicy(), OBJECT, 0, 0, variation="rotation", params=[45.0, 0.0, -90.0])
    finally:
        scene.close()
    assert result.error is None
    assert result.success, f"no success in {result.steps} steps"
