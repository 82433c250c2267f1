"""`evabench check-policy`: a conformance report for a policy plugin, on real LIBERO observations.

Like Gymnasium's env checker, for policies: it loads the submission, runs the
policy for a few steps in a real scene, as a benchmark run runs it (a chunk
executed as its interface says), and reports what it observes, the shape,
range and finiteness of its actions, the time per call, whether several
different episodes batched together act as each does alone, and whether the
same seed and observations give the same actions; then it closes the policy.
Anything that would break a benchmark run is a failure.

Each check is a public function a plugin author can call from their own tests
on a policy object (`check_interface`, `check_actions`, `check_batch`,
`check_determinism`), each returning a `Report`; `check_policy` composes them
for a submission:

    report = check_actions(MyPolicy(), steps=3)
    assert not report.failed, report.lines()
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from evabench.harness.episode import run_episode, run_episodes_batched
from evabench.harness.work import close_policy
from evabench.policy import OLD_ACT_BATCH, PolicyLoadError, act_batch_takes_tasks, as_action_chunk, task_context
from evabench.sim import suites
from evabench.sim.scene import LiberoScene
from evabench.submission import Submission

PASS, WARN, FAIL = "ok", "warn", "FAIL"
BATCH_STEPS = 6
"""Steps of the longer episodes of the batch check (the first runs half as many)."""
ROUNDING = 1e-4
"""Batched actions this close to the lone ones differ by rounding (a batched forward pass), not by state."""


@dataclass(frozen=True)
class Finding:
    status: str
    check: str
    detail: str


class Report:
    def __init__(self) -> None:
        self.findings: list[Finding] = []

    def add(self, status: str, check: str, detail: str) -> None:
        self.findings.append(Finding(status, check, detail))

    def extend(self, other: Report) -> None:
        self.findings += other.findings

    @property
    def failed(self) -> bool:
        return any(f.status == FAIL for f in self.findings)

    def lines(self) -> list[str]:
        width = max(len(f.check) for f in self.findings)
        return [f"  {f.status:4s}  {f.check:{width}s}  {f.detail}" for f in self.findings]


def check_interface(policy: Any) -> Report:
    """What the policy declares it observes and how its actions are executed (always passes: it says)."""
    report = Report()
    interface = policy.interface
    cams = ", ".join(f"{c.name} {c.height}x{c.width}" for c in interface.cameras) or "no camera"
    report.add(
        PASS,
        "observes",
        f"{cams}; proprio {'yes' if interface.proprio else 'no'}; privileged state "
        f"{'YES' if interface.privileged else 'no'}; chunks executed "
        f"{interface.execute_steps or 'whole'}; declared "
        f"{'deterministic' if interface.deterministic else 'stochastic'}",
    )
    return report


def check_actions(
    policy: Any, scene: LiberoScene | None = None, *, suite: str = "libero_spatial", task: int = 0, init: int = 0,
    steps: int = 5, timeout: float = 60.0,
) -> Report:  # fmt: skip
    """An episode of `steps` steps run as a benchmark run runs it (a chunk executed as the interface says):
    the actions' shape, finiteness and range, and the time per call. Builds the task's scene unless given one."""
    report = Report()
    with _scene(scene, suite, task, policy) as sc:
        rollout = _rollout(sc, policy, task_context(suite, task, seed=0), init, steps, timeout, report)
    if rollout is None:
        return report
    _report_actions(rollout.chunks, report)
    median = statistics.median(rollout.seconds)
    report.add(PASS, "time per call", f"median {median * 1e3:.1f} ms, max {max(rollout.seconds) * 1e3:.1f} ms")
    if max(rollout.seconds) > 0.5 * timeout:
        report.add(WARN, "timeout margin", f"a call took over half the {timeout:g} s timeout")
    return report


def check_batch(
    policy: Any, scene: LiberoScene | None = None, *, suite: str = "libero_spatial", task: int = 0, init: int = 0,
    steps: int = 5, timeout: float = 60.0,
) -> Report:  # fmt: skip
    """Different episodes batched together (act_batch) against each run alone: the same actions, or their
    states mix (see `_check_batch`)."""
    report = Report()
    with _scene(scene, suite, task, policy) as sc:
        _check_batch(policy, sc, suite, task, init, steps, timeout, report)
    return report


def check_determinism(
    policy: Any, scene: LiberoScene | None = None, *, suite: str = "libero_spatial", task: int = 0, init: int = 0,
    steps: int = 5, timeout: float = 60.0,
) -> Report:  # fmt: skip
    """Two episodes with the same seed and init state: the same actions, as a policy declared deterministic
    must give (verify compares its action hashes)."""
    report = Report()
    with _scene(scene, suite, task, policy) as sc:
        runs = [_rollout(sc, policy, task_context(suite, task, seed=0), init, steps, timeout, Report())
                for _ in range(2)]  # fmt: skip
    if None in runs:
        report.add(FAIL, "determinism", "an episode failed (see check_actions)")
        return report
    if np.array_equal(runs[0].actions, runs[1].actions):
        report.add(PASS, "determinism", "two episodes with the same seed gave identical actions")
    elif policy.interface.deterministic:
        report.add(FAIL, "determinism", "declared deterministic, but the same seed gave different actions")
    else:
        report.add(WARN, "determinism", "actions differ between runs (declared stochastic: verify compares outcomes)")
    return report


def check_policy(
    submission: Submission, *, suite: str = "libero_spatial", task: int = 0, steps: int = 5, init: int = 0
) -> Report:
    """Every check, in one scene: load, interface, actions, batch, determinism; the policy closed at the end."""
    report = Report()
    try:
        loaded = submission.load_policy()
    except PolicyLoadError as exc:
        report.add(FAIL, "load", str(exc))
        return report
    policy = loaded.policy
    report.add(PASS, "load", f"{loaded.entry} ({loaded.how})")
    options = {"suite": suite, "task": task, "init": init, "steps": steps, "timeout": submission.call_timeout}
    try:
        report.extend(check_interface(policy))
        with LiberoScene(suite, task, cameras=policy.interface.cameras) as scene:
            acted = check_actions(policy, scene, **options)
            report.extend(acted)
            if not acted.failed:
                report.extend(check_batch(policy, scene, **options))
                report.extend(check_determinism(policy, scene, **options))
    finally:
        close_policy(policy, submission.name)
    return report


class _scene:
    """The scene given, or the task's, built for the policy's cameras and closed afterwards."""

    def __init__(self, scene: LiberoScene | None, suite: str, task: int, policy: Any):
        self.given, self.built = scene, None
        self.args = (suite, task, policy.interface.cameras)

    def __enter__(self) -> LiberoScene:
        if self.given is not None:
            return self.given
        suite, task, cameras = self.args
        self.built = LiberoScene(suite, task, cameras=cameras)
        return self.built

    def __exit__(self, *exc: object) -> None:
        if self.built is not None:
            self.built.close()


@dataclass
class _Rollout:
    actions: np.ndarray
    """(steps, 7): the actions executed, as a run executes them."""
    chunks: list[np.ndarray]
    """What each act call returned, as (k, 7)."""
    seconds: list[float]


class _Recorder:
    """The policy, with what each call returned and how long it took noted; reset's failure told apart."""

    def __init__(self, policy: Any):
        self.policy, self.interface = policy, policy.interface
        self.chunks: list[np.ndarray] = []
        self.seconds: list[float] = []
        self.reset_failed = False

    def reset(self, task):
        try:
            self.policy.reset(task)
        except Exception:
            self.reset_failed = True
            raise

    def act(self, observation):
        t0 = time.perf_counter()
        try:
            raw = self.policy.act(observation)
        finally:
            self.seconds.append(time.perf_counter() - t0)
        self.chunks.append(as_action_chunk(raw))
        return raw


