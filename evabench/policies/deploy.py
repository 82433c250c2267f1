"""A policy served by an OpenVLA-style deploy server: json-numpy POSTed to `/act` over HTTP.

OpenVLA's and OpenVLA-OFT's `vla-scripts/deploy.py` serve a model with FastAPI:
each POST to `/act` carries a JSON object whose numpy arrays are in json-numpy's
form, `{"__numpy__": base64 bytes, "dtype": descr, "shape": [...]}`, and the
reply is the action (OpenVLA) or a list of actions (OpenVLA-OFT) in the same
form; when the request fails the server logs the traceback and replies (with
HTTP 200) the JSON string "error". That string, an HTTP error status or a reply
that is not an action raises a `RemoteError`, so the episode loop records an
errored episode; it is never taken for an action.

    policy:
      entry: evabench.policies.deploy:DeployServerPolicy
      kwargs: {preset: openvla, host: 127.0.0.1, port: 8000}

Presets: each reproduces the client side of its stack's LIBERO eval
(`experiments/robot/libero/run_libero_eval.py` and the utils it imports):

`openvla` (openvla/openvla at c8f03f4): sends `image` uint8 (224, 224, 3),
`instruction` (the task's, as the eval's `task.language`) and `unnorm_key`.
The image is the agentview rendered at 256 x 256 (`get_libero_env(...,
resolution=256)`), turned 180 degrees (`libero_utils.get_libero_image`), sent
through a JPEG round trip and a Lanczos3 resize to 224 (`libero_utils.resize_image`),
then centre-cropped to 0.9 of its area and resized back (`openvla_utils.get_vla_action`
with `center_crop=True`, the eval's default, which its fine-tunes trained with
image augmentation need): deploy.py crops nothing, so the client does. The
unnorm key: the eval uses the suite's name, or `<suite>_no_noops` where the
checkpoint has only that; the published LIBERO fine-tunes were trained on the
`*_no_noops` datasets, so the default is `"{suite}_no_noops"` ({suite} is the
episode's). No state. The reply, one action (7,), gets the eval's gripper
post-processing: [0, 1] -> [-1, 1], binarized by its sign, then inverted
(`robot_utils.normalize_gripper_action(binarize=True)`, `invert_gripper_action`):
a raw gripper value g becomes -sign(2g - 1) (0.9 -> -1 open, 0.1 -> +1 closed,
exactly 0.5 -> 0).

`openvla-oft` (moojink/openvla-oft at 213c5ff): sends `full_image` and
`wrist_image` uint8 (224, 224, 3), `state` float64 (8,) and `instruction`. Both
cameras render at 256 (`env_img_res`), are turned 180 degrees (`get_libero_image`,
`get_libero_wrist_image`) and resized by `openvla_utils.resize_image_for_policy`
(the same JPEG round trip and Lanczos3 as OpenVLA's). The centre crop is the
server's (its `--center_crop`, default true as in the eval), so none is done
here. The state is `prepare_observation`'s: eef position, robosuite's
`quat2axisangle` of the eef quaternion, the two gripper joints
(`evabench.policies.remote.libero_state`, proven equal to robosuite's in
tests/test_remote.py). The unnorm key is the server's (`--unnorm_key`): none is
sent. The reply is a chunk (8 actions for LIBERO, `NUM_ACTIONS_CHUNK`), executed
whole as the eval's `num_open_loop_steps = 8`, each with the gripper
post-processing above (`process_action`).

`generic`: evabench's upright images as rendered, keys and processing all from
keyword arguments. Any field of a preset (see `Preset`) is overridden by a
keyword argument of its name, e.g. `unnorm_key: libero_spatial`,
`image_keys: {agentview: img}`, `extra: {temperature: 0}`, `center_crop: false`.
A reply may also be `{"actions": ...}` or `{"action": ...}`, or plain JSON lists.

The image processing is TensorFlow's in both stacks (tf.image.encode_jpeg and
decode_image, tf.image.resize with lanczos3 and antialias, tf.image.crop_and_resize,
convert_image_dtype). evabench does not depend on TensorFlow (1.6 GB); it
reproduces those calls with Pillow and numpy: Pillow's JPEG encoder at quality 95
with 4:2:0 chroma writes the same entropy-coded data as tf.image.encode_jpeg's
defaults; TensorFlow decodes with libjpeg's fast integer IDCT (its default
dct_method), which Pillow runs only in draft mode, so the YCbCr planes are
decoded there and the chroma upsampled (libjpeg's triangle "fancy" filter) and
converted to RGB with libjpeg's integer arithmetic here; the resize is
ScaleAndTranslate's (float32 weights from glibc's sinf, rows then columns,
sequential float32 sums, round half to even); the crop is crop_and_resize's
float32 bilinear, then convert_image_dtype's truncation of x * 255.5.
tests/test_deploy_http.py proves each byte for byte against TensorFlow 2.x
(installed in a throwaway venv) on LIBERO frames and an odd-sized image. Where
glibc's sinf cannot be loaded, the weights come from double-precision sines and
may differ from TensorFlow's by one ulp (measured on 12 LIBERO frames: one value
of 150,528 off by 1 level, in one frame).

Not reproduced: what the servers do (prompt, processor, model); the eval's 10
wait steps and step limits, which are the spec's (`protocol.wait_steps`,
`max_steps`); the frames themselves, which are evabench's renders (equal to stock
LIBERO's within tests/test_fidelity.py's tolerance, not byte for byte), the 180
degrees turn being `remote.orient(..., "openpi")`, proven on robosuite's camera
in tests/test_remote.py; json-numpy's double-encoded `"encoded"` request form,
which a json-numpy server never needs.

The client needs only the standard library, numpy and Pillow (http.client and
its own json-numpy codec). Failures never hang: a connection has
`connect_timeout` to open, a reply `reply_timeout` in all; a refused or lost
connection is retried up to `retries` times (`retry_delay` apart) with the
request sent again, a kept-alive connection the server had closed is reopened
at once; a timeout, an error status or an "error" reply raises at once. The
next call connects afresh.
"""

