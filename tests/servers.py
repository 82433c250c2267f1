"""The policy servers the remote clients' tests talk to, each a real process on 127.0.0.1: `evabench serve`
(openpi's protocol), a vla-eval model server (vla-eval's own or one wrapping a toy policy), and a fake
OpenVLA-style deploy server (FastAPI, json-numpy, uvicorn). Each has `port`, `stop()` (frozen with SIGSTOP),
`kill()` and `proc`; the fake observation they are sent is here too."""

from __future__ import annotations

import http.client
import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import json_numpy
import numpy as np
import pytest

from evabench.sim.scene import Observation
from evabench.submission import load_submission
from tests.helpers import REPO, free_port, freeze, kill

TOY = REPO / "tests" / "plugins" / "toy_camera"
FAIL_OBSERVATION_SEED, FAIL_START_SEED = 13, 14
"""The vla-eval SERVER's toy policy fails on an observation, or an episode start, with these seeds."""


class ServerProcess:
    """A server command run as a process whose output is read line by line as it comes; ready once a line says
    where it listens (`address_in` gives its port), else the test fails with what it printed."""

    what = "the server"

    def __init__(self, command: list[str], wait: float = 60, **popen):
        self.proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **popen)
        self.lines: list[str] = []
        self.listening = threading.Event()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()
        if not self.ready(wait):
            self.kill()
            pytest.fail(f"{self.what} did not start:\n" + self.output)

    def address_in(self, line: str) -> int | None:
        """The port a line of output says the server listens on (None: not such a line)."""
        return int(line.split()[1]) if line.startswith("listening ") else None

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line)
            if self.address_in(line) is not None:
                self.listening.set()
        self.listening.set()

    def ready(self, seconds: float) -> bool:
        return self.listening.wait(seconds) and self.port is not None

    @property
    def output(self) -> str:
        return "".join(self.lines)

    @property
    def port(self) -> int | None:
        return next((port for port in map(self.address_in, list(self.lines)) if port is not None), None)

    def stop(self):
        freeze(self.proc)

    def kill(self):
        kill(self.proc)
        self.reader.join(10)
        self.proc.stdout.close()


class Server(ServerProcess):
    """`python -m evabench serve SUBMISSION` in a subprocess, on 127.0.0.1 (port 0: a free one)."""

    what = "evabench serve"

    def __init__(self, submission=TOY, port=0):
        address = ["--host", "127.0.0.1", "--port", str(port)]
        command = [sys.executable, "-m", "evabench", "serve", str(submission), *address]
        super().__init__(command, cwd=REPO)

    def address_in(self, line: str) -> int | None:
        marker = " on ws://127.0.0.1:"
        return int(line.split(marker)[1].split()[0]) if marker in line else None

    def interrupt(self) -> int:
        self.proc.send_signal(signal.SIGINT)
        code = self.proc.wait(15)
        time.sleep(0.1)  # let the reader take the last lines
        return code


def fake_observation(seed=0, size=64):
    rng = np.random.default_rng(seed)
    quat = rng.normal(size=4)
    quat[0] = abs(quat[0]) + 2  # near LIBERO's gripper-down hand pose
    return Observation(
        images={name: rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for name in ("agentview", "wrist")},
        proprio={
            "eef_pos": rng.normal(size=3),
            "eef_quat": quat / np.linalg.norm(quat),
            "grip_quat": np.array([0.7, 0.7, 0.0, 0.0]) / np.sqrt(0.98),
            "gripper_qpos": np.array([0.03, -0.03]),
            "joint_pos": rng.normal(size=7),
            "joint_vel": rng.normal(size=7),
        },
    )


