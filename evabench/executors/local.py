"""Local executors: inline (one worker, this process) and a pool of spawned worker processes.

A worker process that dies (killed, out of memory, a crash in native code) is
replaced and each of its unfinished episodes is run once more; an episode that
kills its worker twice is recorded as an error.
"""

from __future__ import annotations

import multiprocessing
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

import numpy as np

from evabench.work import EpisodeJob, Outcome, Worker, WorkerConfig, share_the_cpus

MAX_ATTEMPTS = 2


class InlineExecutor:
    def __init__(self, config: WorkerConfig):
        self.worker = Worker(config)
        self.queue: deque[EpisodeJob] = deque()

    def submit(self, job: EpisodeJob) -> None:
        self.queue.append(job)

    def pending(self) -> int:
        return len(self.queue)

    def next_completed(self) -> tuple[EpisodeJob, Outcome]:
        job = self.queue.popleft()
        return job, self.worker.run(job)

    def close(self) -> None:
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
        self.done: deque[tuple[EpisodeJob, Outcome]] = deque()

    def pending(self) -> int:
        return len(self.queue) + len(self.done)

    def next_completed(self) -> tuple[EpisodeJob, Outcome]:
        if not self.done:
            first = self.queue.popleft()
            batch = [first]
            while self.queue and len(batch) < self.max_batch and (self.queue[0].suite, self.queue[0].task) == (
                first.suite, first.task
            ):  # fmt: skip
                batch.append(self.queue.popleft())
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


def _run(job: EpisodeJob) -> Outcome:
    return _WORKER.run(job)


class ProcessExecutor:
    def __init__(self, config: WorkerConfig, workers: int):
        self.config, self.workers = config, workers
        self.futures: dict[Future, EpisodeJob] = {}
        self.attempts: dict[str, int] = {}
        self.done: deque[tuple[EpisodeJob, Outcome]] = deque()
        self.replaced = 0
        self._start()

    def _start(self) -> None:
        self.pool = ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_worker,
            initargs=(self.config, self.workers),
        )

    def submit(self, job: EpisodeJob) -> None:
        self.attempts[job.key] = self.attempts.get(job.key, 0) + 1
        self.futures[self.pool.submit(_run, job)] = job

    def pending(self) -> int:
        return len(self.futures) + len(self.done)

    def next_completed(self) -> tuple[EpisodeJob, Outcome]:
        while not self.done:
            finished, _ = wait(list(self.futures), return_when=FIRST_COMPLETED)
            broken = []
            for future in finished:
                job = self.futures.pop(future)
                try:
                    self.done.append((job, future.result()))
                except BrokenProcessPool:
                    broken.append(job)
            if broken:
                self._recover(broken)
        return self.done.popleft()

    def _recover(self, broken: list[EpisodeJob]) -> None:
        """A worker died: every unfinished episode of the pool goes to a fresh pool."""
        unfinished = broken + list(self.futures.values())
        self.futures.clear()
        self.pool.shutdown(wait=False, cancel_futures=True)
        self.replaced += 1
        self._start()
        for job in unfinished:
            if self.attempts[job.key] >= MAX_ATTEMPTS:
                message = f"episode failed: its worker process died {MAX_ATTEMPTS} times"
                self.done.append((job, Outcome(False, 0, message, np.zeros((0, 7)), np.zeros((0, 3)))))
            else:
                self.submit(job)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)
