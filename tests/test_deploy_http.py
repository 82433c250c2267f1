"""The HTTP deploy-server client against a fake OpenVLA-style server (FastAPI + json-numpy + uvicorn) on loopback."""

import os
import shutil
import subprocess
import sys
import time

import json_numpy
import numpy as np
import pytest
import yaml

from evabench.harness.episode import run_episode
from evabench.policies import deploy
from evabench.policies.deploy import DeployServerPolicy
from evabench.policies.remote import RemoteServerError, RemoteTimeout, libero_state, orient
from evabench.policy import load_policy, task_context
from evabench.sim.render import Camera, Drawing
from evabench.sim.scene import LiberoScene, Observation
from tests.helpers import REPO
from tests.servers import FakeDeployServer, gripper_processed, reply_to

EXAMPLE = REPO / "examples" / "http-deploy"
MINI_SMOKE = REPO / "tests" / "specs" / "mini-smoke.yaml"
CTX = [task_context("libero_spatial", 0, seed=1), task_context("libero_spatial", 1, seed=2)]
FAST = {"connect_timeout": 3.0, "reply_timeout": 10.0, "retries": 1, "retry_delay": 0.2}
CHUNK_GRIPPERS = [0.0, 0.2, 0.49, 0.5, 0.51, 0.8, 1.0, 0.9]
"""The raw gripper values of the fake server's chunk, and what OpenVLA's LIBERO eval makes of them
(normalize_gripper_action(binarize=True), then invert_gripper_action): -sign(2g - 1)."""
CHUNK_GRIPPERS_EXECUTED = [1.0, 1.0, 1.0, 0.0, -1.0, -1.0, -1.0, -1.0]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = FakeDeployServer(tmp_path_factory.mktemp("deploy"))
    yield s
    s.kill()


@pytest.fixture
def fresh(server):
    """The shared server, answering single actions, its log cleared."""
    server.mode("action")
    return server


@pytest.fixture(scope="module")
def scene():
    cameras = (Camera("agentview", 256, 256), Camera("wrist", 256, 256))
    with LiberoScene("libero_spatial", 0, cameras=cameras, drawing=Drawing(antialias=False)) as s:
        yield s


def fake_observation(seed=0, size=256):
    rng = np.random.default_rng(seed)
    quat = rng.normal(size=4)
    return Observation(
        images={name: rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for name in ("agentview", "wrist")},
        proprio={
            "eef_pos": rng.normal(size=3),
            "eef_quat": quat / np.linalg.norm(quat),
            "gripper_qpos": np.array([0.03, -0.03]),
        },
    )


# -- the wire format


@pytest.mark.parametrize(
    "value",
    [
        np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3),
        np.linspace(-1, 1, 56).reshape(8, 7).astype(np.float32),
        np.linspace(-1, 1, 8),
        np.array([1, -2, 3], dtype=">i4"),
        np.array([True, False]),
        np.arange(12, dtype=np.int64).reshape(3, 4).T,  # not C-contiguous
        np.zeros((0, 7)),
        np.float64(0.25),
        np.int64(-3),
        np.array(7.5, dtype=np.float16),  # 0-d: decoded as a scalar, as json-numpy does
        {"image": np.ones((2, 2, 3), np.uint8), "instruction": "pick it", "nested": [np.float32(1.5), 2, None]},
    ],
)
def test_the_codec_writes_and_reads_json_numpys_own_format(value):
    ours = deploy.dumps(value)
    assert ours == json_numpy.dumps(value)  # the same text, byte for byte
    mine, theirs = deploy.loads(ours), json_numpy.loads(ours)
    assert_same(mine, theirs)
    array = value["image"] if isinstance(value, dict) else value
    decoded = mine["image"] if isinstance(value, dict) else mine
    np.testing.assert_array_equal(decoded, array)
    if isinstance(array, np.ndarray) and array.ndim:
        assert decoded.dtype == array.dtype and decoded.shape == array.shape
    with pytest.raises(TypeError, match="not JSON serializable"):
        deploy.dumps({"x": np.array([None])})


