"""The vla-eval client against real vla-eval model servers on loopback, and its observation against vla-eval's own.

Servers run as processes: vla-eval's own zero-action server (`behavior1k_baseline`),
and SERVER (tests/servers.py), a `PredictModelServer` subclass wrapping evabench's toy
policies. The observation tests build vla-eval's LIBERO observation with its
`LIBEROBenchmark` (its `make_obs` at evabench's state, then its whole episode
start on a stock LIBERO env) and compare it with what `VlaEvalPolicy` sends.
"""

from __future__ import annotations

import py_compile
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from evabench.harness import records as rec
from evabench.harness.episode import run_episode, run_episodes_batched
from evabench.harness.run import run_benchmark
from evabench.policies.vlaeval import VlaEvalPolicy, binarize, pack, unpack
from evabench.policy import task_context
from evabench.sim.render import Camera, Drawing
from evabench.sim.scene import LiberoScene
from tests.helpers import REPO
from tests.plugins.stateful import StatefulPolicy
from tests.plugins.toy_policies import ToyCameraPolicy
from tests.servers import FAIL_OBSERVATION_SEED, FAIL_START_SEED, VlaEvalServer, fake_observation

CAMERAS = (Camera("agentview", 64, 64), Camera("wrist", 64, 64))
FAST = {"image_size": 64, "connect_timeout": 3.0, "reply_timeout": 10.0, "retries": 1, "retry_delay": 0.2}
TOY_PARAMS = {"send_wrist_image": True, "send_state": True, "quat_no_antipodal": True}
BATCHING = REPO / "tests" / "specs" / "batching.yaml"
EXAMPLE = REPO / "examples" / "vlaeval" / "submission.yaml"
RECIPE = REPO / "recipes" / "univla" / "server.py"


@pytest.fixture(scope="module")
def tmp_module(tmp_path_factory):
    return tmp_path_factory.mktemp("vlaeval")


@pytest.fixture(scope="module")
def scene():
    with LiberoScene("libero_spatial", 0, cameras=CAMERAS, drawing=Drawing(antialias=False)) as s:
        yield s


@pytest.fixture(scope="module")
def stateful_server(tmp_module):
    server = VlaEvalServer(tmp_module, "stateful", params={"send_state": True})
    yield server
    server.kill()


def eventually(fn, seconds=10.0):
    """fn()'s first truthy value within `seconds` (a server logs what it got a moment after it got it)."""
    deadline = time.monotonic() + seconds
    while not (value := fn()) and time.monotonic() < deadline:
        time.sleep(0.05)
    return value


def contexts(*seeds, task=0):
    return [task_context("libero_spatial", task, seed=s, episode=f"test/{s}") for s in seeds]


# -- the wire format, against vla-eval's own codec


@pytest.mark.parametrize("image_format", ["raw", "png"])
def test_messages_are_vla_evals_bytes(image_format):
    from vla_eval.protocol import numpy_codec
    from vla_eval.protocol.messages import Message, MessageType, pack_message, unpack_message

    obs = fake_observation(3, size=32)
    payload = {
        "images": dict(obs.images),
        "task_description": "put the bowl on the plate",
        "states": np.linspace(-1, 1, 8),
        "controller_states": np.linspace(-1, 1, 8).astype(np.float32),
        "counts": np.arange(6, dtype=">i4").reshape(2, 3),
        "mask": np.array([True, False]),
        "scalars": [np.float32(0.5), np.int64(3), np.bool_(True)],
    }
    before = numpy_codec.get_image_format()
    numpy_codec.set_image_format(image_format)
    try:
        theirs = pack_message(Message(MessageType.OBSERVATION, payload, seq=7, timestamp=12.5))
    finally:
        numpy_codec.set_image_format(before)
    ours = pack("observation", payload, 7, image_format=image_format, timestamp=12.5)
    assert ours == theirs  # byte for byte
    # and each side reads the other's
    read = unpack_message(ours)
    assert (read.type, read.seq) == (MessageType.OBSERVATION, 7)
    kind, back, seq = unpack(theirs)
    assert (kind, seq) == ("observation", 7)
    for got in (read.payload, back):
        for name, image in obs.images.items():
            np.testing.assert_array_equal(got["images"][name], image)  # PNG is lossless
        assert got["states"].dtype == np.float64 and got["counts"].dtype == np.dtype(">i4")
        np.testing.assert_array_equal(got["counts"], payload["counts"])
        assert got["scalars"] == [0.5, 3, True]
    assert ours.count(b"__image__") == (2 if image_format == "png" else 0)  # the two images, and nothing else


