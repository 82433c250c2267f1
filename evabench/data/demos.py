"""Demonstrations: expert episodes rendered into HDF5 files in LIBERO's layout.

`evabench demos` runs a privileged expert (the oracle) from a suite's init
states with the cameras a learned policy will see, and records every step: the
images, the proprioception, the simulator state and the expert's action. With
`--learner SUBMISSION` it collects a DAgger round instead: the learner acts
(the expert takes over a step with probability `beta`), and every visited state
is labelled with what the expert would have done there. `--noise` adds
Gaussian noise to the executed position and rotation commands (never to the
labels), which shows the learner states slightly off the expert's path.

The folder holds `demos.json` (the plan; a resumed collection must match it),
one file per finished episode under `episodes/` (written to a temporary name
and renamed, so a killed collection loses at most the episodes in flight), and,
once every episode is done, one file per task, `<task name>_demo.hdf5`, laid
out as LIBERO's datasets: `data/demo_<i>/{actions, dones, rewards, states,
robot_states, obs/{agentview_rgb, eye_in_hand_rgb, ee_pos, ee_ori, ee_states,
gripper_states, joint_states}}` with the task's BDDL file and instruction in
`data`'s attributes. Two differences, named in the attributes: images are
upright (LIBERO's are upside down), and `executed_actions` holds what was
actually executed when it differs from the label in `actions`.

The same plan gives the same files: the expert and the scenes are
deterministic and every random draw comes from `derive_rng(seed, ...)`.

A plan may instead list its episodes one by one, each with a variation and its
parameters (`evabench adversarial-data` writes such plans from a run's search):
the scenes then carry the variations and render settings of the spec the plan
names, each episode file records its variation, parameters and where they came
from, and with `keep_per_group: N` the per-task files keep the first N
successful episodes of each (task, variation) in plan order, the collection
running further listed episodes only while a group has fewer.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evabench.errors import UserError
from evabench.files import write_atomic
from evabench.policy import PolicyInterface, TaskContext, as_action_chunk, task_context
from evabench.sim.render import PROFILE_VERSIONS, Camera, Drawing, RenderProfile
from evabench.sim.scene import Observation

PLAN_FILE = "demos.json"
EPISODES_DIR = "episodes"
#: Where each camera's images go in LIBERO's layout.
IMAGE_KEYS = {"agentview": "agentview_rgb", "wrist": "eye_in_hand_rgb"}
EXPERT = "evabench.policies.oracle:OraclePolicy"


@dataclass(frozen=True)
class DemoJob:
    """One episode of a plan: a task's init state, and a variation with its parameters where the plan lists one."""

    task: int
    init: int
    variation: str | None = None
    params: tuple[float, ...] | None = None
    """In physical units, in the order of the variation's parameters."""
    source: str | None = None
    """Where the parameters come from (e.g. the run's search and episode they were found in)."""
    index: int = 0
    """Its place among the plan's episodes of the same task and variation."""

    @property
    def file(self) -> str:
        if self.variation is None:
            return episode_name(self.task, self.init)
        return f"task{self.task:02d}_{self.variation}{self.index:03d}_init{self.init:03d}.hdf5"

    @property
    def group(self) -> tuple[int, str | None]:
        return (self.task, self.variation)

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["params"] = list(self.params) if self.params is not None else None
        return out


