"""The unit of work: one episode, described completely enough to run anywhere.

A worker holds the policy (loaded once) and one LIBERO scene per task, and
turns an `EpisodeJob` into an `Outcome`. Executors (in-process, worker
processes, Ray) only move jobs and their results around: any `Job`, an episode
or another task's work that a worker's scenes do (frames.FilmJob).
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import threading
import time
import traceback
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from evabench.harness.episode import run_episode
from evabench.policy import task_context

#: Scenes a worker keeps (one per task); the least recently used goes first.
SCENE_CACHE = 4


@dataclass(frozen=True)
class EpisodeJob:
    key: str
    """Unique, sortable identity, e.g. 'optimized/libero_spatial/00/patch/g003/c02'."""
    suite: str
    task: int
    init: int
    variation: str | None
    phase: str
    index: int
    seed: int
    max_steps: int
    wait_steps: int = 0
    """Hold steps before the policy's first observation (not counted in steps)."""
    generation: int | None = None
    candidate: int | None = None
    z: tuple[float, ...] | None = None
    """Normalized parameters in [-1, 1]^d."""
    params: tuple[float, ...] | None = None
    """The same in physical units."""
    arm: str | None = None
    """The ablation arm whose search this episode is part of (None: the spec's own search, or no search)."""
    oracle: bool = False
    """Whether the worker runs the spec's oracle at this configuration after the episode, where it fails
    (protocol.feasibility; evabench.harness.feasible)."""

    def run_on(self, worker: Worker) -> Outcome:
        return worker.run(self)

    def failed(self, message: str, wall_seconds: float = 0.0) -> Outcome:
        """The outcome of this episode when it could not run: an error, no steps."""
        return Outcome(False, 0, message, np.zeros((0, 7)), np.zeros((0, 3)), wall_seconds=wall_seconds)


DIED_WITH_ITS_WORKERS = re.compile(r"episode failed: its (?:worker process|Ray worker) died \d+ times")
"""The error of an episode that killed each worker that ran it (evabench.harness.executors)."""


def all_died_with_their_workers(records: list[dict[str, Any]]) -> bool:
    """Whether every episode is one that no worker could run (each that tried died): a result of nothing."""
    return bool(records) and all(
        isinstance(r.get("error"), str) and DIED_WITH_ITS_WORKERS.fullmatch(r["error"]) for r in records
    )


def job_from(record: dict[str, Any], spec) -> EpisodeJob:
    """The job that runs a recorded episode again."""
    from evabench.variations import make_variation

    params = None
    if record["params"] is not None:
        names = make_variation(spec.variations[record["variation"]]).space.names
        params = tuple(record["params"][n] for n in names)
    z = tuple(record["params_normalized"]) if record["params_normalized"] is not None else None
    return EpisodeJob(
        key=record["key"], suite=record["suite"], task=record["task"], init=record["init"],
        variation=record["variation"], phase=record["phase"], index=record["index"], seed=record["seed"],
        max_steps=record["max_steps"], wait_steps=record["wait_steps"], generation=record["generation"],
        candidate=record["candidate"], z=z, params=params, arm=record.get("arm"),
    )  # fmt: skip


@dataclass
class Outcome:
    success: bool
    steps: int
    error: str | None
    actions: np.ndarray
    eef: np.ndarray
    applied: dict[str, Any] = field(default_factory=dict)
    wall_seconds: float = 0.0
    act_seconds: float = 0.0
    states: list[str] = field(default_factory=list)
    """Digests of the simulator state after the reset, then after every step (EpisodeResult.states)."""
    observations: list[str] = field(default_factory=list)
    """A digest of each observation handed to the policy (EpisodeResult.observations)."""
    observation_steps: list[int] = field(default_factory=list)
    """The step of each act call (not recorded: where a re-run's inputs first differ)."""
    oracle: Outcome | None = None
    """The oracle's episode at the same configuration, where the job asked for it and the episode failed."""

    @classmethod
    def of(cls, result) -> Outcome:
        """The outcome of an episode.EpisodeResult."""
        return cls(result.success, result.steps, result.error, result.actions, result.eef, result.start.applied,
                   result.wall_seconds, result.act_seconds, result.states, result.observations,
                   result.observation_steps)  # fmt: skip