def test_axis_angles_are_vla_evals_both_conventions():
    from vla_eval.benchmarks.libero.benchmark import _quat_to_axisangle_robosuite
    from vla_eval.rotation import matrix_to_quat, quat_to_axisangle

    from evabench.policies.vlaeval import axis_angle, controller_states

    rng = np.random.default_rng(0)
    quats = rng.normal(size=(200, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    quats[:5, 3] = [-2.6e-4, 2.6e-4, -0.02, 0.999, -0.999]  # LIBERO's hand pose has w = -2.6e-4 at the start
    quats[:5] /= np.linalg.norm(quats[:5], axis=1, keepdims=True)
    assert (quats[:, 3] < 0).sum() > 50
    for q in quats:
        ours, theirs = axis_angle(q, antipodal=True), quat_to_axisangle(q.copy())
        assert ours.dtype == theirs.dtype == np.float32
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-6)
        np.testing.assert_allclose(axis_angle(q, antipodal=False), _quat_to_axisangle_robosuite(q), rtol=0, atol=1e-6)
    # controller_states: vla-eval turns the OSC controller's float32 rotation matrix into a quaternion
    import mujoco

    for q in quats[:20]:
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, q[[3, 0, 1, 2]])
        grip = np.zeros(4)
        mujoco.mju_mat2Quat(grip, mat)
        proprio = {"eef_pos": rng.normal(size=3), "grip_quat": grip[[1, 2, 3, 0]], "gripper_qpos": rng.normal(size=2)}
        theirs = quat_to_axisangle(matrix_to_quat(mat.reshape(3, 3).astype(np.float32)))
        np.testing.assert_allclose(controller_states(proprio)[3:6], theirs, rtol=0, atol=2e-6)


def test_binarize_is_vla_evals_libero_gripper():
    actions = np.array([[0.1, 0, 0, 0, 0, 0, -0.2], [0, 0, 0, 0, 0, 0, 0.0], [0, 0, 0, 0, 0, 0, 0.7]])
    np.testing.assert_array_equal(binarize(actions)[:, 6], [-1, 1, 1])  # 0 closes, as vla-eval's `< 0` rule
    np.testing.assert_array_equal(binarize(actions)[:, :6], actions[:, :6])
    assert np.isnan(binarize(np.array([0, 0, 0, 0, 0, 0, np.nan]))[6])  # left for the episode loop to refuse


# -- episodes against real servers


def test_vla_evals_zero_action_server_drives_an_episode(tmp_module, scene):
    server = VlaEvalServer(tmp_module, None)
    try:
        policy = VlaEvalPolicy(port=server.port, **FAST)
        assert policy.server_info["model_server"] == "Behavior1KBaselineModelServer"
        assert policy.server_info["action_spec"]["joints"]["dims"] == 7
        assert policy.observation_params == {}  # so: agentview only, no state
        assert policy.interface.cameras == (Camera("agentview", 64, 64),) and not policy.interface.proprio
        result = run_episode(scene, policy, contexts(1)[0], 0, max_steps=3, call_timeout=20)
        assert result.error is None and (result.steps, result.act_calls) == (3, 3)
        # the server sends zeros; vla-eval's LIBERO benchmark executes a gripper of 0 as +1 (closed)
        np.testing.assert_array_equal(result.actions, np.tile([0, 0, 0, 0, 0, 0, 1.0], (3, 1)))
        raw = VlaEvalPolicy(port=server.port, binarize_gripper=False, **FAST)
        result = run_episode(scene, raw, contexts(2)[0], 1, max_steps=2, call_timeout=20)
        assert result.error is None
        np.testing.assert_array_equal(result.actions, np.zeros((2, 7)))
        assert raw.last_reply["actions"].dtype == np.float32
        policy.close()
        raw.close()
    finally:
        server.kill()


