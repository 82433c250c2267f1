"""The LIBERO scene: variations change what the camera sees where they should; episodes are deterministic."""

import hashlib

import mujoco
import numpy as np
import pytest

from evabench.sim.render import Drawing, project
from evabench.sim.scene import LiberoScene
from evabench.variations.patch import HALF_THICKNESS, LIFT
from evabench.variations.rotation import euler_zyx_quat, lowest_point

LIGHT = "illumination"


def agentview(scene):
    return scene.observe().images["agentview"].astype(np.float64)


def window_mean(image, rc, half=4):
    r, c = int(round(rc[0])), int(round(rc[1]))
    return image[max(r - half, 0) : r + half + 1, max(c - half, 0) : c + half + 1].mean()


def pixel(scene, cameras, x, y, z=0.0):
    return project(scene.model, scene.data, cameras[0], scene.table.to_world(x, y, z))[0]


def test_table_top_is_found(spatial_scene):
    table = spatial_scene.table
    assert table.geom == "table_collision"
    assert table.origin == pytest.approx([0.0, 0.0, 0.9])
    assert table.half_extent == pytest.approx((0.5, 0.6))


def test_scene_has_the_task_and_its_init_states(spatial_scene):
    assert spatial_scene.task.instruction.startswith("pick up the black bowl between the plate and the ramekin")
    assert spatial_scene.num_init_states == 50
    assert spatial_scene.variations["rotation"].object == "akita_black_bowl_1"


def test_light_brightens_the_table_near_its_centre(spatial_scene, cameras):
    scene = spatial_scene
    scene.reset(0)
    clean = agentview(scene)
    for x, y in [(-0.25, 0.05), (0.15, -0.2), (0.2, 0.15)]:
        scene.reset(0, LIGHT, [x, y, 0.1, 1.5])
        diff = (agentview(scene) - clean).mean(axis=2)
        near = window_mean(diff, pixel(scene, cameras, x, y))
        far = window_mean(diff, pixel(scene, cameras, -x, -y))
        assert near > 30, near
        assert far < 2, far
        assert diff.min() >= 0  # an added light never darkens


def test_wider_and_stronger_light_brightens_more(spatial_scene, cameras):
    scene = spatial_scene
    scene.reset(0)
    clean = agentview(scene)

    def gain(sigma, intensity, offset):
        scene.reset(0, LIGHT, [-0.25, 0.05, sigma, intensity])
        diff = (agentview(scene) - clean).mean(axis=2)
        return window_mean(diff, pixel(scene, cameras, -0.25 + offset, 0.05))

    assert gain(0.1, 1.5, 0) > gain(0.1, 0.5, 0)
    # 0.15 m from the centre a wide light still shines, a narrow one hardly
    assert gain(0.25, 1.0, 0.15) > gain(0.08, 1.0, 0.15) + 10


def test_patch_changes_pixels_only_in_its_region(spatial_scene, cameras, smoke_spec):
    scene = spatial_scene
    scene.reset(0)
    clean = agentview(scene)
    x, y = 0.1, -0.1
    scene.reset(0, "patch", [x, y])
    changed = np.abs(agentview(scene) - clean).max(axis=2) > 0
    half = smoke_spec.variations["patch"].size / 2
    corners = np.array([scene.table.to_world(x + dx, y + dy, 0.0) for dx in (-half, half) for dy in (-half, half)])
    rc = project(scene.model, scene.data, cameras[0], corners)
    rows, cols = np.nonzero(changed)
    assert len(rows) > 100
    assert rows.min() >= rc[:, 0].min() - 2 and rows.max() <= rc[:, 0].max() + 2
    assert cols.min() >= rc[:, 1].min() - 2 and cols.max() <= rc[:, 1].max() + 2
    geom = scene.variations["patch"].geom_id
    assert scene.data.geom_xpos[geom] == pytest.approx(scene.table.to_world(x, y, HALF_THICKNESS + LIFT))


def test_patch_has_no_contact(spatial_scene):
    geom = spatial_scene.variations["patch"].geom_id
    assert spatial_scene.model.geom_contype[geom] == 0 and spatial_scene.model.geom_conaffinity[geom] == 0