SERVER = r'''
"""A vla-eval model server wrapping one of evabench's toy policies (one instance per connection)."""
import json, sys, threading
import numpy as np
from vla_eval.api import serve_background
from vla_eval.model_servers.predict import PredictModelServer
from vla_eval.specs import GRIPPER_CLOSE_POS, IMAGE_RGB, LANGUAGE, POSITION_DELTA, ROTATION_AA
from evabench.policies.remote import axis_angle_to_quat, grip_quat, orient
from evabench.policy import TaskContext
from evabench.sim.scene import Observation
from evabench.submission import load_submission

config = json.loads(sys.argv[1])
lock = threading.Lock()
log = open(config["log"], "a", buffering=1)


def note(**entry):
    with lock:
        log.write(json.dumps(entry) + "\n")


class Counter:
    """Chunks of 4 rows that say which call (0.01 per call) and row (0.001 per row) they are."""

    def reset(self, task):
        self.calls = 0

    def act(self, observation):
        self.calls += 1
        return np.array([[0.01 * self.calls, 0.001 * r, 0, 0, 0, 0, -1] for r in range(4)], dtype=np.float32)


def make_policy():
    if config["policy"] == "toy":
        from tests.plugins.toy_policies import ToyCameraPolicy
        return ToyCameraPolicy()
    if config["policy"] == "stateful":
        from tests.plugins.stateful import StatefulPolicy
        return StatefulPolicy()
    return Counter()


def evabench_observation(obs):
    """vla-eval's LIBERO observation back in evabench's terms: upright images, proprio from the 8-D state."""
    images = {name: orient(image, "openpi") for name, image in obs["images"].items()}
    proprio = {}
    if "states" in obs:
        state = np.asarray(obs["states"], dtype=np.float64)
        hand = axis_angle_to_quat(state[3:6])
        proprio = {"eef_pos": state[:3], "eef_quat": hand, "grip_quat": grip_quat(hand), "gripper_qpos": state[6:8]}
    return Observation(images=images, proprio=proprio)


class Served(PredictModelServer):
    def __init__(self):
        super().__init__(chunk_size=config.get("chunk_size"), max_batch_size=config.get("max_batch_size", 1),
                         max_wait_time=config.get("max_wait_time", 0.01))
        self.policies, self.seeds, self.episodes = {}, {}, {}

    def get_observation_params(self):
        return config.get("params", {})

    def get_action_spec(self):
        return {"position": POSITION_DELTA, "rotation": ROTATION_AA, "gripper": GRIPPER_CLOSE_POS}

    def get_observation_spec(self):
        return {"agentview": IMAGE_RGB, "language": LANGUAGE}

    async def on_episode_start(self, cfg, ctx):
        await super().on_episode_start(cfg, ctx)
        task = cfg["task"]
        note(event="start", session=ctx.session_id, task=task)
        if task["seed"] == config["fail_start_seed"]:
            raise RuntimeError("refused to start")
        self.seeds[ctx.session_id], self.episodes[ctx.session_id] = task["seed"], task["episode"]
        policy = self.policies.setdefault(ctx.session_id, make_policy())
        policy.reset(TaskContext(suite=task["suite"], task_id=task["task_id"], instruction=task["name"], goal=(),
                                 seed=task["seed"], episode=task["episode"]))

    async def on_episode_end(self, result, ctx):
        await super().on_episode_end(result, ctx)
        note(event="end", session=ctx.session_id, result=result)

    def predict(self, obs, ctx):
        note(event="observation", session=ctx.session_id, episode=self.episodes[ctx.session_id], step=ctx.step,
             instruction=obs["task_description"],
             keys=sorted(obs), images={k: [str(v.dtype), *v.shape] for k, v in obs["images"].items()})
        if self.seeds[ctx.session_id] == config["fail_observation_seed"] and ctx.step == 1:
            raise ValueError("asked to fail")
        return {"actions": self.policies[ctx.session_id].act(evabench_observation(obs))}

    def predict_batch(self, obs_batch, ctx_batch):
        note(event="batch", size=len(obs_batch))
        return [self.predict(o, c) for o, c in zip(obs_batch, ctx_batch)]


handle = serve_background(Served(), host="127.0.0.1", port=config.get("port", 0))
print("listening", handle.port, flush=True)
threading.Event().wait()
'''


class VlaEvalServer(ServerProcess):
    """A vla-eval model server process on 127.0.0.1: SERVER wrapping a toy policy, or vla-eval's zero-action one
    (which prints no address: it is ready once vla-eval's health probe answers on the port it was given)."""

    what = "the vla-eval server"

    def __init__(self, tmp_path: Path, policy: str | None = "stateful", port: int | None = None, **config):
        self.log_path = tmp_path / f"server-{time.monotonic_ns()}.jsonl"
        env = {**{k: v for k, v in os.environ.items() if "proxy" not in k.lower()}, "PYTHONPATH": str(REPO)}
        self.given = None
        if policy is None:  # vla-eval's own zero-action server, 7-D
            self.given = port or free_port()
            command = [sys.executable, "-m", "vla_eval.model_servers.behavior1k_baseline",
                       "--address", f"127.0.0.1:{self.given}", "--args.action_dim", "7"]  # fmt: skip
        else:
            script = tmp_path / "server.py"
            script.write_text(SERVER)
            failing = {"fail_observation_seed": FAIL_OBSERVATION_SEED, "fail_start_seed": FAIL_START_SEED}
            config = {"policy": policy, "log": str(self.log_path), "port": port or 0, **failing, **config}
            command = [sys.executable, str(script), json.dumps(config)]
        super().__init__(command, env=env)

    @property
    def port(self) -> int | None:
        return self.given if self.given is not None else super().port

    def ready(self, seconds: float) -> bool:
        if self.given is None:
            return super().ready(seconds)
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and self.proc.poll() is None:
            try:  # vla-eval's readiness probe
                with urllib.request.urlopen(f"http://127.0.0.1:{self.given}/health", timeout=1) as reply:
                    return reply.status == 200
            except OSError:
                time.sleep(0.1)
        return False

    def events(self, kind: str | None = None) -> list[dict]:
        if not self.log_path.exists():
            return []
        entries = [json.loads(line) for line in self.log_path.read_text().splitlines()]
        return [e for e in entries if kind is None or e["event"] == kind]