@dataclass(frozen=True)
class DemoPlan:
    """What to collect. Everything that decides the files' contents is here."""

    suite: str
    tasks: tuple[int, ...]
    inits: tuple[int, ...]
    cameras: tuple[Camera, ...]
    max_steps: int
    wait_steps: int = 10
    antialias: bool = False
    """Multisampled rendering; match the spec the policy will be evaluated with (eva-libero-lite: off)."""
    seed: int = 0
    noise: float = 0.0
    """Std of Gaussian noise on the executed position and rotation commands (in action units)."""
    learner: str | None = None
    """A submission folder: collect a DAgger round with it acting."""
    beta: float = 0.0
    """In a DAgger round, the probability that a step executes the expert's action instead."""
    keep_failures: bool = True
    """Whether episodes the expert (or learner) did not finish go into the per-task files."""
    learner_sha256: tuple[tuple[str, str], ...] = field(default=())
    """The learner's weights, so a resumed round is known to use the same ones."""
    spec: str | None = None
    """A spec file whose variations and render settings the scenes take (with `episodes`)."""
    spec_hash: str | None = None
    """Its hash when the plan was written: a changed spec is refused."""
    episodes: tuple[DemoJob, ...] = ()
    """The episodes one by one, instead of every task with every init state."""
    keep_per_group: int | None = None
    """Keep the first N successful episodes of each (task, variation), in plan order."""
    profile: str | None = None
    """A render profile (evabench.sim.render.PROFILES) the cameras draw with instead of `antialias` alone; match the
    spec the policy will be evaluated with (eva-libero-ablations: fast)."""
    observed_at: str = "robosuite"
    """When within a step the observation is taken (evabench.sim.scene.OBSERVATION_INSTANTS); plans written
    before it observed at the step's end. A spec's plan takes its spec's."""
    profile_version: int | None = None
    """The profile's version (evabench.sim.render.PROFILE_VERSIONS); plans written before it drew as version 2,
    and a plan naming version 2 is written as they were."""
    every: int = 1
    """Keep every n-th step of an episode (steps 0, n, 2n, ...): the cameras draw only there (the expert observes
    none), so the collection costs about 1/n of the drawing, which is most of a step's time. The physics and the
    expert still run every step, so the kept steps are a full collection's at those indices, bit for bit. Not
    for a DAgger round: the learner acts on every step's images."""

    def __post_init__(self) -> None:
        if self.every < 1:
            raise UserError(f"a plan keeps every n-th step for n of at least 1 (every: {self.every})")
        if self.every > 1 and self.learner is not None:
            raise UserError("a DAgger round keeps every step (every: 1): its learner acts on every step's images")

    @property
    def render_profile(self) -> RenderProfile | None:
        """The profile's version the plan draws with (a plan that names none: version 2), or None for no profile."""
        return PROFILE_VERSIONS[(self.profile, self.profile_version or 2)] if self.profile else None

    @property
    def drawing(self) -> Drawing:
        """How the cameras draw, where no spec says: the profile's version, or anti-aliasing alone."""
        profile = self.render_profile
        return profile.drawing if profile else Drawing(antialias=self.antialias)

    @property
    def pinned(self) -> bool:
        """Whether the plan's profile version pins the numerics (evabench.numerics.PINS)."""
        profile = self.render_profile
        return bool(profile and profile.pinned)

    def jobs(self) -> list[DemoJob]:
        if self.episodes:
            return list(self.episodes)
        return [DemoJob(task, init) for task in self.tasks for init in self.inits]

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["cameras"] = [asdict(c) for c in self.cameras]
        data["tasks"], data["inits"] = list(self.tasks), list(self.inits)
        data["learner_sha256"] = [list(pair) for pair in self.learner_sha256]
        data["episodes"] = [job.to_json() for job in self.episodes]
        # plans written before these fields compare equal
        for name in ("spec", "spec_hash", "episodes", "keep_per_group", "profile", "profile_version"):
            if not data[name]:
                del data[name]
        if data["every"] == 1:
            del data["every"]
        if data["observed_at"] == "step_end":
            del data["observed_at"]
        if data.get("profile_version") == 2:  # what a plan that names no version draws: the same plan
            del data["profile_version"]
        return data


def episode_name(task: int, init: int) -> str:
    return f"task{task:02d}_init{init:03d}.hdf5"


