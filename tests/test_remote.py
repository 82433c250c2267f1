"""Remote policies over openpi's websocket protocol, and `evabench serve`, on real loopback connections."""

import contextlib
import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time

import msgpack
import numpy as np
import pytest

from evabench.harness.episode import run_episode
from evabench.policies.remote import (
    RemotePolicy,
    RemoteServerError,
    libero_state,
    orient,
    resize_with_pad,
)
from evabench.policy import TaskContext, load_policy, task_context
from evabench.serving import wire
from evabench.serving.serve import PolicyServer, as_image, proprio_from_state
from evabench.sim.render import Camera, Drawing
from evabench.sim.scene import LiberoScene, Observation
from tests.helpers import REPO, free_port
from tests.servers import Server, fake_observation, toy

GOOD = REPO / "tests" / "plugins" / "submissions" / "good"
CAMERAS = (Camera("agentview", 64, 64), Camera("wrist", 64, 64))
CTX = [task_context("libero_spatial", 0, seed=5), task_context("libero_spatial", 0, seed=6)]
FAST = {"image_size": 64, "connect_timeout": 3.0, "reply_timeout": 10.0, "retries": 1, "retry_delay": 0.2}


@pytest.fixture(scope="module")
def scene():
    with LiberoScene("libero_spatial", 0, cameras=CAMERAS, drawing=Drawing(antialias=False)) as s:
        yield s


@pytest.fixture(scope="module")
def server():
    s = Server()
    yield s
    s.kill()


# -- the wire format


@pytest.mark.parametrize(
    "array",
    [
        np.arange(24, dtype=np.uint8).reshape(2, 3, 4),
        np.linspace(-1, 1, 14).reshape(2, 7),
        np.array([[1.5, -2.25]], dtype=np.float32),
        np.array([1, -2, 3], dtype=">i4"),
        np.array([True, False]),
        np.array(3.25, dtype=np.float16),
        np.zeros((0, 7)),
        np.arange(12, dtype=np.int64).reshape(3, 4).T,  # not C-contiguous
        np.array(["ab", "c"]),
    ],
)
def test_arrays_round_trip_with_dtype_and_shape(array):
    back = wire.unpackb(wire.packb({"a": array, "nested": {"list": [array, 1, "x"]}}))
    for got in (back["a"], back["nested"]["list"][0]):
        assert got.dtype == array.dtype and got.shape == array.shape
        np.testing.assert_array_equal(got, array)
        assert got.flags.writeable
    assert back["nested"]["list"][1:] == [1, "x"]


def test_the_format_is_openpis_msgpack_numpy():
    array = np.array([[1.0, 2.0, 3.0]], dtype=np.float32)
    expected = msgpack.packb(
        {"x": {b"__ndarray__": True, b"data": array.tobytes(), b"dtype": "<f4", b"shape": [1, 3]}}, use_bin_type=True
    )
    assert wire.packb({"x": array}) == expected
    scalar = msgpack.packb({b"__npgeneric__": True, b"data": 7, b"dtype": "<i8"})
    assert wire.packb(np.int64(7)) == scalar
    got = wire.unpackb(scalar)
    assert got == 7 and got.dtype == np.int64
    assert type(wire.unpackb(wire.packb(np.float32(0.5)))) is np.float32
    with pytest.raises(TypeError, match="dtype object"):
        wire.packb({"x": np.array([None])})
    with pytest.raises(TypeError, match="complex"):
        wire.packb(np.array([1j]))


# -- conversions


def test_state_is_robosuites_eef_state():
    """The 8-D state equals what robosuite's own observation gives (LIBERO's datasets were recorded from it).
    robosuite's sensors read the live state, so the scene observes at the step's end here; that the observation
    is taken at robosuite's instant otherwise is tests/test_fidelity.py's to show."""
    import robosuite.utils.transform_utils as T

    with LiberoScene("libero_spatial", 0, observed_at="step_end") as scene:
        scene.reset(1)
        rng = np.random.default_rng(3)
        for _ in range(4):
            obs = scene.env._get_observations(force_update=True)
            expected = np.concatenate(
                [obs["robot0_eef_pos"], T.quat2axisangle(obs["robot0_eef_quat"].copy()), obs["robot0_gripper_qpos"]]
            )
            proprio = scene.proprio()
            np.testing.assert_allclose(libero_state(proprio), expected, atol=1e-9)
            np.testing.assert_array_equal(proprio["eef_quat"], obs["robot0_eef_quat"])
            # and back: the server rebuilds both quaternions from it, up to their sign
            rebuilt = proprio_from_state(expected)
            for key in ("eef_quat", "grip_quat"):
                assert abs(float(np.dot(rebuilt[key], proprio[key]))) == pytest.approx(1.0, abs=1e-9)
            np.testing.assert_array_equal(rebuilt["eef_pos"], expected[:3])
            scene.step(np.concatenate([rng.uniform(-0.5, 0.5, 6), [-1.0]]))