from __future__ import annotations

import base64
import contextlib
import ctypes
import ctypes.util
import dataclasses
import functools
import http.client
import io
import json
import math
import socket
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit

import numpy as np
from numpy.lib.format import descr_to_dtype, dtype_to_descr
from PIL import Image

from evabench.errors import clip
from evabench.policies.remote import (
    IMAGE_KEYS,
    ORIENTATIONS,
    ConnectionOptions,
    RemoteConnectionError,
    RemoteError,
    RemoteServerError,
    RemoteTimeout,
    libero_state,
    orient,
    resize,
    resize_with_pad,
    size_option,
    why,
)
from evabench.policy import ACTION_DIM, PolicyInterface, TaskContext
from evabench.sim.render import Camera
from evabench.sim.scene import Observation

RESIZES = {
    "jpeg-lanczos3": "OpenVLA's resize_image: JPEG round trip, then Lanczos3 (antialiased), as TensorFlow does it",
    "bilinear": "stretched (Pillow bilinear)",
    "pad": "fitted with zero padding (Pillow bilinear, as openpi-client's resize_with_pad)",
    "none": "as rendered (render_size must equal image_size)",
}
GRIPPERS = {
    "openvla": "OpenVLA's LIBERO eval: -sign(2g - 1) (normalize [0, 1] -> [-1, 1], binarize, invert)",
    "none": "as the server sends it",
}
CROP_SCALE = 0.9
"""The area of OpenVLA's centre crop (openvla_utils.get_vla_action)."""
JPEG_QUALITY = 95
"""tf.image.encode_jpeg's default quality (with 4:2:0 chroma)."""


# -- json-numpy's wire format ---------------------------------------------------------------------------


def dumps(value: Any, **options: Any) -> str:
    """`value` as JSON, numpy arrays and scalars in json-numpy's form (`options` go to json.dumps)."""
    return json.dumps(value, default=_encode, **options)


def loads(text: str | bytes) -> Any:
    """JSON with json-numpy's arrays decoded (read-only, as json-numpy gives them)."""
    return json.loads(text, object_hook=_decode)


def _encode(value: Any) -> dict[str, Any]:
    if isinstance(value, np.ndarray | np.generic) and not value.dtype.hasobject:
        data = value.data if value.flags["C_CONTIGUOUS"] else value.tobytes()
        encoded = base64.b64encode(data).decode()
        return {"__numpy__": encoded, "dtype": dtype_to_descr(value.dtype), "shape": value.shape}
    raise TypeError(f"Object of type {type(value).__name__} is not JSON serializable")


