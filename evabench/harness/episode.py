"""One episode: reset the scene, then act and step until success or the step limit.

A policy that raises, returns a wrong shape, NaN or infinity, or takes longer
than the per-call timeout ends its episode as an error, with the message
recorded; the caller goes on. An errored episode counts as a failure.
"""

from __future__ import annotations

import dataclasses
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from evabench.errors import UserError
from evabench.harness import records as rec
from evabench.policy import OLD_ACT_BATCH, TaskContext, act_batch_takes_tasks, as_action_chunk
from evabench.sim.scene import EpisodeStart, LiberoScene


class PolicyTimeout(Exception):
    pass


@dataclass
class EpisodeResult:
    start: EpisodeStart
    success: bool
    steps: int
    actions: np.ndarray
    """(steps, 7): the actions executed."""
    eef: np.ndarray
    """(steps + 1, 3): end-effector positions from the first observation on."""
    error: str | None
    wall_seconds: float
    act_calls: int
    act_seconds: float
    """Total time spent inside the policy's act()."""
    states: list[str] = field(default_factory=list)
    """(steps + 1): digests of the simulator state after the reset and settling, then after every step."""
    observations: list[str] = field(default_factory=list)
    """One digest per act call: of the observation handed to the policy (records.observation_digest)."""
    observation_steps: list[int] = field(default_factory=list)
    """The step (actions executed so far) of each act call."""


def call_with_timeout(fn: Callable[[], Any], seconds: float | None) -> Any:
    """fn(), or PolicyTimeout after `seconds` (SIGALRM in the main thread, a watcher thread elsewhere)."""
    if not seconds:
        return fn()
    if threading.current_thread() is threading.main_thread():

        def expire(signum, frame):
            raise PolicyTimeout(f"no answer within {seconds:g} s")

        previous = signal.signal(signal.SIGALRM, expire)
        signal.setitimer(signal.ITIMER_REAL, seconds)
        try:
            return fn()
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)
    box: dict[str, Any] = {}

    def target():
        try:
            box["value"] = fn()
        except BaseException as exc:  # handed to the caller below
            box["error"] = exc

    worker = threading.Thread(target=target, daemon=True)
    worker.start()
    worker.join(seconds)
    if worker.is_alive():
        raise PolicyTimeout(f"no answer within {seconds:g} s")
    if "error" in box:
        raise box["error"]
    return box["value"]


def describe(exc: BaseException) -> str:
    if isinstance(exc, PolicyTimeout):
        return f"policy timed out: {exc}"
    return f"policy raised {type(exc).__name__}: {exc}"


@dataclass
class _Running:
    """One episode in progress: what it did so far, and the one way a step is taken, alone or batched."""

    scene: LiberoScene
    task: TaskContext
    start: EpisodeStart
    max_steps: int
    execute_steps: int | None
    privileged: bool
    draws: bool
    """Whether the policy observes a camera (the oracle in a policy's scene does not: nothing is drawn)."""
    draw_every: int = 1
    """Draw the cameras only for the observations at every n-th step (a demonstration that keeps those steps
    alone: its privileged expert needs no image in between)."""
    actions: list[np.ndarray] = field(default_factory=list)
    eef: list[np.ndarray] = field(default_factory=list)
    states: list[str] = field(default_factory=list)
    seen: list[str] = field(default_factory=list)
    seen_at: list[int] = field(default_factory=list)
    queue: list[np.ndarray] = field(default_factory=list)
    error: str | None = None
    success: bool = False

    @classmethod
    def begin(cls, scene, policy, task, init_index, variation, params, max_steps, wait_steps,
              draw_every: int = 1) -> _Running:  # fmt: skip
        """Reset the scene to the episode's start and let it settle (the policy is not reset here)."""
        start = scene.reset(init_index, variation, params)
        scene.settle(wait_steps)
        interface = policy.interface
        episode = cls(scene, task, start, max_steps, interface.execute_steps, interface.privileged,
                      bool(interface.cameras), draw_every)  # fmt: skip
        episode.eef.append(scene.proprio()["eef_pos"])
        episode.states.append(scene.state_digest())
        return episode

    @property
    def done(self) -> bool:
        return self.error is not None or self.success or len(self.actions) >= self.max_steps

    @property
    def asking(self) -> bool:
        """Whether the next step needs the policy's answer (its last chunk is spent)."""
        return not self.done and not self.queue

    def observe(self):
        """The observation handed to the policy now, its digest noted."""
        drawn = self.draws and len(self.actions) % self.draw_every == 0
        observation = self.scene.observe(privileged=self.privileged, images=drawn)
        self.seen.append(rec.observation_digest(observation))
        self.seen_at.append(len(self.actions))
        return observation

    def answer(self, reply: Any) -> None:
        """The policy's reply to the last observation: the part of the chunk that will be executed."""
        chunk = as_action_chunk(reply)
        self.queue = list(chunk[: self.execute_steps or len(chunk)])

    def step(self, observer: Callable[[LiberoScene, int], None] | None = None) -> None:
        action = self.queue.pop(0)
        self.scene.step(action)
        self.actions.append(action)
        self.eef.append(self.scene.proprio()["eef_pos"])
        self.states.append(self.scene.state_digest())
        if observer:
            observer(self.scene, len(self.actions))
        if self.scene.success():
            self.success = True

    def result(self, wall_seconds: float, act_calls: int, act_seconds: float) -> EpisodeResult:
        return EpisodeResult(
            start=self.start,
            success=self.success,
            steps=len(self.actions),
            actions=np.array(self.actions, dtype=np.float64).reshape(-1, 7),
            eef=np.array(self.eef),
            error=self.error,
            wall_seconds=wall_seconds,
            act_calls=act_calls,
            act_seconds=act_seconds,
            states=self.states,
            observations=self.seen,
            observation_steps=self.seen_at,
        )