def test_orientations_are_their_own_inverse_and_resize_pads():
    image = np.random.default_rng(0).integers(0, 256, (6, 8, 3), dtype=np.uint8)
    for orientation in ("openpi", "upright", "robosuite"):
        np.testing.assert_array_equal(orient(orient(image, orientation), orientation), image)
    np.testing.assert_array_equal(orient(image, "openpi"), image[:, ::-1])
    padded = resize_with_pad(np.full((32, 64, 3), 200, np.uint8), 16, 16)
    assert padded.shape == (16, 16, 3)
    assert (padded[:4] == 0).all() and (padded[12:] == 0).all() and (padded[4:12] == 200).all()


# -- what the server answers


@contextlib.contextmanager
def serving(policy, **options):
    """`policy` behind an in-process PolicyServer on a free port; yields the server and its log lines."""
    logs: list[str] = []
    server = PolicyServer(policy, port=0, log=logs.append, **options)
    server.start()
    accepting = threading.Thread(target=server.serve_forever, daemon=True)
    accepting.start()
    try:
        yield server, logs
    finally:
        server.shutdown()
        accepting.join(10)


def refusal(port, message):
    """Send one message on a fresh connection; return the text frame the server refuses it with and the close code."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    with connect(f"ws://127.0.0.1:{port}", compression=None, max_size=None, proxy=None) as ws:
        wire.unpackb(ws.recv(timeout=10))  # the metadata
        ws.send(message)
        text = ws.recv(timeout=10)
        with pytest.raises(ConnectionClosed):
            ws.recv(timeout=10)
        return text, ws.close_code


def assert_one_clean_line(text):
    assert isinstance(text, str) and text and "\n" not in text.strip(), text
    assert "Traceback" not in text and "/work" not in text and '.py"' not in text and str(REPO) not in text, text


def test_a_single_action_is_served_as_a_chunk_of_one():
    from tests.plugins.faulty import ChunkPolicy, GoodPolicy

    server = PolicyServer(GoodPolicy(gain=4.0), log=lambda line: None)
    session = server.open_session()
    obs = fake_observation(3)
    state = libero_state(obs.proprio)
    reply = server.answer(session, wire.packb({"observation/state": state, "prompt": "go"}))
    local = GoodPolicy(gain=4.0)
    expected = local.act(Observation(images={}, proprio=proprio_from_state(state)))
    assert expected.shape == (7,)
    assert reply["actions"].shape == (1, 7) and reply["actions"].dtype == np.float64
    np.testing.assert_array_equal(reply["actions"][0], expected)
    chunked = PolicyServer(ChunkPolicy(), log=lambda line: None)
    reply = chunked.answer(chunked.open_session(), {"observation/state": state, "prompt": "go"})
    assert reply["actions"].shape == (4, 7)  # a chunk stays the chunk it is


def test_float_images_in_0_1_are_converted_as_openpi_does_and_others_refused():
    rng = np.random.default_rng(4)
    upright = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    np.testing.assert_array_equal(as_image(upright, "k"), upright)  # uint8: as it is
    unit = rng.uniform(0, 1, (64, 64, 3)).astype(np.float32)
    unit[0, 0] = (0.0, 1.0, 0.5)
    converted = as_image(unit, "k")
    assert converted.dtype == np.uint8
    np.testing.assert_array_equal(converted, (255 * unit).astype(np.uint8))  # openpi-client's convert_to_uint8
    assert tuple(converted[0, 0]) == (0, 255, 127)
    np.testing.assert_array_equal(as_image(np.moveaxis(unit, -1, 0), "k"), converted)  # channel-first too
    wide = upright.astype(np.float64)  # a float image in 0..255: 255 * x would wrap, so it is refused
    with pytest.raises(ValueError, match=r"'k' is a float image with values in \[0, 255\]; a float image must lie in"):
        as_image(wide, "k")
    for bad in (unit - 0.1, np.where(unit > 0.5, np.nan, unit)):
        with pytest.raises(ValueError, match="a float image must lie in \\[0, 1\\]"):
            as_image(bad, "k")
    with pytest.raises(ValueError, match=r"'k' must be an \(H, W, 3\) uint8 image, got int64"):
        as_image(upright.astype(np.int64), "k")

    # served: the policy sees the [0, 1] image as the uint8 one, and a [0, 255] one is refused in one line
    with serving(toy()) as (server, _):
        obs = fake_observation(5)
        message = {
            "observation/image": orient(obs.images["agentview"], "openpi").astype(np.float32) / 255,
            "observation/wrist_image": orient(obs.images["wrist"], "openpi"),
            "observation/state": libero_state(obs.proprio),
            "prompt": "pick up the bowl",
        }
        session = server.open_session()
        got = server.answer(session, message)["actions"]
        local = toy()
        local.reset(TaskContext(suite="", task_id=-1, instruction="pick up the bowl", goal=(), seed=0))
        floor = orient((255 * message["observation/image"]).astype(np.uint8), "openpi")
        expected = local.act(Observation({"agentview": floor, "wrist": obs.images["wrist"]}, proprio_from_state(
            message["observation/state"])))  # fmt: skip
        np.testing.assert_array_equal(got, expected)
        message["observation/image"] = orient(obs.images["agentview"], "openpi").astype(np.float32)
        text, code = refusal(server.port, wire.packb(message))
        assert_one_clean_line(text)
        assert text.startswith("'observation/image' is a float image with values in [") and "as uint8" in text
        assert code == 1011


def test_an_error_reply_is_one_line_without_the_servers_traceback(server):
    # a malformed observation, from a separate process
    obs = fake_observation(1)
    text, code = refusal(server.port, wire.packb({"observation/image": obs.images["agentview"], "prompt": "x"}))
    assert_one_clean_line(text)
    assert text.startswith("the policy observes 'wrist' but the message has no 'observation/wrist_image'")
    assert code == 1011
    for message, start in (
        (b"\xc1", "the message is not msgpack: "),
        (wire.packb([1, 2]), "expected a dict, got list"),
    ):
        text, _ = refusal(server.port, message)
        assert_one_clean_line(text)
        assert text.startswith(start), text

    # a policy that raises, one that returns a bad action: named for the client, the traceback in the server's log
    from tests.plugins.faulty import RaisingPolicy, WrongShapePolicy

    state = {"observation/state": libero_state(obs.proprio), "prompt": "x"}
    with serving(RaisingPolicy()) as (raising, logs):
        text, code = refusal(raising.port, wire.packb(state))
        assert text == "the policy raised RuntimeError: model exploded" and code == 1011
        assert any(line.startswith("Traceback") and "faulty.py" in line for line in logs), logs
    with serving(WrongShapePolicy()) as (wrong, _):
        text, _ = refusal(wrong.port, wire.packb(state))
        assert text == "the policy returned a bad action: action must have shape (7,) or (k, 7), got (6,)"


def test_each_live_connection_has_its_own_slot_so_a_stateful_policy_serves_them_at_once():
    from tests.plugins.stateful import StatefulPolicy

    served = StatefulPolicy()
    observations = [fake_observation(i) for i in range(7)]
    with serving(served) as (server, logs):
        clients = [RemotePolicy(port=server.port, cameras=(), **FAST) for _ in CTX]
        for client, ctx in zip(clients, CTX, strict=True):
            client.reset(ctx)
        got = [[], []]
        for obs in observations:  # the two episodes' calls interleave, one by one
            for i, client in enumerate(clients):
                got[i].append(client.act(obs))
        assert sorted(slot for _, slot in served.resets) == [0, 1]
        for i, ctx in enumerate(CTX):  # each episode as it runs in-process, alone
            local = StatefulPolicy()
            local.reset(dataclasses.replace(ctx, slot=0))
            for obs, actions in zip(observations, got[i], strict=True):
                expected = np.asarray(local.act(obs), dtype=np.float64)
                np.testing.assert_array_equal(actions, expected if expected.ndim == 2 else expected[None])
        assert len(served.resets) == 2  # reset once per episode, never again when calls interleave

        clients[0].close()  # a closed connection's slot is free again: the next connection takes it
        deadline = time.monotonic() + 10
        while not any("closed" in line for line in logs) and time.monotonic() < deadline:
            time.sleep(0.01)
        third = RemotePolicy(port=server.port, cameras=(), **FAST)
        third.reset(CTX[0])
        assert served.resets[-1][1] == 0
        clients[1].act(observations[0])  # slot 1's episode goes on
        assert len(served.resets) == 3
        third.close()
        clients[1].close()


def test_a_plain_openpi_clients_episode_is_reset_with_its_prompt_alone():
    from websockets.sync.client import connect

    from tests.plugins.stateful import StatefulPolicy

    class Recording(StatefulPolicy):
        def __init__(self):
            super().__init__()
            self.tasks = []

        def reset(self, task):
            super().reset(task)
            self.tasks.append(task)

    served = Recording()
    state = libero_state(fake_observation(0).proprio)
    with serving(served) as (server, _), connect(f"ws://127.0.0.1:{server.port}", proxy=None) as ws:
        ws.recv(timeout=10)
        for prompt in ("open the drawer", "open the drawer", "close it"):
            ws.send(wire.packb({"observation/state": state, "prompt": prompt}))
            assert wire.unpackb(ws.recv(timeout=10))["actions"].shape in ((1, 7), (3, 7))
    plain = dict(suite="", task_id=-1, goal=(), seed=0, objects=(), fixtures=(), episode="", slot=0)
    assert served.tasks == [TaskContext(instruction=p, **plain) for p in ("open the drawer", "close it")]


# -- remote episodes


def test_remote_episodes_equal_in_process_ones(scene, server):
    local = toy()
    remote = load_policy("evabench.policies.remote:RemotePolicy", {"port": server.port, **FAST}).policy
    assert remote.serves_evabench and remote.metadata["policy"] == "toy_camera"
    assert remote.interface.cameras == CAMERAS and remote.interface.execute_steps == 2
    runs = []
    for init, ctx in enumerate(CTX):
        here = run_episode(scene, local, ctx, init, max_steps=6, call_timeout=20)
        there = run_episode(scene, remote, ctx, init, max_steps=6, call_timeout=20)
        assert here.error is None and there.error is None, there.error
        assert (there.steps, there.success, there.act_calls) == (here.steps, here.success, here.act_calls)
        assert (here.steps, here.act_calls) == (6, 3)
        np.testing.assert_array_equal(there.actions, here.actions)
        np.testing.assert_array_equal(there.eef, here.eef)
        runs.append(here.actions)
    assert not np.allclose(runs[0], runs[1])  # the init states differ, and so do the actions
    remote.close()
    assert "episode 2: 'pick up the black bowl between the plate and the ramekin" in server.output


def test_plain_openpi_messages_reset_on_a_new_prompt(server):
    """A client sending only openpi's LIBERO keys (images as openpi sends them) gets the in-process actions."""
    from websockets.sync.client import connect

    local = toy()
    with connect(f"ws://127.0.0.1:{server.port}", compression=None, max_size=None, proxy=None) as ws:
        assert wire.unpackb(ws.recv(timeout=10))["server"] == "evabench"
        for i, prompt in enumerate(["pick up the bowl", "pick up the bowl", "open the drawer", "open the drawer"]):
            obs = fake_observation(i)
            state = libero_state(obs.proprio)
            ws.send(
                wire.packb(
                    {
                        "observation/image": orient(obs.images["agentview"], "openpi"),
                        "observation/wrist_image": orient(obs.images["wrist"], "openpi"),
                        "observation/state": state,
                        "prompt": prompt,
                    }
                )
            )
            reply = wire.unpackb(ws.recv(timeout=10))
            if i in (0, 2):
                local.reset(TaskContext(suite="", task_id=-1, instruction=prompt, goal=(), seed=0))
            expected = local.act(Observation(images=obs.images, proprio=proprio_from_state(state)))
            np.testing.assert_allclose(reply["actions"], expected, rtol=0, atol=1e-12)
            assert "infer_ms" in reply["server_timing"]