class Job(Protocol):
    """What executors run: work in one task's scene, with a unique key, that a worker turns into a result."""

    @property
    def key(self) -> str: ...
    @property
    def suite(self) -> str: ...
    @property
    def task(self) -> int: ...
    def run_on(self, worker: Worker) -> Any: ...
    def failed(self, message: str) -> Any:
        """The result to record when no worker could run it (each that tried died)."""


@dataclass(frozen=True)
class WorkerState:
    """What a worker holds after a job, for the executor routing the next: the tasks whose scenes it keeps
    (least recently used first) and how many scenes it has built."""

    tasks: tuple[tuple[str, int], ...] = ()
    builds: int = 0


def share_the_cpus(workers: int) -> None:
    """Give this worker process its share of the CPUs for drawing; call it before its first frame.

    Mesa's llvmpipe starts one rasteriser thread per CPU in every process that draws, so `workers`
    processes on as many CPUs run `workers` times too many threads. Each worker gets its share
    (LP_NUM_THREADS = CPUs // workers - 1 helper threads; 0 draws in the calling thread). Images are
    the same whatever the thread count (tests/test_render_threads.py). A value already set is kept.
    """
    if workers > 1 and "LP_NUM_THREADS" not in os.environ:
        os.environ["LP_NUM_THREADS"] = str(max(0, (os.cpu_count() or 1) // workers - 1))


@dataclass(frozen=True)
class WorkerConfig:
    spec_path: Path
    submission_path: Path
    scene_cache: int = SCENE_CACHE
    """Scenes a worker keeps."""


class Worker:
    def __init__(self, config: WorkerConfig):
        from evabench.spec import load_spec
        from evabench.submission import load_submission

        self.spec = load_spec(config.spec_path)
        self.submission = load_submission(config.submission_path)
        self.policy = self.submission.load_policy().policy
        self._oracle: Any = None
        """The spec's oracle (protocol.feasibility), loaded for the first job that asks for it."""
        if self.spec.render.pinned:  # the environment's pins came with the process; torch's are set here
            from evabench.numerics import pin_torch

            pin_torch()
        self.scenes: OrderedDict[tuple[str, int, int], Any] = OrderedDict()
        self.cache_size = config.scene_cache
        self.builds = 0
        """Scenes built so far (each costs seconds and the scene's memory)."""

    def scene(self, suite: str, task: int, copy: int = 0):
        """The worker's scene of a task (copy > 0: further instances, for batched episodes)."""
        from evabench.sim.scene import LiberoScene

        key = (suite, task, copy)
        if key in self.scenes:
            self.scenes.move_to_end(key)
            return self.scenes[key]
        if len(self.scenes) >= self.cache_size:
            _, old = self.scenes.popitem(last=False)
            old.close()
        scene = LiberoScene(
            suite,
            task,
            variations=self.spec.variations,
            cameras=self.policy.interface.cameras,
            drawing=self.spec.render.drawing,
            observed_at=self.spec.render.observed_at,
        )
        self.scenes[key] = scene
        self.builds += 1
        return scene

    def state(self) -> WorkerState:
        return WorkerState(tuple(dict.fromkeys((suite, task) for suite, task, _ in self.scenes)), self.builds)

    def run_batch(self, jobs: list[EpisodeJob]) -> list[Outcome]:
        """Episodes of one task in lockstep, with one act_batch call per step (each its own slot)."""
        from evabench.harness.episode import run_episodes_batched

        self.cache_size = max(self.cache_size, len(jobs))
        scenes = [self.scene(job.suite, job.task, i) for i, job in enumerate(jobs)]
        episodes = [(task_context(j.suite, j.task, j.seed, episode=j.key), j.init, j.variation, j.params) for j in jobs]
        results = run_episodes_batched(scenes, self.policy, episodes, max_steps=[j.max_steps for j in jobs],
                                       call_timeout=self.submission.call_timeout,
                                       wait_steps=[j.wait_steps for j in jobs])  # fmt: skip
        outcomes = [Outcome.of(r) for r in results]
        for job, outcome, copy in zip(jobs, outcomes, range(len(jobs)), strict=True):
            self._check_feasible(job, outcome, copy)
        return outcomes

    def run(self, job: EpisodeJob) -> Outcome:
        outcome = self.episode(self.policy, self.submission.call_timeout, job)
        self._check_feasible(job, outcome)
        return outcome

    def episode(self, policy: Any, call_timeout: float | None, job: EpisodeJob, copy: int = 0) -> Outcome:
        """`policy`'s episode at the job's configuration, in this worker's scene of its task: the policy's own,
        the oracle's after it (the same scene, reset the same way), or the oracle's alone, as `evabench
        feasibility` and verify run it."""
        began = time.perf_counter()
        try:
            scene = self.scene(job.suite, job.task, copy)
            result = run_episode(
                scene,
                policy,
                task_context(job.suite, job.task, job.seed, episode=job.key),
                job.init,
                job.variation,
                job.params,
                max_steps=job.max_steps,
                call_timeout=call_timeout,
                wait_steps=job.wait_steps,
            )
        except Exception as exc:  # a scene fault: recorded, the run goes on
            return job.failed(f"episode failed: {last_line(exc)}", time.perf_counter() - began)
        return Outcome.of(result)

    def run_oracle(self, job: EpisodeJob, copy: int = 0) -> Outcome:
        """The spec's oracle's episode at the job's configuration (evabench.harness.feasible)."""
        from evabench.harness.feasible import load_oracle

        if self._oracle is None:
            self._oracle = load_oracle(self.spec.protocol.feasibility.oracle)
        return self.episode(self._oracle, None, job, copy)

    def _check_feasible(self, job: EpisodeJob, outcome: Outcome, copy: int = 0) -> None:
        """Where the job asks for it and its episode failed after starting, the oracle's episode there."""
        from evabench.harness.feasible import started

        if job.oracle and not outcome.success and started(outcome):
            outcome.oracle = self.run_oracle(job, copy)

    def close(self) -> None:
        """Close the scenes, then the policy (its optional `close()`: connections, processes, memory)."""
        for scene in self.scenes.values():
            scene.close()
        self.scenes.clear()
        close_policy(self.policy, self.submission.name)


class WorkerNotStarted(Exception):
    """A job handed to a worker whose policy did not load: the run stops with the load's one line."""


def start_worker(config: WorkerConfig) -> tuple[Worker | None, str | None]:
    """A worker for a worker process or actor, or the one line that says why its policy did not start.

    The line is the one the main process prints for the same fault with one worker (the policy's load error),
    so a policy that cannot load stops a run the same way whatever the executor and worker count.
    """
    try:
        return Worker(config), None
    except Exception as exc:  # a policy that does not load: a PolicyLoadError, already one line
        from evabench.errors import UserError

        return None, str(exc) if isinstance(exc, UserError) else f"the worker could not start: {last_line(exc)}"
    except SystemExit as exc:  # a plugin module that calls sys.exit() on import
        return None, f"the worker could not start: the policy's code called sys.exit({exc.code!r})"


LOADING_NOTICE_AFTER = 10.0
"""Seconds a policy may take to load before the run says that it is loading."""


@contextlib.contextmanager
def loading_notice(config: WorkerConfig, stream=None):
    """Within the block the policy loads: past LOADING_NOTICE_AFTER seconds, 'loading policy NAME ...' once."""
    from evabench.submission import load_submission

    name = load_submission(config.submission_path).name
    stream = sys.stderr if stream is None else stream

    def say():
        print(f"loading policy '{name}' ...", file=stream, flush=True)

    timer = threading.Timer(LOADING_NOTICE_AFTER, say)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


POLICY_CLOSE_TIMEOUT = 30.0
"""Seconds a policy's close() may take before the worker goes on without it."""


def close_policy(policy: Any, name: str, timeout: float | None = None) -> None:
    """Call the policy's close(), if it has one; one that raises or hangs is reported, never raised: every
    episode is recorded by then."""
    close = getattr(policy, "close", None)
    if not callable(close):
        return
    timeout = POLICY_CLOSE_TIMEOUT if timeout is None else timeout
    failed: list[BaseException] = []

    def call():
        try:
            close()
        except Exception as exc:
            failed.append(exc)

    thread = threading.Thread(target=call, daemon=True, name=f"{name}.close")
    thread.start()
    thread.join(timeout)
    if thread.is_alive():
        print(f"warning: policy '{name}': close() did not return within {timeout:.0f} s", file=sys.stderr)
    elif failed:
        print(f"warning: policy '{name}': close() raised {last_line(failed[0])}", file=sys.stderr)


def last_line(exc: BaseException) -> str:
    """An exception as the last line of its traceback ('ValueError: ...')."""
    return traceback.format_exception_only(type(exc), exc)[-1].strip()