def test_episodes_over_the_wire_equal_in_process_ones(tmp_module, scene, stateful_server):
    # the stateful policy reads the eef position and the seed, which travel exactly: the same actions, bit for bit
    remote = VlaEvalPolicy(port=stateful_server.port, execute_steps=2, **FAST)
    assert remote.interface.proprio and remote.interface.cameras == (Camera("agentview", 64, 64),)
    local = StatefulPolicy()
    for init, ctx in enumerate(contexts(5, 6)):
        here = run_episode(scene, local, ctx, init, max_steps=7, call_timeout=20)
        there = run_episode(scene, remote, ctx, init, max_steps=7, call_timeout=20)
        assert here.error is None and there.error is None, there.error
        assert (there.steps, there.act_calls) == (here.steps, here.act_calls) == (7, 4)
        np.testing.assert_array_equal(there.actions, here.actions)
        np.testing.assert_array_equal(there.eef, here.eef)
    remote.close()

    # the toy policy reads both images (mirroring changes its actions), the instruction, reset and eef_quat,
    # which arrives through vla-eval's float32 axis-angle: equal to within that rounding (the toy weighs eef_quat
    # by 0.01; measured up to 1.3e-6 apart in its actions, at a state where the hand's quaternion is ill-conditioned)
    toy = VlaEvalServer(tmp_module, "toy", params=TOY_PARAMS)
    try:
        remote = VlaEvalPolicy(port=toy.port, execute_steps=2, binarize_gripper=False, **FAST)
        assert remote.interface.cameras == CAMERAS and not remote.antipodal
        local, runs = ToyCameraPolicy(), []
        for init, ctx in enumerate(contexts(5, 6)):
            here = run_episode(scene, local, ctx, init, max_steps=6, call_timeout=20)
            there = run_episode(scene, remote, ctx, init, max_steps=6, call_timeout=20)
            assert here.error is None and there.error is None, there.error
            assert (there.steps, there.act_calls) == (here.steps, here.act_calls) == (6, 3)
            np.testing.assert_allclose(there.actions, here.actions, rtol=0, atol=1e-5)
            runs.append(here.actions)
        assert not np.allclose(runs[0], runs[1])
        remote.close()
        observed = toy.events("observation")
        assert observed[0]["images"] == {"agentview": ["uint8", 64, 64, 3], "wrist": ["uint8", 64, 64, 3]}
        assert observed[0]["keys"] == ["controller_states", "images", "states", "task_description"]
    finally:
        toy.kill()


def test_chunks_are_returned_whole_and_a_chunking_server_buffers_its_own(tmp_module, scene):
    rows = lambda call, n: [[0.01 * call, 0.001 * r, 0, 0, 0, 0, -1] for r in range(n)]  # noqa: E731
    ctx = contexts(3)[0]
    whole = VlaEvalServer(tmp_module, "counter")
    chunking = VlaEvalServer(tmp_module, "counter", chunk_size=4)
    try:
        policy = VlaEvalPolicy(port=whole.port, **FAST)
        result = run_episode(scene, policy, ctx, 0, max_steps=6)
        assert result.error is None and result.act_calls == 2  # a (4, 7) reply is one chunk, executed whole
        expected = np.array(rows(1, 4) + rows(2, 2), dtype=np.float32)
        np.testing.assert_array_equal(result.actions, expected)
        assert policy.last_reply["actions"].shape == (4, 7)

        two = VlaEvalPolicy(port=whole.port, execute_steps=2, **FAST)
        result = run_episode(scene, two, ctx, 0, max_steps=6)
        assert result.act_calls == 3
        np.testing.assert_array_equal(result.actions, np.array(rows(1, 2) + rows(2, 2) + rows(3, 2), np.float32))

        # vla-eval's own chunk buffer (chunk_size=4): one (7,) action per observation, the model asked every 4th
        buffered = VlaEvalPolicy(port=chunking.port, **FAST)
        result = run_episode(scene, buffered, ctx, 0, max_steps=6)
        assert result.error is None and result.act_calls == 6
        np.testing.assert_array_equal(result.actions, expected)
        assert buffered.last_reply["actions"].shape == (7,)
        assert len(chunking.events("observation")) == 2
        for p in (policy, two, buffered):
            p.close()
    finally:
        whole.kill()
        chunking.kill()