class _Recorder:
    """A privileged policy for the episode loop: the expert labels, the learner (if any) acts, it records."""

    def __init__(self, plan: DemoPlan, expert: Any, learner: Any | None):
        self.plan, self.expert, self.learner = plan, expert, learner
        self.interface = PolicyInterface(cameras=plan.cameras, proprio=True, privileged=True)
        self.steps: list[dict[str, Any]] = []
        self.queue: list[np.ndarray] = []
        self.rng = np.random.default_rng(0)
        self.calls = 0

    def start(self, rng: np.random.Generator) -> None:
        self.rng, self.steps, self.queue, self.calls = rng, [], [], 0

    def reset(self, task: TaskContext) -> None:
        self.expert.reset(task)
        if self.learner is not None:
            self.learner.reset(task)

    def act(self, observation: Observation) -> np.ndarray:
        label = as_action_chunk(self.expert.act(observation))[0]
        executed = label
        if self.learner is not None:
            if not self.queue:
                seen = Observation(images=observation.images, proprio=observation.proprio)
                chunk = as_action_chunk(self.learner.act(seen))
                self.queue = list(chunk[: self.learner.interface.execute_steps or len(chunk)])
            learned = self.queue.pop(0)
            executed = label if self.rng.random() < self.plan.beta else learned
        if self.plan.noise > 0:
            executed = executed.copy()
            executed[:6] = np.clip(executed[:6] + self.rng.normal(0.0, self.plan.noise, 6), -1.0, 1.0)
        self.calls += 1
        if (self.calls - 1) % self.plan.every:
            return executed
        self.steps.append(
            {
                "images": {name: image.copy() for name, image in observation.images.items()},
                "proprio": {k: np.asarray(v, dtype=np.float64).copy() for k, v in observation.proprio.items()},
                "label": np.asarray(label, dtype=np.float64),
                "executed": np.asarray(executed, dtype=np.float64),
            }
        )
        return executed


class Collector:
    """Runs episodes of one plan in one process, keeping a scene per task."""

    def __init__(self, plan: DemoPlan):
        from evabench.policies.oracle import OraclePolicy

        learner = None
        if plan.learner is not None:
            from evabench.submission import load_submission

            learner = load_submission(plan.learner).load_policy().policy
            if tuple(learner.interface.cameras) != plan.cameras:
                raise UserError(f"the learner {plan.learner} observes other cameras than the plan records")
        self.plan = plan
        self.recorder = _Recorder(plan, OraclePolicy(), learner)
        self.scenes: dict[int, Any] = {}
        self.variations: Any = ()
        self.drawing = plan.drawing
        self.observed_at = plan.observed_at
        if plan.spec is not None:
            spec = load_plan_spec(plan)
            self.variations, self.drawing = spec.variations, spec.render.drawing
            self.observed_at = spec.render.observed_at

    def scene(self, task: int):
        from evabench.sim.scene import LiberoScene

        if task not in self.scenes:
            for old in self.scenes.values():
                old.close()
            self.scenes = {
                task: LiberoScene(
                    self.plan.suite,
                    task,
                    variations=self.variations,
                    cameras=self.plan.cameras,
                    drawing=self.drawing,
                    observed_at=self.observed_at,
                )
            }
        return self.scenes[task]

    def collect(self, job: DemoJob, folder: Path) -> dict[str, Any]:
        """Run one episode and write its file; returns a short record of it."""
        from evabench.harness.episode import run_episode
        from evabench.seeding import derive_rng, derive_seed

        plan = self.plan
        task, init = job.task, job.init
        scene = self.scene(task)
        states: list[np.ndarray] = []

        def keep_state(scene, step):
            states.append(scene.env.sim.get_state().flatten())

        varied = () if job.variation is None else (job.variation, job.index)  # plain plans keep their draws
        self.recorder.start(derive_rng(plan.seed, "demos", plan.suite, task, init, *varied))
        context = task_context(plan.suite, task, derive_seed(plan.seed, "demos-task", plan.suite, task, init, *varied))
        began = time.perf_counter()
        result = run_episode(
            scene,
            self.recorder,
            context,
            init,
            job.variation,
            job.params,
            max_steps=plan.max_steps,
            observer=keep_state,
            wait_steps=plan.wait_steps,
            draw_every=plan.every,
        )
        if result.error is not None:
            raise RuntimeError(f"task {task} init {init}: {result.error}")
        steps = self.recorder.steps
        record = {
            "task": task,
            "init": init,
            "success": bool(result.success),
            "steps": len(steps),
            "seconds": round(time.perf_counter() - began, 3),
        }
        if plan.every > 1:
            record.update(every=plan.every, episode_steps=result.steps)
        if job.variation in ("illumination", "patch"):  # the oracle sees no camera: the clean trajectory, varied
            record["pair"] = json.dumps({"task": task, "init": init, "variation": None})
        if job.variation is not None:
            record.update(variation=job.variation, params=json.dumps(list(job.params or ())), source=job.source or "",
                          applied=json.dumps(result.start.applied, sort_keys=True, default=_plain))  # fmt: skip
        write_episode(folder / EPISODES_DIR / job.file, steps, states[:: plan.every][: len(steps)], record)
        return record

    def close(self) -> None:
        for scene in self.scenes.values():
            scene.close()
        self.scenes = {}


