"""Demonstrations: LIBERO's layout, determinism, resume, DAgger labelling."""

from __future__ import annotations

import io
import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from evabench.cli import main as cli
from evabench.data import demos
from evabench.errors import UserError
from evabench.sim import suites
from evabench.sim.render import Camera
from tests.helpers import REPO

TOY_LEARNER = REPO / "tests" / "plugins" / "submissions" / "good"


def tiny_plan(**changes) -> demos.DemoPlan:
    values = dict(
        suite="libero_object",
        tasks=(1,),
        inits=(3, 4),
        cameras=(Camera("agentview", 32, 32), Camera("wrist", 32, 32)),
        max_steps=12,
        wait_steps=2,
        seed=5,
    )
    values.update(changes)
    return demos.DemoPlan(**values)


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demos")
    plan = tiny_plan()
    written = demos.collect(plan, folder)
    return plan, folder, written


def test_task_file_has_libero_layout(collected):
    plan, folder, written = collected
    info = suites.task_info("libero_object", 1)
    assert written == [folder / f"{info.name}_demo.hdf5"]
    with h5py.File(written[0], "r") as f:
        data = f["data"]
        assert sorted(data) == ["demo_0", "demo_1"]
        assert json.loads(data.attrs["problem_info"])["language_instruction"] == info.instruction
        assert data.attrs["bddl_file_name"] == info.bddl_file
        assert data.attrs["image_orientation"] == "upright"
        demo = data["demo_0"]
        n = int(demo.attrs["num_samples"])
        assert n == plan.max_steps  # the oracle does not finish in 12 steps
        assert demo.attrs["init"] == 3 and not demo.attrs["success"]
        assert demo["actions"].shape == (n, 7)
        assert demo["states"].shape[0] == n
        obs = demo["obs"]
        assert obs["agentview_rgb"].shape == (n, 32, 32, 3) and obs["agentview_rgb"].dtype == np.uint8
        assert obs["eye_in_hand_rgb"].shape == (n, 32, 32, 3)
        for key, width in (("ee_pos", 3), ("ee_ori", 3), ("ee_states", 6), ("gripper_states", 2), ("joint_states", 7)):
            assert obs[key].shape == (n, width), key
        # without noise or a learner, what was executed is the label
        assert "executed_actions" not in demo
        # images change as the arm moves
        assert not np.array_equal(obs["eye_in_hand_rgb"][0], obs["eye_in_hand_rgb"][-1])


def test_states_replay_the_episode(collected):
    """The recorded simulator state at step k, stepped with action k, gives the state at step k + 1."""
    from evabench.sim.scene import LiberoScene

    _, _, written = collected
    with h5py.File(written[0], "r") as f:
        states, actions = f["data/demo_0/states"][()], f["data/demo_0/actions"][()]
    scene = LiberoScene("libero_object", 1)
    try:
        scene.reset(3)
        scene.settle(2)
        np.testing.assert_array_equal(scene.env.sim.get_state().flatten(), states[0])
        for k in range(3):
            scene.step(actions[k])
            np.testing.assert_array_equal(scene.env.sim.get_state().flatten(), states[k + 1])
    finally:
        scene.close()


def test_same_plan_same_files_and_resume_skips_done(collected, tmp_path):
    plan, folder, written = collected
    episode = folder / demos.EPISODES_DIR / demos.episode_name(1, 4)
    # A fresh collection of one of the episodes is identical to the first.
    again = tmp_path / "again"
    demos.collect(tiny_plan(inits=(4,)), again)
    with h5py.File(episode, "r") as a, h5py.File(again / demos.EPISODES_DIR / demos.episode_name(1, 4), "r") as b:
        for key in ("actions", "states", "obs/agentview_rgb", "obs/eye_in_hand_rgb", "obs/joint_states"):
            np.testing.assert_array_equal(a["demo"][key][()], b["demo"][key][()])
    # Resuming a finished folder runs nothing; a torn write from a killed run is cleared.
    (folder / demos.EPISODES_DIR / "task01_init004.partial").write_bytes(b"torn")
    before = episode.stat().st_mtime_ns
    assert demos.prepare(plan, folder) == []
    assert episode.stat().st_mtime_ns == before
    assert not (folder / demos.EPISODES_DIR / "task01_init004.partial").exists()
    # A missing episode is the only one re-run.
    removed = folder / demos.EPISODES_DIR / demos.episode_name(1, 3)
    removed.rename(tmp_path / "kept.hdf5")
    try:
        assert demos.prepare(plan, folder) == [demos.DemoJob(1, 3)]
    finally:
        (tmp_path / "kept.hdf5").rename(removed)


