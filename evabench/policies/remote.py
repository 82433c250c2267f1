"""A policy served elsewhere over openpi's websocket protocol (pi0, pi0.5, or `evabench serve`).

openpi serves a policy on a websocket: on connect the server sends one message,
its metadata; then each message the client sends is an observation dict and
each reply is a dict holding `"actions"`. Every binary frame is msgpack with
numpy arrays (`evabench.serving.wire`); a text frame from the server is an error (its
traceback), after which it closes the connection.

    policy:
      entry: evabench.policies.remote:RemotePolicy
      kwargs: {host: 127.0.0.1, port: 8000, cameras: [agentview, wrist], image_size: 224}

What is sent is the dict of openpi's LIBERO example:

    "observation/image"        agentview, uint8 (H, W, 3)
    "observation/wrist_image"  wrist camera, uint8 (H, W, 3)
    "observation/state"        float64 (8,): eef position, eef orientation as axis-angle, 2 gripper joints
    "prompt"                   the task's instruction

Image orientation. evabench's images are upright (row 0 at the top). robosuite's
camera observations, which LIBERO's datasets were recorded from, are upside down
(MuJoCo reads pixels bottom row first and robosuite 1.4's default
`IMAGE_CONVENTION = "opengl"` keeps that), and openpi's LIBERO example rotates
them by 180 degrees before sending ("to match train preprocessing"). Upside down
then rotated by 180 degrees is upright mirrored left to right, so the default,
`image_orientation: openpi`, sends our images mirrored left-right: what openpi's
LIBERO models (and OpenVLA's, which share the preprocessing) were trained on.
`upright` sends them as they are; `robosuite` sends robosuite's raw upside-down
frames. Each is its own inverse, so a server undoes it the same way.

Sizes. Cameras render at `render_size` (default: `image_size`); an image that is
not `image_size` is resized with zero padding to keep its aspect ratio
(bilinear, as openpi-client's `resize_with_pad`). openpi's example renders 256
and sends 224: `render_size: 256, image_size: 224` reproduces that.

State. openpi's 8-D LIBERO state is the eef position, the axis-angle of
robosuite's `robot0_eef_quat` (the hand body's orientation, which is
`proprio["eef_quat"]`) as robosuite's `quat2axisangle` computes it, and the two
gripper joints.

Talking to an `evabench serve` server (its metadata says `"server": "evabench"`)
the client also sends what openpi's dict cannot carry: the whole proprio
(`"evabench/proprio"`), the images' orientation (`"evabench/image_orientation"`)
and the episode's task: `reset(task)` sends `{"evabench/reset": {...}}` on its
own and waits for `{"evabench/ack": "reset"}`; after a reconnection the first
observation carries `"evabench/reset"` again. A plain openpi server gets the
LIBERO dict only, and `reset` sends nothing to it.

Failures never hang and never pass silently: the connection has `connect_timeout`
to open and send its metadata, each reply `reply_timeout`; a lost connection is
reopened up to `retries` times per call (`retry_delay` apart) and the observation
sent again; after that, or on a timeout or a server error, `act` raises a
`RemoteError` naming the server, so the episode loop records an errored episode
and goes on. The next call connects afresh.
"""

from __future__ import annotations

import contextlib
import inspect
import math
import socket
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import mujoco
import numpy as np
from PIL import Image
from websockets.exceptions import ConnectionClosed, WebSocketException
from websockets.sync.client import ClientConnection, connect

from evabench.policy import PolicyInterface, TaskContext
from evabench.serving import wire
from evabench.sim.render import Camera
from evabench.sim.scene import Observation

#: openpi's LIBERO observation key of each evabench camera.
IMAGE_KEYS = {"agentview": "observation/image", "wrist": "observation/wrist_image"}
STATE_KEY = "observation/state"
PROMPT_KEY = "prompt"

#: Keys only an evabench server reads (a plain openpi server is never sent them).
RESET_KEY = "evabench/reset"
PROPRIO_KEY = "evabench/proprio"
ORIENTATION_KEY = "evabench/image_orientation"
ACK_KEY = "evabench/ack"
SERVER_NAME = "evabench"
PROTOCOL_VERSION = 1

ORIENTATIONS = {
    "openpi": "mirrored left-right: robosuite's upside-down frame turned 180 degrees, as openpi's LIBERO example sends",
    "upright": "as rendered by evabench (row 0 at the top)",
    "robosuite": "upside down, as robosuite 1.4's camera observations (OpenGL convention)",
}