def _plain(value: Any) -> Any:
    """numpy values as JSON can hold them."""
    return value.tolist() if hasattr(value, "tolist") else float(value)


def write_episode(path: Path, steps: list[dict[str, Any]], states: Sequence[np.ndarray], record: dict) -> None:
    """One demo group in LIBERO's layout, written under a temporary name and renamed into place."""
    import h5py

    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial")
    with h5py.File(partial, "w") as f:
        demo = f.create_group("demo")
        _fill_demo(demo, steps, states, record)
    os.replace(partial, path)


def _fill_demo(demo, steps: list[dict[str, Any]], states: Sequence[np.ndarray], record: dict) -> None:
    from evabench.policies.remote import quat_to_axis_angle

    n = len(steps)
    labels = np.array([s["label"] for s in steps]).reshape(n, 7)
    executed = np.array([s["executed"] for s in steps]).reshape(n, 7)
    demo.create_dataset("actions", data=labels)
    if not np.array_equal(labels, executed):
        demo.create_dataset("executed_actions", data=executed)
    dones = np.zeros(n, dtype=np.uint8)
    rewards = np.zeros(n, dtype=np.uint8)
    if record["success"] and n:
        dones[-1] = rewards[-1] = 1
    demo.create_dataset("dones", data=dones)
    demo.create_dataset("rewards", data=rewards)
    demo.create_dataset("states", data=np.array(states).reshape(n, -1))
    obs = demo.create_group("obs")
    for camera, key in IMAGE_KEYS.items():
        if n and camera in steps[0]["images"]:
            images = np.stack([s["images"][camera] for s in steps])
            obs.create_dataset(key, data=images, compression="gzip", compression_opts=4, chunks=(1, *images.shape[1:]))

    def proprio(key: str) -> np.ndarray:
        return np.array([s["proprio"][key] for s in steps]).reshape(n, -1)

    ee_pos, ee_quat = proprio("eef_pos"), proprio("eef_quat")
    ee_ori = np.array([quat_to_axis_angle(q) for q in ee_quat]).reshape(n, 3)
    obs.create_dataset("ee_pos", data=ee_pos)
    obs.create_dataset("ee_ori", data=ee_ori)
    obs.create_dataset("ee_states", data=np.concatenate([ee_pos, ee_ori], axis=1))
    obs.create_dataset("ee_quat", data=ee_quat)
    obs.create_dataset("gripper_states", data=proprio("gripper_qpos"))
    obs.create_dataset("joint_states", data=proprio("joint_pos"))
    demo.create_dataset("robot_states", data=np.concatenate([proprio("gripper_qpos"), ee_pos, ee_quat], axis=1))
    for key, value in record.items():
        demo.attrs[key] = value
    demo.attrs["num_samples"] = n


# -- the collection


_COLLECTOR: Collector | None = None


def _init_worker(plan_json: str) -> None:
    from multiprocessing.util import Finalize

    from evabench.harness.executors.local import _exit_with_parent

    _exit_with_parent()
    global _COLLECTOR
    _COLLECTOR = Collector(plan_from_json(json.loads(plan_json)))
    # Its scenes' GL contexts are closed while the worker can still reach its EGL display: left to the
    # interpreter's exit, each renderer's __del__ printed an EGLError traceback.
    Finalize(_COLLECTOR, _COLLECTOR.close, exitpriority=10)