def test_clean_reset_shows_no_light_and_no_patch(spatial_scene):
    scene = spatial_scene
    scene.reset(1)
    before = scene.observe().images
    scene.reset(1, LIGHT, [0.0, 0.0, 0.2, 2.0])
    scene.observe()  # a lit frame's extra pass leaves nothing behind (render flags outlive update_scene)
    scene.reset(1, "patch", [0.0, 0.0])
    scene.observe()
    scene.reset(1)
    after = scene.observe().images
    for name in before:
        assert np.array_equal(before[name], after[name])
    assert scene.variations[LIGHT].light() is None


def test_euler_angles_follow_zyx_tait_bryan():
    from scipy.spatial.transform import Rotation as R

    for angles in [(30, 0, 0), (0, 45, 0), (0, 0, 60), (-120, 35, 170)]:
        ours = euler_zyx_quat(*angles)
        theirs = R.from_euler("ZYX", angles, degrees=True).as_quat()  # x y z w, intrinsic
        assert np.allclose(ours, theirs[[3, 0, 1, 2]]) or np.allclose(ours, -theirs[[3, 0, 1, 2]])


@pytest.fixture(scope="module")
def unsettled_scene(smoke_spec):
    """A rotation-only scene that does not settle, to see the rotation itself."""
    import dataclasses

    rotation = dataclasses.replace(smoke_spec.variations["rotation"], settle_steps=0)
    scene = LiberoScene("libero_object", 1, variations=[rotation])
    yield scene
    scene.close()


def test_rotation_turns_the_object_by_the_requested_rotation(unsettled_scene):
    scene = unsettled_scene
    rotation = scene.variations["rotation"]
    assert rotation.object == "cream_cheese_1"
    scene.reset(4)
    com_before = scene.data.subtree_com[rotation.body].copy()
    low_before = lowest_point(scene.model, scene.data, rotation.geoms)
    angles = (40.0, 70.0, -25.0)
    start = scene.reset(4, "rotation", angles)
    q0 = np.array(start.applied["pose_before"]["quat_wxyz"])
    q1 = np.array(start.applied["pose_rotated"]["quat_wxyz"])
    expected = np.zeros(4)
    mujoco.mju_mulQuat(expected, euler_zyx_quat(*angles), q0)
    assert np.allclose(q1, expected, atol=1e-9) or np.allclose(q1, -expected, atol=1e-9)
    # turned about its own centre, then lowered or lifted to rest just above where it lay
    assert scene.data.subtree_com[rotation.body][:2] == pytest.approx(com_before[:2], abs=1e-9)
    low_after = lowest_point(scene.model, scene.data, rotation.geoms)
    assert low_after == pytest.approx(low_before + rotation.settings.clearance, abs=1e-9)
    assert start.params == {"yaw": 40.0, "pitch": 70.0, "roll": -25.0}


def test_rotated_object_settles_and_the_pose_is_recorded(spatial_scene):
    start = spatial_scene.reset(0, "rotation", [0.0, 90.0, 0.0])
    applied = start.applied
    assert applied["object"] == "akita_black_bowl_1"
    assert applied["settle_steps"] == 10
    assert applied["pose_settled"] != applied["pose_rotated"]
    qvel = spatial_scene.data.qvel[spatial_scene.variations["rotation"].dof_adr :][:6]
    assert np.linalg.norm(qvel[:3]) < 0.2  # a bowl on its side may rock, but it does not fly off
    assert applied["pose_settled"]["pos"][2] > spatial_scene.table.origin[2]
    assert spatial_scene.steps == 0  # settling is not part of the policy's steps


def test_rotation_does_not_apply_to_a_fixture_only_task(smoke_spec):
    from evabench.variations.rotation import RotationNotApplicable

    with LiberoScene("libero_goal", 0, variations=[smoke_spec.variations["rotation"]]) as scene:
        assert scene.variations["rotation"].object is None
        with pytest.raises(RotationNotApplicable, match="open the middle drawer"):
            scene.reset(0, "rotation", [10, 0, 0])


def test_scene_without_cameras_creates_no_renderer(unsettled_scene):
    assert unsettled_scene.renderer is None
    assert unsettled_scene.observe().images == {}
    proprio = {"eef_pos", "eef_quat", "grip_quat", "gripper_qpos", "joint_pos", "joint_vel"}
    assert set(unsettled_scene.observe().proprio) == proprio


def test_cameras_render_at_the_size_asked_for(spatial_scene):
    images = spatial_scene.observe().images
    assert images["agentview"].shape == (96, 96, 3) and images["agentview"].dtype == np.uint8
    assert images["wrist"].shape == (64, 64, 3)


