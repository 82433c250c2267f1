"""`evabench serve SUBMISSION`: any evabench policy behind openpi's websocket protocol.

The server speaks what openpi's `WebsocketPolicyServer` speaks, so openpi's
client (`openpi_client.websocket_client_policy.WebsocketClientPolicy`, with or
without its `ActionChunkBroker`) and evabench's `RemotePolicy` can both use it:

- on connect it sends its metadata: `{"server": "evabench", "protocol": 1,
  "policy": <submission name>, "cameras": [...], "proprio": ..., "execute_steps": ...,
  "deterministic": ..., "image_orientation": <the default it assumes>}`;
- each binary message is an observation dict in openpi's LIBERO keys
  ("observation/image", "observation/wrist_image", "observation/state", "prompt");
  the reply is `{"actions": float64 (k, 7), "server_timing": {"infer_ms": ...}}`,
  always a chunk: a policy that returns one action (7,) is served as (1, 7);
- a failure (a malformed observation, a policy that raises or returns a bad
  action) is answered with one line of text naming the problem (never the
  server's traceback, which only the server's own log shows), then the
  connection is closed with code 1011, as openpi's server does; the server goes on.
- `GET /healthz` answers 200.

Episodes. A policy is reset (`policy.reset(TaskContext)`) when an episode starts:
- when a message holds `"evabench/reset": {suite, task_id, instruction, goal, seed,
  objects, fixtures, episode}` (RemotePolicy sends it on its own at reset, answered with
  `{"evabench/ack": "reset"}`, and with the first observation after a reconnection);
- otherwise, for plain openpi clients, on a connection's first observation and
  whenever its "prompt" changes. openpi's `WebsocketClientPolicy.reset()` sends
  nothing, so all such a policy learns is the prompt: its reset gets
  `TaskContext(suite="", task_id=-1, instruction=<the prompt>, goal=(), seed=0,
  objects=(), fixtures=(), episode="", slot=<the connection's slot>)`, no suite,
  task or seed. An episode boundary with an unchanged prompt cannot be marked,
  so a stateful policy should be driven by RemotePolicy, or a new connection per episode.
Each live connection has a slot of its own (`TaskContext.slot`, the lowest one
free; a closed connection's slot is reused), so episodes served at once never
share one. One policy instance serves every connection, one call at a time. A
policy with `act_batch(observations, tasks)` is asked `act_batch([observation],
[task])`, so it acts with the caller's episode state, kept by slot as the batch
contract says (see `evabench.policy`), and concurrent clients are right for it.
A policy with `act` alone cannot be told whose call it is: when calls of two
connections interleave, it is reset to the caller's episode before it acts, so
concurrent clients are right only for policies without memory.

Observations. Images are turned upright from the orientation the message names
(`"evabench/image_orientation"`) or, without one, from the server's default
(`openpi`: what openpi's LIBERO clients send, see `evabench.policies.remote`),
and resized (bilinear) to the sizes the policy declares when they differ.
Channel-first images are accepted, and float images in [0, 1], converted as
openpi-client's `convert_to_uint8` does (`(255 * x).astype(uint8)`); a float image
with values outside [0, 1] (one in [0, 255], say) is refused, never wrapped: send
those as uint8. The proprio is `"evabench/proprio"` when present (exact);
otherwise it is rebuilt from the 8-D state: eef_pos, eef_quat (robosuite's hand
quaternion), grip_quat (the grip site's, from the hand's) and gripper_qpos;
joint_pos and joint_vel are then absent. Privileged policies cannot be served: the
protocol carries no object state.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import signal
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evabench.errors import UserError, clip
from evabench.policies.remote import (
    ACK_KEY,
    IMAGE_KEYS,
    ORIENTATION_KEY,
    ORIENTATIONS,
    PROMPT_KEY,
    PROPRIO_KEY,
    PROTOCOL_VERSION,
    RESET_KEY,
    SERVER_NAME,
    STATE_KEY,
    axis_angle_to_quat,
    grip_quat,
    orient,
    resize,
    task_from_wire,
)
from evabench.policy import TaskContext, act_batch_takes_tasks, as_action_chunk
from evabench.serving import wire
from evabench.sim.scene import Observation

DEFAULT_PORT = 8000

#: Longest error line sent to a client.
ERROR_LIMIT = 500


class ServeError(Exception):
    """A message the server cannot answer; its text is the one line the client is sent."""


@dataclass
class _Session:
    """One connection's view of the episode it is in."""

    id: int
    slot: int = 0
    """Its place among the live connections (TaskContext.slot), no two alike."""
    task: TaskContext | None = None
    episode: int = 0
    prompt: str | None = None
    reset_for: int = 0
    """The episode the policy was last reset for in this session's slot (0: none yet)."""