def test_a_server_error_is_reported_and_the_server_goes_on(server):
    blind = RemotePolicy(port=server.port, cameras=["agentview"], **FAST)
    blind.reset(CTX[0])
    with pytest.raises(RemoteServerError, match="the policy observes 'wrist' but the message has no") as error:
        blind.act(fake_observation())
    assert len(str(error.value).splitlines()) == 1  # a one-line reply is not repeated
    good = RemotePolicy(port=server.port, **FAST)
    good.reset(CTX[0])
    assert good.act(fake_observation()).shape == (3, 7)


# -- the command


def test_serve_prints_its_address_and_stops_on_ctrl_c():
    s = Server()
    assert s.interrupt() == 0
    assert "serving toy_camera" in s.output and s.output.rstrip().endswith("stopped")


def test_serve_stops_on_ctrl_c_even_when_started_with_sigint_ignored():
    """A background job of a script inherits SIGINT ignored; the server must still stop on it."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # inherited by the child started now
    try:
        s = Server()
    finally:
        signal.signal(signal.SIGINT, previous)
    assert s.interrupt() == 0
    assert "stopped" in s.output


def test_serve_refuses_a_bad_submission_in_one_line(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "evabench", "serve", str(tmp_path), "--port", "0"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert out.returncode == 2 and out.stderr.startswith("error: ") and "Traceback" not in out.stderr


def test_the_command_line_has_the_serve_subcommand():
    from evabench.cli import build_parser

    args = build_parser().parse_args(["serve", "submissions/x", "--port", "9001"])
    assert (args.port, args.host, args.image_orientation) == (9001, "127.0.0.1", "openpi")
    assert args.handler.__name__ == "cmd_serve"


# -- image orientation against robosuite's own camera (last: it adds robosuite's render context to the scene)


def test_openpi_orientation_is_robosuites_frame_turned_180_degrees(scene):
    """openpi's LIBERO example sends robosuite's frame rotated 180 degrees; our default sends the same picture."""
    from robosuite.utils.binding_utils import MjRenderContextOffscreen

    robosuites = MjRenderContextOffscreen(scene.env.sim, device_id=-1)
    scene.reset(0)
    ours = scene.observe().images
    for name, robosuite_name in (("agentview", "agentview"), ("wrist", "robot0_eye_in_hand")):
        # robosuite's render draws in whatever GL context is current (it makes its own current only when made),
        # and drawing ours made ours current: draw robosuite's frame in robosuite's context
        robosuites.gl_ctx.make_current()
        raw = scene.env.sim.render(camera_name=robosuite_name, width=64, height=64)
        openpi_input = raw[::-1, ::-1].astype(float)
        up = ours[name]
        candidates = {o: np.abs(orient(up, o).astype(float) - openpi_input).mean() for o in ("openpi", "upright")}
        candidates["rot180"] = np.abs(up[::-1, ::-1].astype(float) - openpi_input).mean()
        best = min(candidates, key=candidates.get)
        assert best == "openpi", candidates
        assert candidates["openpi"] < 0.5 * min(v for k, v in candidates.items() if k != "openpi"), candidates


# -- the real openpi client


OPENPI_CLIENT_SCRIPT = r"""
import sys
import numpy as np
from openpi_client import image_tools, msgpack_numpy
from openpi_client import websocket_client_policy as wcp