def test_a_server_error_ends_the_episode_as_errored_and_the_next_one_runs(scene, stateful_server):
    remote = VlaEvalPolicy(port=stateful_server.port, execute_steps=2, **FAST)
    failing, starting, good = contexts(FAIL_OBSERVATION_SEED, FAIL_START_SEED, 8)
    result = run_episode(scene, remote, failing, 0, max_steps=6, call_timeout=20)
    assert result.steps == 2 and not result.success  # the first chunk ran; the second observation failed
    assert result.error.startswith("policy raised RemoteServerError: the vla-eval server at ws://127.0.0.1:")
    assert "failed (observation 2 of the episode, seq 4): observation_failed: ValueError: asked to fail" in result.error

    result = run_episode(scene, remote, starting, 0, max_steps=6, call_timeout=20)
    assert result.steps == 0
    assert "failed (starting the episode): episode_start_failed: RuntimeError: refused to start" in result.error

    here = run_episode(scene, StatefulPolicy(), good, 1, max_steps=5, call_timeout=20)
    there = run_episode(scene, remote, good, 1, max_steps=5, call_timeout=20)
    assert there.error is None
    np.testing.assert_array_equal(there.actions, here.actions)
    remote.close()
    # the errored episode's connection was dropped (the server ends its episode itself); the good one was ended
    failed = {e["session"] for e in stateful_server.events("start") if e["task"]["episode"] == "test/13"}
    ended = eventually(lambda: [e for e in stateful_server.events("end") if e["result"].get("episode") == "test/8"])
    assert ended[0]["result"] == {"episode": "test/8", "observations": 3}
    ends = stateful_server.events("end")
    assert failed and all(any(e["session"] == s and e["result"] == {} for e in ends) for s in failed)


def test_a_server_asking_for_what_evabench_cannot_do_is_refused(tmp_module):
    for params, says in [
        ({"num_steps_wait": 5}, r"num_steps_wait=5, but the spec holds the robot for wait_steps=10"),
        ({"absolute_action": True}, "evabench executes delta OSC_POSE actions"),
    ]:
        server = VlaEvalServer(tmp_module, "stateful", params=params)
        try:
            with pytest.raises(ValueError, match=says):
                VlaEvalPolicy(port=server.port, **FAST)
            if "num_steps_wait" in params:
                VlaEvalPolicy(port=server.port, wait_steps=5, **FAST).close()  # a spec waiting 5 steps is served
        finally:
            server.kill()


@pytest.fixture(scope="module")
def more_scenes():
    scenes = [LiberoScene("libero_spatial", 0, cameras=CAMERAS, drawing=Drawing(antialias=False)) for _ in range(2)]
    yield scenes
    for s in scenes:
        s.close()


def test_batched_episodes_go_over_one_connection_each_and_equal_one_at_a_time(scene, more_scenes, stateful_server):
    remote = VlaEvalPolicy(port=stateful_server.port, execute_steps=2, **FAST)
    episodes = [(ctx, i % 2, None, None) for i, ctx in enumerate(contexts(21, 22, 23))]
    scenes = [scene, *more_scenes]
    limits = [3, 7, 5]
    alone = [run_episode(s, StatefulPolicy(), ctx, i, max_steps=n) for s, (ctx, i, _, _), n in
             zip(scenes, episodes, limits, strict=True)]  # fmt: skip
    together = run_episodes_batched(scenes, remote, episodes, max_steps=limits)
    for a, b in zip(alone, together, strict=True):
        assert b.error is None, b.error
        np.testing.assert_array_equal(a.actions, b.actions)
    sessions = {e["session"] for e in stateful_server.events("start") if e["task"]["episode"] in ("test/22", "test/23")}
    assert len(sessions) == 2 and len(remote._connections) == 3
    remote.close()


def vlaeval_submission(folder: Path, port: int, **kwargs) -> Path:
    """A submission folder for a VlaEvalPolicy on `port`, written as an author writes one."""
    folder.mkdir(parents=True, exist_ok=True)
    size = kwargs.get("image_size", 32)
    submission = {
        "name": folder.name,
        "display_name": "A toy policy behind a vla-eval server",
        "authors": ["evabench tests"],
        "license": "MIT",
        "policy": {
            "entry": "evabench.policies.vlaeval:VlaEvalPolicy",
            "kwargs": {"port": port, "image_size": size, "execute_steps": 2, "deterministic": True, **kwargs},
            "call_timeout": 20,
        },
        "observes": {"cameras": [{"name": "agentview", "height": size, "width": size}], "proprio": True},
        "privileged": False,
    }
    (folder / "submission.yaml").write_text(yaml.safe_dump(submission, sort_keys=False))
    return folder


def assert_instructions_sent(server, records):
    """Each record's instruction is the task name its episode_start carried and every observation's."""
    starts = {e["task"]["episode"]: e["task"]["name"] for e in server.events("start")}
    sent: dict[str, set] = {}
    for e in server.events("observation"):
        sent.setdefault(e["episode"], set()).add(e["instruction"])
    for r in records:
        assert starts[r["key"]] == r["instruction"], r["key"]
        assert sent[r["key"]] == {r["instruction"]}, r["key"]


