"""What a long command shows on a terminal while it works: a status line redrawn in place, and the live
progress of a run's episodes (done, rate, ETA, failure rate per phase). On a log (not a terminal) the same
line is written plainly, now and then."""

from __future__ import annotations

import sys
import time
from typing import Any


class StatusLine:
    """A status line on `stream` (default stderr): on a terminal redrawn in place at most every `every` s;
    elsewhere (a log file, a pipe) written as plain lines, the first, then at most one per `plain_every` s,
    and the last by `end`, never carriage returns or escape codes."""

    def __init__(self, stream=None, every: float = 0.5, plain_every: float = 30.0):
        self.stream = sys.stderr if stream is None else stream
        try:
            self.tty = bool(self.stream.isatty())
        except (AttributeError, ValueError, OSError):
            self.tty = False
        self.every = every if self.tty else plain_every
        self.last: float | None = None
        self.pending: str | None = None
        """The newest text not written yet."""

    def show(self, text: str, *, now: float | None = None) -> None:
        now = time.perf_counter() if now is None else now
        if self.last is not None and now - self.last < self.every:
            self.pending = text
            return
        self.last = now
        self._write(text)

    def end(self) -> None:
        """Write the newest text if it is not yet, and end the line."""
        if self.pending is not None:
            self._write(self.pending)
        if self.tty and self.last is not None:
            self.stream.write("\n")
            self.stream.flush()

    def _write(self, text: str) -> None:
        self.pending = None
        self.stream.write("\r" + text + "\x1b[K" if self.tty else text + "\n")
        self.stream.flush()


class Progress:
    """A one-line live display: episodes done / planned, rate, ETA, failure rate per phase (see StatusLine).

    The ETA is an upper estimate: the episodes still planned (early stopping may drop some), each as long
    as its step limit allows, at the steps per second so far. Episodes that succeed early (most clean ones)
    would otherwise make the later, failing ones look cheap. It is no bound: a lit step costs more than a
    clean one. Records without step counts (demo collections) give the plain episode rate's estimate.
    """

    def __init__(self, total: int, stream=None, every: float = 0.5, already: int = 0, plain_every: float = 30.0):
        self.total = total - already
        self.status = StatusLine(stream, every, plain_every)
        self.started = time.perf_counter()
        self.count = 0
        self.by_phase: dict[str, list[int]] = {}
        self.steps = 0
        self.limits = 0
        """Steps run, and the steps their episodes' limits allowed (both with the wait steps)."""

    def update(self, record: dict[str, Any]) -> None:
        self.count += 1
        stats = self.by_phase.setdefault(record["phase"], [0, 0])
        stats[0] += 1
        stats[1] += 0 if record["success"] else 1
        if "steps" in record and "max_steps" in record:
            wait = record.get("wait_steps") or 0
            self.steps += record["steps"] + wait
            self.limits += record["max_steps"] + wait
        now = time.perf_counter()
        self.status.show(self.line(now), now=now)

    def line(self, now: float) -> str:
        elapsed = now - self.started
        rate = self.count / elapsed if elapsed > 0 else 0.0
        left = self.total - self.count
        if self.steps > 0 and elapsed > 0:
            eta = left * (self.limits / self.count) / (self.steps / elapsed)
        else:
            eta = left / rate if rate > 0 else float("inf")
        eta_text = (
            "--:--:--"
            if eta == float("inf")
            else f"{int(eta) // 3600:02d}:{int(eta) % 3600 // 60:02d}:{int(eta) % 60:02d}"
        )
        phases = "  ".join(f"{p} FR {f / n:.0%} ({n})" for p, (n, f) in self.by_phase.items() if n)
        return f"[{self.count}/{self.total}] {rate:.2f} ep/s  ETA {eta_text} (at most)  {phases}"

    def finish(self) -> None:
        self.status.end()
