"""SIGTERM and SIGINT stop a command in one line, its folder resumable, whichever process they reach.

SIGTERM (a scheduler's stop, a container's, CI's timeout) is raised in the main
process as Ctrl-C is, as a KeyboardInterrupt (`Terminated`), so one path stops
both. Worker processes start with SIGINT blocked (`sigint_ignored_by_children`), so Ctrl-C
at a terminal, which reaches the whole process group, is answered by the main
process alone, which then stops its workers; SIGTERM to the group ends each
worker quietly (its default action), and the main process stops the rest.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

from evabench.errors import UserError


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as Ctrl-C is."""


class Interrupted(UserError):
    """A command stopped by a signal: printed as one line, exit 128 + the signal's number."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.exit_code = 128 + signum


def interrupted(exc: KeyboardInterrupt, message: str) -> Interrupted:
    """The one-line error for a command stopped by SIGINT or SIGTERM (`exc`)."""
    return Interrupted(message, signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _raise_terminated(signum, frame) -> None:
    raise Terminated()


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises `Terminated` in the main thread (elsewhere: nothing changes)."""
    if not _main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """SIGINT and SIGTERM that arrive within the block (stopping workers, say) are raised after it, once."""
    if not _main_thread():
        yield
        return
    arrived: list[int] = []
    previous = {s: signal.signal(s, lambda signum, frame: arrived.append(signum)) for s in _STOPS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if arrived:
            raise Terminated() if arrived[0] == signal.SIGTERM else KeyboardInterrupt()


_STOPS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def sigint_ignored_by_children() -> Iterator[None]:
    """Processes started within the block never receive SIGINT; one that reaches this process meanwhile is
    raised after the block (as `deferred` raises it), not lost.

    SIGINT is blocked in the main thread meanwhile: a blocked signal stays blocked across fork and exec, and
    Python does not unblock it at start-up, so such a worker never raises KeyboardInterrupt, not even while
    it imports. A Ctrl-C then reaches this process through another thread, or once the block ends, and is
    raised after it.
    """
    if not _main_thread():
        yield
        return
    with deferred():
        before = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            yield
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, before)
