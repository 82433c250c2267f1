"""A policy served by any vla-eval model server (protocol version 1), observing as vla-eval's LIBERO benchmark does.

vla-eval (allenai's vla-evaluation-harness, the `vla-eval` package) serves a model on a
websocket; every frame is one msgpack document, the envelope
`{"type", "payload", "seq", "timestamp"}`. The client says `hello` and the server
answers `hello` with what it wants observed (`observation_params`) and its
`action_spec` / `observation_spec`; an `episode_start` (no reply) opens an
episode and an `episode_end` closes it; each `observation` gets one `action`
whose `seq` echoes the observation's, or an `error`. numpy arrays travel as
`{"__ndarray__": True, "data": bytes, "dtype": dtype.str, "shape": [...]}` with
str keys (openpi's `evabench.serving.wire` uses bytes keys), and images either so
(`image_format: raw`, the default: on loopback about 8x cheaper) or as vla-eval's
`{"__image__": True, "format": "png", "data", "shape"}` (`image_format: png`).

    policy:
      entry: evabench.policies.vlaeval:VlaEvalPolicy
      kwargs: {host: 127.0.0.1, port: 8000}

What is sent is what `vla_eval.benchmarks.libero.LIBEROBenchmark.make_obs` sends;
tests/test_vlaeval.py runs vla-eval's own code at one MuJoCo state and finds the
images equal byte for byte, `states` to the bit, `controller_states` within a
float32 rounding:

    "images"            {"agentview": uint8 (256, 256, 3)} and, if asked for, "wrist"
    "task_description"  the task's instruction (LIBERO's `task.language`)
    "states"            if asked for: float64 (8,): eef position, axis-angle (float32 values), 2 gripper joints
    "controller_states" with "states": float32 (8,): the OSC controller's eef position, axis-angle, gripper joints

Images. vla-eval flips robosuite's frames on both axes (`[::-1, ::-1]`); robosuite's
frames are evabench's upright images upside down (row 0 at the bottom), so what
vla-eval sends is our upright image mirrored left-right: openpi's orientation
(`evabench.policies.remote.orient(image, "openpi")`). vla-eval renders at 256 and
sends that size; `image_size` (and `render_size`, default `image_size`) change it,
a different render size being fitted with zero padding as openpi-client does.

State. The eef position is the grip site's, the axis-angle that of the hand
body's quaternion (`robot0_eef_quat`), computed as vla-eval does: by default
with the quaternion first turned to w >= 0 (vla-eval's `quat_to_axisangle`), so
the axis-angle jumps where w changes sign; with `quat_no_antipodal` as robosuite
computes it (OpenVLA-OFT's and VLA-Next's servers ask for this). vla-eval casts
the axis-angle to float32 and concatenates it with float64 position and joints.
`controller_states` is the grip site's pose as the OSC controller caches it (the
same site, w >= 0 always), all float32; X-VLA reads it.

When. vla-eval's benchmark reads robosuite's observation, which robosuite samples
after the 24th of the 25 physics substeps of a control step; evabench observes
after the 25th. evabench's reset and wait steps reach the simulator state of
vla-eval's episode start bit for bit (tested), so its first observation differs
only by that last substep (the state by under 1e-4) and by evabench's renderer
(under a level on average from stock LIBERO's); while the arm moves, a state is
one substep's motion ahead (about 0.2 mm). Only the scene could observe a
substep earlier; this client cannot undo it.

observation_params. A server asks through `hello` for what vla-eval's LIBERO
benchmark takes as arguments; a keyword argument here wins, as vla-eval's eval
config does. Honoured: `send_wrist_image`, `send_state`, `quat_no_antipodal`.
Checked: `num_steps_wait` must equal `wait_steps`, the spec's hold steps before the
first observation (evabench holds the robot with LIBERO's dummy action, six zeros
and an open gripper, exactly as vla-eval's benchmark does; every evabench spec
waits 10, vla-eval's default), and `absolute_action` must be false (evabench
executes delta OSC_POSE actions); a mismatch refuses the server. Not applicable,
kept in `observation_params`: `seed` / `env_seed` seed the global generator
stock LIBERO places its fixtures with at each reset, where evabench fixes one
layout per task; `max_steps` and `suite` are the spec's.

Actions. vla-eval's LIBERO benchmark executes a 7-D action with its gripper made
-1 where negative and +1 otherwise (0 closes it); so does this client unless
`binarize_gripper: false`. A server that chunks (`chunk_size`) keeps its chunk
and answers each observation with one (7,) action; a (k, 7) reply is returned
as a chunk, which evabench executes (`execute_steps` of it, default all).

Episodes. `reset(task)` ends the previous episode on that connection
(`episode_end`) and starts the next: `{"task": {"name", "suite", "task_id",
"seed", "episode"}}`. The policy learns of no episode's end before the next reset
or `close()`. A vla-eval server keeps each episode's state (chunk buffer,
history) per connection, so batching (`act_batch`, the batched executor) opens
one connection per `task.slot` and puts each step's observations on all of them
before reading any reply: a server with `max_batch_size` > 1 batches them.

Failures never hang and never pass silently: opening a connection (and its hello)
has `connect_timeout`, tried `retries` more times `retry_delay` apart; every
reply `reply_timeout`. An `error` reply, a timeout or a lost connection raises a
`RemoteError` naming the server, so the episode loop records the episode as
errored and goes on; the connection is dropped (a late reply must never be
taken for another) and the next reset opens a new one. A lost connection is
never reopened within an episode: the server's state for it would be gone.
"""