port, data_path, out_path = int(sys.argv[1]), sys.argv[2], sys.argv[3]
data = dict(np.load(data_path))
client = wcp.WebsocketClientPolicy("127.0.0.1", port)
assert client.get_server_metadata()["server"] == "evabench"
out = {}
for i, prompt in enumerate(["put the bowl on the plate", "put the bowl on the plate", "open the top drawer"]):
    img = np.ascontiguousarray(data["agentview"][::-1, ::-1])  # what openpi's LIBERO example does to robosuite's frame
    wrist = np.ascontiguousarray(data["wrist"][::-1, ::-1])
    obs = {
        "observation/image": image_tools.convert_to_uint8(image_tools.resize_with_pad(img, 64, 64)),
        "observation/wrist_image": image_tools.convert_to_uint8(image_tools.resize_with_pad(wrist, 64, 64)),
        "observation/state": data["state"] * (1 + i),
        "prompt": prompt,
    }
    out[f"actions{i}"] = client.infer(obs)["actions"]
out["padded"] = image_tools.resize_with_pad(data["agentview"][:48], 64, 64)
out["packed"] = np.frombuffer(msgpack_numpy.packb({"a": data["state"], "b": data["agentview"], "s": "x"}), np.uint8)
np.savez(out_path, **out)
print("ok")
"""

OPENPI_BROKER_SCRIPT = r"""
import sys
import numpy as np
from openpi_client import action_chunk_broker
from openpi_client import websocket_client_policy as wcp

