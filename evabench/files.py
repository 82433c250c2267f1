"""Writing files so that nothing is lost: whole files or none, and one writer per run folder.

Every file evabench writes (summaries, sorted rewrites, manifests, frames, a
filed result) is written beside its place under a temporary name, fsynced and
renamed over it (`atomic_file`, `write_atomic`); a result folder is swapped in
whole (`replace_folder`). A kill at any moment leaves the old file or the new
one; a failed write (a full disk) removes its temporary file and raises an
OSError naming the file it was for.

A command that records into a run folder holds an OS lock on its `run.lock`
(flock, tied to the open file: it ends with the process however the process
ends, so a killed run never leaves its folder locked); a second command into
the same folder is refused, naming the process that holds it.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from evabench.errors import UserError

LOCK_FILE = "run.lock"


class FolderLock:
    """The lock on a run folder, held until `release` (or the process ends)."""

    def __init__(self, folder: Path, fd: int):
        self.folder, self.fd = folder, fd

    def release(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)  # closing the last descriptor of the open file releases the flock
            self.fd = -1

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def lock_folder(folder: Path) -> FolderLock:
    """Take `folder`'s lock, or refuse in one line naming the process that holds it."""
    path = folder / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        raise UserError(f"cannot write the run folder {folder}: {exc.strerror or exc}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _holder(fd)
        os.close(fd)
        raise UserError(
            f"{folder} is in use by another evabench process ({holder}); one process at a time records into a run "
            "folder: wait for it to end or stop it, then continue with --resume"
        ) from None
    try:  # who holds it, for the message above; a full disk leaves it unsaid, not the lock untaken
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    except OSError:
        pass
    return FolderLock(folder, fd)


def _holder(fd: int) -> str:
    """'PID n' of the lock's holder, as it wrote it (it writes it just after taking the lock)."""
    for _ in range(20):
        text = os.pread(fd, 32, 0).decode(errors="replace").strip()
        if text.isdigit():
            return f"PID {text}"
        time.sleep(0.05)
    return "its PID unrecorded"


TEMPORARY = ".tmp"
"""What a file's temporary name adds to its own."""


@contextlib.contextmanager
def atomic_file(path: Path, mode: str = "w") -> Iterator[IO]:
    """A file opened for writing (`mode` "w" or "wb") that replaces `path` once the block ends without error.

    Written as `path` + ".tmp" in the same folder, fsynced, renamed over `path`, the folder fsynced. On any
    error the temporary file is removed, and an OSError is raised with `path` as its filename.
    """
    tmp = path.with_name(path.name + TEMPORARY)
    try:
        f = open(tmp, mode, encoding=None if "b" in mode else "utf-8")  # noqa: SIM115 (closed below)
    except OSError as exc:
        raise _naming(exc, path) from None
    try:
        try:
            yield f
            f.flush()
            os.fsync(f.fileno())
        finally:
            f.close()
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError):
            raise _naming(exc, path) from None
        raise
    sync_folder(path.parent)


def write_atomic(path: Path, data: str | bytes) -> None:
    """`data` as the whole of `path`, atomically (see atomic_file)."""
    with atomic_file(path, "wb" if isinstance(data, bytes) else "w") as f:
        f.write(data)


def copy_atomic(source: Path, target: Path) -> None:
    """A copy of `source` as `target`, atomically (see atomic_file)."""
    with atomic_file(target, "wb") as f, open(source, "rb") as src:
        shutil.copyfileobj(src, f)


def sync_folder(folder: Path) -> None:
    """fsync a folder, so that the renames in it survive a power cut (where the file system allows it)."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _naming(exc: OSError, path: Path) -> OSError:
    """`exc` again, with `path` as the file it names (a failed write() or fsync() names none)."""
    return type(exc)(exc.errno, exc.strerror or str(exc), str(path))


def replace_folder(new: Path, target: Path) -> None:
    """Put the finished folder `new` where `target` is, in one step; the old `target`, if any, is deleted.

    An existing `target` is exchanged with `new` by one rename (Linux renameat2 RENAME_EXCHANGE), so a kill at
    any moment leaves the old folder or the new one in its place; the old one, then under `new`'s name, is
    deleted after. Where the file system cannot exchange, the old folder is first moved aside to
    `stale_name(target)`, which `recover_folder` puts back should the process die before the second rename.
    """
    if not target.exists():
        os.rename(new, target)
    elif _exchange(new, target):
        shutil.rmtree(new)
    else:
        aside = stale_name(target)
        shutil.rmtree(aside, ignore_errors=True)
        os.rename(target, aside)
        os.rename(new, target)
        shutil.rmtree(aside)
    sync_folder(target.parent)


def stale_name(folder: Path) -> Path:
    """Where `replace_folder` moves an old folder aside (a hidden name: listings skip it)."""
    return folder.with_name(f".{folder.name}.old")


def recover_folder(target: Path) -> None:
    """Put back an old folder that `replace_folder` moved aside and was killed before replacing."""
    aside = stale_name(target)
    if aside.is_dir() and not target.exists():
        os.rename(aside, target)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically; False where this system or file system cannot."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except AttributeError:
        return False
    result = renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if result == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(code, os.strerror(code), str(b))