from __future__ import annotations

import contextlib
import io
import socket
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np
from PIL import Image
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from evabench import __version__
from evabench.policies.remote import (
    CONNECT_OPTIONS,
    CONNECTION_ERRORS,
    ConnectionOptions,
    RemoteConnectionError,
    RemoteError,
    RemoteServerError,
    RemoteTimeout,
    orient,
    quat_to_axis_angle,
    resize_with_pad,
    send_within,
    size_option,
    websocket_uri,
    why,
)
from evabench.policy import PolicyInterface, TaskContext
from evabench.sim.render import Camera
from evabench.sim.scene import Observation

PROTOCOL_VERSION = 1
HELLO, OBSERVATION, ACTION = "hello", "observation", "action"
EPISODE_START, EPISODE_END, ERROR = "episode_start", "episode_end", "error"

IMAGE_FORMATS = ("raw", "png")
#: vla-eval's LIBERO benchmark renders and sends 256 x 256.
LIBERO_RESOLUTION = 256
#: vla-eval's LIBERO benchmark's default `num_steps_wait`, and every evabench spec's `wait_steps`.
LIBERO_WAIT_STEPS = 10

#: observation_params this client acts on, and those it cannot apply (see the module docstring).
HONOURED = ("send_wrist_image", "send_state", "quat_no_antipodal", "num_steps_wait", "absolute_action")
NOT_APPLICABLE = ("seed", "env_seed", "max_steps", "suite")

_ARRAY, _IMAGE = "__ndarray__", "__image__"
_NUMERIC_KINDS = "biuf"


# -- the wire: vla-eval's msgpack envelope ---------------------------------------------------------------


def _encoder(image_format: str):
    """msgpack's fallback for numpy values: arrays tagged with str keys, HWC uint8 images as PNG if asked."""

    def encode(obj: Any) -> Any:
        if isinstance(obj, np.ndarray):
            if obj.dtype.kind not in _NUMERIC_KINDS:
                raise TypeError(f"cannot send a numpy array of dtype {obj.dtype} (bool, int, uint and float only)")
            if image_format == "png" and obj.dtype == np.uint8 and obj.ndim == 3 and obj.shape[2] in (1, 3, 4):
                buffer = io.BytesIO()
                Image.fromarray(obj).save(buffer, format="PNG")
                return {_IMAGE: True, "format": "png", "data": buffer.getvalue(), "shape": list(obj.shape)}
            return {_ARRAY: True, "data": obj.tobytes(), "dtype": obj.dtype.str, "shape": list(obj.shape)}
        if isinstance(obj, np.bool_):
            return bool(obj)
        if isinstance(obj, np.integer):
            return int(obj)
        if isinstance(obj, np.floating):
            return float(obj)
        raise TypeError(f"cannot send a value of type {type(obj).__name__}")

    return encode


def _decode(obj: dict) -> Any:
    """msgpack's hook for every map it reads: tagged arrays and images become numpy arrays."""
    if obj.get(_ARRAY) is True:
        dtype = np.dtype(obj["dtype"])
        if dtype.kind not in _NUMERIC_KINDS:
            raise ValueError(f"refusing an array of dtype {dtype}")
        return np.frombuffer(obj["data"], dtype=dtype).reshape(obj["shape"]).copy()
    if obj.get(_IMAGE) is True:
        if obj.get("format") == "raw":
            return np.frombuffer(obj["data"], dtype=np.dtype(obj["dtype"])).reshape(obj["shape"]).copy()
        return np.asarray(Image.open(io.BytesIO(obj["data"])))
    return obj