port, data_path, out_path = int(sys.argv[1]), sys.argv[2], sys.argv[3]
state = np.load(data_path)["state"]
client = wcp.WebsocketClientPolicy("127.0.0.1", port)
broker = action_chunk_broker.ActionChunkBroker(client, action_horizon=1)
out = {}
for i in range(4):
    out[f"step{i}"] = np.asarray(broker.infer({"observation/state": state * (1 + 0.1 * i), "prompt": "go"})["actions"])
try:
    client.infer({"observation/image": np.zeros((8, 8, 3), np.uint8), "prompt": "go"})  # no state: refused
except RuntimeError as exc:
    out["error"] = np.array(str(exc))
np.savez(out_path, **out)
print("ok")
"""

OPENPI_CODEC_SERVER = r"""
import asyncio, sys
import numpy as np
import websockets.asyncio.server
from openpi_client import msgpack_numpy

async def handler(ws):
    await ws.send(msgpack_numpy.packb({"codec": "openpi"}))
    async for message in ws:
        obs = msgpack_numpy.unpackb(message)
        state = obs["observation/state"]
        mean = float(obs["observation/image"].mean())
        actions = np.stack([np.concatenate([state[:6] * k, [mean / 255]]) for k in (1, 2, 3, 4, 5)]).astype(np.float32)
        seen = {k: [str(v.dtype), list(v.shape)] if hasattr(v, "dtype") else type(v).__name__ for k, v in obs.items()}
        await ws.send(msgpack_numpy.packb({"actions": actions, "seen": seen, "prompt": obs["prompt"]}))