def _decode(obj: dict[str, Any]) -> Any:
    if "__numpy__" not in obj:
        return obj
    array = np.frombuffer(base64.b64decode(obj["__numpy__"]), dtype=descr_to_dtype(obj["dtype"]))
    shape = obj["shape"]
    return array.reshape(shape) if shape else array[0]


# -- OpenVLA's image processing, as TensorFlow computes it --------------------------------------------


def jpeg_round_trip(image: np.ndarray) -> np.ndarray:
    """tf.io.decode_image(tf.image.encode_jpeg(image)) for a uint8 RGB image, byte for byte."""
    height, width = image.shape[:2]
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(buffer, format="JPEG", quality=JPEG_QUALITY, subsampling="4:2:0")
    buffer.seek(0)
    with Image.open(buffer) as decoded:
        decoded.draft("YCbCr", None)  # the planes as stored, no colour conversion
        decoded.decoderconfig = (1, 1)  # scale 1, draft: libjpeg's fast IDCT (TensorFlow's), chroma box-upsampled
        planes = np.asarray(decoded)
    y = planes[..., 0].astype(np.int64)
    cb, cr = (_fancy_upsample(planes[::2, ::2, c])[:height, :width] for c in (1, 2))
    return _ycc_to_rgb(y, cb, cr)


def _fancy_upsample(plane: np.ndarray) -> np.ndarray:
    """libjpeg's h2v2 'fancy' (triangle) upsampling of a chroma plane, in its integer arithmetic."""
    p = plane.astype(np.int64)
    out = np.empty((2 * p.shape[0], 2 * p.shape[1]), dtype=np.int64)
    for row, neighbour in ((0, np.vstack([p[:1], p[:-1]])), (1, np.vstack([p[1:], p[-1:]]))):
        sums = 3 * p + neighbour  # each column's vertical blend, x16 below with the horizontal one
        left = np.hstack([sums[:, :1], sums[:, :-1]])
        right = np.hstack([sums[:, 1:], sums[:, -1:]])
        even, odd = (3 * sums + left + 8) >> 4, (3 * sums + right + 7) >> 4
        even[:, 0] = (4 * sums[:, 0] + 8) >> 4
        odd[:, -1] = (4 * sums[:, -1] + 7) >> 4
        out[row::2, 0::2], out[row::2, 1::2] = even, odd
    return out


def _fixed(x: float) -> int:
    return int(x * 65536 + 0.5)


_CHROMA = np.arange(256, dtype=np.int64) - 128
_CR_R = (_fixed(1.40200) * _CHROMA + 32768) >> 16
_CB_B = (_fixed(1.77200) * _CHROMA + 32768) >> 16
_CR_G = -_fixed(0.71414) * _CHROMA
_CB_G = -_fixed(0.34414) * _CHROMA + 32768


def _ycc_to_rgb(y: np.ndarray, cb: np.ndarray, cr: np.ndarray) -> np.ndarray:
    """libjpeg's YCbCr -> RGB (jdcolor.c's fixed-point tables)."""
    rgb = np.stack([y + _CR_R[cr], y + ((_CB_G[cb] + _CR_G[cr]) >> 16), y + _CB_B[cb]], axis=-1)
    return np.clip(rgb, 0, 255).astype(np.uint8)


def _load_sinf():
    """glibc's single-precision sine (TensorFlow's std::sin(float)), or a rounded double-precision one."""
    with contextlib.suppress(OSError, AttributeError, TypeError):
        sinf = ctypes.CDLL(ctypes.util.find_library("m") or "libm.so.6").sinf
        sinf.restype, sinf.argtypes = ctypes.c_float, [ctypes.c_float]
        return lambda x: np.float32(sinf(float(x)))
    return lambda x: np.float32(math.sin(float(x)))


_sinf = _load_sinf()
_F = np.float32