@pytest.mark.slow
def test_a_batching_server_serves_a_cma_es_population_and_the_run_is_the_in_process_one(tmp_module, tmp_path):
    server = VlaEvalServer(tmp_module, "stateful", params={"send_state": True}, max_batch_size=4, max_wait_time=0.05)
    try:
        sub = vlaeval_submission(tmp_path / "served", server.port)
        good = REPO / "tests" / "plugins" / "submissions" / "good" / "submission.yaml"
        local_sub = tmp_path / "sub"
        local_sub.mkdir()
        text = good.read_text().replace("tests.plugins.faulty:GoodPolicy", "tests.plugins.stateful:StatefulPolicy")
        text = text.replace("kwargs: {gain: 4.0}", "kwargs: {}").replace("name: good", "name: sub")
        (local_sub / "submission.yaml").write_text(text)
        run_benchmark(BATCHING, local_sub, tmp_path / "in-process", frames=False)
        run_benchmark(BATCHING, sub, tmp_path / "one", frames=False)
        run_benchmark(BATCHING, sub, tmp_path / "batched", executor="batched", frames=False)
        runs = {
            name: {r["key"]: r for r in rec.read_records(tmp_path / name / "episodes.jsonl")}
            for name in ("in-process", "one", "batched")
        }
        assert len(runs["in-process"]) == 2 + 2 + 4 * 2 + 2
        for name in ("one", "batched"):
            assert set(runs[name]) == set(runs["in-process"])
            for key, r in runs[name].items():
                assert r["error"] is None and r["actions_sha256"] == runs["in-process"][key]["actions_sha256"], key
        sizes = [e["size"] for e in server.events("batch")]
        assert max(sizes) >= 2, sizes  # the population's observations reached the model together

        # every episode's instruction, as its record names it, is what the server was sent
        assert_instructions_sent(server, runs["batched"].values())
    finally:
        server.kill()


@pytest.mark.slow
def test_each_record_names_the_instruction_the_server_received(tmp_module, tmp_path):
    server = VlaEvalServer(tmp_module, "stateful", params={"send_state": True})
    spec = tmp_path / "two-tasks.yaml"
    spec.write_text(
        yaml.safe_dump(
            {
                "name": "two-tasks",
                "version": 1,
                "seed": 3,
                "render": {"backend": "egl", "antialias": False},
                "suites": {"libero_goal": {"tasks": [0, 3], "init_states": {"first": 1}, "max_steps": 2}},
                "variations": {},
                "protocol": {
                    "wait_steps": 10,
                    "random": {"episodes_per_task": 1},
                    "optimized": {"population": 2, "generations": 1},
                    "evaluation": {"episodes_per_task": 1},
                },
            }  # fmt: skip
        )
    )
    try:
        run_benchmark(spec, vlaeval_submission(tmp_path / "served", server.port), tmp_path / "run", frames=False)
        records = list(rec.read_records(tmp_path / "run" / "episodes.jsonl"))
        assert len(records) == 2 and len({r["instruction"] for r in records}) == 2
        assert_instructions_sent(server, records)
        from libero.libero import benchmark

        goal = benchmark.get_benchmark_dict()["libero_goal"]()
        assert sorted(r["instruction"] for r in records) == sorted(goal.get_task(t).language for t in (0, 3))
    finally:
        server.kill()


