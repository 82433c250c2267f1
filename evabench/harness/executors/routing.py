"""Which waiting job a free worker runs next: one of a task whose scene it holds, when there is one.

A scene costs seconds to build and hundreds of MiB to hold, and a worker keeps
only a few (work.SCENE_CACHE); jobs handed out in submission order would make
every worker build every task's scene again and again when a phase interleaves
many tasks. So each worker gets the oldest job of a task it holds; else the
oldest of a task no other worker holds or is working on; else the oldest.
Which worker runs a job never changes its result, only what it costs.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Collection, Iterator, Sequence
from typing import Any

from evabench.harness.work import Job, WorkerState

MAX_ATTEMPTS = 2
"""Runs of one episode before the deaths of its workers make it an error."""

Task = tuple[str, int]


def task_of(job: Job) -> Task:
    return (job.suite, job.task)


class TaskQueue:
    """Jobs waiting for a worker, oldest first."""

    def __init__(self):
        self.jobs: list[Job] = []

    def __len__(self) -> int:
        return len(self.jobs)

    def put(self, job: Job) -> None:
        self.jobs.append(job)

    def put_first(self, job: Job) -> None:
        """A job to run again (its worker died) goes before the others."""
        self.jobs.insert(0, job)

    def take(self, holds: Collection[Task], elsewhere: Collection[Task] = ()) -> Job:
        """The next job for a worker that holds the scenes of `holds`, while others hold or use `elsewhere`."""
        for wanted in (lambda t: t in holds, lambda t: t not in elsewhere):
            for i, job in enumerate(self.jobs):
                if wanted(task_of(job)):
                    return self.jobs.pop(i)
        return self.jobs.pop(0)

    def take_more(self, like: Job, limit: int, kind: type) -> list[Job]:
        """Up to `limit` more waiting jobs of `like`'s task and of type `kind`, oldest first."""
        taken = [job for job in self.jobs if task_of(job) == task_of(like) and isinstance(job, kind)][:limit]
        chosen = {id(job) for job in taken}
        self.jobs = [job for job in self.jobs if id(job) not in chosen]
        return taken


class Seat:
    """One worker as the executor sees it: the job it runs, what it held after its last, the scenes it built."""

    def __init__(self, builds_before: int = 0):
        self.job: Job | None = None
        self.state = WorkerState()
        self.builds_before = builds_before
        """Scenes built by the workers this one replaced."""

    @property
    def builds(self) -> int:
        return self.builds_before + self.state.builds

    def holds(self) -> set[Task]:
        """Tasks whose scenes the worker holds, or will once its job has begun."""
        return set(self.state.tasks) | ({task_of(self.job)} if self.job else set())


def hand_out(seats: Sequence[Seat], queue: TaskQueue) -> Iterator[tuple[Seat, Job]]:
    """Each idle seat and its next job, while jobs wait (the seat's `job` is set). Call it once every job
    of the moment is submitted: a job handed out early goes to whichever worker is idle, not the one that
    will be."""
    for seat in seats:
        if seat.job is None and queue:
            elsewhere = set().union(*(other.holds() for other in seats if other is not seat))
            seat.job = queue.take(seat.state.tasks, elsewhere)
            yield seat, seat.job


class Dispatch:
    """What an executor of worker seats keeps: the jobs waiting, each job's runs so far and the results not
    yet taken. Its `seats` are the workers it hands jobs to."""

    def __init__(self, seats: list):
        self.seats = seats
        self.queue = TaskQueue()
        self.attempts: dict[str, int] = {}
        self.done: deque[tuple[Job, Any]] = deque()

    def submit(self, job: Job) -> None:
        self.queue.put(job)

    def pending(self) -> int:
        return len(self.queue) + sum(seat.job is not None for seat in self.seats) + len(self.done)

    def began(self, job: Job) -> None:
        """`job` has reached a worker: one more run of it."""
        self.attempts[job.key] = self.attempts.get(job.key, 0) + 1

    def replace(self, seat: Seat, fresh: Seat) -> None:
        """A fresh worker takes the seat of one that died."""
        self.seats[self.seats.index(seat)] = fresh

    def lost(self, job: Job, its_worker: str) -> bool:
        """`job`'s worker died running it: it runs once more, first, or, its `MAX_ATTEMPTS`-th such death, is
        recorded as an error ("episode failed: {its_worker} died 2 times"). True when it runs again."""
        if self.attempts[job.key] >= MAX_ATTEMPTS:
            self.done.append((job, job.failed(f"episode failed: {its_worker} died {MAX_ATTEMPTS} times")))
            return False
        self.queue.put_first(job)
        return True

    def builds(self) -> list[int]:
        """Scenes each worker has built (with those of the workers it replaced)."""
        return [seat.builds for seat in self.seats]