def _collect(job: DemoJob, folder: str) -> dict[str, Any]:
    assert _COLLECTOR is not None
    return _COLLECTOR.collect(job, Path(folder))


def load_plan_spec(plan: DemoPlan):
    """The spec a plan names, refused if it changed since the plan was written."""
    from evabench.spec import load_spec

    spec = load_spec(plan.spec)
    if plan.spec_hash is not None and spec.hash != plan.spec_hash:
        raise UserError(
            f"{plan.spec} changed since the plan was written (hash {spec.hash[:12]}, the plan's {plan.spec_hash[:12]})"
        )
    return spec


def plan_from_json(data: dict[str, Any]) -> DemoPlan:
    return DemoPlan(
        suite=data["suite"],
        tasks=tuple(data["tasks"]),
        inits=tuple(data["inits"]),
        cameras=tuple(Camera(**c) for c in data["cameras"]),
        max_steps=int(data["max_steps"]),
        wait_steps=int(data["wait_steps"]),
        antialias=bool(data["antialias"]),
        seed=int(data["seed"]),
        noise=float(data["noise"]),
        learner=data["learner"],
        beta=float(data["beta"]),
        keep_failures=bool(data["keep_failures"]),
        learner_sha256=tuple(tuple(pair) for pair in data["learner_sha256"]),
        spec=data.get("spec"),
        spec_hash=data.get("spec_hash"),
        episodes=tuple(
            DemoJob(**{**job, "params": tuple(job["params"]) if job["params"] is not None else None})
            for job in data.get("episodes", ())
        ),
        keep_per_group=data.get("keep_per_group"),
        every=int(data.get("every", 1)),
        profile=data.get("profile"),
        observed_at=data.get("observed_at", "step_end"),
        profile_version=data.get("profile_version"),
    )


def prepare(plan: DemoPlan, folder: Path) -> list[DemoJob]:
    """Write or check the plan file; the jobs still to run."""
    folder.mkdir(parents=True, exist_ok=True)
    plan_path = folder / PLAN_FILE
    wanted = plan.to_json()
    if plan_path.exists():
        recorded = json.loads(plan_path.read_text())
        differing = sorted(k for k in set(wanted) | set(recorded) if wanted.get(k) != recorded.get(k))
        if differing:
            raise UserError(
                f"{folder} holds demonstrations of another plan (differs in: {', '.join(differing)}); "
                "use a new folder, or the same options to resume"
            )
    else:
        write_atomic(plan_path, json.dumps(wanted, indent=2) + "\n")
    for stale in (folder / EPISODES_DIR).glob("*.partial"):
        stale.unlink()
    return not_done(plan, folder)


def not_done(plan: DemoPlan, folder: Path) -> list[DemoJob]:
    """The plan's episodes without a file in `folder` yet."""
    done = {p.name for p in (folder / EPISODES_DIR).glob("*.hdf5")}
    return [job for job in plan.jobs() if job.file not in done]


def kept(plan: DemoPlan, folder: Path) -> list[DemoJob]:
    """The episodes the per-task files hold, in plan order: every finished one, or only successes, or the
    first `keep_per_group` successes of each (task, variation)."""
    import h5py

    out, count = [], {}
    for job in plan.jobs():
        path = folder / EPISODES_DIR / job.file
        if not path.exists():
            continue
        with h5py.File(path, "r") as f:
            success = bool(f["demo"].attrs["success"])
        if plan.keep_per_group is not None:
            if not success or count.get(job.group, 0) >= plan.keep_per_group:
                continue
            count[job.group] = count.get(job.group, 0) + 1
        elif not plan.keep_failures and not success:
            continue
        out.append(job)
    return out


def next_wave(plan: DemoPlan, folder: Path, todo: list[DemoJob]) -> list[DemoJob]:
    """Of the episodes not done (`todo`, in plan order), those to run now: all of them, or, with
    `keep_per_group`, for each group short of successes as many of its next listed episodes as it still
    lacks (so the kept ones do not depend on the order episodes finish in)."""
    if plan.keep_per_group is None:
        return todo
    counted: dict[tuple[int, str | None], int] = {}  # kept, then taken into this wave
    for job in kept(plan, folder):
        counted[job.group] = counted.get(job.group, 0) + 1
    wave = []
    for job in todo:
        if counted.get(job.group, 0) < plan.keep_per_group:
            wave.append(job)
            counted[job.group] = counted.get(job.group, 0) + 1
    return wave


