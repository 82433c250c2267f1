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

from evabench import records as rec
from evabench.errors import UserError
from evabench.policy import OLD_ACT_BATCH, TaskContext, act_batch_takes_tasks, as_action_chunk
from evabench.scene import EpisodeStart, LiberoScene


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
) -> EpisodeResult:
    """Run one episode of `policy` in `scene`; never raises for a fault of the policy's.

    `observer(scene, step)` is called after the reset (step 0) and after every step, e.g. to film it.
    """
    began = time.perf_counter()
    interface = policy.interface
    start = scene.reset(init_index, variation, params)
    scene.settle(wait_steps)
    actions: list[np.ndarray] = []
    eef = [scene.proprio()["eef_pos"]]
    states = [scene.state_digest()]
    seen: list[str] = []
    seen_at: list[int] = []
    error: str | None = None
    success = False
    calls, act_seconds = 0, 0.0
    queue: list[np.ndarray] = []
    if observer:
        observer(scene, 0)
    try:
        call_with_timeout(lambda: policy.reset(task), call_timeout)
    except Exception as exc:
        error = describe(exc)
    while error is None and len(actions) < max_steps:
        if not queue:
            observation = scene.observe(privileged=interface.privileged)
            seen.append(rec.observation_digest(observation))
            seen_at.append(len(actions))
            t0 = time.perf_counter()
            try:
                chunk = as_action_chunk(call_with_timeout(lambda obs=observation: policy.act(obs), call_timeout))
            except ValueError as exc:
                error = f"policy returned a bad action: {exc}"
                break
            except Exception as exc:
                error = describe(exc)
                break
            finally:
                calls += 1
                act_seconds += time.perf_counter() - t0
            queue = list(chunk[: interface.execute_steps or len(chunk)])
        action = queue.pop(0)
        scene.step(action)
        actions.append(action)
        eef.append(scene.proprio()["eef_pos"])
        states.append(scene.state_digest())
        if observer:
            observer(scene, len(actions))
        if scene.success():
            success = True
            break
    return EpisodeResult(
        start=start,
        success=success,
        steps=len(actions),
        actions=np.array(actions, dtype=np.float64).reshape(-1, 7),
        eef=np.array(eef),
        error=error,
        wall_seconds=time.perf_counter() - began,
        act_calls=calls,
        act_seconds=act_seconds,
        states=states,
        observations=seen,
        observation_steps=seen_at,
    )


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
    for each before the first call. Every step follows `run_episode` exactly, so a policy that keeps
    each episode's state by its slot, and whose `act_batch` agrees with `act`, gives the same results.
    A failing batched call ends every episode it was serving as an error. Raises UserError for a policy
    whose act_batch takes no tasks (it would act with one episode's state in all).
    """
    if not act_batch_takes_tasks(policy):
        raise UserError(OLD_ACT_BATCH)
    began = time.perf_counter()
    interface = policy.interface
    states = []
    waits = wait_steps or [0] * len(scenes)
    for slot, (scene, (task, init, variation, params), wait) in enumerate(zip(scenes, episodes, waits, strict=True)):
        start = scene.reset(init, variation, params)
        scene.settle(wait)
        task = dataclasses.replace(task, slot=slot)
        states.append({"scene": scene, "task": task, "start": start, "actions": [], "eef": [scene.proprio()["eef_pos"]],
                       "states": [scene.state_digest()], "seen": [], "seen_at": [], "queue": [], "error": None,
                       "success": False, "done": False})  # fmt: skip
        try:
            call_with_timeout(lambda t=task: policy.reset(t), call_timeout)
        except Exception as exc:
            states[-1].update(error=describe(exc), done=True)
    calls, act_seconds = 0, 0.0
    for state, limit in zip(states, max_steps, strict=True):
        state["limit"] = limit
        if limit == 0:
            state["done"] = True
    while True:
        active = [s for s in states if not s["done"]]
        if not active:
            break
        asking = [s for s in active if not s["queue"]]
        if asking:
            observations = [s["scene"].observe(privileged=interface.privileged) for s in asking]
            for s, observation in zip(asking, observations, strict=True):
                s["seen"].append(rec.observation_digest(observation))
                s["seen_at"].append(len(s["actions"]))
            tasks = [s["task"] for s in asking]
            t0 = time.perf_counter()
            try:
                replies = call_with_timeout(lambda obs=observations, ts=tasks: policy.act_batch(obs, ts), call_timeout)
                if len(replies) != len(asking):
                    raise ValueError(f"act_batch returned {len(replies)} actions for {len(asking)} observations")
                chunks = [as_action_chunk(r) for r in replies]
            except ValueError as exc:
                for s in asking:
                    s.update(error=f"policy returned a bad action: {exc}", done=True)
                chunks = []
            except Exception as exc:
                for s in asking:
                    s.update(error=describe(exc), done=True)
                chunks = []
            finally:
                calls += 1
                act_seconds += time.perf_counter() - t0
            for s, chunk in zip(asking, chunks, strict=False):
                s["queue"] = list(chunk[: interface.execute_steps or len(chunk)])
        for s in active:
            if s["done"]:
                continue
            action = s["queue"].pop(0)
            s["scene"].step(action)
            s["actions"].append(action)
            s["eef"].append(s["scene"].proprio()["eef_pos"])
            s["states"].append(s["scene"].state_digest())
            if s["scene"].success():
                s.update(success=True, done=True)
            elif len(s["actions"]) >= s["limit"]:
                s["done"] = True
    wall = time.perf_counter() - began
    return [
        EpisodeResult(
            start=s["start"],
            success=s["success"],
            steps=len(s["actions"]),
            actions=np.array(s["actions"], dtype=np.float64).reshape(-1, 7),
            eef=np.array(s["eef"]),
            error=s["error"],
            wall_seconds=wall / len(states),
            act_calls=calls,
            act_seconds=act_seconds / len(states),
            states=s["states"],
            observations=s["seen"],
            observation_steps=s["seen_at"],
        )  # fmt: skip
        for s in states
    ]