def test_another_plan_in_the_same_folder_is_refused(collected):
    _, folder, _ = collected
    with pytest.raises(UserError, match=r"differs in: noise, seed"):
        demos.prepare(tiny_plan(seed=6, noise=0.2), folder)


def test_a_folder_begun_before_the_observation_instant_resumes_only_at_the_steps_end(collected, tmp_path):
    """A plan written before `observed_at` existed observed at the step's end: it reads back so and writes back
    as it was; a plan observing at robosuite's instant (the default) is another plan for that folder."""
    plan, folder, _ = collected
    assert plan.observed_at == "robosuite" and plan.to_json()["observed_at"] == "robosuite"
    old = {k: v for k, v in plan.to_json().items() if k != "observed_at"}
    read = demos.plan_from_json(old)
    assert read.observed_at == "step_end" and read.to_json() == old
    before = tmp_path / "before"
    demos.prepare(read, before)
    demos.prepare(tiny_plan(observed_at="step_end"), before)  # the same plan: resumes
    with pytest.raises(UserError, match=r"differs in: observed_at"):
        demos.prepare(tiny_plan(), before)


def test_a_plan_names_its_profile_s_version_and_one_written_before_draws_as_version_2(tmp_path):
    """A profile's version decides its drawing (version 3 computes sRGB mipmaps on the CPU): a plan records the
    version it draws with, a plan written before versions were recorded draws as version 2 did, and a folder
    begun under one version refuses to resume under another."""
    from evabench.sim.render import PROFILE_VERSIONS

    plan = tiny_plan(profile="fast", profile_version=3)
    assert plan.to_json()["profile_version"] == 3 and plan.drawing == PROFILE_VERSIONS[("fast", 3)].drawing
    assert plan.drawing.exact_mipmaps and plan.pinned
    old = {k: v for k, v in plan.to_json().items() if k != "profile_version"}
    read = demos.plan_from_json(old)
    assert read.drawing == PROFILE_VERSIONS[("fast", 2)].drawing and not read.pinned and read.to_json() == old
    folder = tmp_path / "begun"
    demos.prepare(read, folder)
    demos.prepare(tiny_plan(profile="fast", profile_version=2), folder)  # version 2 named: the same plan
    with pytest.raises(UserError, match=r"differs in: profile_version"):
        demos.prepare(plan, folder)


def test_a_render_profile_draws_the_demonstrations_as_an_evaluation_with_that_profile_would(collected, tmp_path):
    """`--profile fast` records what a scene drawn with the fast profile shows at the first step, not the default."""
    from evabench.sim.render import PROFILES
    from evabench.sim.scene import LiberoScene

    plan, folder, _ = collected
    fast = tmp_path / "fast"
    options = [
        "--tasks",
        "1",
        "--inits",
        "3",
        "--size",
        "32",
        "--max-steps",
        "3",
        "--wait-steps",
        "2",
        "--seed",
        "5",
        "--profile",
        "fast",
    ]
    assert cli(["demos", "--suite", "libero_object", *options, "--out", str(fast)]) == 0
    assert json.loads((fast / demos.PLAN_FILE).read_text())["profile"] == "fast"
    assert "profile" not in json.loads((folder / demos.PLAN_FILE).read_text())  # older plans still compare equal
    name = demos.episode_name(1, 3)
    with h5py.File(fast / demos.EPISODES_DIR / name, "r") as f, h5py.File(folder / demos.EPISODES_DIR / name, "r") as g:
        drawn_fast, drawn_default = f["demo/obs/agentview_rgb"][0], g["demo/obs/agentview_rgb"][0]
    scene = LiberoScene("libero_object", 1, cameras=plan.cameras, drawing=PROFILES["fast"].drawing)
    try:
        scene.reset(3)
        scene.settle(2)
        np.testing.assert_array_equal(scene.observe().images["agentview"], drawn_fast)
    finally:
        scene.close()
    assert np.abs(drawn_fast.astype(int) - drawn_default).mean() > 0.5
    assert cli(["demos", "--suite", "libero_object", "--profile", "fast", "--antialias", "--out", str(tmp_path)]) != 0