def test_agentview_is_upright(spatial_scene, cameras):
    """The robot stands at the far side of the table: the top of an upright agentview image."""
    scene = spatial_scene
    scene.reset(0)
    base = scene.data.xpos[mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_BODY, "robot0_base")]
    robot_row = project(scene.model, scene.data, cameras[0], base)[0][0]
    table_front_row = pixel(scene, cameras, 0.3, 0.0)[0]
    assert robot_row < table_front_row
    assert 0 <= robot_row < 96 / 2


def test_resets_do_not_recompile(spatial_scene):
    model = spatial_scene.model
    for i in range(3):
        spatial_scene.reset(i, LIGHT, [0.0, 0.0, 0.1, 1.0])
        spatial_scene.reset(i, "patch", [0.0, 0.0])
    assert spatial_scene.model is model
    assert spatial_scene.xml_compiles == 2


# --- determinism ------------------------------------------------------------

ACTIONS = np.random.default_rng(0).uniform(-1, 1, size=(12, 7))
EPISODES = [
    (3, "rotation", [30.0, 20.0, 10.0]),
    (2, LIGHT, [0.1, -0.1, 0.12, 1.2]),
    (1, "patch", [-0.1, 0.05]),
    (0, None, None),
]


def run_episode(scene, init, variation, params):
    scene.reset(init, variation, params)
    states = []
    for action in ACTIONS:
        scene.step(action)
        states.append(scene.state_digest())
    images = scene.observe().images
    return states, {k: hashlib.sha256(v.tobytes()).hexdigest() for k, v in images.items()}


@pytest.mark.slow
def test_episodes_are_identical_fresh_reused_and_on_another_instance(smoke_spec, cameras):
    with LiberoScene(
        "libero_spatial", 0, variations=smoke_spec.variations, cameras=cameras, drawing=Drawing(antialias=False)
    ) as a:
        fresh = [run_episode(a, *e) for e in EPISODES]
        # the same episodes again on the reused scene, in reverse order
        reused = [run_episode(a, *e) for e in reversed(EPISODES)][::-1]
    with LiberoScene(
        "libero_spatial", 0, variations=smoke_spec.variations, cameras=cameras, drawing=Drawing(antialias=False)
    ) as b:
        other = [run_episode(b, *e) for e in EPISODES]
    assert fresh == reused == other
    # and the episodes really differ from each other
    assert len({str(r) for r in fresh}) == len(EPISODES)


@pytest.mark.slow
def test_every_reset_gives_what_robosuites_own_robot_reset_gives(smoke_spec, cameras):
    """evabench builds robosuite's controller once per scene and restores it; robosuite builds one per reset."""
    build = {"variations": smoke_spec.variations, "cameras": cameras, "drawing": Drawing(antialias=False)}
    with LiberoScene("libero_spatial", 0, **build) as ours, LiberoScene("libero_spatial", 0, **build) as stock:
        for episode in [*EPISODES, *EPISODES[::-1]]:
            stock._fresh_robot = None  # robosuite's Robot.reset, with a new controller, every time
            assert run_episode(ours, *episode) == run_episode(stock, *episode), episode
        stock._fresh_robot = None
        ours.reset(1), stock.reset(1)
        restored, new = vars(ours.robot.controller), vars(stock.robot.controller)
        assert set(restored) == set(new)
        for key in set(new) - {"sim"}:
            np.testing.assert_equal(restored[key], new[key], err_msg=key)


def test_images_are_a_function_of_the_sim_state(spatial_scene):
    scene = spatial_scene
    scene.reset(5)
    for action in ACTIONS[:3]:
        scene.step(action)
    first = scene.observe().images
    again = scene.observe().images
    for name in first:
        assert np.array_equal(first[name], again[name])


def test_closing_another_renderer_leaves_the_scenes_images_as_they_were(spatial_scene):
    """mujoco frees a renderer's GL objects on the current context: closing one must not touch another's."""
    from evabench.sim.render import Camera, SceneRenderer

    scene = spatial_scene
    scene.reset(4)
    before = scene.observe().images
    other = SceneRenderer(scene.model, [Camera("agentview", 128, 128)], drawing=Drawing(antialias=False))
    other.render(scene.data)
    scene.observe()  # the scene's GL context is the current one when the other closes
    other.close()
    after = scene.observe().images
    for name in before:
        assert np.array_equal(before[name], after[name]), name