@pytest.mark.slow
def test_the_example_submission_passes_check_policy_against_a_real_server(tmp_module, tmp_path):
    raw = yaml.safe_load(EXAMPLE.read_text())
    assert raw["name"] == EXAMPLE.parent.name and raw["license"]
    assert raw["policy"]["entry"] == "evabench.policies.vlaeval:VlaEvalPolicy"
    server = VlaEvalServer(tmp_module, None)  # vla-eval's own server: asks for agentview alone, as the example declares
    try:
        folder = tmp_path / raw["name"]
        folder.mkdir()
        raw["policy"]["kwargs"]["port"] = server.port
        (folder / "submission.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
        out = subprocess.run(
            [str(REPO / ".venv" / "bin" / "evabench"), "check-policy", str(folder), "--steps", "3"],
            capture_output=True,
            text=True,
            timeout=600,
            cwd=REPO,
        )
        assert out.returncode == 0, out.stdout + out.stderr
        assert "3 different episodes batched together acted as each did alone" in out.stdout
        assert "two episodes with the same seed gave identical actions" in out.stdout
        assert out.stdout.rstrip().endswith("passed")
    finally:
        server.kill()


# -- the UniVLA recipe (it needs a GPU and UniVLA's weights: compiled and checked here, not run)


def test_the_univla_recipe_compiles_and_is_a_vla_eval_predict_server(tmp_path, monkeypatch):
    import importlib.util
    import types

    from vla_eval.model_servers.predict import PredictModelServer

    py_compile.compile(str(RECIPE), cfile=str(tmp_path / "recipe.pyc"), doraise=True)
    spec = importlib.util.spec_from_file_location("univla_recipe", RECIPE)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "univla_recipe", module)
    spec.loader.exec_module(module)  # UniVLA itself is imported only when the server starts
    server_class = module.UniVLALiberoServer
    assert issubclass(server_class, PredictModelServer)
    for name in ("predict", "on_episode_start", "on_episode_end", "get_observation_params", "get_action_spec"):
        assert name in vars(server_class), name

    # with UniVLA's modules stubbed: the episode's history is reset at episode_start, and kept per connection
    calls: list = []

    class Net:
        def load_state_dict(self, state):
            pass

        def to(self, device):
            return self

        def eval(self):
            return self

    class Decoder:
        def __init__(self, window_size):
            self.window_size, self.net = window_size, Net()

        def reset(self):
            pass

        def __call__(self, latent, visual, mask, low, high):
            return np.array([0.1, 0, 0, 0, 0, 0, 0.8])

    class Model:
        norm_stats = {"libero_goal_no_noops": {}}

        def get_action_stats(self, key):
            return {"q01": np.zeros(7), "q99": np.ones(7)}

    def latent_action(vla, processor, checkpoint, obs, instruction, unnorm_key, center_crop=False, hist_action=""):
        calls.append((instruction, hist_action, unnorm_key, obs["full_image"].shape))
        return "latent", "visual", np.array([[32001 + len(calls), 32003]])

    stubs = {
        "experiments": types.ModuleType("experiments"),
        "experiments.robot": types.ModuleType("experiments.robot"),
        "experiments.robot.libero": types.ModuleType("experiments.robot.libero"),
        "experiments.robot.openvla_utils": types.SimpleNamespace(
            get_vla=lambda cfg: Model(), get_processor=lambda cfg: "processor", get_vla_latent_action=latent_action
        ),
        "experiments.robot.libero.libero_utils": types.SimpleNamespace(resize_image=lambda img, size: img[:224, :224]),
        "experiments.robot.robot_utils": types.SimpleNamespace(
            normalize_gripper_action=lambda a, binarize=True: np.concatenate([a[:6], [np.sign(2 * a[6] - 1)]]),
            invert_gripper_action=lambda a: np.concatenate([a[:6], [-a[6]]]),
        ),
        "experiments.robot.libero.run_libero_eval": types.SimpleNamespace(ActionDecoder=Decoder),
    }
    for name, stub in stubs.items():
        monkeypatch.setitem(sys.modules, name, stub)
    monkeypatch.setattr(module, "_load_decoder_weights", lambda path: {})
    server = server_class(
        checkpoint="ckpt", action_decoder="decoder.pt", suite="libero_goal", univla_root=str(tmp_path)
    )
    assert server.get_observation_params() == {"num_steps_wait": 10, "env_seed": 0}

    import anyio
    from vla_eval.model_servers.base import SessionContext

    image = np.zeros((256, 256, 3), np.uint8)
    obs = {"images": {"agentview": image}, "task_description": "open the drawer"}
    ctx = SessionContext(session_id="s", episode_id="e1")
    anyio.run(server.on_episode_start, {"task": {"suite": "libero_goal"}}, ctx)
    first = server.predict(obs, ctx)["actions"]
    server.predict(obs, ctx)
    np.testing.assert_array_equal(first, np.float32([0.1, 0, 0, 0, 0, 0, -1]))  # gripper [0, 1] -> {-1, 1}, inverted
    anyio.run(server.on_episode_start, {"task": {"suite": "libero_goal"}}, ctx)
    server.predict(obs, ctx)
    assert [c[1] for c in calls] == ["", "<ACT_1><ACT_2>", ""]  # the history starts afresh each episode
    assert calls[0][0] == "open the drawer" and calls[0][2] == "libero_goal_no_noops" and calls[0][3] == (224, 224, 3)
    with pytest.raises(ValueError, match="libero_10"):
        anyio.run(server.on_episode_start, {"task": {"suite": "libero_10"}}, ctx)


# -- the observation, against vla-eval's own LIBERO benchmark (last: the stock env adds robosuite's GL context)

