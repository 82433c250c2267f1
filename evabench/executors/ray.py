"""Episodes on a Ray cluster: one actor per worker, each holding the policy and its scenes.

`pip install '.[ray]'`. Without --ray-address a local cluster is started for
the run and stopped after it. An actor that dies is replaced and its episode
run once more; an episode that kills two actors is recorded as an error.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from evabench.errors import UserError
from evabench.executors.local import MAX_ATTEMPTS
from evabench.work import EpisodeJob, Outcome, Worker, WorkerConfig, share_the_cpus


class _ActorWorker:
    def __init__(self, config: WorkerConfig, workers_here: int):
        share_the_cpus(workers_here)
        self.worker = Worker(config)

    def run(self, job: EpisodeJob) -> Outcome:
        return self.worker.run(job)


class RayExecutor:
    def __init__(self, config: WorkerConfig, workers: int, address: str | None = None):
        try:
            import ray
        except ImportError:
            raise UserError("the ray executor needs Ray: pip install '.[ray]'") from None
        self.ray = ray
        self.owns_cluster = not ray.is_initialized() and address is None
        if not ray.is_initialized():
            options = {"address": address} if address else {"num_cpus": workers}
            ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False, **options)
        self.config = config
        self.actor_class = ray.remote(num_cpus=1, max_restarts=0)(_ActorWorker)
        self.workers_here = workers if self.owns_cluster else 1  # on a cluster of its own, all on this machine
        self.idle = deque(self.actor_class.remote(config, self.workers_here) for _ in range(workers))
        self.queue: deque[EpisodeJob] = deque()
        self.running: dict = {}
        self.attempts: dict[str, int] = {}
        self.done: deque[tuple[EpisodeJob, Outcome]] = deque()
        self.replaced = 0

    def submit(self, job: EpisodeJob) -> None:
        self.queue.append(job)
        self._dispatch()

    def _dispatch(self) -> None:
        while self.idle and self.queue:
            actor, job = self.idle.popleft(), self.queue.popleft()
            self.attempts[job.key] = self.attempts.get(job.key, 0) + 1
            self.running[actor.run.remote(job)] = (job, actor)

    def pending(self) -> int:
        return len(self.queue) + len(self.running) + len(self.done)

    def next_completed(self) -> tuple[EpisodeJob, Outcome]:
        ray = self.ray
        while not self.done:
            (ref,), _ = ray.wait(list(self.running), num_returns=1)
            job, actor = self.running.pop(ref)
            try:
                self.done.append((job, ray.get(ref)))
                self.idle.append(actor)
            except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError):
                self.replaced += 1
                self.idle.append(self.actor_class.remote(self.config, self.workers_here))
                if self.attempts[job.key] >= MAX_ATTEMPTS:
                    message = f"episode failed: its Ray worker died {MAX_ATTEMPTS} times"
                    self.done.append((job, Outcome(False, 0, message, np.zeros((0, 7)), np.zeros((0, 3)))))
                else:
                    self.queue.appendleft(job)
            self._dispatch()
        return self.done.popleft()

    def close(self) -> None:
        for actor in list(self.idle) + [a for _, a in self.running.values()]:
            self.ray.kill(actor)
        if self.owns_cluster:
            self.ray.shutdown()