def collect(plan: DemoPlan, folder: Path, *, workers: int = 1, stream=sys.stderr) -> list[Path]:
    """Collect every episode of the plan not yet in `folder` (in waves, with `keep_per_group`), then write
    the per-task files."""
    from evabench.harness.console import Progress

    pending = prepare(plan, folder)
    todo = next_wave(plan, folder, pending)
    total = len(plan.jobs())
    done = total - len(pending)
    progress = Progress(total, stream=stream, already=done)
    phase = "dagger" if plan.learner else "demos"
    stream.write(f"{plan.suite}: {total} episodes planned, {done} already in {folder}\n")
    ran = False
    collector, pool = None, None
    deaths: dict[str, int] = {}  # per episode file: worker deaths while it was running
    try:
        while todo:
            ran = True
            if workers <= 1:
                collector = collector or Collector(plan)
                for job in todo:
                    record = collector.collect(job, folder)
                    progress.update({"phase": phase, "success": record["success"]})
            else:
                if pool is None:
                    import multiprocessing

                    context = multiprocessing.get_context("spawn")
                    plan_json = json.dumps(plan.to_json())
                    pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker,
                                               initargs=(plan_json,))  # fmt: skip
                running: dict[Future, DemoJob] = {pool.submit(_collect, job, str(folder)): job for job in todo}
                try:
                    while running:
                        finished, _ = wait(running, return_when=FIRST_COMPLETED)
                        for future in finished:
                            record = future.result()  # a dead worker: BrokenProcessPool, the job still running
                            running.pop(future)
                            progress.update({"phase": phase, "success": record["success"]})
                except BrokenProcessPool:
                    pool.shutdown(wait=False, cancel_futures=True)
                    pool = None
                    _worker_died(running.values(), deaths, stream)
            todo = next_wave(plan, folder, not_done(plan, folder))
    finally:
        if collector is not None:
            collector.close()
        if pool is not None:
            pool.shutdown()
    if ran:
        progress.finish()
    return merge(plan, folder)


MAX_DEATHS = 2
"""Worker deaths an episode may be running in before the collection stops with its name."""


def _worker_died(running, deaths: dict[str, int], stream) -> None:
    """A worker process died (a crash in native code, killed, out of memory): the episodes it may have been
    running count one death each and are run again by fresh workers; one at MAX_DEATHS stops the collection
    (what is collected stays, and running the command again carries on)."""
    names = sorted(job.file for job in running)
    for name in names:
        deaths[name] = deaths.get(name, 0) + 1
    stream.write(f"\na worker process died; running {', '.join(names) or 'nothing'} again with fresh workers\n")
    given_up = [name for name in names if deaths[name] >= MAX_DEATHS]
    if given_up:
        raise UserError(f"{given_up[0]}: its worker process died {MAX_DEATHS} times while running it; "
                        "the episodes collected so far are kept")  # fmt: skip


def merge(plan: DemoPlan, folder: Path) -> list[Path]:
    """One file per task in LIBERO's layout, from the per-episode files (in init-state order)."""
    import h5py

    from evabench.sim import suites

    written = []
    chosen = kept(plan, folder)
    groups = list(dict.fromkeys(job.group for job in plan.jobs()))
    for task, variation in groups:
        info = suites.task_info(plan.suite, task)
        path = folder / (f"{info.name}_demo.hdf5" if variation is None else f"{info.name}_{variation}_demo.hdf5")
        partial = path.with_suffix(".partial")
        with h5py.File(partial, "w") as out:
            data = out.create_group("data")
            count, samples = 0, 0
            for job in (j for j in chosen if j.group == (task, variation)):
                with h5py.File(folder / EPISODES_DIR / job.file, "r") as f:
                    f.copy(f["demo"], data, name=f"demo_{count}")
                    samples += int(f["demo"].attrs["num_samples"])
                    count += 1
            data.attrs["num_demos"] = count
            data.attrs["total"] = samples
            data.attrs["bddl_file_name"] = info.bddl_file
            data.attrs["problem_info"] = json.dumps(
                {"problem_name": info.name, "language_instruction": info.instruction, "suite": plan.suite}
            )
            data.attrs["env_args"] = json.dumps(
                {
                    "env_name": "evabench.LiberoScene",
                    "controller": "OSC_POSE",
                    "control_freq": 20,
                    "cameras": [asdict(c) for c in plan.cameras],
                }  # fmt: skip
            )
            data.attrs["image_orientation"] = "upright"
            data.attrs["evabench_plan"] = json.dumps(plan.to_json())
        os.replace(partial, path)
        written.append(path)
    return written