@functools.lru_cache(maxsize=16)
def _lanczos3_spans(out_size: int, in_size: int) -> tuple[np.ndarray, np.ndarray]:
    """ScaleAndTranslate's spans for tf.image.resize(method='lanczos3', antialias=True): starts, float32 weights."""
    radius, pi = _F(3), _F(3.14159265359)
    scale = _F(out_size) / _F(in_size)
    inv_scale = _F(1.0 / float(scale))
    kernel_scale = max(inv_scale, _F(1))
    one_over_kernel_scale = _F(1) / kernel_scale
    reach = _F(radius * kernel_scale)
    span = min(2 * math.ceil(float(reach)) + 1, in_size)
    starts = np.zeros(out_size, dtype=np.int64)
    weights = np.zeros((out_size, span), dtype=_F)
    for x in range(out_size):
        sample = _F(_F(x) + _F(0.5)) * inv_scale
        if sample < 0 or sample > in_size:
            continue
        first = min(max(math.ceil(_F(sample - reach) - _F(0.5)), 0), in_size - 1)
        last = min(max(math.floor(_F(sample + reach) - _F(0.5)), 0), in_size - 1) + 1
        values = []
        for source in range(first, last):
            t = abs(_F(_F(_F(source) + _F(0.5)) - sample) * one_over_kernel_scale)
            if t > radius:
                values.append(_F(0))
            elif float(t) <= 1e-3:
                values.append(_F(1))
            else:
                numerator = _F(_F(radius * _sinf(_F(pi * t))) * _sinf(_F(_F(pi * t) / radius)))
                values.append(_F(numerator / _F(_F(_F(pi * pi) * t) * t)))
        total = _F(0)
        for value in values:
            total = _F(total + value)
        if abs(total) >= 1000 * np.finfo(_F).tiny:
            weights[x, : len(values)] = [_F(v * (_F(1) / total)) for v in values]
        starts[x] = first
    return starts, weights


def _gather(image: np.ndarray, spans: tuple[np.ndarray, np.ndarray], axis: int) -> np.ndarray:
    starts, weights = spans
    source = np.moveaxis(image, axis, 0)
    out = np.zeros((len(starts), *source.shape[1:]), dtype=_F)
    for tap in range(weights.shape[1]):
        rows = np.minimum(starts + tap, source.shape[0] - 1)  # past the end the weight is 0
        w = weights[:, tap].reshape(-1, *([1] * (source.ndim - 1)))
        out += w * source[rows]
    return np.moveaxis(out, 0, axis)