def assert_same(a, b):
    """Equal values of the same types, dtypes and shapes, all the way down."""
    assert type(a) is type(b), (type(a), type(b))
    if isinstance(a, dict):
        assert list(a) == list(b)
        for key in a:
            assert_same(a[key], b[key])
    elif isinstance(a, list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_same(x, y)
    elif isinstance(a, np.ndarray | np.generic):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b


# -- the presets on the wire


def test_openvla_sends_deploy_pys_fields_and_maps_its_gripper(fresh):
    policy = DeployServerPolicy("openvla", port=fresh.port, **FAST)
    assert policy.interface.cameras == (Camera("agentview", 256, 256),) and not policy.interface.proprio
    assert policy.interface.execute_steps is None and not policy.interface.deterministic
    actions = []
    for i, ctx in enumerate(CTX):
        policy.reset(ctx)
        obs = fake_observation(i)
        actions.append(policy.act(obs))
        received = fresh.log()[-1]
        assert received["keys"] == ["image", "instruction", "unnorm_key"]
        image = received["payload"]["image"]
        assert image.dtype == np.uint8 and image.shape == (224, 224, 3)
        expected = deploy.center_crop(deploy.openvla_resize(orient(obs.images["agentview"], "openpi"), 224, 224))
        np.testing.assert_array_equal(image, expected)
        assert received["payload"]["instruction"] == ctx.instruction
        assert received["payload"]["unnorm_key"] == "libero_spatial_no_noops"
        raw = received["reply"]
        assert raw.shape == (7,) and actions[-1].shape == (7,) and actions[-1].dtype == np.float64
        np.testing.assert_array_equal(actions[-1], gripper_processed(raw))
    assert CTX[0].instruction != CTX[1].instruction and not np.array_equal(actions[0], actions[1])


def test_openvla_oft_sends_both_images_and_the_state_and_executes_the_chunk(fresh):
    fresh.mode("chunk")
    policy = load_policy("evabench.policies.deploy:DeployServerPolicy", {"preset": "openvla-oft", "port": fresh.port})
    policy = policy.policy
    assert [c.name for c in policy.interface.cameras] == ["agentview", "wrist"] and policy.interface.proprio
    assert policy.interface.cameras[0].height == 256 and policy.interface.execute_steps is None
    policy.reset(CTX[1])
    obs = fake_observation(3)
    chunk = policy.act(obs)
    received = fresh.log()[-1]
    payload = received["payload"]
    assert received["keys"] == ["full_image", "wrist_image", "state", "instruction"]
    for key, camera in (("full_image", "agentview"), ("wrist_image", "wrist")):
        assert payload[key].dtype == np.uint8 and payload[key].shape == (224, 224, 3)
        np.testing.assert_array_equal(
            payload[key], deploy.openvla_resize(orient(obs.images[camera], "openpi"), 224, 224)
        )
    assert payload["state"].dtype == np.float64 and payload["state"].shape == (8,)
    np.testing.assert_array_equal(payload["state"], libero_state(obs.proprio))
    assert payload["instruction"] == CTX[1].instruction
    raw = np.stack(received["reply"])
    assert raw.dtype == np.float32 and raw.shape == (8, 7) and chunk.shape == (8, 7)
    np.testing.assert_array_equal(raw[:, 6], np.float32(CHUNK_GRIPPERS))
    np.testing.assert_array_equal(chunk[:, :6], raw[:, :6].astype(np.float64))
    np.testing.assert_array_equal(chunk[:, 6], CHUNK_GRIPPERS_EXECUTED)
    np.testing.assert_array_equal(chunk, deploy.openvla_gripper(raw))
    np.testing.assert_array_equal(chunk, gripper_processed(raw))


def test_a_generic_server_gets_its_own_keys_and_may_reply_in_other_shapes(fresh):
    policy = DeployServerPolicy(
        "generic",
        port=fresh.port,
        image_keys={"wrist": "wrist_rgb"},
        state_key="proprio",
        instruction_key="prompt",
        unnorm_key="{suite}",
        extra={"temperature": 0.0, "tag": "evabench"},
        render_size=64,
        image_size=32,
        resize="bilinear",
        **FAST,
    )
    assert policy.interface.cameras == (Camera("wrist", 64, 64),) and policy.interface.proprio
    policy.reset(CTX[0])
    obs = fake_observation(5, size=64)
    for mode in ("dict", "list"):
        fresh.mode(mode)
        actions = policy.act(obs)
        received = fresh.log()[-1]
        assert received["keys"] == ["wrist_rgb", "proprio", "prompt", "unnorm_key", "temperature", "tag"]
        payload = received["payload"]
        assert payload["wrist_rgb"].shape == (32, 32, 3) and payload["prompt"] == CTX[0].instruction
        assert (payload["unnorm_key"], payload["temperature"], payload["tag"]) == ("libero_spatial", 0.0, "evabench")
        assert "instruction" not in payload
        raw = received["reply"]["actions"] if mode == "dict" else received["reply"]
        np.testing.assert_array_equal(actions, np.asarray(raw, dtype=np.float64))  # gripper: none
        assert actions.shape == ((1, 7) if mode == "dict" else (7,))


def test_bad_options_are_refused_with_what_is_allowed(fresh):
    for kwargs, message in (
        ({"preset": "pi0"}, "unknown preset 'pi0' \\(choose openvla, openvla-oft, generic\\)"),
        ({"unnorm": "x"}, "unknown option\\(s\\) unnorm; a preset's fields are port, image_keys"),
        ({"resize": "area"}, "unknown resize 'area' \\(choose jpeg-lanczos3, bilinear, pad, none\\)"),
        ({"image_keys": {"top": "image"}}, "image_keys must map cameras among agentview, wrist"),
        ({"unnorm_key": "{task}"}, "unnorm_key '{task}' may name only {suite}"),
        ({"preset": "generic", "render_size": 256}, "resize 'none' needs render_size = image_size"),
        ({"reply_timeout": 0}, "reply_timeout must be numbers > 0"),
    ):
        with pytest.raises(ValueError, match=message):
            DeployServerPolicy(**{"port": fresh.port, **kwargs})
    policy = DeployServerPolicy("openvla", port=fresh.port, **FAST)
    with pytest.raises(deploy.RemoteError, match="act\\(\\) before reset\\(\\)"):
        policy.act(fake_observation())


# -- failures


def test_an_error_reply_or_a_500_raises_and_the_server_goes_on(fresh):
    policy = DeployServerPolicy("openvla", port=fresh.port, **FAST)
    policy.reset(CTX[0])
    fresh.mode("error")
    with pytest.raises(RemoteServerError, match=f'deploy server at http://127.0.0.1:{fresh.port}/act replied "error"'):
        policy.act(fake_observation())
    fresh.mode("crash")
    with pytest.raises(RemoteServerError, match="answered HTTP 500 Internal Server Error: Internal Server Error"):
        policy.act(fake_observation())
    fresh.mode("action")
    assert policy.act(fake_observation()).shape == (7,)


def test_an_error_reply_ends_the_episode_as_an_error_and_the_next_episode_works(fresh, scene):
    policy = DeployServerPolicy("openvla-oft", port=fresh.port, **FAST)
    fresh.mode("chunk")
    good = run_episode(scene, policy, CTX[0], 0, max_steps=9, call_timeout=30)
    assert good.error is None and (good.steps, good.act_calls) == (9, 2)
    replies = [np.stack(e["reply"]) for e in fresh.log()]
    np.testing.assert_array_equal(good.actions, np.concatenate([gripper_processed(r) for r in replies])[:9])
    fresh.mode("error")
    bad = run_episode(scene, policy, CTX[0], 0, max_steps=9, call_timeout=30)
    assert bad.steps == 0 and not bad.success
    assert bad.error.startswith("policy raised RemoteServerError: the deploy server at http://127.0.0.1:")
    assert 'replied "error"' in bad.error
    fresh.mode("chunk")
    again = run_episode(scene, policy, CTX[0], 0, max_steps=9, call_timeout=30)
    assert again.error is None
    np.testing.assert_array_equal(again.actions, good.actions)  # the same episode, the same replies


def test_a_slow_reply_is_cut_at_the_reply_timeout_and_the_next_call_gets_its_own(fresh):
    policy = DeployServerPolicy("openvla", port=fresh.port, **{**FAST, "reply_timeout": 1.0})
    policy.reset(CTX[0])
    fresh.mode("slow")
    began = time.monotonic()
    with pytest.raises(RemoteTimeout, match="within 1 s"):
        policy.act(fake_observation(1))
    assert time.monotonic() - began < 2.5
    fresh.mode("action")
    action = policy.act(fake_observation(2))
    np.testing.assert_array_equal(action, gripper_processed(reply_to(fresh.log(), policy.last_request["image"])))


def test_a_kept_alive_connection_the_server_closed_is_reopened_at_once(tmp_path):
    short = FakeDeployServer(tmp_path, keep_alive=1)
    try:
        policy = DeployServerPolicy("openvla", port=short.port, retries=0, connect_timeout=3, reply_timeout=10)
        policy.reset(CTX[0])
        policy.act(fake_observation())
        time.sleep(2)  # uvicorn closes the idle connection after 1 s
        began = time.monotonic()
        assert policy.act(fake_observation(1)).shape == (7,)  # no retry left, no retry_delay spent
        assert time.monotonic() - began < 1
    finally:
        short.kill()


# -- end to end


def example_for(port, folder):
    """A copy of examples/http-deploy (its folder keeps the name) pointing at `port`."""
    target = folder / "http-deploy"
    shutil.copytree(EXAMPLE, target)
    raw = yaml.safe_load((target / "submission.yaml").read_text())
    raw["policy"]["kwargs"].update(port=port, connect_timeout=3, retries=1)
    (target / "submission.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    return target


@pytest.mark.slow
def test_a_benchmark_run_through_the_deploy_server_records_what_the_server_got(fresh, tmp_path):
    from evabench.harness import records as rec
    from evabench.harness.run import run_benchmark

    submission = example_for(fresh.port, tmp_path)
    run_benchmark(MINI_SMOKE, submission, tmp_path / "run", frames=False)
    records = list(rec.read_records(tmp_path / "run" / "episodes.jsonl"))
    received = fresh.log()
    assert len(records) == 2 and len(received) == 12  # 2 clean episodes of 6 single actions
    for i, r in enumerate(records):
        assert r["error"] is None and r["steps"] == 6
        mine = received[6 * i : 6 * (i + 1)]
        assert {e["payload"]["instruction"] for e in mine} == {r["instruction"]}
        assert {e["payload"]["unnorm_key"] for e in mine} == {"libero_object_no_noops"}
        assert all(e["payload"]["image"].shape == (224, 224, 3) for e in mine)
        expected = np.stack([gripper_processed(e["reply"]) for e in mine])
        np.testing.assert_allclose(r["actions"], expected, rtol=0, atol=1e-12)
    assert records[0]["instruction"] == task_context("libero_object", 0, seed=0).instruction


@pytest.mark.slow
def test_check_policy_passes_the_example_against_a_live_server(fresh, tmp_path):
    submission = example_for(fresh.port, tmp_path)
    out = subprocess.run(
        [sys.executable, "-m", "evabench.cli", "check-policy", str(submission), "--steps", "3"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=600,
        env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "check-policy http-deploy" in out.stdout and out.stdout.rstrip().endswith("passed")
    assert "evabench.policies.deploy:DeployServerPolicy (module)" in out.stdout
    assert "agentview 256x256; proprio no" in out.stdout
    assert len(fresh.log()) >= 6  # both rollouts reached the server


def test_the_example_submission_declares_what_its_policy_observes(fresh, tmp_path):
    from evabench.submission import load_submission

    example = load_submission(EXAMPLE)
    assert (example.name, example.license, example.kwargs["preset"]) == ("http-deploy", "MIT", "openvla")
    assert example.kwargs["port"] == 8000 and example.call_timeout > example.kwargs["reply_timeout"]
    loaded = load_submission(example_for(fresh.port, tmp_path)).load_policy()  # raises if the declarations differ
    assert loaded.policy.url == f"http://127.0.0.1:{fresh.port}/act"


# -- the image conventions against TensorFlow itself

TENSORFLOW_SCRIPT = r'''
"""OpenVLA's LIBERO image processing, composed of TensorFlow's calls as libero_utils.resize_image and
openvla_utils.get_vla_action compose them (OpenVLA-OFT's resize_image_for_policy and center_crop_image
are the same calls)."""
import sys

import numpy as np
import tensorflow as tf

images = dict(np.load(sys.argv[1]))
out = {}
for name, img in images.items():
    jpeg = tf.io.decode_image(tf.image.encode_jpeg(img), expand_animations=False, dtype=tf.uint8)
    out[name + "/jpeg"] = jpeg.numpy()
    resized = tf.image.resize(jpeg, (224, 224), method="lanczos3", antialias=True)
    resized = tf.cast(tf.clip_by_value(tf.round(resized), 0, 255), tf.uint8)
    out[name + "/resized"] = resized.numpy()
    image = tf.image.convert_image_dtype(resized, tf.float32)[None]
    side = tf.reshape(tf.clip_by_value(tf.sqrt(0.9), 0, 1), shape=(1,))
    offset = (1 - side) / 2
    boxes = tf.stack([offset, offset, offset + side, offset + side], axis=1)
    cropped = tf.image.crop_and_resize(image, boxes, tf.range(1), (224, 224))[0]
    cropped = tf.image.convert_image_dtype(tf.clip_by_value(cropped, 0, 1), tf.uint8, saturate=True)
    out[name + "/cropped"] = cropped.numpy()
np.savez(sys.argv[2], **out)
print("tensorflow", tf.__version__)
'''


TENSORFLOW = "tensorflow-cpu==2.22.0"
"""The TensorFlow the image conventions are held to (the newest on 2026-12-25), pinned so that a new release
cannot change what this test compares against."""


@pytest.fixture(scope="module")
def tensorflow_python(request):
    """A venv with TensorFlow (CPU; about 1.6 GB, a minute to install), which evabench does not depend on; kept
    in pytest's cache folder (.pytest_cache/d/) by its pin, so that it is installed once per checkout. A venv
    whose install did not finish is never used: it is built beside and renamed into place."""
    folder = request.config.cache.mkdir(TENSORFLOW.replace("==", "-"))
    python = folder / "venv" / "bin" / "python"
    if python.is_file():
        return python
    building = folder / "building"
    shutil.rmtree(building, ignore_errors=True)
    subprocess.run([sys.executable, "-m", "venv", str(building)], check=True, timeout=300)
    pip = subprocess.run(
        [str(building / "bin" / "python"), "-m", "pip", "install", "-q", TENSORFLOW],
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert pip.returncode == 0, f"pip could not install {TENSORFLOW}: " + (pip.stderr or pip.stdout)[-2000:]
    building.rename(folder / "venv")
    return python


@pytest.mark.slow
def test_openvlas_image_processing_is_tensorflows_byte_for_byte(tensorflow_python, scene, tmp_path):
    frames = {}
    for init in (0, 1):
        scene.reset(init)
        for camera, image in scene.observe().images.items():
            frames[f"{camera}{init}"] = orient(image, "openpi")  # robosuite's frame turned 180 degrees, as the evals
    rng = np.random.default_rng(0)
    frames["odd noise"] = rng.integers(0, 256, (250, 197, 3), dtype=np.uint8)  # upsampled across, odd chroma
    frames["smooth"] = np.clip(np.add.outer(np.arange(300), np.arange(260))[..., None] * [0.3, 0.6, 0.9], 0, 255)
    frames["smooth"] = frames["smooth"].astype(np.uint8)
    np.savez(tmp_path / "in.npz", **frames)
    (tmp_path / "tf_openvla.py").write_text(TENSORFLOW_SCRIPT)
    run = subprocess.run(
        [str(tensorflow_python), "tf_openvla.py", "in.npz", "out.npz"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
        env={**os.environ, "TF_CPP_MIN_LOG_LEVEL": "2", "CUDA_VISIBLE_DEVICES": ""},
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.startswith("tensorflow 2.")
    tf_out = dict(np.load(tmp_path / "out.npz"))
    for name, image in frames.items():
        jpeg = deploy.jpeg_round_trip(image)
        np.testing.assert_array_equal(jpeg, tf_out[name + "/jpeg"], err_msg=name)
        resized = deploy.openvla_resize(image, 224, 224)
        np.testing.assert_array_equal(resized, tf_out[name + "/resized"], err_msg=name)
        np.testing.assert_array_equal(deploy.center_crop(resized), tf_out[name + "/cropped"], err_msg=name)
    # and the presets compose them so: OpenVLA's image, and OFT's two, from evabench's upright frames
    observation = Observation(images={c: orient(frames[f"{c}1"], "openpi") for c in ("agentview", "wrist")}, proprio={})
    openvla, oft = deploy.PRESETS["openvla"], deploy.PRESETS["openvla-oft"]
    np.testing.assert_array_equal(openvla.image(observation, "agentview"), tf_out["agentview1/cropped"])
    for camera in ("agentview", "wrist"):
        np.testing.assert_array_equal(oft.image(observation, camera), tf_out[f"{camera}1/resized"])