async def main():
    async with websockets.asyncio.server.serve(handler, "127.0.0.1", 0, compression=None, max_size=None) as server:
        print("listening", server.sockets[0].getsockname()[1], flush=True)
        await server.serve_forever()

asyncio.run(main())
"""


@pytest.fixture(scope="module")
def openpi_venv(tmp_path_factory):
    """A throwaway venv with the real openpi-client (numpy<2, so it cannot live in ours).

    openpi-client 0.1.2 imports typing_extensions without declaring it, hence the second package.
    """
    venv = tmp_path_factory.mktemp("openpi") / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    python = venv / "bin" / "python"
    pip = subprocess.run(
        [str(python), "-m", "pip", "install", "-q", "openpi-client==0.1.2", "typing-extensions"],
        capture_output=True,
        text=True,
        timeout=900,
    )
    if pip.returncode != 0:
        tail = " | ".join((pip.stderr or pip.stdout).strip().splitlines()[-3:])
        pytest.fail(f"pip could not install openpi-client (no network to the package index?): {tail}")
    return python


def _no_proxy_env():
    return {k: v for k, v in os.environ.items() if "proxy" not in k.lower()}


@pytest.mark.slow
def test_the_real_openpi_client_gets_our_servers_actions(openpi_venv, server, tmp_path):
    rng = np.random.default_rng(7)
    raw = {name: rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for name in ("agentview", "wrist")}  # robosuite's
    state = libero_state(fake_observation(1).proprio)
    np.savez(tmp_path / "in.npz", state=state, **raw)
    (tmp_path / "client.py").write_text(OPENPI_CLIENT_SCRIPT)
    run = subprocess.run(
        [str(openpi_venv), "client.py", str(server.port), "in.npz", "out.npz"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env=_no_proxy_env(),
    )
    assert run.returncode == 0, run.stderr
    out = np.load(tmp_path / "out.npz")
    # what our server must have seen: robosuite's frames made upright (their [::-1, ::-1], then our un-mirroring)
    upright = {name: np.ascontiguousarray(image[::-1]) for name, image in raw.items()}
    local = toy()
    for i, prompt in enumerate(["put the bowl on the plate", "put the bowl on the plate", "open the top drawer"]):
        if i != 1:
            local.reset(TaskContext(suite="", task_id=-1, instruction=prompt, goal=(), seed=0))
        expected = local.act(Observation(images=upright, proprio=proprio_from_state(state * (1 + i))))
        np.testing.assert_allclose(out[f"actions{i}"], expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(resize_with_pad(raw["agentview"][:48], 64, 64), out["padded"])
    ours = wire.packb({"a": state, "b": raw["agentview"], "s": "x"})
    assert out["packed"].tobytes() == ours  # byte for byte


@pytest.mark.slow
def test_openpis_chunk_broker_gets_a_single_action_policys_actions_one_by_one(openpi_venv, tmp_path):
    """A policy returning (7,) is served as a (1, 7) chunk, so openpi's ActionChunkBroker yields (7,) actions."""
    from tests.plugins.faulty import GoodPolicy

    state = libero_state(fake_observation(1).proprio)
    np.savez(tmp_path / "in.npz", state=state)
    (tmp_path / "broker.py").write_text(OPENPI_BROKER_SCRIPT)
    good = Server(GOOD)
    try:
        run = subprocess.run(
            [str(openpi_venv), "broker.py", str(good.port), "in.npz", "out.npz"],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=tmp_path,
            env=_no_proxy_env(),
        )
    finally:
        good.kill()
    assert run.returncode == 0, run.stderr
    out = np.load(tmp_path / "out.npz")
    local = GoodPolicy(gain=4.0)  # the submission's kwargs
    for i in range(4):
        expected = local.act(Observation(images={}, proprio=proprio_from_state(state * (1 + 0.1 * i))))
        assert out[f"step{i}"].shape == (7,)
        np.testing.assert_array_equal(out[f"step{i}"], expected)
    error = str(out["error"])  # openpi's client raises with the server's text frame, which is one line
    assert error == "Error in inference server:\nthe policy observes proprio but the message has no 'observation/state'"