STOCK_SIZE = 256


@pytest.fixture(scope="module")
def asking_server(tmp_module):
    server = VlaEvalServer(tmp_module, "stateful", params={"send_wrist_image": True, "send_state": True})
    yield server
    server.kill()


@pytest.fixture(scope="module", params=["robosuite"])
def stock_scene(request):
    """A LIBERO-Spatial scene drawn with the stock profile at version 2, its sRGB mipmaps the GL driver's as
    robosuite's are, so that its images can be robosuite's bit for bit (version 3's CPU-made mipmaps are
    stock's to the bound of tests/test_fidelity.py); observed at robosuite's instant unless a test asks for
    another (`indirect` parametrization)."""
    from evabench.spec import RenderSettings

    cameras = (Camera("agentview", STOCK_SIZE, STOCK_SIZE), Camera("wrist", STOCK_SIZE, STOCK_SIZE))
    drawing = RenderSettings(profile_version=2).drawing
    assert not drawing.exact_mipmaps
    with LiberoScene("libero_spatial", 0, cameras=cameras, drawing=drawing, observed_at=request.param) as s:
        yield s


def libero_instruction(suite: str, task: int) -> str:
    from libero.libero import benchmark

    return benchmark.get_benchmark_dict()[suite]().get_task(task).language


def frame(payload: dict, image_format: str) -> bytes:
    """vla-eval's own frame of an observation, its codec set to `image_format`."""
    from vla_eval.protocol import numpy_codec
    from vla_eval.protocol.messages import Message, MessageType, pack_message

    before = numpy_codec.get_image_format()
    numpy_codec.set_image_format(image_format)
    try:
        return pack_message(Message(MessageType.OBSERVATION, payload, seq=3, timestamp=1.0))
    finally:
        numpy_codec.set_image_format(before)


@pytest.mark.slow
@pytest.mark.parametrize("stock_scene", ["step_end"], indirect=True)
def test_the_observation_is_vla_evals_make_obs_at_the_same_state(stock_scene, asking_server):
    """At one MuJoCo state: vla-eval's make_obs on robosuite's own observation of it, and ours, byte for byte.
    robosuite's observables are forced at the live state here, so the scene observes at the step's end."""
    from vla_eval.benchmarks.libero.benchmark import LIBEROBenchmark

    scene = stock_scene
    instruction = libero_instruction("libero_spatial", 0)
    assert task_context("libero_spatial", 0, seed=0).instruction == instruction
    policies = {anti: VlaEvalPolicy(port=asking_server.port, quat_no_antipodal=not anti) for anti in (True, False)}
    benches = {}
    for anti in (True, False):
        benches[anti] = LIBEROBenchmark("libero_spatial", send_wrist_image=True, send_state=True,
                                        quat_no_antipodal=not anti)  # fmt: skip
        benches[anti]._env = scene.env  # make_obs reads the OSC controller's pose from the env's robot
    rng = np.random.default_rng(5)
    scene.reset(1)
    scene.settle(10)
    flips = 0
    for _ in range(4):
        observation = scene.observe()
        raw = dict(scene.env._get_observations(force_update=True))  # robosuite's own observables, this state
        # robosuite's frames are upside down; made from ours, the image conversion is compared exactly
        raw["agentview_image"] = np.ascontiguousarray(observation.images["agentview"][::-1])
        raw["robot0_eye_in_hand_image"] = np.ascontiguousarray(observation.images["wrist"][::-1])
        for anti in (True, False):
            theirs = benches[anti].make_obs(raw, {"name": instruction})
            ours = policies[anti].observation_payload(observation, instruction)
            assert list(ours) == list(theirs) == ["images", "task_description", "states", "controller_states"]
            assert ours["task_description"] == theirs["task_description"] == instruction
            for name in ("agentview", "wrist"):
                assert ours["images"][name].tobytes() == theirs["images"][name].tobytes()
            for key in ("states", "controller_states"):
                assert ours[key].dtype == theirs[key].dtype
            np.testing.assert_array_equal(ours["states"], theirs["states"])  # to the bit, either convention
            # vla-eval takes the controller's rotation from its float32 matrix, ours from the site's quaternion
            np.testing.assert_allclose(ours["controller_states"], theirs["controller_states"], rtol=0, atol=1e-6)
            same = {**theirs, "controller_states": ours["controller_states"]}
            for image_format in ("raw", "png"):  # and the rest of the frame on the wire, in either image form
                assert pack("observation", ours, 3, image_format=image_format, timestamp=1.0) == frame(
                    same, image_format
                )
        flips += np.sign(policies[True].observation_payload(observation, "")["states"][3]) != np.sign(
            policies[False].observation_payload(observation, "")["states"][3]
        )
        scene.step(np.concatenate([rng.uniform(-0.6, 0.6, 6), [rng.choice([-1.0, 1.0])]]))
    assert flips > 0  # LIBERO's hand starts with w near 0: the two conventions give opposite axis-angles
    for policy in policies.values():
        policy.close()