#: openpi's LIBERO example executes 5 actions of each chunk before asking again.
OPENPI_LIBERO_REPLAN_STEPS = 5

#: Quaternion (x y z w) of the grip site in the hand body's frame.
_SITE_IN_HAND = np.array([0.0, 0.0, -math.sqrt(0.5), math.sqrt(0.5)])

CONNECTION_ERRORS = (OSError, EOFError, WebSocketException)
"""What a lost or refused connection raises, for every remote client (openpi's, vla-eval's, the HTTP deploy one)."""

#: connect() options of newer websockets releases: no proxy for a policy server, a connection held open.
CONNECT_OPTIONS = {
    name: value for name, value in (("proxy", None), ("legacy", True)) if name in inspect.signature(connect).parameters
}


class RemoteError(RuntimeError):
    """The remote policy could not answer; the message names the server."""


class RemoteConnectionError(RemoteError):
    pass


class RemoteTimeout(RemoteError):
    pass


class RemoteServerError(RemoteError):
    """The server reported an error (openpi sends its traceback as a text frame)."""


# -- conversions shared with evabench.serving.serve -------------------------------------------------------------


def orient(image: np.ndarray, orientation: str) -> np.ndarray:
    """An upright image in `orientation`, or an image in `orientation` upright again (each is an involution)."""
    if orientation == "openpi":
        return np.ascontiguousarray(image[:, ::-1])
    if orientation == "robosuite":
        return np.ascontiguousarray(image[::-1])
    if orientation == "upright":
        return image
    raise ValueError(f"unknown image orientation '{orientation}' (choose {', '.join(ORIENTATIONS)})")


def resize_with_pad(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Fit `image` into (height, width) keeping its aspect ratio, zero-padded and centred (bilinear)."""
    h, w = image.shape[:2]
    if (h, w) == (height, width):
        return image
    scale = max(w / width, h / height)
    new_w, new_h = int(w / scale), int(h / scale)
    resized = np.asarray(Image.fromarray(image).resize((new_w, new_h), resample=Image.BILINEAR))
    out = np.zeros((height, width, *image.shape[2:]), dtype=image.dtype)
    top, left = max(0, (height - new_h) // 2), max(0, (width - new_w) // 2)
    out[top : top + new_h, left : left + new_w] = resized
    return out


def resize(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """`image` stretched to (height, width) (bilinear); no copy when it already has that size."""
    if image.shape[:2] == (height, width):
        return image
    return np.asarray(Image.fromarray(image).resize((width, height), resample=Image.BILINEAR))


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions given x y z w."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def grip_quat(hand: np.ndarray) -> np.ndarray:
    """evabench's `grip_quat` (x y z w, with the sign MuJoCo's mat2Quat gives) from the hand body's quaternion."""
    q = _qmul(np.asarray(hand, dtype=np.float64), _SITE_IN_HAND)
    mat, wxyz = np.zeros(9), np.zeros(4)
    mujoco.mju_quat2Mat(mat, q[[3, 0, 1, 2]] / np.linalg.norm(q))
    mujoco.mju_mat2Quat(wxyz, mat)
    return wxyz[[1, 2, 3, 0]]


def quat_to_axis_angle(quat: np.ndarray) -> np.ndarray:
    """Axis-angle (3,) of a quaternion (x y z w), computed as robosuite's `quat2axisangle`."""
    w = min(max(float(quat[3]), -1.0), 1.0)
    den = math.sqrt(1.0 - w * w)
    if den == 0.0:
        return np.zeros(3)
    return np.asarray(quat[:3], dtype=np.float64) * 2.0 * math.acos(w) / den


def axis_angle_to_quat(axis_angle: np.ndarray) -> np.ndarray:
    """The quaternion (x y z w) that `quat_to_axis_angle` maps to `axis_angle`."""
    v = np.asarray(axis_angle, dtype=np.float64)
    angle = float(np.linalg.norm(v))
    if angle == 0.0:
        return np.array([0.0, 0.0, 0.0, 1.0])
    return np.concatenate([v / angle * math.sin(angle / 2), [math.cos(angle / 2)]])