@pytest.mark.slow
def test_remote_policy_talks_to_a_server_using_openpis_codec(openpi_venv, tmp_path):
    (tmp_path / "server.py").write_text(OPENPI_CODEC_SERVER)
    proc = subprocess.Popen(
        [str(openpi_venv), str(tmp_path / "server.py")], stdout=subprocess.PIPE, text=True, cwd=tmp_path
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("listening"), line
        remote = RemotePolicy(port=int(line.split()[1]), **FAST)
        assert remote.metadata == {"codec": "openpi"} and not remote.serves_evabench
        assert remote.interface.execute_steps == 5 and not remote.interface.deterministic
        remote.reset(CTX[0])
        obs = fake_observation(2)
        actions = remote.act(obs)
        state = libero_state(obs.proprio)
        image = resize_with_pad(orient(obs.images["agentview"], "openpi"), 64, 64)
        expected = np.stack([np.concatenate([state[:6] * k, [image.mean() / 255]]) for k in (1, 2, 3, 4, 5)])
        assert actions.dtype == np.float32 and actions.shape == (5, 7)
        np.testing.assert_array_equal(actions, expected.astype(np.float32))
        assert remote.last_reply["seen"] == {
            "observation/image": ["uint8", [64, 64, 3]],
            "observation/wrist_image": ["uint8", [64, 64, 3]],
            "observation/state": ["float64", [8]],
            "prompt": "str",
        }
        assert remote.last_reply["prompt"] == CTX[0].instruction
    finally:
        proc.kill()
        proc.wait(10)


@pytest.mark.parametrize("client", ["openpi", "vla-eval", "deploy"])
@pytest.mark.parametrize(
    "bad",
    [{"connect_timeout": 0}, {"reply_timeout": -1.0}, {"retries": 1.5}, {"retries": True}, {"retry_delay": "1"}],
    ids=["no-connect-time", "negative-reply", "fractional-retries", "boolean-retries", "text-delay"],
)
def test_every_remote_client_refuses_bad_connection_options_alike_before_it_connects(client, bad):
    """The three clients share one ConnectionOptions: the same bad value, the same ValueError, raised before any
    connection is tried (nothing listens on the port, so a client that tried first would fail otherwise)."""
    from evabench.policies.deploy import DeployServerPolicy
    from evabench.policies.vlaeval import VlaEvalPolicy

    make = {"openpi": RemotePolicy, "vla-eval": VlaEvalPolicy, "deploy": DeployServerPolicy}[client]
    with pytest.raises(ValueError, match=r"^connect_timeout and reply_timeout must be numbers > 0, retries an integer"):
        make(port=free_port(), **{"retries": 0, "connect_timeout": 0.5, "retry_delay": 0, **bad})