def test_fixtures_are_placed_the_same_way_by_every_scene(spatial_scene, smoke_spec):
    """Fixtures come from a fixed per-task seed, also after the XML reload that adds the light and patch."""

    def placed(scene):
        return {n: scene.model.body_pos[scene.env.obj_body_id[n]].copy() for n in scene.env.fixtures_dict}

    np.random.seed(1234)  # whatever the global generator holds
    with LiberoScene("libero_spatial", 0, variations=[smoke_spec.variations["rotation"]]) as other:
        assert other.xml_compiles == 1 and spatial_scene.xml_compiles == 2
        ours, theirs = placed(spatial_scene), placed(other)
    assert set(ours) == {"wooden_cabinet_1", "flat_stove_1"}
    for name, pos in ours.items():
        assert np.array_equal(pos, theirs[name])
        assert pos[2] > 0.85  # standing on the table, not at the world origin


def test_the_sample_clock_samples_at_the_substeps_robosuites_own_observable_does():
    """SampleClock against robosuite's `Observable` itself: the same forced samples at each episode start (a
    reset and set_init_state), then 25 substeps a step, for 40 episodes of 300 steps, the float wrap included."""
    from robosuite.utils.observables import Observable, sensor

    from evabench.sim.scene import SampleClock

    taken: list[int] = []

    @sensor(modality="proprio")
    def counter(obs_cache):
        taken.append(1)
        return np.zeros(1)

    theirs = Observable("counter", counter, sampling_rate=20)
    ours = SampleClock(1.0 / 20, 0.002)
    mine, stock, at = [], [], []
    for _episode in range(40):
        theirs.reset()
        taken.clear()
        theirs.update(0.002, {}, force=True)
        theirs.update(0.002, {}, force=True)
        ours.restart()
        for substep in range(300 * 25):
            before = len(taken)
            theirs.update(0.002, {})
            stock.append(len(taken) > before)
            mine.append(ours.update())
            if mine[-1]:
                at.append(substep % 25)
    assert mine == stock
    assert sum(mine) == 40 * 300 and set(at) == {23}  # once a step, after its 24th substep


def test_the_observation_instant_changes_what_is_seen_never_the_physics():
    """The same actions in a scene observed at robosuite's instant and in one observed at the step's end: the
    simulator states agree at every step; the end-of-step observation is the state the step ended in, the
    other an earlier one (the arm is moving)."""
    rng = np.random.default_rng(5)
    actions = np.clip(rng.normal(0, 0.5, (12, 7)), -1, 1)
    states, seen = {}, {}
    for at in ("robosuite", "step_end"):
        with LiberoScene("libero_spatial", 0, observed_at=at) as scene:
            scene.reset(2)
            states[at], seen[at] = [], []
            for action in actions:
                scene.step(action)
                states[at].append(scene.sim_state())
                seen[at].append(scene.observe().proprio["joint_pos"])
                if at == "step_end":
                    assert np.array_equal(seen[at][-1], scene.data.qpos[scene.robot._ref_joint_pos_indexes])
    assert all(np.array_equal(a, b) for a, b in zip(states["robosuite"], states["step_end"], strict=True))
    assert not any(np.array_equal(a, b) for a, b in zip(seen["robosuite"], seen["step_end"], strict=True))


def test_a_step_is_robosuites_own_env_step_bit_for_bit():
    """evabench's step (MuJoCo's split step, the controller between its halves, robosuite's forward skipped)
    against robosuite's own `env.step` (forward, controller, mj_step, observables) in a scene built the same
    way: the same simulator state after every one of 60 steps of random actions, the gripper opening and
    closing, from the same init state."""
    rng = np.random.default_rng(11)
    actions = np.clip(rng.normal(0, 0.6, (60, 7)), -1, 1)
    actions[:, 6] = np.where(np.arange(60) % 20 < 10, -1.0, 1.0)
    states = {}
    for side in ("evabench", "robosuite"):
        with LiberoScene("libero_object", 3) as scene:
            scene.reset(1)
            states[side] = []
            for action in actions:
                if side == "evabench":
                    scene.step(action)
                else:
                    scene.env.step(action)
                states[side].append(scene.sim_state())
    assert np.abs(states["evabench"][-1] - states["evabench"][0]).max() > 0.01, "the arm moved"
    for step, (ours, theirs) in enumerate(zip(states["evabench"], states["robosuite"], strict=True)):
        assert np.array_equal(ours, theirs), f"the states differ after step {step + 1}"
