"""Writing run folders so that nothing is lost: one writer per folder at a time.

A command that records into a run folder holds an OS lock on its `run.lock`
(flock, tied to the open file: it ends with the process however the process
ends, so a killed run never leaves its folder locked); a second command into
the same folder is refused, naming the process that holds it.
"""

from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path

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