def test_noise_perturbs_what_is_executed_not_the_label(tmp_path):
    demos.collect(tiny_plan(inits=(3,), noise=0.3), tmp_path)
    with h5py.File(tmp_path / demos.EPISODES_DIR / demos.episode_name(1, 3), "r") as f:
        labels, executed = f["demo/actions"][()], f["demo/executed_actions"][()]
    assert np.all(np.abs(executed[:, :6]) <= 1.0)
    assert not np.allclose(labels[:, :6], executed[:, :6])
    np.testing.assert_array_equal(labels[:, 6], executed[:, 6])  # the gripper is never perturbed


def test_a_collection_that_keeps_every_third_step_is_the_full_ones_at_those_steps_and_draws_only_them(
    tmp_path, monkeypatch
):
    """--every 3: the physics, the expert and the noise run every step, so steps 0, 3, 6, 9 are the full
    collection's, bit for bit (images, states, labels, what was executed, proprioception); the cameras draw
    those 4 observations only, not 12."""
    from evabench.sim.render import SceneRenderer

    drawn = []
    real = SceneRenderer.render
    monkeypatch.setattr(SceneRenderer, "render", lambda self, data: drawn.append(1) or real(self, data))
    demos.collect(tiny_plan(inits=(3,), noise=0.3), tmp_path / "full")
    full_draws = len(drawn)
    demos.collect(tiny_plan(inits=(3,), noise=0.3, every=3), tmp_path / "every3")
    assert (full_draws, len(drawn) - full_draws) == (12, 4)
    name = demos.episode_name(1, 3)
    with h5py.File(tmp_path / "full" / demos.EPISODES_DIR / name, "r") as a, \
            h5py.File(tmp_path / "every3" / demos.EPISODES_DIR / name, "r") as b:  # fmt: skip
        full, kept = a["demo"], b["demo"]
        attrs = kept.attrs
        assert (int(attrs["num_samples"]), int(attrs["every"]), int(attrs["episode_steps"])) == (4, 3, 12)
        assert "every" not in full.attrs
        for key in ("actions", "executed_actions", "states", "obs/agentview_rgb", "obs/eye_in_hand_rgb",
                    "obs/joint_states", "obs/ee_states", "obs/gripper_states"):  # fmt: skip
            assert kept[key].shape[0] == 4, key
            np.testing.assert_array_equal(kept[key][()], full[key][()][::3], err_msg=key)
    # the plan says so; a plan that keeps every step is written as before the option
    assert json.loads((tmp_path / "every3" / demos.PLAN_FILE).read_text())["every"] == 3
    assert "every" not in json.loads((tmp_path / "full" / demos.PLAN_FILE).read_text())
    with pytest.raises(UserError, match="differs in: every"):
        demos.prepare(tiny_plan(inits=(3,), noise=0.3), tmp_path / "every3")


def test_a_dagger_round_cannot_skip_steps(tmp_path, capsys):
    assert cli(["demos", "--suite", "libero_object", "--learner", str(TOY_LEARNER), "--every", "2",
                "--out", str(tmp_path)]) != 0  # fmt: skip
    assert "--every must be at least 1, and 1 with --learner" in capsys.readouterr().err
    assert cli(["demos", "--suite", "libero_object", "--every", "0", "--out", str(tmp_path)]) != 0
    assert "--every must be at least 1" in capsys.readouterr().err
    with pytest.raises(UserError, match="a DAgger round keeps every step"):
        demos.Collector(tiny_plan(cameras=(), learner=str(TOY_LEARNER), every=2))
    with pytest.raises(UserError, match=r"for n of at least 1 \(every: 0\)"):  # a plan file, as --plan reads it
        demos.plan_from_json({**tiny_plan().to_json(), "every": 0})


def test_dagger_round_executes_the_learner_and_keeps_the_oracles_labels(tmp_path):
    from evabench.submission import load_submission

    learner = load_submission(TOY_LEARNER)
    plan = tiny_plan(inits=(3,), cameras=(), learner=str(TOY_LEARNER), learner_sha256=learner.weights)
    demos.collect(plan, tmp_path / "learner")
    with h5py.File(tmp_path / "learner" / demos.EPISODES_DIR / demos.episode_name(1, 3), "r") as f:
        labels, executed = f["demo/actions"][()], f["demo/executed_actions"][()]
    # the oracle's own episode from the same start: its actions are the labels of the learner's first state
    demos.collect(tiny_plan(inits=(3,), cameras=()), tmp_path / "expert")
    with h5py.File(tmp_path / "expert" / demos.EPISODES_DIR / demos.episode_name(1, 3), "r") as f:
        expert = f["demo/actions"][()]
    np.testing.assert_array_equal(labels[0], expert[0])
    assert not np.allclose(executed[1:], expert[1:])  # the learner went its own way
    assert not np.allclose(labels[1:], executed[1:])
    # with beta = 1 the expert executes every step: the learner's round is the expert's demo
    demos.collect(
        tiny_plan(inits=(3,), cameras=(), learner=str(TOY_LEARNER), beta=1.0, learner_sha256=learner.weights),
        tmp_path / "beta1",
    )
    with h5py.File(tmp_path / "beta1" / demos.EPISODES_DIR / demos.episode_name(1, 3), "r") as f:
        assert "executed_actions" not in f["demo"]
        np.testing.assert_array_equal(f["demo/actions"][()], expert)


