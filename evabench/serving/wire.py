"""Messages of openpi's policy-server protocol: msgpack, with numpy arrays as tagged maps.

openpi (Physical Intelligence) serves its policies over a websocket whose every
binary frame is one msgpack document. msgpack has no array type, so a numpy
array travels as a map with *binary* (not string) keys:

    ndarray      {b"__ndarray__": True, b"data": <raw bytes, C order>, b"dtype": "<f4", b"shape": [2, 3]}
    numpy scalar {b"__npgeneric__": True, b"data": <the Python value>, b"dtype": "<i8"}

in that key order, `dtype` being numpy's `dtype.str` (byte order included). Python
`bytes` are packed as msgpack bin and `str` as msgpack str (msgpack's
`use_bin_type=True`, its default); tuples become lists. `packb` here produces
the same bytes as openpi-client's `msgpack_numpy.packb` for the same value, and
`unpackb` reads what it produces (and the reverse), so either side of a
connection can be openpi's.

Two consequences of msgpack itself, on both sides alike: `np.float64` and
`np.str_` scalars are subclasses of Python's float and str and arrive as those;
object, void and complex arrays cannot be sent. Unlike openpi's reader, arrays
come out writable (a copy, not a view of the received buffer).
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

_ARRAY = b"__ndarray__"
_SCALAR = b"__npgeneric__"
_UNSUPPORTED_KINDS = ("V", "O", "c")


def _encode(obj: Any) -> Any:
    """msgpack's fallback for values it cannot pack itself."""
    if isinstance(obj, np.ndarray | np.generic):
        if obj.dtype.kind in _UNSUPPORTED_KINDS:
            raise TypeError(
                f"cannot send a numpy value of dtype {obj.dtype} (object, void and complex are not supported)"
            )
        if isinstance(obj, np.ndarray):
            return {_ARRAY: True, b"data": obj.tobytes(), b"dtype": obj.dtype.str, b"shape": obj.shape}
        return {_SCALAR: True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot send a value of type {type(obj).__name__}")


def _decode(obj: dict) -> Any:
    """msgpack's hook for every map it reads: tagged maps become numpy values again."""
    if _ARRAY in obj:
        dtype = np.dtype(obj[b"dtype"])
        shape = tuple(obj[b"shape"])
        return np.frombuffer(obj[b"data"], dtype=dtype).reshape(shape).copy()
    if _SCALAR in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def packb(value: Any) -> bytes:
    """One message: a dict (or any msgpack value) that may hold numpy arrays and scalars."""
    return msgpack.packb(value, default=_encode)


def unpackb(data: bytes) -> Any:
    """The value of one message, numpy arrays and scalars restored."""
    return msgpack.unpackb(data, object_hook=_decode)