def pack(
    kind: str, payload: Mapping[str, Any], seq: int, *, image_format: str = "raw", timestamp: float | None = None
) -> bytes:
    """One message as vla-eval frames it (the same bytes as its `pack_message` for the same fields)."""
    envelope = {
        "type": kind,
        "payload": payload,
        "seq": seq,
        "timestamp": time.time() if timestamp is None else timestamp,
    }
    return msgpack.packb(envelope, default=_encoder(image_format), use_bin_type=True)


def unpack(data: bytes) -> tuple[str, Any, int]:
    """(type, payload, seq) of one message; ValueError for anything that is not a vla-eval envelope."""
    try:
        raw = msgpack.unpackb(data, object_hook=_decode, raw=False)
    except Exception as exc:
        raise ValueError(f"undecodable message ({len(data)} bytes): {exc}") from None
    if not isinstance(raw, dict) or not {"type", "payload", "seq"} <= raw.keys():
        keys = sorted(map(str, raw)) if isinstance(raw, dict) else type(raw).__name__
        raise ValueError(f"not a vla-eval message (got {keys})")
    return str(raw["type"]), raw["payload"], raw["seq"]


# -- the observation ------------------------------------------------------------------------------------


def axis_angle(quat: np.ndarray, *, antipodal: bool) -> np.ndarray:
    """float32 axis-angle of a quaternion (x y z w) as vla-eval computes it: w made >= 0 first if `antipodal`."""
    q = np.asarray(quat, dtype=np.float64)
    if antipodal and q[3] < 0:
        q = -q
    return quat_to_axis_angle(q).astype(np.float32)


def libero_states(proprio: Mapping[str, np.ndarray], *, antipodal: bool) -> np.ndarray:
    """vla-eval's 8-D LIBERO `states`: eef position, axis-angle of the hand's quaternion, 2 gripper joints."""
    return np.concatenate(
        [
            np.asarray(proprio["eef_pos"], dtype=np.float64),
            axis_angle(proprio["eef_quat"], antipodal=antipodal),
            np.asarray(proprio["gripper_qpos"], dtype=np.float64),
        ]
    )


def controller_states(proprio: Mapping[str, np.ndarray]) -> np.ndarray:
    """vla-eval's `controller_states`: the grip site's position and axis-angle (w >= 0), gripper joints; float32."""
    return np.concatenate(
        [
            np.asarray(proprio["eef_pos"], dtype=np.float32),
            axis_angle(proprio["grip_quat"], antipodal=True),
            np.asarray(proprio["gripper_qpos"], dtype=np.float32),
        ]
    )


def binarize(actions: np.ndarray) -> np.ndarray:
    """The gripper command as vla-eval's LIBERO benchmark executes it: -1 if negative, else +1 (NaN kept)."""
    out = np.array(actions, dtype=np.float64)
    if out.ndim in (1, 2) and out.shape[-1] > 0:
        grip = out[..., -1]
        out[..., -1] = np.where(grip < 0, -1.0, np.where(grip >= 0, 1.0, grip))
    return out


def task_payload(task: TaskContext) -> dict[str, Any]:
    """The `episode_start` payload: the task as vla-eval's runner describes one, plus evabench's seed and key."""
    return {
        "task": {
            "name": task.instruction,
            "suite": task.suite,
            "task_id": task.task_id,
            "seed": task.seed,
            "episode": task.episode,
        }
    }


# -- connections ----------------------------------------------------------------------------------------


@dataclass
class _Connection:
    """One websocket: its server's hello, its sequence numbers and the episode it carries."""

    ws: ClientConnection
    hello: dict[str, Any]
    seq: int = 0
    task: TaskContext | None = None
    start_seq: int | None = None
    observations: int = 0

    def next_seq(self) -> int:
        self.seq += 1
        return self.seq


# -- the policy -----------------------------------------------------------------------------------------


