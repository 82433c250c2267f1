"""Native memory a worker gives back once a scene is built.

Compiling a LIBERO scene leaves about 600 MiB resident that nothing reads again: MuJoCo's asset cache
(decoded textures and meshes, kept for the next compile), the parsed XML of the last model it loaded
(kept for `mj_saveLastXML`) and glibc's free pages. `give_back_build_memory()` frees them.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
from pathlib import Path

import mujoco

_libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def _mujoco_library() -> ctypes.CDLL:
    """MuJoCo's shared library, for the calls its Python bindings leave out (mj_freeLastXML)."""
    folder = Path(mujoco.__file__).parent
    return ctypes.CDLL(str(next(folder.glob("libmujoco.so*"))))


def give_back_build_memory() -> None:
    """Free what compiling a model left behind: MuJoCo's asset cache and last parsed XML, glibc's free pages.

    The cache only speeds up compiling the same assets again; a scene compiles its XML at most twice,
    both times before this is called.
    """
    mujoco.mj_clearCache(mujoco.mj_getCache())
    with contextlib.suppress(OSError, StopIteration, AttributeError):
        _mujoco_library().mj_freeLastXML()
    trim()


def trim() -> None:
    """Hand glibc's free pages back to the system (a no-op where the C library has no malloc_trim)."""
    with contextlib.suppress(AttributeError):
        _libc.malloc_trim(0)


__all__ = ["give_back_build_memory", "trim"]
