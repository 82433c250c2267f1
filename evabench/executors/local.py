"""Local executors: inline (one worker, this process) and spawned worker processes.

Each worker is handed its jobs one at a time, by task (executors/routing.py),
so its scenes are rarely rebuilt. A worker process that dies (killed, out of
memory, a crash in native code) is replaced and its unfinished job is run once
more; a job that kills its worker twice is recorded as an error.
"""

from __future__ import annotations

import contextlib
import multiprocessing
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from evabench.executors.routing import Seat, TaskQueue, hand_out
from evabench.signals import sigint_ignored_by_children
from evabench.work import POLICY_CLOSE_TIMEOUT, EpisodeJob, Job, Worker, WorkerConfig, WorkerState, share_the_cpus

MAX_ATTEMPTS = 2


class InlineExecutor:
    def __init__(self, config: WorkerConfig):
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
        from evabench.errors import UserError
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


def _init_worker(config: WorkerConfig, workers: int) -> None:
    global _WORKER
    _exit_with_parent()
    share_the_cpus(workers)
    _WORKER = Worker(config)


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
    return job.run_on(_WORKER), _WORKER.state()


def _close_worker() -> None:
    _WORKER.close()


CLOSE_TIMEOUT = POLICY_CLOSE_TIMEOUT + 30.0
"""Seconds a worker process may take to close its scenes and policy before it is shut down regardless."""
INTERRUPTED_CLOSE_TIMEOUT = 5.0
"""The same when the run was interrupted: a signal's stop takes seconds, not minutes."""


class _WorkerProcess(multiprocessing.context.SpawnProcess):
    """A spawned worker that ignores SIGINT for life: Ctrl-C, which reaches the whole process group, is the
    main process's to answer (see evabench.signals)."""

    def start(self) -> None:
        with sigint_ignored_by_children():
            super().start()


class _WorkerContext(multiprocessing.context.SpawnContext):
    Process = _WorkerProcess


class _Lane(Seat):
    """One worker process: a pool of one, so that each job goes to the worker chosen for it."""

    def __init__(self, config: WorkerConfig, workers: int, builds_before: int = 0):
        super().__init__(builds_before)
        self.pool = ProcessPoolExecutor(
            max_workers=1,
            mp_context=_WorkerContext(),
            initializer=_init_worker,
            initargs=(config, workers),
        )
        self.future: Future | None = None


class ProcessExecutor:
    def __init__(self, config: WorkerConfig, workers: int):
        self.config, self.workers = config, workers
        self.lanes = [_Lane(config, workers) for _ in range(workers)]
        self.queue = TaskQueue()
        self.attempts: dict[str, int] = {}
        self.done: deque[tuple[Job, Any]] = deque()
        self.replaced = 0

    def submit(self, job: Job) -> None:
        self.queue.put(job)

    def pending(self) -> int:
        return len(self.queue) + sum(lane.job is not None for lane in self.lanes) + len(self.done)

    def next_completed(self) -> tuple[Job, Any]:
        while not self.done:
            for lane, job in hand_out(self.lanes, self.queue):
                self.attempts[job.key] = self.attempts.get(job.key, 0) + 1
                lane.future = lane.pool.submit(_run, job)
            running = {lane.future: lane for lane in self.lanes if lane.future is not None}
            finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for future in finished:
                lane = running[future]
                job, lane.job, lane.future = lane.job, None, None
                try:
                    result, lane.state = future.result()
                except BrokenProcessPool:
                    self._replace(lane, job)
                else:
                    self.done.append((job, result))
        return self.done.popleft()

    def _replace(self, lane: _Lane, job: Job) -> None:
        """A worker died: a fresh one takes its place, and its job runs once more (or is an error)."""
        lane.pool.shutdown(wait=False, cancel_futures=True)
        self.lanes[self.lanes.index(lane)] = _Lane(self.config, self.workers, lane.builds)
        self.replaced += 1
        if self.attempts[job.key] >= MAX_ATTEMPTS:
            self.done.append((job, job.failed(f"episode failed: its worker process died {MAX_ATTEMPTS} times")))
        else:
            self.queue.put_first(job)

    def builds(self) -> list[int]:
        """Scenes each worker has built (with those of the processes it replaced)."""
        return [lane.builds for lane in self.lanes]

    def close(self, interrupted: bool = False) -> None:
        """Each idle worker closes its scenes and policy, then all stop. `interrupted`: a signal stops the run,
        so the busy ones are stopped at once (their episodes are not recorded: a resume runs them) and the idle
        ones get seconds to close."""
        closing = []
        for lane in self.lanes:
            if lane.future is None:
                with contextlib.suppress(RuntimeError):  # its process died (BrokenProcessPool): nothing to close
                    closing.append(lane.pool.submit(_close_worker))
        # a worker that fails to close is reported by it, then shut down
        wait(closing, timeout=INTERRUPTED_CLOSE_TIMEOUT if interrupted else CLOSE_TIMEOUT)
        for lane in self.lanes:
            if interrupted:
                for process in list((getattr(lane.pool, "_processes", None) or {}).values()):
                    _kill(process)
            lane.pool.shutdown(wait=True, cancel_futures=True)


def _kill(process) -> None:
    """Stop a worker process now (it may have ended already)."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        process.kill()