def test_cli_errors_name_the_option(tmp_path, capsys):
    assert cli(["demos", "--suite", "libero_nope", "--out", str(tmp_path)]) != 0
    assert "unknown suite 'libero_nope'" in capsys.readouterr().err
    assert cli(["demos", "--suite", "libero_object", "--inits", "5-2", "--out", str(tmp_path)]) != 0
    assert "--inits: expected indices" in capsys.readouterr().err
    assert cli(["demos", "--suite", "libero_object", "--cameras", "top", "--out", str(tmp_path)]) != 0
    assert "--cameras: choose among agentview, wrist" in capsys.readouterr().err


def test_parse_range():
    assert demos.parse_range("0-3,7", "--tasks") == (0, 1, 2, 3, 7)
    with pytest.raises(UserError, match="--tasks"):
        demos.parse_range("a", "--tasks")


def dying_learner(tmp_path, entry: str, kwargs: str):
    sub = tmp_path / "learner"
    sub.mkdir()
    text = (TOY_LEARNER / "submission.yaml").read_text().replace("name: good", "name: learner")
    text = text.replace("tests.plugins.faulty:GoodPolicy", f"tests.plugins.faulty:{entry}")
    (sub / "submission.yaml").write_text(text.replace("kwargs: {gain: 4.0}", f"kwargs: {kwargs}"))
    return sub


@pytest.mark.slow
def test_a_worker_that_dies_is_replaced_and_its_episode_collected_as_if_it_had_not(tmp_path):
    marker = tmp_path / "died"
    sub = dying_learner(tmp_path, "DyingPolicy", f"{{marker: '{marker}'}}")
    plan = tiny_plan(inits=(3, 4), cameras=(), learner=str(sub))
    log = io.StringIO()
    demos.collect(plan, tmp_path / "two", workers=2, stream=log)
    assert marker.exists() and "a worker process died" in log.getvalue()
    demos.collect(plan, tmp_path / "inline")  # the marker is there now: nobody dies
    for init in (3, 4):
        name = demos.episode_name(1, init)
        with (
            h5py.File(tmp_path / "two" / demos.EPISODES_DIR / name, "r") as a,
            h5py.File(tmp_path / "inline" / demos.EPISODES_DIR / name, "r") as b,
        ):
            np.testing.assert_array_equal(a["demo/executed_actions"][()], b["demo/executed_actions"][()])
            np.testing.assert_array_equal(a["demo/states"][()], b["demo/states"][()])


@pytest.mark.slow
def test_an_episode_that_kills_every_worker_stops_the_collection_by_name(tmp_path):
    plan = tiny_plan(inits=(3,), cameras=(), learner=str(dying_learner(tmp_path, "KillingPolicy", "{}")))
    with pytest.raises(UserError, match=f"{demos.episode_name(1, 3)}: its worker process died 2 times"):
        demos.collect(plan, tmp_path / "out", workers=2)


@pytest.mark.slow
def test_worker_processes_close_their_scenes_and_exit_without_a_traceback(tmp_path):
    """`evabench demos --workers 2` with cameras: each worker closes its scenes' GL contexts before it exits
    (they used to be left to the interpreter's exit, where every renderer printed an EGLError traceback)."""
    out = tmp_path / "demos"
    done = subprocess.run(
        [sys.executable, "-m", "evabench.cli", "demos", "--suite", "libero_object", "--tasks", "0",
         "--inits", "10-11", "--max-steps", "3", "--size", "32", "--workers", "2", "--out", str(out)],
        cwd=REPO, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr and "Exception ignored" not in done.stderr, done.stderr[-3000:]
    assert len(list((out / demos.EPISODES_DIR).iterdir())) == 2