SERVER_SCRIPT = r'''
"""A fake deploy server built as vla-scripts/deploy.py builds its own: json-numpy patched in, FastAPI, uvicorn."""
import json_numpy

json_numpy.patch()
import socket
import sys
import time
from typing import Any, Dict

import numpy as np
import uvicorn
from fastapi import FastAPI
from fastapi.responses import JSONResponse

GRIPPERS = [0.0, 0.2, 0.49, 0.5, 0.51, 0.8, 1.0, 0.9]
state = {"mode": "action", "log": []}


def action_for(payload):
    """A pure function of the request, so that its replies can be checked and repeated."""
    images = [v for v in payload.values() if isinstance(v, np.ndarray) and v.ndim == 3]
    level = float(np.mean([im.mean() for im in images])) / 255 if images else 0.5
    grip = (sum(int(im.sum()) for im in images) % 11) / 10
    robot = payload.get("state")
    lean = 0.0 if robot is None else float(np.tanh(robot[0]))
    return np.array([level - 0.5, len(str(payload.get("instruction", ""))) / 200, lean, -0.1, 0.05, 0.0, grip])


def act(payload: Dict[str, Any]):
    mode = state["mode"]
    entry = {"keys": list(payload), "payload": payload, "mode": mode}
    state["log"] = state["log"][-63:] + [entry]
    if mode == "crash":
        raise RuntimeError("the fake server crashed")  # FastAPI answers 500
    if mode == "slow":
        time.sleep(30)
    try:
        if mode == "error":
            raise KeyError("image")  # deploy.py logs it and returns "error"
        action = action_for(payload)
        if mode == "chunk":
            reply = [np.concatenate([action[:6] * (1 - k / 8), [g]]).astype(np.float32) for k, g in enumerate(GRIPPERS)]
        elif mode == "list":
            reply = action.tolist()
        elif mode == "dict":
            reply = {"actions": action[None], "server": "fake"}
        else:
            reply = action
        entry["reply"] = reply
        return JSONResponse(reply)
    except Exception:
        return "error"


def set_mode(body: Dict[str, Any]):
    state["mode"] = body["mode"]
    if body.get("clear"):
        state["log"] = []
    return {"mode": state["mode"]}


def get_log():
    return JSONResponse(state["log"])


app = FastAPI()
app.post("/act")(act)
app.post("/mode")(set_mode)
app.get("/log")(get_log)

# IPPROTO_TCP, as uvicorn.run(app, host, port) gets it from asyncio: only then does asyncio set TCP_NODELAY on
# each connection (a proto-0 socket leaves Nagle on, and every kept-alive reply waits 40 ms for a delayed ACK)
sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM, socket.IPPROTO_TCP)
sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
sock.bind(("127.0.0.1", int(sys.argv[1])))
sock.listen(128)
print("listening", sock.getsockname()[1], flush=True)
uvicorn.Server(uvicorn.Config(app, log_level="warning", timeout_keep_alive=int(sys.argv[2]))).run(sockets=[sock])
'''


class FakeDeployServer(ServerProcess):
    """SERVER_SCRIPT in a subprocess on 127.0.0.1 (port 0: a free one)."""

    what = "the fake deploy server"

    def __init__(self, script_dir, port=0, keep_alive=5):
        script = script_dir / "fake_deploy_server.py"
        script.write_text(SERVER_SCRIPT)
        super().__init__([sys.executable, str(script), str(port), str(keep_alive)], cwd=script_dir)

    def _ask(self, method, path, body=None):
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)
        try:
            conn.request(method, path, body=json_numpy.dumps(body), headers={"Content-Type": "application/json"})
            response = conn.getresponse()
            assert response.status == 200, response.read()
            return json_numpy.loads(response.read())
        finally:
            conn.close()

    def mode(self, mode: str, clear: bool = True) -> None:
        self._ask("POST", "/mode", {"mode": mode, "clear": clear})

    def log(self) -> list[dict]:
        """What the server received (and replied), oldest first, decoded by json-numpy itself."""
        return self._ask("GET", "/log")


def gripper_processed(raw):
    """The documented post-processing, written out: gripper above 0.5 -> -1 (open), below -> +1 (closed), 0.5 -> 0."""
    out = np.array(raw, dtype=np.float64)
    g = out[..., -1]
    out[..., -1] = np.where(g > 0.5, -1.0, np.where(g < 0.5, 1.0, 0.0))
    return out


def reply_to(log, image):
    """The one logged request whose image is `image`, and the server's reply to it."""
    matches = [e for e in log if np.array_equal(e["payload"].get("image"), image)]
    assert len(matches) == 1, f"{len(matches)} logged requests carry this image"
    return matches[0]["reply"]


def toy():
    """The policy `evabench serve TOY` serves, loaded here."""
    return load_submission(TOY).load_policy().policy
