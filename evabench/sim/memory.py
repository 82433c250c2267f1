"""Native memory a worker gives back once a scene is built, and the model data only a renderer reads, on disk.

Compiling a LIBERO scene leaves about 600 MiB resident that nothing reads again: MuJoCo's asset cache
(decoded textures and meshes, kept for the next compile), the parsed XML of the last model it loaded
(kept for `mj_saveLastXML`) and glibc's free pages. `give_back_build_memory()` frees them.

The model keeps every texture's pixels and the meshes' normals and texture coordinates (170 MiB for
LIBERO-Object's task 0) though only a renderer's upload reads them. `keep_render_data_on_disk(model)`
moves them into private mappings of an unlinked temporary file: every reader still sees the same bytes,
the kernel reads them back from the file when they are read, and `evict_render_data(model)` drops them
from the resident set after an upload. `return_render_data_to_memory(model)` undoes it before the model is
freed (a scene's close): glibc may hand the pages out again from its heap, where they must be plain memory
again and the file's blocks are given back. A model freed without it leaves its pages mapped from the file:
they still read and write as memory does, and a later model on them can be moved to disk again.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import mmap
import os
import tempfile
import weakref
from pathlib import Path

import mujoco
import numpy as np

_libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
_libc.mmap.restype = ctypes.c_void_p
_libc.mmap.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_long)
_libc.madvise.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
_MAP_FIXED = 0x10
_MADV_DONTNEED = 4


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


#: Model arrays only a renderer's upload reads: the textures' pixels and the meshes' normals and texture coordinates.
RENDER_DATA = ("tex_data", "mesh_normal", "mesh_texcoord", "mesh_facenormal", "mesh_facetexcoord")

_on_disk: weakref.WeakKeyDictionary[mujoco.MjModel, list[tuple[int, int]]] = weakref.WeakKeyDictionary()
#: (device, inode) of every temporary file this process mapped model data from.
_our_files: set[tuple[str, int]] = set()


def _plain_memory(start: int, end: int) -> bool:
    """Whether [start, end) is covered, without a gap, by private memory a malloc may have handed out:
    anonymous mappings (a large malloc's own, glibc's heap) or private mappings of our own temporary files
    (left by a model freed without `return_render_data_to_memory`: private, they read and write as memory)."""
    at = start
    for line in Path("/proc/self/maps").read_text().splitlines():
        fields = line.split()
        low, high = (int(x, 16) for x in fields[0].split("-"))
        if high <= at or low >= end:
            continue
        if low > at or fields[1][3] != "p":
            return False
        anonymous = len(fields) == 5 or fields[5] == "[heap]"
        if not anonymous and (fields[3], int(fields[4])) not in _our_files:
            return False
        at = high
        if at >= end:
            return True
    return False


def _whole_pages(array: np.ndarray) -> tuple[int, int]:
    page = mmap.PAGESIZE
    address = array.ctypes.data
    return -(-address // page) * page, (address + array.nbytes) // page * page


def keep_render_data_on_disk(model: mujoco.MjModel) -> bool:
    """Back the model's `RENDER_DATA` by a temporary file instead of memory; False where that cannot be done.

    The arrays stay where they are and read the same; only their pages change hands, from anonymous memory
    to a private (copy-on-write) mapping of the file: a write still lands in memory, and stays there.
    """
    if model in _on_disk:
        return True
    ranges = []
    for name in RENDER_DATA:
        array = np.asarray(getattr(model, name))
        start, end = _whole_pages(array)
        if end - start >= 16 * mmap.PAGESIZE and _plain_memory(start, end):
            ranges.append((array, start, end))
    if not ranges:
        return False
    mapped = []
    try:
        with tempfile.TemporaryFile() as file:  # unlinked at once; the mappings keep it while they last
            status = os.fstat(file.fileno())
            _our_files.add((f"{os.major(status.st_dev):02x}:{os.minor(status.st_dev):02x}", status.st_ino))
            for array, start, end in ranges:
                offset = start - array.ctypes.data
                file.write(memoryview(array.reshape(-1).view(np.uint8))[offset : offset + end - start])
            file.flush()
            at = 0
            for _, start, end in ranges:
                flags = mmap.MAP_PRIVATE | _MAP_FIXED
                got = _libc.mmap(start, end - start, mmap.PROT_READ | mmap.PROT_WRITE, flags, file.fileno(), at)
                if got != start:
                    raise RuntimeError(f"could not map model data onto its copy on disk (errno {ctypes.get_errno()})")
                mapped.append((start, end - start))
                at += end - start
    except OSError:
        if mapped:
            raise
        return False
    _on_disk[model] = mapped
    return True


def evict_render_data(model: mujoco.MjModel) -> None:
    """Drop the model's `RENDER_DATA` pages from the resident set, if they are kept on disk (else nothing).

    Only pages that are still the file's are dropped (the kernel reads them back from it when next read);
    a page something wrote to is memory of its own now, and stays.
    """
    for start, length in _on_disk.get(model, ()):
        for run_start, run_length in _file_page_runs(start, length):
            _libc.madvise(ctypes.c_void_p(run_start), run_length, _MADV_DONTNEED)


def _file_page_runs(start: int, length: int) -> list[tuple[int, int]]:
    """(start, length) of each run of resident pages in [start, start + length) still mapped from the file."""
    page = mmap.PAGESIZE
    with open("/proc/self/pagemap", "rb") as pagemap:  # one 64-bit entry per page
        pagemap.seek(start // page * 8)
        entries = np.frombuffer(pagemap.read(length // page * 8), dtype=np.uint64)
    resident = (entries >> np.uint64(63)) & np.uint64(1)
    from_file = (entries >> np.uint64(61)) & np.uint64(1)  # cleared once a write made the page a private copy
    drop = np.concatenate([[0], (resident & from_file).astype(np.int8), [0]])
    edges = np.flatnonzero(np.diff(drop))
    return [(start + int(a) * page, int(b - a) * page) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def return_render_data_to_memory(model: mujoco.MjModel, chunk: int = 8 << 20) -> None:
    """Make the model's `RENDER_DATA` plain memory again, with the bytes it holds now (written pages too).

    A chunk at a time, so that at most `chunk` bytes more are resident while it copies.
    """
    prot, flags = mmap.PROT_READ | mmap.PROT_WRITE, mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS | _MAP_FIXED
    for start, length in _on_disk.pop(model, ()):
        for at in range(start, start + length, chunk):
            size = min(chunk, start + length - at)
            held = ctypes.string_at(at, size)
            if _libc.mmap(at, size, prot, flags, -1, 0) != at:
                raise RuntimeError(f"could not map model data back into memory (errno {ctypes.get_errno()})")
            ctypes.memmove(at, held, size)


def render_data_on_disk(model: mujoco.MjModel) -> bool:
    return model in _on_disk


__all__ = ["RENDER_DATA", "evict_render_data", "give_back_build_memory", "keep_render_data_on_disk",
           "render_data_on_disk", "return_render_data_to_memory", "trim"]  # fmt: skip
