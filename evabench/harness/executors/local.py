"""Local executors: inline (one worker, this process) and spawned worker processes.

Each worker is handed its jobs one at a time, by task (executors/routing.py),
so its scenes are rarely rebuilt. A worker process that dies (killed, out of
memory, a crash in native code), busy or idle, is replaced, its unfinished job
(if any) is run once more, and stderr says so in one line; a job that kills its
worker twice is recorded as an error. The workers load the policy before any
episode: one that does not load stops the run with its one line.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.connection
import signal
import sys
import time
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from evabench.errors import UserError
from evabench.harness.executors.routing import Dispatch, Seat, TaskQueue, hand_out
from evabench.harness.signals import sigint_ignored_by_children
from evabench.harness.work import (
    POLICY_CLOSE_TIMEOUT,
    EpisodeJob,
    Job,
    Worker,
    WorkerConfig,
    WorkerNotStarted,
    WorkerState,
    loading_notice,
    share_the_cpus,
    start_worker,
)


class InlineExecutor:
    def __init__(self, config: WorkerConfig):
        with loading_notice(config):
            self.worker = Worker(config)
        self.queue = TaskQueue()

    def submit(self, job: Job) -> None:
        self.queue.put(job)

    def pending(self) -> int:
        return len(self.queue)

    def next_completed(self) -> tuple[Job, Any]:
        job = self.queue.take(self.worker.state().tasks)
        return job, job.run_on(self.worker)

    def builds(self) -> list[int]:
        """Scenes each worker has built."""
        return [self.worker.builds]

    def close(self, interrupted: bool = False) -> None:
        self.worker.close()


class BatchedExecutor(InlineExecutor):
    """For policies with act_batch(observations, tasks): the queued episodes of one task run together,
    one batched call per step, each episode in its own slot."""

    def __init__(self, config: WorkerConfig, max_batch: int = 16):
        super().__init__(config)
        from evabench.policy import OLD_ACT_BATCH, act_batch_takes_tasks

        name = self.worker.submission.name
        if not hasattr(self.worker.policy, "act_batch"):
            self.worker.close()
            raise UserError(
                f"the batched executor needs a policy with act_batch(observations, tasks); '{name}' has none"
            )
        if not act_batch_takes_tasks(self.worker.policy):
            self.worker.close()
            raise UserError(f"the batched executor refuses '{name}': {OLD_ACT_BATCH}")
        self.max_batch = max_batch
        self.done: deque[tuple[Job, Any]] = deque()

    def pending(self) -> int:
        return len(self.queue) + len(self.done)

    def next_completed(self) -> tuple[Job, Any]:
        if not self.done:
            first = self.queue.take(self.worker.state().tasks)
            if not isinstance(first, EpisodeJob):  # filming: one at a time
                return first, first.run_on(self.worker)
            batch = [first, *self.queue.take_more(first, self.max_batch - 1, EpisodeJob)]
            self.done.extend(zip(batch, self.worker.run_batch(batch), strict=True))
        return self.done.popleft()


_WORKER: Worker | None = None
_START_ERROR: str | None = None
"""Why this worker process's policy did not load (None: it did)."""


def _init_worker(config: WorkerConfig, workers: int) -> None:
    """Never raises: a failing initializer would break the pool, and each job would kill a worker in turn."""
    global _WORKER, _START_ERROR
    _exit_with_parent()
    share_the_cpus(workers)
    _WORKER, _START_ERROR = start_worker(config)


def _started() -> str | None:
    """Why the policy did not load in this worker (None: it did)."""
    return _START_ERROR


def _exit_with_parent() -> None:
    """A worker whose run was killed (kill -9 leaves no one to stop it) exits instead of running on."""
    import os
    import threading
    import time

    parent = os.getppid()

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _run(job: Job) -> tuple[Any, WorkerState]:
    if _WORKER is None:
        raise WorkerNotStarted(_START_ERROR)
    return job.run_on(_WORKER), _WORKER.state()


def _close_worker() -> None:
    if _WORKER is not None:
        _WORKER.close()


CLOSE_TIMEOUT = POLICY_CLOSE_TIMEOUT + 30.0
"""Seconds a worker process may take to close its scenes and policy before it is shut down regardless."""
INTERRUPTED_CLOSE_TIMEOUT = 5.0
"""The same when the run was interrupted: a signal's stop takes seconds, not minutes."""


class _WorkerProcess(multiprocessing.context.SpawnProcess):
    """A spawned worker that never receives SIGINT (it starts with it blocked): Ctrl-C, which reaches the whole
    process group, is the main process's to answer (see evabench.harness.signals)."""

    def start(self) -> None:
        with sigint_ignored_by_children():
            super().start()


class _WorkerContext(multiprocessing.context.SpawnContext):
    Process = _WorkerProcess