def _rollout(scene, policy, ctx, init, steps, timeout, report) -> _Rollout | None:
    """An episode of `steps` steps, as a run runs it (run_episode); None, with a FAIL, if the policy failed."""
    recorder = _Recorder(policy)
    result = run_episode(scene, recorder, ctx, init, max_steps=steps, call_timeout=timeout)
    if result.error is not None:
        if recorder.reset_failed:
            report.add(FAIL, "reset", result.error)
        elif result.error.startswith("policy returned a bad action: "):
            report.add(FAIL, "action", result.error.removeprefix("policy returned a bad action: "))
        else:
            report.add(FAIL, "act", result.error)
        return None
    return _Rollout(result.actions, recorder.chunks, recorder.seconds)


def _report_actions(actions: list[np.ndarray], report: Report) -> None:
    lengths = sorted({len(a) for a in actions})
    shape = "(7,)" if lengths == [1] else f"chunks of {', '.join(map(str, lengths))} x 7"
    report.add(PASS, "action shape", shape)
    report.add(PASS, "finite", "no NaN or infinity")
    stacked = np.concatenate(actions)
    low, high = stacked.min(axis=0), stacked.max(axis=0)
    if (low < -1).any() or (high > 1).any():
        report.add(
            WARN, "range", f"values outside [-1, 1] (robosuite clips them): min {low.min():.2f}, max {high.max():.2f}"
        )
    else:
        report.add(PASS, "range", f"within [-1, 1]: min {low.min():.2f}, max {high.max():.2f}")
    gripper = stacked[:, 6]
    if not np.isin(np.sign(gripper), (-1, 1)).all():
        report.add(WARN, "gripper", "some gripper commands are 0 (robosuite then keeps the last command)")