class VlaEvalPolicy:
    """An evabench policy whose actions come from a vla-eval model server; see the module docstring."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int | None = 8000,
        image_size: int | Sequence[int] = LIBERO_RESOLUTION,
        render_size: int | Sequence[int] | None = None,
        image_format: str = "raw",
        send_wrist_image: bool | None = None,
        send_state: bool | None = None,
        quat_no_antipodal: bool | None = None,
        wait_steps: int = LIBERO_WAIT_STEPS,
        binarize_gripper: bool = True,
        execute_steps: int | None = None,
        deterministic: bool = False,
        connect_timeout: float = 10.0,
        reply_timeout: float = 60.0,
        retries: int = 2,
        retry_delay: float = 1.0,
    ):
        if image_format not in IMAGE_FORMATS:
            raise ValueError(f"unknown image_format '{image_format}' (choose {', '.join(IMAGE_FORMATS)})")
        self.options = ConnectionOptions(connect_timeout, reply_timeout, retries, retry_delay)
        if execute_steps is not None and (not isinstance(execute_steps, int) or execute_steps < 1):
            raise ValueError(f"execute_steps must be a positive integer or null (got {execute_steps!r})")
        self.uri = websocket_uri(host, port)
        self.image_size = size_option(image_size, "image_size")
        self.render_size = size_option(render_size, "render_size") if render_size is not None else self.image_size
        self.image_format = image_format
        self.binarize_gripper = bool(binarize_gripper)

        self._connections: dict[int, _Connection] = {}
        self._slot = 0
        self._lock = threading.Lock()
        self.last_reply: dict[str, Any] = {}
        first = self._connect(0)
        self.server_info: dict[str, Any] = first.hello
        """The server's hello: model_server, harness_version, observation_params, action_spec, observation_spec."""
        self.observation_params: dict[str, Any] = dict(first.hello.get("observation_params") or {})
        """What the server asked for, as it asked (see the module docstring for what is applied)."""

        params = self.observation_params
        self.send_wrist_image = bool(
            params.get("send_wrist_image", False) if send_wrist_image is None else send_wrist_image
        )
        self.send_state = bool(params.get("send_state", False) if send_state is None else send_state)
        self.antipodal = not bool(
            params.get("quat_no_antipodal", False) if quat_no_antipodal is None else quat_no_antipodal
        )
        asked_wait = params.get("num_steps_wait", wait_steps)
        problems = []
        if asked_wait != wait_steps:
            problems.append(
                f"it asks for num_steps_wait={asked_wait!r}, but the spec holds the robot for wait_steps={wait_steps} "
                f"before the first observation (run a spec with wait_steps: {asked_wait!r} and pass that wait_steps)"
            )
        if params.get("absolute_action"):
            problems.append("it asks for absolute_action, but evabench executes delta OSC_POSE actions")
        if problems:
            self.close()
            raise ValueError(f"the vla-eval server at {self.uri} cannot be served faithfully: " + "; ".join(problems))

        cameras = ("agentview", "wrist") if self.send_wrist_image else ("agentview",)
        self.interface = PolicyInterface(
            cameras=tuple(Camera(name, *self.render_size) for name in cameras),
            proprio=self.send_state,
            privileged=False,
            execute_steps=execute_steps,
            deterministic=bool(deterministic),
        )

    # -- the protocol

    def reset(self, task: TaskContext) -> None:
        """End the episode on `task.slot`'s connection, if one is open, and start `task`'s there."""
        with self._locked():
            self._slot = task.slot
            failures: list[BaseException] = []
            for attempt in range(self.options.attempts):
                if attempt:
                    time.sleep(self.options.retry_delay)
                try:
                    connection = self._connections.get(task.slot) or self._open_slot(task.slot)
                    self._end(connection)
                    seq = connection.next_seq()
                    send_within(connection.ws, pack(EPISODE_START, task_payload(task), seq), self.options.reply_timeout)
                except (*CONNECTION_ERRORS, RemoteConnectionError) as exc:
                    self._drop(task.slot)
                    failures.append(exc)
                    continue
                connection.task, connection.start_seq, connection.observations = task, seq, 0
                return
            raise RemoteConnectionError(
                f"cannot start an episode on the vla-eval server at {self.uri} "
                f"({self.options.attempts} attempt(s)): {why(failures[-1])}"
            )

    def act(self, observation: Observation) -> np.ndarray:
        """The action (7,) or chunk (k, 7) for the episode reset last."""
        with self._locked():
            return self._exchange([self._slot], [observation])[0]

    def act_batch(self, observations: Sequence[Observation], tasks: Sequence[TaskContext]) -> list[np.ndarray]:
        """Each observation's action from its episode's connection (`tasks[i].slot`), all sent before any is read."""
        slots = [task.slot for task in tasks]
        if len(slots) != len(observations) or len(set(slots)) != len(slots):
            raise ValueError(f"act_batch needs one task per observation, each with its own slot (slots: {slots})")
        with self._locked():
            return self._exchange(slots, list(observations))

    def observation_payload(self, observation: Observation, instruction: str) -> dict[str, Any]:
        """The observation dict vla-eval's LIBERO benchmark would send for `observation`."""
        names = ("agentview", "wrist") if self.send_wrist_image else ("agentview",)
        images = {}
        for name in names:
            if name not in observation.images:
                raise RemoteError(
                    f"no '{name}' image in the observation (it has {', '.join(observation.images) or 'none'})"
                )
            image = orient(np.asarray(observation.images[name], dtype=np.uint8), "openpi")
            images[name] = np.ascontiguousarray(resize_with_pad(image, *self.image_size))
        payload: dict[str, Any] = {"images": images, "task_description": instruction}
        if self.send_state:
            payload["states"] = libero_states(observation.proprio, antipodal=self.antipodal)
            payload["controller_states"] = controller_states(observation.proprio)
        return payload

    def close(self) -> None:
        """End every open episode and close every connection."""
        for slot in list(self._connections):
            with contextlib.suppress(*CONNECTION_ERRORS):
                self._end(self._connections[slot])
            self._drop(slot, graceful=True)

    def __del__(self) -> None:
        # the episode loop never closes a policy: one dropped closes its sockets (the server ends their episodes)
        for slot in list(getattr(self, "_connections", ())):
            self._drop(slot)

    def __enter__(self) -> VlaEvalPolicy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- exchanges

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        if not self._lock.acquire(
            timeout=self.options.connect_timeout * self.options.attempts + self.options.reply_timeout
        ):
            raise RemoteError(f"a previous call to {self.uri} is still waiting for its reply")
        try:
            yield
        finally:
            self._lock.release()

    def _exchange(self, slots: list[int], observations: list[Observation]) -> list[np.ndarray]:
        """Send every observation on its slot's connection, then read every reply; any failure drops them all."""
        try:
            pending = []
            for slot, observation in zip(slots, observations, strict=True):
                connection = self._connections.get(slot)
                if connection is None or connection.task is None:
                    raise RemoteConnectionError(
                        f"no episode is open on connection {slot} to the vla-eval server at {self.uri} (its "
                        "connection was lost or dropped after a failure; the next reset opens a new one)"
                    )
                seq = connection.next_seq()
                message = pack(
                    OBSERVATION,
                    self.observation_payload(observation, connection.task.instruction),
                    seq,
                    image_format=self.image_format,
                )
                self._guard(lambda c=connection, m=message: send_within(c.ws, m, self.options.reply_timeout))
                connection.observations += 1
                pending.append((connection, seq))
            deadline = time.monotonic() + self.options.reply_timeout
            replies = [self._guard(lambda c=c, s=s: self._receive(c, s, deadline)) for c, s in pending]
        except BaseException:
            # A timeout, a signal (the episode loop's call timeout) or an error reply leaves these connections
            # in an unknown state: a late reply must never be taken for the next one's.
            for slot in slots:
                self._drop(slot)
            raise
        return [self._actions(reply) for reply in replies]

    def _guard(self, fn):
        """fn(), its connection failures raised as RemoteError naming the server."""
        try:
            return fn()
        except TimeoutError:
            raise RemoteTimeout(
                f"no reply from the vla-eval server at {self.uri} within {self.options.reply_timeout:g} s "
                "(reply_timeout)"
            ) from None
        except CONNECTION_ERRORS as exc:
            what = "lost the connection to" if isinstance(exc, ConnectionClosed) else "cannot reach"
            raise RemoteConnectionError(
                f"{what} the vla-eval server at {self.uri} during an episode: {why(exc)} (a vla-eval server keeps "
                "an episode's state per connection, so the episode cannot go on)"
            ) from None

    def _receive(self, connection: _Connection, seq: int, deadline: float) -> dict[str, Any]:
        """The action reply to observation `seq`; raises on an error reply, another message, or past `deadline`."""
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError
        data = connection.ws.recv(timeout=remaining)
        if isinstance(data, str):
            raise RemoteError(f"the vla-eval server at {self.uri} sent text, not a message: {data[-2000:]}")
        try:
            kind, payload, reply_seq = unpack(data)
        except ValueError as exc:
            raise RemoteError(f"the vla-eval server at {self.uri} sent {exc}") from None
        if kind == ERROR:
            detail = payload.get("error", payload) if isinstance(payload, dict) else payload
            if reply_seq == connection.start_seq:
                during = "starting the episode"
            else:
                during = f"observation {connection.observations} of the episode, seq {reply_seq}"
            raise RemoteServerError(f"the vla-eval server at {self.uri} failed ({during}): {detail}")
        if kind != ACTION or reply_seq != seq or not isinstance(payload, dict):
            raise RemoteError(
                f"the vla-eval server at {self.uri} answered observation {seq} with a '{kind}' message "
                f"(seq {reply_seq}); expected its action"
            )
        self.last_reply = payload
        return payload

    def _actions(self, payload: dict[str, Any]) -> np.ndarray:
        value = payload.get("actions", payload.get("action"))
        if value is None:
            raise RemoteError(
                f"the reply from {self.uri} has no 'actions' (keys: {', '.join(sorted(map(str, payload))) or 'none'})"
            )
        actions = np.asarray(value)
        if self.binarize_gripper and actions.dtype.kind in _NUMERIC_KINDS:
            return binarize(actions)
        return actions

    # -- connections

    def _open(self) -> _Connection:
        """A new connection, its hello exchanged (within connect_timeout)."""
        ws = connect(
            self.uri,
            compression=None,
            max_size=None,
            open_timeout=self.options.connect_timeout,
            close_timeout=1.0,
            ping_interval=None,  # a model may hold the server busy; replies are bounded by reply_timeout instead
            **CONNECT_OPTIONS,
        )
        try:
            connection = _Connection(ws=ws, hello={})
            hello = {"harness_version": f"evabench {__version__}", "protocol_version": PROTOCOL_VERSION}
            seq = connection.next_seq()
            send_within(ws, pack(HELLO, hello, seq), self.options.connect_timeout)
            data = ws.recv(timeout=self.options.connect_timeout)
            if isinstance(data, str):
                raise RemoteServerError(f"{self.uri} sent text instead of its hello: {data[-2000:]}")
            kind, payload, _ = unpack(data)
            if kind != HELLO or not isinstance(payload, dict):
                raise RemoteServerError(f"{self.uri} answered hello with a '{kind}' message: {str(payload)[:500]}")
            if payload.get("protocol_version") != PROTOCOL_VERSION:
                raise RemoteServerError(
                    f"{self.uri} speaks vla-eval protocol version {payload.get('protocol_version')!r}; "
                    f"this client speaks {PROTOCOL_VERSION}"
                )
            connection.hello = payload
            return connection
        except BaseException:
            ws.close()
            raise

    def _open_slot(self, slot: int) -> _Connection:
        try:
            connection = self._open()
        except ValueError as exc:
            raise RemoteServerError(f"{self.uri} sent {exc}") from None
        self._connections[slot] = connection
        return connection

    def _connect(self, slot: int) -> _Connection:
        """Open `slot`'s connection, with `retries`; raises RemoteConnectionError naming the server."""
        last: BaseException | None = None
        for attempt in range(self.options.attempts):
            if attempt:
                time.sleep(self.options.retry_delay)
            try:
                return self._open_slot(slot)
            except CONNECTION_ERRORS as exc:
                last = exc
        raise RemoteConnectionError(
            f"cannot connect to the vla-eval server at {self.uri} "
            f"({self.options.attempts} attempt(s), {self.options.connect_timeout:g} s each): {why(last)}"
        )

    def _end(self, connection: _Connection) -> None:
        """Send `episode_end` for the episode the connection carries, if any."""
        if connection.task is None:
            return
        ended = {"episode": connection.task.episode, "observations": connection.observations}
        connection.task = connection.start_seq = None
        send_within(connection.ws, pack(EPISODE_END, ended, connection.next_seq()), self.options.reply_timeout)

    def _drop(self, slot: int, graceful: bool = False) -> None:
        connection = self._connections.pop(slot, None)
        if connection is None:
            return
        try:
            if not graceful:
                connection.ws.socket.shutdown(socket.SHUT_RDWR)
            connection.ws.close()
        except Exception:
            pass