class PolicyServer:
    """Serves one loaded evabench policy to any number of connections; see the module docstring."""

    def __init__(
        self,
        policy: Any,
        *,
        name: str = "policy",
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        image_orientation: str = "openpi",
        log=print,
    ):
        if image_orientation not in ORIENTATIONS:
            raise UserError(f"unknown image orientation '{image_orientation}' (choose {', '.join(ORIENTATIONS)})")
        interface = policy.interface
        if interface.privileged:
            raise UserError(f"cannot serve '{name}': it is privileged, and the protocol carries no object state")
        self.policy = policy
        self.name = name
        self.host = host
        self.port = port
        self.image_orientation = image_orientation
        self.log = log
        self.metadata = {
            "server": SERVER_NAME,
            "protocol": PROTOCOL_VERSION,
            "policy": name,
            "cameras": [{"name": c.name, "height": c.height, "width": c.width} for c in interface.cameras],
            "proprio": bool(interface.proprio),
            "execute_steps": interface.execute_steps,
            "deterministic": bool(interface.deterministic),
            "image_orientation": image_orientation,
        }
        self.by_slot = hasattr(policy, "act_batch") and act_batch_takes_tasks(policy)
        """Whether the policy keeps each episode's state by slot (act_batch with tasks), so calls may interleave."""
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._slots: set[int] = set()
        self._slots_lock = threading.Lock()
        self._owner: tuple[int, int] | None = None
        """(session, episode) the policy was last reset for."""
        self._server = None

    # -- lifecycle

    def start(self) -> str:
        """Listen (port 0 picks a free one) and return the address, ws://host:port."""
        from websockets.sync.server import serve

        try:
            self._server = serve(
                self._handle,
                self.host,
                self.port,
                compression=None,
                max_size=None,
                process_request=_health_check,
            )
        except OSError as exc:
            raise UserError(f"cannot listen on {self.host}:{self.port}: {exc.strerror or exc}") from None
        self.port = self._server.socket.getsockname()[1]
        return self.address

    @property
    def address(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def serve_forever(self) -> None:
        self._server.serve_forever()

    def shutdown(self) -> None:
        if self._server is not None:
            self._server.shutdown()

    # -- one connection

    def open_session(self) -> _Session:
        """A session for a new connection, in the lowest slot no live connection holds."""
        with self._slots_lock:
            slot = next(i for i in itertools.count() if i not in self._slots)
            self._slots.add(slot)
        return _Session(next(self._ids), slot)

    def close_session(self, session: _Session) -> None:
        with self._slots_lock:
            self._slots.discard(session.slot)

    def _handle(self, ws) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.frames import CloseCode

        session = self.open_session()
        peer = _peer(ws)
        self.log(f"connection {session.id} from {peer} opened (slot {session.slot})")
        try:
            ws.send(wire.packb(self.metadata))
            for message in ws:
                try:
                    reply = self.answer(session, message)
                except Exception as exc:
                    reason = self.refusal(session, exc)
                    ws.send(reason)
                    ws.close(CloseCode.INTERNAL_ERROR, "Internal server error. The reason is in the previous frame.")
                    return
                ws.send(wire.packb(reply))
        except ConnectionClosed:
            pass
        finally:
            self.close_session(session)
            self.log(f"connection {session.id} from {peer} closed")

    def refusal(self, session: _Session, exc: Exception) -> str:
        """The one line a client is sent for `exc`; a traceback goes to the server's log only."""
        ours = isinstance(exc, ServeError | ValueError)  # worded for the client; the rest are our own faults
        reason = str(exc) if ours else f"{type(exc).__name__}: {exc}"
        cause = exc.__cause__ if isinstance(exc, ServeError) else None if ours else exc
        if cause is not None:  # the policy's exception, or ours: its traceback is for the server's operator
            self.log("".join(traceback.format_exception(cause)).rstrip())
        reason = clip(reason, ERROR_LIMIT)
        self.log(f"connection {session.id}: refused: {reason}")
        return reason

    def answer(self, session: _Session, message: bytes | str | Any) -> dict[str, Any]:
        """The reply to one message of `session`'s connection (raw bytes, or already decoded)."""
        if isinstance(message, str):
            raise ServeError("expected a binary msgpack message, got text")
        if isinstance(message, bytes | bytearray | memoryview):
            try:
                request = wire.unpackb(message)
            except Exception as exc:
                raise ServeError(f"the message is not msgpack: {type(exc).__name__}: {exc}") from None
        else:
            request = message
        if not isinstance(request, dict):
            raise ServeError(f"expected a dict, got {type(request).__name__}")
        if RESET_KEY in request:
            self._start_episode(session, task_from_wire(request[RESET_KEY]))
        elif PROMPT_KEY in request and (session.task is None or request[PROMPT_KEY] != session.prompt):
            prompt = str(request[PROMPT_KEY])
            self._start_episode(session, TaskContext(suite="", task_id=-1, instruction=prompt, goal=(), seed=0))
        elif session.task is None:
            self._start_episode(session, TaskContext(suite="", task_id=-1, instruction="", goal=(), seed=0))
        if not any(k in request for k in (STATE_KEY, PROPRIO_KEY, *IMAGE_KEYS.values())):
            with self._lock:
                self._ensure_reset(session)
            return {ACK_KEY: "reset" if RESET_KEY in request else "nothing to do"}
        observation = self.observation(request)
        with self._lock:
            self._ensure_reset(session)
            began = time.monotonic()
            try:
                if self.by_slot:
                    replies = self.policy.act_batch([observation], [session.task])
                    if len(replies) != 1:
                        raise ValueError(f"act_batch returned {len(replies)} actions for 1 observation")
                    value = replies[0]
                else:
                    value = self.policy.act(observation)
            except Exception as exc:
                raise ServeError(f"the policy raised {type(exc).__name__}: {exc}") from exc
            infer_ms = (time.monotonic() - began) * 1000
        try:
            actions = as_action_chunk(value)  # the episode loop's checks: shape (7,) or (k, 7), finite
        except ValueError as exc:
            raise ServeError(f"the policy returned a bad action: {exc}") from None
        return {"actions": actions, "server_timing": {"infer_ms": infer_ms}}

    def _start_episode(self, session: _Session, task: TaskContext) -> None:
        session.task = dataclasses.replace(task, slot=session.slot)  # the wire's slot is the client's, not ours
        session.prompt = task.instruction
        session.episode += 1
        where = f"{task.suite} task {task.task_id}, seed {task.seed}" if task.suite else "from the prompt"
        self.log(f"connection {session.id}: episode {session.episode}: '{task.instruction}' ({where})")

    def _ensure_reset(self, session: _Session) -> None:
        """Reset the policy for the session's episode unless it already is (call with the lock held).

        A policy keeping state by slot is reset once per episode; one with `act` alone also again
        whenever another connection's episode was reset since.
        """
        owner = (session.id, session.episode)
        if session.reset_for == session.episode and (self.by_slot or self._owner == owner):
            return
        self._owner = None
        try:
            self.policy.reset(session.task)
        except Exception as exc:
            raise ServeError(f"the policy's reset raised {type(exc).__name__}: {exc}") from exc
        session.reset_for = session.episode
        self._owner = owner

    def observation(self, request: dict[str, Any]) -> Observation:
        """Our Observation from an openpi-style observation dict."""
        interface = self.policy.interface
        orientation = str(request.get(ORIENTATION_KEY, self.image_orientation))
        if orientation not in ORIENTATIONS:
            raise ValueError(f"unknown image orientation '{orientation}' (choose {', '.join(ORIENTATIONS)})")
        images = {}
        for camera in interface.cameras:
            key = IMAGE_KEYS.get(camera.name)
            if key not in request:
                have = ", ".join(sorted(request)) or "none"
                raise ValueError(f"the policy observes '{camera.name}' but the message has no '{key}' (keys: {have})")
            image = orient(as_image(request[key], key), orientation)
            images[camera.name] = np.ascontiguousarray(resize(image, camera.height, camera.width))
        proprio: dict[str, np.ndarray] = {}
        if PROPRIO_KEY in request:
            proprio = {str(k): np.asarray(v, dtype=np.float64) for k, v in dict(request[PROPRIO_KEY]).items()}
        elif STATE_KEY in request:
            proprio = proprio_from_state(request[STATE_KEY])
        elif interface.proprio:
            raise ValueError(f"the policy observes proprio but the message has no '{STATE_KEY}'")
        return Observation(images=images, proprio=proprio)


def proprio_from_state(state: Any) -> dict[str, np.ndarray]:
    """eef_pos, eef_quat, grip_quat and gripper_qpos from openpi's 8-D LIBERO state (robosuite's hand frame)."""
    state = np.asarray(state, dtype=np.float64).reshape(-1)
    if state.shape != (8,):
        raise ValueError(f"'{STATE_KEY}' must have 8 values (eef pos, axis-angle, 2 gripper joints), got {state.size}")
    hand = axis_angle_to_quat(state[3:6])
    return {
        "eef_pos": state[:3].copy(),
        "eef_quat": hand,
        "grip_quat": grip_quat(hand),
        "gripper_qpos": state[6:8].copy(),
    }


def as_image(value: Any, key: str) -> np.ndarray:
    """An (H, W, 3) uint8 image from a message: uint8 as it is, float in [0, 1] as openpi-client converts it.

    A float image with any value outside [0, 1] (or not finite) is refused: `255 * x` would wrap.
    """
    image = np.asarray(value)
    if np.issubdtype(image.dtype, np.floating):
        finite = bool(np.isfinite(image).all())
        if image.size and (not finite or image.min() < 0 or image.max() > 1):
            seen = f"values in [{image.min():g}, {image.max():g}]" if finite else "NaN or infinite values"
            raise ValueError(
                f"'{key}' is a float image with {seen}; a float image must lie in [0, 1] "
                "(send an image in 0..255 as uint8)"
            )
        image = (255 * image).astype(np.uint8)  # openpi-client's image_tools.convert_to_uint8
    if image.ndim == 3 and image.shape[0] == 3 and image.shape[-1] != 3:
        image = np.moveaxis(image, 0, -1)
    if image.ndim != 3 or image.shape[-1] != 3 or image.dtype != np.uint8:
        raise ValueError(f"'{key}' must be an (H, W, 3) uint8 image, got {image.dtype} {image.shape}")
    return image


def _health_check(connection, request):
    import http

    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None


def _peer(ws) -> str:
    try:
        host, port = ws.remote_address[:2]
        return f"{host}:{port}"
    except Exception:
        return "?"


def serve(
    submission_folder: str | Path,
    host: str = "127.0.0.1",
    port: int = DEFAULT_PORT,
    *,
    image_orientation: str = "openpi",
) -> None:
    """Load a submission's policy and serve it until Ctrl-C (or SIGTERM)."""
    from evabench.submission import load_submission

    submission = load_submission(submission_folder)
    loaded = submission.load_policy()
    server = PolicyServer(
        loaded.policy, name=submission.name, host=host, port=port, image_orientation=image_orientation
    )
    cams = ", ".join(f"{c.name} {c.height}x{c.width}" for c in loaded.policy.interface.cameras) or "no cameras"
    previous = None
    if threading.current_thread() is threading.main_thread():
        # SIGINT too: a process started with SIGINT ignored (a background job of a script, nohup, some test
        # runners) inherits that, and Python then leaves it ignored, so Ctrl-C would never stop the server.
        previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        address = server.start()
        # Accepting runs in a thread of its own, so that Ctrl-C, whenever it comes, reaches this one.
        accepting = threading.Thread(target=server.serve_forever, name="evabench-serve", daemon=True)
        accepting.start()
        try:
            print(f"serving {submission.name} ({loaded.entry}; {cams}) on {address}  (Ctrl-C to stop)", flush=True)
            while accepting.is_alive():
                accepting.join(0.5)
        except KeyboardInterrupt:
            print("stopping", flush=True)
        finally:
            server.shutdown()
    finally:
        for sig, handler in (previous or {}).items():
            signal.signal(sig, handler)
    print("stopped", flush=True)


def _interrupt(signum, frame):
    raise KeyboardInterrupt


# -- command line


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("submission", type=Path, metavar="SUBMISSION", help="submissions/<name> folder")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port (default {DEFAULT_PORT}; 0 picks a free one)")
    p.add_argument(
        "--image-orientation",
        choices=list(ORIENTATIONS),
        default="openpi",
        help="orientation of images from clients that do not name theirs (default openpi: as openpi's LIBERO client)",
    )