def libero_state(proprio: Mapping[str, np.ndarray]) -> np.ndarray:
    """openpi's 8-D LIBERO state: eef position, axis-angle of the hand's quaternion, 2 gripper joints."""
    quat = np.asarray(proprio["eef_quat"], dtype=np.float64)
    return np.concatenate(
        [
            np.asarray(proprio["eef_pos"], dtype=np.float64),
            quat_to_axis_angle(quat),
            np.asarray(proprio["gripper_qpos"], dtype=np.float64),
        ]
    )


def task_to_wire(task: TaskContext) -> dict[str, Any]:
    """The task as a plain dict (msgpack sends its tuples as lists)."""
    return asdict(task)


def task_from_wire(raw: Mapping[str, Any]) -> TaskContext:
    return TaskContext(
        suite=str(raw.get("suite", "")),
        task_id=int(raw.get("task_id", -1)),
        instruction=str(raw.get("instruction", "")),
        goal=tuple(tuple(str(x) for x in p) for p in raw.get("goal", ())),
        seed=int(raw.get("seed", 0)),
        objects=tuple(str(x) for x in raw.get("objects", ())),
        fixtures=tuple(str(x) for x in raw.get("fixtures", ())),
        episode=str(raw.get("episode", "")),
    )


def size_option(value: int | Sequence[int], what: str) -> tuple[int, int]:
    """A client's size option (an integer, or [height, width]) as (height, width); ValueError names `what`."""
    if isinstance(value, int) and not isinstance(value, bool):
        size = (value, value)
    elif isinstance(value, Sequence) and len(value) == 2 and all(isinstance(v, int) for v in value):
        size = (int(value[0]), int(value[1]))
    else:
        raise ValueError(f"{what} must be an integer or [height, width] (got {value!r})")
    if min(size) < 1:
        raise ValueError(f"{what} must be positive (got {value!r})")
    return size


def why(exc: BaseException | None) -> str:
    """A connection failure in one phrase for a client's error message, its type named once."""
    if exc is None:
        return "unknown error"
    text = str(exc) or type(exc).__name__
    return f"{type(exc).__name__}: {text}" if type(exc).__name__ not in text else text


@dataclass(frozen=True)
class ConnectionOptions:
    """How every remote client (openpi, vla-eval, HTTP deploy) talks to its server: `connect_timeout` (s) to
    open a connection, `reply_timeout` (s) for each reply, and a refused or lost connection retried up to
    `retries` times, `retry_delay` (s) apart. The clients take these as keyword arguments (a submission's
    kwargs) and hold them as one of these; a bad value raises ValueError as the client is made."""

    connect_timeout: float = 10.0
    reply_timeout: float = 60.0
    retries: int = 2
    retry_delay: float = 1.0

    def __post_init__(self) -> None:
        def number(value) -> bool:
            return isinstance(value, int | float) and not isinstance(value, bool)

        timeouts_ok = number(self.connect_timeout) and number(self.reply_timeout) and number(self.retry_delay)
        if not (
            timeouts_ok
            and self.connect_timeout > 0
            and self.reply_timeout > 0
            and self.retry_delay >= 0
            and isinstance(self.retries, int)
            and not isinstance(self.retries, bool)
            and self.retries >= 0
        ):
            raise ValueError(
                "connect_timeout and reply_timeout must be numbers > 0, retries an integer >= 0 and retry_delay a "
                f"number >= 0 (got {self.connect_timeout!r}, {self.reply_timeout!r}, {self.retries!r}, "
                f"{self.retry_delay!r})"
            )

    @property
    def attempts(self) -> int:
        """Tries in all: the first and each retry."""
        return 1 + self.retries


def websocket_uri(host: str, port: int | None) -> str:
    """ws://host:port, or `host` as it is when it is a ws:// or wss:// URI already."""
    if host.startswith(("ws://", "wss://")):
        return host
    return f"ws://{host}" if port is None else f"ws://{host}:{int(port)}"


def send_within(ws: ClientConnection, data: bytes, timeout: float) -> None:
    """Send one frame; a peer that stops reading cannot block it past `timeout` (raises TimeoutError)."""
    expired = threading.Event()

    def abort() -> None:
        expired.set()
        with contextlib.suppress(OSError):
            ws.socket.shutdown(socket.SHUT_RDWR)

    timer = threading.Timer(timeout, abort)
    timer.daemon = True
    timer.start()
    try:
        ws.send(data)
    except CONNECTION_ERRORS:
        if expired.is_set():
            raise TimeoutError from None
        raise
    finally:
        timer.cancel()


# -- the policy -----------------------------------------------------------------------------------------


