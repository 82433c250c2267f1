"""Jobs go to the worker that holds their task's scene: few scene builds, and the same episodes."""

from dataclasses import dataclass

import pytest

from evabench.harness import records as rec
from evabench.harness.executors import InlineExecutor, ProcessExecutor
from evabench.harness.executors.routing import Seat, TaskQueue, hand_out
from evabench.harness.run import Campaign
from evabench.harness.work import WorkerConfig, WorkerState
from evabench.spec import load_spec
from tests.helpers import GOOD, REPO

TASKS = REPO / "tests" / "specs" / "tasks.yaml"  # three tasks


@dataclass(frozen=True)
class Job:
    key: str
    suite: str = "s"
    task: int = 0


def queue_of(*tasks: int) -> TaskQueue:
    queue = TaskQueue()
    for i, task in enumerate(tasks):
        queue.put(Job(f"j{i}", task=task))
    return queue


def test_a_worker_gets_the_oldest_job_of_a_task_it_holds():
    queue = queue_of(0, 1, 2, 1)
    assert queue.take(holds={("s", 1), ("s", 2)}).key == "j1"
    assert queue.take(holds={("s", 2)}).key == "j2"
    assert [j.key for j in queue.jobs] == ["j0", "j3"]


def test_else_the_oldest_of_a_task_no_other_worker_holds_else_the_oldest():
    assert queue_of(0, 1, 2).take(holds=(), elsewhere={("s", 0), ("s", 1)}).key == "j2"
    assert queue_of(0, 1).take(holds={("s", 5)}, elsewhere={("s", 0), ("s", 1)}).key == "j0"
    queue = queue_of(0, 1)
    queue.put_first(Job("again", task=1))
    assert queue.take(holds=()).key == "again"


def test_idle_workers_share_out_the_tasks_and_a_busy_one_is_passed_over():
    busy, idle, fresh = Seat(), Seat(), Seat()
    busy.job = Job("running", task=0)
    idle.state = WorkerState(tasks=(("s", 2),), builds=1)
    queue = queue_of(0, 1, 2, 0)
    handed = [(seat, job.key) for seat, job in hand_out([busy, idle, fresh], queue)]
    # idle keeps its task 2; fresh takes task 1, which no one holds, not task 0, which busy will hold
    assert handed == [(idle, "j2"), (fresh, "j1")]
    assert fresh.holds() == {("s", 1)} and [j.key for j in queue.jobs] == ["j0", "j3"]


@dataclass(frozen=True)
class OtherJob:
    key: str
    suite: str = "s"
    task: int = 0


def test_take_more_takes_only_jobs_of_the_task_and_kind_asked_for():
    queue = TaskQueue()
    for job in (OtherJob("film", task=1), Job("a", task=1), Job("b", task=0), Job("c", task=1), Job("d", task=1)):
        queue.put(job)
    assert [j.key for j in queue.take_more(Job("x", task=1), 2, Job)] == ["a", "c"]
    assert [j.key for j in queue.jobs] == ["film", "b", "d"]


def episodes(executor) -> list[dict]:
    records = Campaign(load_spec(TASKS)).run(executor, lambda record: None)
    drop = (*rec.TIMING_FIELDS, "digest")
    return sorted(({k: v for k, v in r.items() if k not in drop} for r in records), key=lambda r: r["key"])


@pytest.fixture(scope="module")
def inline():
    """The tasks spec's episodes on one worker that keeps two scenes; and the scenes it built."""
    executor = InlineExecutor(WorkerConfig(spec_path=TASKS, submission_path=GOOD, scene_cache=2))
    try:
        return episodes(executor), executor.builds()
    finally:
        executor.close()


@pytest.mark.slow
def test_one_worker_builds_each_scene_once_a_phase(inline):
    # Three tasks, two scenes kept. The clean phase builds all three; the variation phase runs the
    # two tasks held to their end before building the third again. Handed out in the order they
    # were submitted, the interleaved searches would build a scene for nearly every episode (15).
    assert inline[1] == [3 + 1]


@pytest.mark.slow
def test_two_workers_build_few_scenes_and_give_the_same_episodes(inline):
    executor = ProcessExecutor(WorkerConfig(spec_path=TASKS, submission_path=GOOD, scene_cache=2), 2)
    try:
        records = episodes(executor)
        builds = executor.builds()
    finally:
        executor.close()
    assert records == inline[0]
    # Each worker keeps to its own tasks and builds another's only when its own have nothing waiting:
    # 4 or 5 scenes here (at most 6 in a simulation of 300 different timings). Handed out in submission
    # order, the 30 episodes would build about 30.
    assert 3 <= sum(builds) <= 8, builds