def _check_batch(policy, scene, suite, task, init, steps, timeout, report) -> None:
    """Different episodes batched together against each run alone: the same actions, or their states mix."""
    if not hasattr(policy, "act_batch"):
        report.add(PASS, "batch", "no act_batch (episodes run one at a time)")
        return
    takes_tasks = act_batch_takes_tasks(policy)
    other = (task + 1) % len(suites.suite_tasks(suite))
    length = max(steps, BATCH_STEPS)
    # another init state, another task, each its own seed; the first ends early, so later calls serve a subset
    plan = [
        (task, init, 1, length // 2),
        (task, (init + 1) % scene.num_init_states, 2, length),
        (other, init % suites.num_init_states(suite, other), 3, length),
    ]
    contexts = [
        task_context(suite, t, seed, episode=f"check-policy/batch/{i}") for i, (t, _, seed, _) in enumerate(plan)
    ]
    extra = [LiberoScene(suite, t, cameras=policy.interface.cameras) for t, *_ in plan[1:]]
    scenes = [scene, *extra]
    try:
        alone = [
            run_episode(sc, policy, ctx, i, max_steps=n, call_timeout=timeout)
            for sc, ctx, (_, i, _, n) in zip(scenes, contexts, plan, strict=True)
        ]
        together = run_episodes_batched(
            scenes, policy if takes_tasks else _WithoutTasks(policy),
            [(ctx, i, None, None) for ctx, (_, i, _, _) in zip(contexts, plan, strict=True)],
            max_steps=[n for *_, n in plan], call_timeout=timeout,
        )  # fmt: skip
    finally:
        for sc in extra:
            sc.close()
    described = [f"{suite} task {t}, init {i}, seed {seed}" for t, i, seed, _ in plan]
    for k, (one, batched) in enumerate(zip(alone, together, strict=True)):
        if one.error or batched.error:
            how = "alone" if one.error else "batched"
            report.add(FAIL, "batch", f"episode {k + 1} ({described[k]}) {how}: {one.error or batched.error}")
            return
    pairs = enumerate(zip(alone, together, strict=True))
    differing = [k for k, (a, b) in pairs if not np.array_equal(a.actions, b.actions)]
    n = len(plan)
    if not differing:
        if takes_tasks:
            report.add(PASS, "batch", f"{n} different episodes batched together acted as each did alone")
        else:
            report.add(WARN, "batch", f"act_batch agrees here, but the batched executor refuses it: {OLD_ACT_BATCH}")
        return
    k = differing[0]
    a, b = alone[k].actions, together[k].actions
    common = min(len(a), len(b))
    unequal = np.flatnonzero((a[:common] != b[:common]).any(axis=1))
    step = int(unequal[0]) if len(unequal) else common
    gap = float(np.abs(a[:common] - b[:common]).max()) if common else float("inf")
    what = (
        f"{len(differing)} of {n} episodes batched acted otherwise than alone; episode {k + 1} ({described[k]}) "
        f"from step {step} (largest difference {gap:.2g})"
    )
    if not takes_tasks:
        report.add(FAIL, "batch", f"{what}: {OLD_ACT_BATCH}")
    elif len(a) == len(b) and gap <= ROUNDING:
        report.add(
            WARN, "batch", f"{what}: batched inference rounds otherwise than one at a time, so a batched run's "
            "action hashes will not match a re-run (evabench verify runs episodes one at a time)"
        )  # fmt: skip
    elif policy.interface.deterministic:
        report.add(
            FAIL, "batch", f"{what}: each episode's state must be its own (kept by tasks[i].slot, not by its "
            "place in the batch), and act_batch must agree with act"
        )  # fmt: skip
    else:
        report.add(WARN, "batch", f"{what} (declared stochastic)")


class _WithoutTasks:
    """An act_batch(observations) policy put through the lockstep runner, to show what it would do."""

    def __init__(self, policy: Any):
        self.policy, self.interface = policy, policy.interface

    def reset(self, task):
        self.policy.reset(task)

    def act_batch(self, observations, tasks):
        return self.policy.act_batch(observations)


def run_check(submission: Submission, **kwargs: Any) -> int:
    report = check_policy(submission, **kwargs)
    print(f"check-policy {submission.name} ({submission.display_name})")
    for line in report.lines():
        print(line)
    if report.failed:
        print("FAILED: this policy would break a benchmark run")
        return 1
    print("passed")
    return 0


__all__ = [
    "FAIL", "PASS", "WARN", "Finding", "Report",
    "check_actions", "check_batch", "check_determinism", "check_interface", "check_policy", "run_check",
]  # fmt: skip