class RemotePolicy:
    """An evabench policy whose actions come from an openpi-protocol server; see the module docstring."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int | None = 8000,
        cameras: Sequence[str] = ("agentview", "wrist"),
        image_size: int | Sequence[int] = 224,
        render_size: int | Sequence[int] | None = None,
        image_orientation: str = "openpi",
        execute_steps: int | str | None = "auto",
        deterministic: bool | str = "auto",
        connect_timeout: float = 10.0,
        reply_timeout: float = 60.0,
        retries: int = 2,
        retry_delay: float = 1.0,
        api_key: str | None = None,
    ):
        unknown = [c for c in cameras if c not in IMAGE_KEYS]
        if unknown or len(set(cameras)) != len(cameras):
            raise ValueError(f"cameras must be distinct names among {', '.join(IMAGE_KEYS)} (got {list(cameras)})")
        if image_orientation not in ORIENTATIONS:
            raise ValueError(f"unknown image_orientation '{image_orientation}' (choose {', '.join(ORIENTATIONS)})")
        self.options = ConnectionOptions(connect_timeout, reply_timeout, retries, retry_delay)
        self.uri = websocket_uri(host, port)
        self.cameras = tuple(cameras)
        self.image_size = size_option(image_size, "image_size")
        self.render_size = size_option(render_size, "render_size") if render_size is not None else self.image_size
        self.image_orientation = image_orientation
        self.api_key = api_key

        self.metadata: dict[str, Any] = {}
        self.last_reply: dict[str, Any] = {}
        self._ws: ClientConnection | None = None
        self._fresh = False
        """Whether the connection has not yet carried this episode's reset (evabench servers only)."""
        self._task: TaskContext | None = None
        self._lock = threading.Lock()
        self._connect_initially()

        evabench = self.serves_evabench
        if execute_steps == "auto":
            execute_steps = self.metadata.get("execute_steps") if evabench else OPENPI_LIBERO_REPLAN_STEPS
        if execute_steps is not None and (not isinstance(execute_steps, int) or execute_steps < 1):
            raise ValueError(f"execute_steps must be a positive integer, null or 'auto' (got {execute_steps!r})")
        if deterministic == "auto":
            deterministic = bool(self.metadata.get("deterministic", False)) if evabench else False
        self.interface = PolicyInterface(
            cameras=tuple(Camera(name, *self.render_size) for name in self.cameras),
            proprio=True,
            privileged=False,
            execute_steps=execute_steps,
            deterministic=bool(deterministic),
        )

    # -- the protocol

    @property
    def serves_evabench(self) -> bool:
        return isinstance(self.metadata, dict) and self.metadata.get("server") == SERVER_NAME

    def reset(self, task: TaskContext) -> None:
        self._task = task
        if not self.serves_evabench:
            return
        reply = self._call(lambda: {RESET_KEY: task_to_wire(task)}, resets=False)
        if reply.get(ACK_KEY) != "reset":
            raise RemoteError(f"{self.uri} did not acknowledge the reset (replied with keys {sorted(reply)})")

    def act(self, observation: Observation) -> np.ndarray:
        request = self.observation_dict(observation)
        reply = self._call(lambda: request, resets=True)
        if "actions" not in reply:
            raise RemoteError(
                f"the reply from {self.uri} has no 'actions' (keys: {', '.join(sorted(reply)) or 'none'})"
            )
        return np.asarray(reply["actions"])

    def observation_dict(self, observation: Observation) -> dict[str, Any]:
        """openpi's LIBERO observation dict for `observation` (plus evabench's keys for an evabench server)."""
        message: dict[str, Any] = {}
        for name in self.cameras:
            if name not in observation.images:
                raise RemoteError(
                    f"no '{name}' image in the observation (it has {', '.join(observation.images) or 'none'})"
                )
            image = orient(np.asarray(observation.images[name], dtype=np.uint8), self.image_orientation)
            message[IMAGE_KEYS[name]] = np.ascontiguousarray(resize_with_pad(image, *self.image_size))
        message[STATE_KEY] = libero_state(observation.proprio)
        message[PROMPT_KEY] = self._task.instruction if self._task is not None else ""
        if self.serves_evabench:
            message[PROPRIO_KEY] = {k: np.asarray(v) for k, v in observation.proprio.items()}
            message[ORIENTATION_KEY] = self.image_orientation
        return message

    def close(self) -> None:
        self._drop(graceful=True)

    def __enter__(self) -> RemotePolicy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the connection

    def _open(self) -> tuple[ClientConnection, dict[str, Any]]:
        headers = {"Authorization": f"Api-Key {self.api_key}"} if self.api_key else None
        ws = connect(
            self.uri,
            compression=None,
            max_size=None,
            open_timeout=self.options.connect_timeout,
            close_timeout=1.0,
            ping_interval=None,  # a model may hold the server busy; replies are bounded by reply_timeout instead
            additional_headers=headers,
            **CONNECT_OPTIONS,
        )
        try:
            first = ws.recv(timeout=self.options.connect_timeout)
            if isinstance(first, str):
                raise RemoteServerError(f"{self.uri} sent text instead of its metadata: {first[-2000:]}")
            metadata = wire.unpackb(first)
        except BaseException:
            ws.close()
            raise
        return ws, metadata if isinstance(metadata, dict) else {"metadata": metadata}

    def _connect_initially(self) -> None:
        last: BaseException | None = None
        for attempt in range(self.options.attempts):
            if attempt:
                time.sleep(self.options.retry_delay)
            try:
                self._ws, self.metadata = self._open()
                self._fresh = True
                return
            except CONNECTION_ERRORS as exc:
                last = exc
        raise RemoteConnectionError(
            f"cannot connect to the policy server at {self.uri} "
            f"({self.options.attempts} attempt(s), {self.options.connect_timeout:g} s each): {why(last)}"
        )

    def _drop(self, graceful: bool = False) -> None:
        ws, self._ws = self._ws, None
        if ws is None:
            return
        try:
            if not graceful:
                ws.socket.shutdown(socket.SHUT_RDWR)
            ws.close()
        except Exception:
            pass

    def _call(self, build, *, resets: bool) -> dict[str, Any]:
        """Send build()'s message and return the reply, reconnecting up to `retries` times; raises RemoteError."""
        if not self._lock.acquire(timeout=self.options.connect_timeout + self.options.reply_timeout):
            raise RemoteError(f"a previous call to {self.uri} is still waiting for its reply")
        try:
            return self._exchange(build, resets)
        except BaseException:
            # A timeout, a signal (the episode loop's call timeout) or a broken reply leaves the
            # connection in an unknown state: a late reply must never be taken for the next one's.
            self._drop()
            raise
        finally:
            self._lock.release()

    def _exchange(self, build, resets: bool) -> dict[str, Any]:
        failures: list[BaseException] = []
        for attempt in range(self.options.attempts):
            if self._ws is None:
                if attempt:
                    time.sleep(self.options.retry_delay)
                try:
                    self._ws, self.metadata = self._open()
                except CONNECTION_ERRORS as exc:
                    failures.append(exc)
                    continue
                self._fresh = True
            message = dict(build())
            if resets and self._fresh and self._task is not None and self.serves_evabench:
                message[RESET_KEY] = task_to_wire(self._task)
            try:
                self._send(wire.packb(message))
                reply = self._ws.recv(timeout=self.options.reply_timeout)
            except TimeoutError:
                raise RemoteTimeout(
                    f"no reply from the policy server at {self.uri} within {self.options.reply_timeout:g} s "
                    "(reply_timeout)"
                ) from None
            except CONNECTION_ERRORS as exc:
                self._drop()
                failures.append(exc)
                continue
            self._fresh = False
            if isinstance(reply, str):
                lines = reply.strip().splitlines() or ["no message"]
                detail = "" if len(lines) == 1 else "\n" + reply[-4000:]  # a traceback (plain openpi servers send one)
                raise RemoteServerError(f"the policy server at {self.uri} failed: {lines[-1]}{detail}")
            value = wire.unpackb(reply)
            if not isinstance(value, dict):
                raise RemoteError(f"{self.uri} replied with a {type(value).__name__}, not a dict")
            self.last_reply = value
            return value
        first, last = failures[0], failures[-1]
        what = "lost the connection to" if isinstance(first, ConnectionClosed) else "cannot reach"
        message = f"{what} the policy server at {self.uri}: {why(first)}"
        if len(failures) > 1:
            message += f"; {len(failures) - 1} reconnection attempt(s) failed, the last: {why(last)}"
        raise RemoteConnectionError(message)

    def _send(self, payload: bytes) -> None:
        """Send one message; a peer that stops reading cannot block it past reply_timeout."""
        send_within(self._ws, payload, self.options.reply_timeout)