def run_episode(
    scene: LiberoScene,
    policy: Any,
    task: TaskContext,
    init_index: int,
    variation: str | None = None,
    params: Sequence[float] | None = None,
    *,
    max_steps: int,
    call_timeout: float | None = None,
    observer: Callable[[LiberoScene, int], None] | None = None,
    wait_steps: int = 0,
    draw_every: int = 1,
) -> EpisodeResult:
    """Run one episode of `policy` in `scene`; never raises for a fault of the policy's.

    `observer(scene, step)` is called after the reset (step 0) and after every step, e.g. to film it. With
    `draw_every` n, the policy's observations carry images only at steps 0, n, 2n, ... (see _Running.draw_every).
    """
    began = time.perf_counter()
    episode = _Running.begin(scene, policy, task, init_index, variation, params, max_steps, wait_steps, draw_every)
    calls, act_seconds = 0, 0.0
    if observer:
        observer(scene, 0)
    try:
        call_with_timeout(lambda: policy.reset(task), call_timeout)
    except Exception as exc:
        episode.error = describe(exc)
    while not episode.done:
        if episode.asking:
            observation = episode.observe()
            t0 = time.perf_counter()
            try:
                episode.answer(call_with_timeout(lambda obs=observation: policy.act(obs), call_timeout))
            except ValueError as exc:
                episode.error = f"policy returned a bad action: {exc}"
                break
            except Exception as exc:
                episode.error = describe(exc)
                break
            finally:
                calls += 1
                act_seconds += time.perf_counter() - t0
        episode.step(observer)
    return episode.result(time.perf_counter() - began, calls, act_seconds)


def run_episodes_batched(
    scenes: Sequence[LiberoScene],
    policy: Any,
    episodes: Sequence[tuple[TaskContext, int, str | None, Sequence[float] | None]],
    *,
    max_steps: Sequence[int],
    call_timeout: float | None = None,
    wait_steps: Sequence[int] | None = None,
) -> list[EpisodeResult]:
    """Run several episodes in lockstep, one `act_batch(observations, tasks)` call per step for all that need an action.

    Each episode has its own scene, and its task the slot of its place in `episodes`; `reset` is called
    for each before the first call. Every step is `run_episode`'s (the same `_Running` steps both), so a
    policy that keeps each episode's state by its slot, and whose `act_batch` agrees with `act`, gives the
    same results. A failing batched call ends every episode it was serving as an error. Raises UserError
    for a policy whose act_batch takes no tasks (it would act with one episode's state in all).
    """
    if not act_batch_takes_tasks(policy):
        raise UserError(OLD_ACT_BATCH)
    began = time.perf_counter()
    running: list[_Running] = []
    waits = wait_steps or [0] * len(scenes)
    for slot, (scene, (task, init, variation, params), limit, wait) in enumerate(
        zip(scenes, episodes, max_steps, waits, strict=True)
    ):
        task = dataclasses.replace(task, slot=slot)
        episode = _Running.begin(scene, policy, task, init, variation, params, limit, wait)
        running.append(episode)
        try:
            call_with_timeout(lambda t=task: policy.reset(t), call_timeout)
        except Exception as exc:
            episode.error = describe(exc)
    calls, act_seconds = 0, 0.0
    while active := [e for e in running if not e.done]:
        asking = [e for e in active if e.asking]
        if asking:
            observations = [e.observe() for e in asking]
            tasks = [e.task for e in asking]
            t0 = time.perf_counter()
            try:
                replies = call_with_timeout(lambda obs=observations, ts=tasks: policy.act_batch(obs, ts), call_timeout)
                if len(replies) != len(asking):
                    raise ValueError(f"act_batch returned {len(replies)} actions for {len(asking)} observations")
                chunks = [as_action_chunk(r) for r in replies]
                for e, chunk in zip(asking, chunks, strict=True):
                    e.answer(chunk)
            except ValueError as exc:
                for e in asking:
                    e.error = f"policy returned a bad action: {exc}"
            except Exception as exc:
                for e in asking:
                    e.error = describe(exc)
            finally:
                calls += 1
                act_seconds += time.perf_counter() - t0
        for e in active:
            if not e.done:
                e.step()
    wall = time.perf_counter() - began
    return [e.result(wall / len(running), calls, act_seconds / len(running)) for e in running]