class _Lane(Seat):
    """One worker process: a pool of one, so that each job goes to the worker chosen for it. Its process starts
    at once and loads the policy (`started` says whether it did)."""

    def __init__(self, config: WorkerConfig, workers: int, builds_before: int = 0):
        super().__init__(builds_before)
        self.pool = ProcessPoolExecutor(
            max_workers=1,
            mp_context=_WorkerContext(),
            initializer=_init_worker,
            initargs=(config, workers),
        )
        self.started = self.pool.submit(_started)
        self.process = next(iter(self.pool._processes.values()))
        self.future: Future | None = None

    def dead(self) -> bool:
        """Whether its process has ended. Read from the process's sentinel, not its exit code: the pool's own
        thread reaps a dead worker too, and whichever of two waitpid calls loses sees no exit code yet."""
        return self.process.exitcode is not None or bool(multiprocessing.connection.wait([self.process.sentinel], 0))

    def loaded(self) -> bool:
        """Whether its policy loaded (a process that died before saying so did not)."""
        return self.started.done() and self.started.exception() is None and self.started.result() is None

    def death(self) -> str:
        """How its process ended, e.g. 'worker process 123 died (SIGKILL)'."""
        self.process.join(timeout=5.0)  # dead already: reaped at once, by this thread or by the pool's
        deadline = time.monotonic() + 5.0
        while (code := self.process.exitcode) is None and time.monotonic() < deadline:
            time.sleep(0.01)  # the pool's thread reaped it and is about to record its status
        if code is None:
            how = "died"
        elif code < 0:
            try:
                how = f"died ({signal.Signals(-code).name})"
            except ValueError:
                how = f"died (signal {-code})"
        else:
            how = f"exited (status {code})"
        return f"worker process {self.process.pid} {how}"


class ProcessExecutor(Dispatch):
    def __init__(self, config: WorkerConfig, workers: int):
        self.config, self.workers = config, workers
        super().__init__([_Lane(config, workers) for _ in range(workers)])
        with loading_notice(config):
            wait([lane.started for lane in self.seats])
        for lane in self.seats:
            try:
                failure = lane.started.result()
            except BrokenProcessPool:
                failure = f"{lane.death()} while loading the policy"
            if failure:
                self._stop(CLOSE_TIMEOUT)
                raise UserError(failure)

    def next_completed(self) -> tuple[Job, Any]:
        while not self.done:
            for lane in list(self.seats):
                if lane.future is None and lane.dead():  # died between jobs: replaced before it gets one
                    self._replace(lane, None)
            for lane, job in hand_out(self.seats, self.queue):
                try:
                    lane.future = lane.pool.submit(_run, job)
                except BrokenProcessPool:  # died a moment ago, between jobs: the job never reached it
                    lane.job = None
                    self.queue.put_first(job)
                    self._replace(lane, None)
                    continue
                self.began(job)
            running = {lane.future: lane for lane in self.seats if lane.future is not None}
            if not running:
                continue
            finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for future in finished:
                lane = running[future]
                job, lane.job, lane.future = lane.job, None, None
                try:
                    result, lane.state = future.result()
                except BrokenProcessPool:
                    self._replace(lane, job)
                except WorkerNotStarted as exc:  # a fresh worker whose policy no longer loads
                    raise UserError(str(exc)) from None
                else:
                    self.done.append((job, result))
        return self.done.popleft()

    def _replace(self, lane: _Lane, job: Job | None) -> None:
        """A worker died: a fresh one takes its place, its job (if any) runs once more (or is an error), and
        stderr says so in one line."""
        death = lane.death()
        lane.pool.shutdown(wait=False, cancel_futures=True)
        if not lane.loaded():  # a fresh worker, after one died: not a job's fault, and not one to retry forever
            self.seats.remove(lane)
            raise UserError(
                f"{death} while loading the policy; the episodes recorded so far are intact, continue with --resume"
            )
        self.replace(lane, _Lane(self.config, self.workers, lane.builds))
        if job is None:
            what = "between jobs; a fresh one takes its place"
        elif self.lost(job, "its worker process"):
            what = f"running {job.key}; a fresh one takes its place and runs it again"
        else:
            what = f"running {job.key}, the second to die on it; a fresh one takes its place, {job.key} is an error"
        print(f"warning: {death} {what}", file=sys.stderr, flush=True)

    def close(self, interrupted: bool = False) -> None:
        """Each idle worker closes its scenes and policy, then all stop. `interrupted`: a signal stops the run,
        so the busy ones are stopped at once (their episodes are not recorded: a resume runs them) and the idle
        ones get seconds to close."""
        for lane in self.seats:
            if lane.future is None and lane.dead() and not interrupted:
                print(f"warning: {lane.death()} between jobs, after its last; nothing to run again",
                      file=sys.stderr, flush=True)  # fmt: skip
        self._stop(INTERRUPTED_CLOSE_TIMEOUT if interrupted else CLOSE_TIMEOUT, interrupted)

    def _stop(self, timeout: float, interrupted: bool = False) -> None:
        closing = []
        for lane in self.seats:
            if lane.future is None and not lane.dead():
                with contextlib.suppress(RuntimeError):  # its process died (BrokenProcessPool): nothing to close
                    closing.append(lane.pool.submit(_close_worker))
        # a worker that fails to close is reported by it, then shut down
        wait(closing, timeout=timeout)
        for lane in self.seats:
            if interrupted:
                for process in list((getattr(lane.pool, "_processes", None) or {}).values()):
                    _kill(process)
            lane.pool.shutdown(wait=True, cancel_futures=True)


def _kill(process) -> None:
    """Stop a worker process now (it may have ended already)."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        process.kill()