def resize_lanczos3(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """tf.image.resize(image, (height, width), 'lanczos3', antialias=True), rounded and clipped to uint8."""
    pixels = image.astype(_F)
    rows = _gather(pixels, _lanczos3_spans(height, image.shape[0]), 0)
    resized = _gather(rows, _lanczos3_spans(width, image.shape[1]), 1)
    return np.clip(np.round(resized), 0, 255).astype(np.uint8)


def openvla_resize(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """OpenVLA's `resize_image` (and OFT's `resize_image_for_policy`): JPEG round trip, then Lanczos3."""
    return resize_lanczos3(jpeg_round_trip(image), height, width)


def center_crop(image: np.ndarray, scale: float = CROP_SCALE) -> np.ndarray:
    """OpenVLA's centre crop: `scale` of the area, resized back (tf.image.crop_and_resize, bilinear), uint8."""
    height, width = image.shape[:2]
    pixels = image.astype(_F) * _F(1 / 255)
    side = np.clip(np.sqrt(_F(scale)), _F(0), _F(1))
    low = (_F(1) - side) / _F(2)
    high = _F(low + side)

    def samples(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        step = _F(_F(_F(high - low) * _F(n - 1)) / _F(n - 1)) if n > 1 else _F(0)
        at = _F(low * _F(n - 1)) + np.arange(n, dtype=_F) * step
        below = np.floor(at).astype(np.int64)
        return below, np.ceil(at).astype(np.int64), at - below.astype(_F)

    top, bottom, y_lerp = samples(height)
    left, right, x_lerp = samples(width)
    x_lerp = x_lerp[None, :, None]
    upper = pixels[top][:, left] + (pixels[top][:, right] - pixels[top][:, left]) * x_lerp
    lower = pixels[bottom][:, left] + (pixels[bottom][:, right] - pixels[bottom][:, left]) * x_lerp
    cropped = upper + (lower - upper) * y_lerp[:, None, None]
    return np.trunc(np.clip(np.clip(cropped, 0, 1) * _F(255.5), 0, 255)).astype(np.uint8)


def openvla_gripper(actions: np.ndarray) -> np.ndarray:
    """OpenVLA's LIBERO gripper post-processing of the last dimension: -sign(2g - 1), on a float64 copy."""
    out = np.array(actions, dtype=np.float64)
    out[..., -1] = np.sign(2 * out[..., -1] - 1) * -1.0
    return out


# -- the presets -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Preset:
    """What one deploy server expects on /act and how its stack's LIBERO eval builds and reads it."""

    port: int
    """The server's default port."""
    image_keys: Mapping[str, str]
    """Request key of each camera sent ('agentview', 'wrist'), in the request's order."""
    state_key: str | None
    """Request key of the 8-D LIBERO state (eef position, axis-angle, gripper joints), or None."""
    instruction_key: str | None = "instruction"
    unnorm_key: str | None = None
    """The `unnorm_key` sent ('{suite}' is the episode's suite), or None to send none."""
    extra: Mapping[str, Any] = field(default_factory=dict)
    """Fields sent unchanged with every request."""
    render_size: int | tuple[int, int] = 256
    image_size: int | tuple[int, int] = 224
    image_orientation: str = "openpi"
    """'openpi': robosuite's frame turned 180 degrees, as both evals send it (see evabench.policies.remote)."""
    resize: str = "jpeg-lanczos3"
    center_crop: bool = False
    """OpenVLA's centre crop (0.9 of the area, resized back) after the resize."""
    gripper: str = "openvla"
    execute_steps: int | None = None
    """Of a chunk, how many actions to execute before asking again (None: all)."""

    def __post_init__(self) -> None:
        keys = dict(self.image_keys)
        if not keys or any(c not in IMAGE_KEYS or not isinstance(k, str) for c, k in keys.items()):
            raise ValueError(f"image_keys must map cameras among {', '.join(IMAGE_KEYS)} to request keys (got {keys})")
        object.__setattr__(self, "image_keys", keys)
        object.__setattr__(self, "extra", dict(self.extra))
        object.__setattr__(self, "render_size", size_option(self.render_size, "render_size"))
        object.__setattr__(self, "image_size", size_option(self.image_size, "image_size"))
        for name, value, known in (
            ("image_orientation", self.image_orientation, ORIENTATIONS),
            ("resize", self.resize, RESIZES),
            ("gripper", self.gripper, GRIPPERS),
        ):
            if value not in known:
                raise ValueError(f"unknown {name} '{clip(value)}' (choose {', '.join(known)})")
        if self.resize == "none" and self.render_size != self.image_size:
            raise ValueError(f"resize 'none' needs render_size = image_size ({self.render_size} != {self.image_size})")
        if self.execute_steps is not None and (not isinstance(self.execute_steps, int) or self.execute_steps < 1):
            raise ValueError(f"execute_steps must be a positive integer or null (got {self.execute_steps!r})")
        if self.unnorm_key is not None:
            try:
                self.unnorm_key.format(suite="libero_spatial")
            except (KeyError, IndexError, ValueError, AttributeError) as exc:
                raise ValueError(f"unnorm_key '{clip(self.unnorm_key)}' may name only {{suite}} ({exc})") from None
        sent = [*keys.values(), self.state_key, self.instruction_key, None if self.unnorm_key is None else "unnorm_key"]
        sent = [k for k in sent if k is not None] + list(self.extra)
        if len(set(sent)) != len(sent):
            raise ValueError(f"request keys must be distinct (got {sent})")

    def request(self, observation: Observation, task: TaskContext) -> dict[str, Any]:
        """The body POSTed for `observation` in `task`'s episode: the preset's keys, in its order."""
        request: dict[str, Any] = {key: self.image(observation, camera) for camera, key in self.image_keys.items()}
        if self.state_key is not None:
            request[self.state_key] = libero_state(observation.proprio)
        if self.instruction_key is not None:
            request[self.instruction_key] = task.instruction
        if self.unnorm_key is not None:
            request["unnorm_key"] = self.unnorm_key.format(suite=task.suite)
        request.update(self.extra)
        return request

    def image(self, observation: Observation, camera: str) -> np.ndarray:
        """One camera's image as the preset's stack sends it."""
        if camera not in observation.images:
            raise RemoteError(
                f"no '{camera}' image in the observation (it has {', '.join(observation.images) or 'none'})"
            )
        image = orient(np.asarray(observation.images[camera], dtype=np.uint8), self.image_orientation)
        height, width = self.image_size
        if self.resize == "jpeg-lanczos3":
            image = openvla_resize(image, height, width)
        elif self.resize == "bilinear":
            image = resize(image, height, width)
        elif self.resize == "pad":
            image = resize_with_pad(image, height, width)
        elif image.shape[:2] != (height, width):
            raise RemoteError(f"the '{camera}' image is {image.shape[:2]}, not {(height, width)} (resize: none)")
        if self.center_crop:
            image = center_crop(image)
        return np.ascontiguousarray(image)


PRESETS = {
    "openvla": Preset(
        port=8000, image_keys={"agentview": "image"}, state_key=None, unnorm_key="{suite}_no_noops", center_crop=True
    ),
    "openvla-oft": Preset(port=8777, image_keys={"agentview": "full_image", "wrist": "wrist_image"}, state_key="state"),
    "generic": Preset(
        port=8000,
        image_keys={"agentview": "image"},
        state_key=None,
        render_size=224,
        image_orientation="upright",
        resize="none",
        gripper="none",
    ),
}


# -- the policy -----------------------------------------------------------------------------------------


class DeployServerPolicy:
    """An evabench policy whose actions come from an OpenVLA-style deploy server; see the module docstring."""

    def __init__(
        self,
        preset: str = "openvla",
        host: str = "127.0.0.1",
        port: int | None = None,
        path: str = "/act",
        *,
        deterministic: bool = False,
        connect_timeout: float = 10.0,
        reply_timeout: float = 60.0,
        retries: int = 2,
        retry_delay: float = 1.0,
        **overrides: Any,
    ):
        if preset not in PRESETS:
            raise ValueError(f"unknown preset '{clip(preset)}' (choose {', '.join(PRESETS)})")
        fields = [f.name for f in dataclasses.fields(Preset)]
        unknown = sorted(set(overrides) - set(fields))
        if unknown:
            raise ValueError(f"unknown option(s) {', '.join(unknown)}; a preset's fields are {', '.join(fields)}")
        self.options = ConnectionOptions(connect_timeout, reply_timeout, retries, retry_delay)
        self.preset = dataclasses.replace(PRESETS[preset], **overrides)
        if "://" in host:
            parts = urlsplit(host)
            if parts.scheme != "http" or not parts.hostname:
                raise ValueError(f"host must be a name, an address or http://name[:port] (got '{clip(host)}')")
            host, port = parts.hostname, port or parts.port
        self.host = host
        self.port = int(port if port is not None else self.preset.port)
        self.path = path if path.startswith("/") else f"/{path}"
        self.url = f"http://{self.host}:{self.port}{self.path}"
        self.interface = PolicyInterface(
            cameras=tuple(Camera(name, *self.preset.render_size) for name in self.preset.image_keys),
            proprio=self.preset.state_key is not None,
            privileged=False,
            execute_steps=self.preset.execute_steps,
            deterministic=bool(deterministic),
        )
        self.last_request: dict[str, Any] = {}
        self.last_reply: Any = None
        self._task: TaskContext | None = None
        self._conn: http.client.HTTPConnection | None = None
        self._lock = threading.Lock()
        self._connect_initially()

    # -- the protocol

    def reset(self, task: TaskContext) -> None:
        self._task = task

    def act(self, observation: Observation) -> np.ndarray:
        if self._task is None:
            raise RemoteError("act() before reset(): the episode's instruction is not known yet")
        request = self.preset.request(observation, self._task)
        self.last_request = request
        status, reason, data = self._call(dumps(request, separators=(",", ":")).encode())
        if status != 200:
            text = data.decode("utf-8", "replace").strip()
            raise RemoteServerError(f"the deploy server at {self.url} answered HTTP {status} {reason}: {clip(text)}")
        try:
            reply = loads(data)
        except (ValueError, KeyError, TypeError) as exc:
            raise RemoteServerError(
                f"the deploy server at {self.url} replied with what is not json-numpy ({clip(exc)}): "
                f"{clip(data.decode('utf-8', 'replace'))}"
            ) from None
        self.last_reply = reply
        return self.actions(reply)

    def actions(self, reply: Any) -> np.ndarray:
        """A reply as (7,) or (k, 7) float64, after the preset's gripper post-processing."""
        if isinstance(reply, str):
            if reply == "error":
                raise RemoteServerError(
                    f'the deploy server at {self.url} replied "error": it could not act on the request '
                    "(its log has the traceback)"
                )
            raise RemoteServerError(f"the deploy server at {self.url} replied with the text {clip(reply)}")
        if isinstance(reply, dict):
            key = next((k for k in ("actions", "action") if k in reply), None)
            if key is None:
                keys = ", ".join(sorted(map(str, reply))) or "none"
                raise RemoteError(f"the reply from {self.url} has no 'actions' or 'action' (keys: {clip(keys)})")
            reply = reply[key]
        try:
            actions = np.asarray(reply, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise RemoteError(f"the reply from {self.url} is not an array of numbers: {clip(exc)}") from None
        if actions.ndim not in (1, 2) or actions.shape[-1] != ACTION_DIM or actions.size == 0:
            raise RemoteError(f"the reply from {self.url} has shape {actions.shape}, not (7,) or (k, 7)")
        return openvla_gripper(actions) if self.preset.gripper == "openvla" else actions.copy()

    def close(self) -> None:
        self._drop()

    def __enter__(self) -> DeployServerPolicy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # the episode loop never closes a policy: its connection goes with it
        if getattr(self, "_conn", None) is not None:
            self._drop()

    # -- the connection

    def _open(self) -> http.client.HTTPConnection:
        conn = http.client.HTTPConnection(self.host, self.port, timeout=self.options.connect_timeout)
        try:
            conn.connect()
            conn.sock.settimeout(self.options.reply_timeout)
        except BaseException:
            conn.close()
            raise
        return conn

    def _connect_initially(self) -> None:
        last: BaseException | None = None
        for attempt in range(self.options.attempts):
            if attempt:
                time.sleep(self.options.retry_delay)
            try:
                self._conn = self._open()
                return
            except OSError as exc:
                last = exc
        raise RemoteConnectionError(
            f"cannot connect to the deploy server at {self.url} "
            f"({self.options.attempts} attempt(s), {self.options.connect_timeout:g} s each): {why(last)}"
        )

    def _drop(self) -> None:
        conn, self._conn = self._conn, None
        if conn is not None:
            with contextlib.suppress(Exception):
                conn.close()

    def _call(self, body: bytes) -> tuple[int, str, bytes]:
        """POST `body`, reconnecting up to `retries` times; returns (status, reason, reply body)."""
        if not self._lock.acquire(timeout=self.options.connect_timeout + self.options.reply_timeout):
            raise RemoteError(f"a previous call to {self.url} is still waiting for its reply")
        try:
            return self._exchange(body)
        except BaseException:
            # A timeout, a signal (the episode loop's call timeout) or a broken reply leaves the
            # connection in an unknown state: a late reply must never be read as the next one's.
            self._drop()
            raise
        finally:
            self._lock.release()

    def _exchange(self, body: bytes) -> tuple[int, str, bytes]:
        failures: list[BaseException] = []
        stale_allowed = True
        while len(failures) <= self.options.retries:
            reused = self._conn is not None
            if not reused:
                if failures:
                    time.sleep(self.options.retry_delay)
                try:
                    self._conn = self._open()
                except OSError as exc:
                    failures.append(exc)
                    continue
            try:
                return self._post(body)
            except (OSError, http.client.HTTPException) as exc:
                self._drop()
                if reused and stale_allowed:
                    stale_allowed = False  # a kept-alive connection the server has closed since: reopen it at once
                    continue
                failures.append(exc)
        first, last = failures[0], failures[-1]
        lost = isinstance(first, http.client.HTTPException | ConnectionResetError | BrokenPipeError)
        what = "lost the connection to" if lost else "cannot reach"
        message = f"{what} the deploy server at {self.url}: {why(first)}"
        if len(failures) > 1:
            message += f"; {len(failures) - 1} reconnection attempt(s) failed, the last: {why(last)}"
        raise RemoteConnectionError(message)

    def _post(self, body: bytes) -> tuple[int, str, bytes]:
        """One request on the open connection; the whole reply is bounded by reply_timeout."""
        conn = self._conn
        expired = threading.Event()

        def abort() -> None:
            expired.set()
            with contextlib.suppress(OSError, AttributeError):
                conn.sock.shutdown(socket.SHUT_RDWR)

        timer = threading.Timer(self.options.reply_timeout, abort)
        timer.daemon = True
        timer.start()
        try:
            conn.request("POST", self.path, body=body, headers={"Content-Type": "application/json"})
            response = conn.getresponse()
            data = response.read()
        except (TimeoutError, OSError, http.client.HTTPException) as exc:
            if isinstance(exc, TimeoutError) or expired.is_set():
                raise RemoteTimeout(
                    f"no reply from the deploy server at {self.url} within {self.options.reply_timeout:g} s "
                    "(reply_timeout)"
                ) from None
            raise
        finally:
            timer.cancel()
        if response.will_close:
            self._drop()
        return response.status, response.reason, data