@pytest.mark.slow
def test_the_first_observation_is_vla_evals_libero_benchmark_episode_start(stock_scene, asking_server):
    """vla-eval's LIBEROBenchmark runs its own episode start (stock env, init state, 10 wait steps) at evabench's
    fixture layout; evabench's reset and wait_steps reach the same simulator state bit for bit, and send its
    observation: the same images and state, bit for bit."""
    import anyio
    from libero.libero import benchmark
    from libero.libero.envs import OffScreenRenderEnv
    from vla_eval.benchmarks.libero.benchmark import LIBEROBenchmark

    scene, init = stock_scene, 1
    instruction = libero_instruction("libero_spatial", 0)
    policy = VlaEvalPolicy(port=asking_server.port)
    scene.reset(init)
    scene.settle(10)  # the spec's wait_steps, vla-eval's num_steps_wait
    ours = policy.observation_payload(scene.observe(), instruction)  # rendered before robosuite's GL context exists
    ours_qpos = scene.data.qpos.copy()

    bench = LIBEROBenchmark("libero_spatial", send_wrist_image=True, send_state=True)
    suite = benchmark.get_benchmark_dict()["libero_spatial"]()
    bench._task_suite = suite  # (its own loader would patch torch.load for the whole test process)
    env = OffScreenRenderEnv(bddl_file_name=scene.task.bddl_file, camera_heights=STOCK_SIZE, camera_widths=STOCK_SIZE)
    try:
        env.seed(bench.env_seed)
        stock_reset = env.reset

        def reset_at_our_layout():  # stock LIBERO draws fixture poses at random each reset; evabench fixes them
            obs = stock_reset()
            for name, (pos, quat) in scene.fixture_poses.items():
                body = env.env.obj_body_id[name]
                env.env.sim.model.body_pos[body] = pos
                env.env.sim.model.body_quat[body] = quat
            return obs

        env.reset = reset_at_our_layout
        bench._env, bench._current_task_id = env, 0
        task = {"name": instruction, "suite": "libero_spatial", "task_id": 0, "task_obj": suite.get_task(0),
                "episode_idx": init}  # fmt: skip
        anyio.run(bench.start_episode, task)
        theirs = anyio.run(bench.get_observation)

        np.testing.assert_array_equal(env.env.sim.data.qpos, ours_qpos)  # the same state, bit for bit
        assert list(ours) == list(theirs) and ours["task_description"] == theirs["task_description"]
        for name in ("agentview", "wrist"):
            a, b = ours["images"][name].astype(int), theirs["images"][name].astype(int)
            assert ours["images"][name].shape == theirs["images"][name].shape == (STOCK_SIZE, STOCK_SIZE, 3)
            assert np.array_equal(a, b), (name, np.abs(a - b).mean())
            assert np.abs(a[:, ::-1] - b).mean() > 1.0  # and not the mirrored picture
        for key in ("states", "controller_states"):
            assert ours[key].dtype == theirs[key].dtype
        np.testing.assert_array_equal(ours["states"], theirs["states"])  # both taken at robosuite's instant
        # vla-eval reads the OSC controller's pose, which the controller last updated at the start of the step's
        # last substep; ours is the hand's pose at robosuite's sampling instant, a substep earlier
        np.testing.assert_allclose(ours["controller_states"], theirs["controller_states"], rtol=0, atol=1e-4)

        # one step: vla-eval executes a gripper of 0 as closing, as this client sends it to evabench
        action = np.array([0.4, -0.3, 0.2, 0.1, -0.1, 0.2, 0.0])
        anyio.run(bench.apply_action, {"actions": action.astype(np.float32)})
        scene.step(binarize(action.astype(np.float32)))
        np.testing.assert_array_equal(env.env.sim.data.qpos, scene.data.qpos)
        np.testing.assert_array_equal(scene.robot.gripper.current_action, env.env.robots[0].gripper.current_action)
    finally:
        env.close()
        policy.close()