def parse_range(text: str, what: str) -> tuple[int, ...]:
    """'0-9' or '0,3,5' or '10-49' -> the indices."""
    values: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part:
                low, high = (int(x) for x in part.split("-", 1))
                if high < low:
                    raise ValueError
                values.extend(range(low, high + 1))
            else:
                values.append(int(part))
    except ValueError:
        raise UserError(f"{what}: expected indices like '0-9' or '0,3,5', got '{text}'") from None
    return tuple(values)


# -- the command line


def parse_cameras(text: str) -> tuple[str, ...]:
    """'agentview,wrist' -> the camera names, each one evabench knows."""
    from evabench.sim.render import CAMERA_ALIASES

    names = tuple(c.strip() for c in text.split(",") if c.strip())
    if not names or any(c not in CAMERA_ALIASES for c in names):
        raise UserError(f"--cameras: choose among {', '.join(CAMERA_ALIASES)} (got {text})")
    return names


def collect_plan(folder: Path, workers: int) -> int:
    """`evabench demos --plan FOLDER`: collect the plan written there, then say what each group kept."""
    path = folder / PLAN_FILE
    try:
        plan = plan_from_json(json.loads(path.read_text()))
    except FileNotFoundError:
        raise UserError(f"{path}: no plan there (write one with evabench adversarial-data)") from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise UserError(f"{path}: not a demonstration plan ({exc})") from None
    if workers < 1:
        raise UserError("--workers must be at least 1")
    if plan.pinned or (plan.spec is not None and load_plan_spec(plan).render.pinned):
        from evabench import numerics

        numerics.pin()
    began = time.perf_counter()
    written = collect(plan, folder, workers=workers)
    for line in group_report(plan, folder):
        print(line)
    print(f"{len(written)} task files under {folder}; this call took {time.perf_counter() - began:.0f} s")
    return 0


def group_report(plan: DemoPlan, folder: Path) -> list[str]:
    """Per (task, variation): episodes listed, run, succeeded and kept."""
    import h5py

    stats: dict[tuple[int, str | None], list[int]] = {}
    for job in plan.jobs():
        entry = stats.setdefault(job.group, [0, 0, 0, 0])
        entry[0] += 1
        path = folder / EPISODES_DIR / job.file
        if path.exists():
            entry[1] += 1
            with h5py.File(path, "r") as f:
                entry[2] += int(bool(f["demo"].attrs["success"]))
    for job in kept(plan, folder):
        stats[job.group][3] += 1
    return [
        f"task {task} {variation or 'clean'}: {listed} listed, {ran} run, {ok} succeeded, {keep} kept"
        for (task, variation), (listed, ran, ok, keep) in stats.items()
    ]


def summarize(folder: Path, plan: DemoPlan) -> tuple[int, int]:
    """How many of the plan's episodes that ran succeeded, and their steps, from the episode files."""
    import h5py

    succeeded = steps = 0
    for job in plan.jobs():
        path = folder / EPISODES_DIR / job.file
        if not path.exists():  # with keep_per_group, listed episodes a group did not need never run
            continue
        with h5py.File(path, "r") as f:
            succeeded += int(bool(f["demo"].attrs["success"]))
            steps += int(f["demo"].attrs["num_samples"])
    return succeeded, steps
