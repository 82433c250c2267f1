"""The policy protocol, and loading a policy from an entry point, a module or a file.

A policy is any object with an `interface`, `reset(task)` and `act(observation)`:

    class MyPolicy:
        interface = PolicyInterface(cameras=(Camera("agentview", 224, 224),), proprio=True)

        def reset(self, task: TaskContext) -> None: ...
        def act(self, observation: Observation) -> np.ndarray:   # (7,) or a chunk (k, 7)
            ...

An action is LIBERO's OSC_POSE command: delta position (3) and delta rotation
(3, axis-angle), each in [-1, 1] (robosuite scales them to at most 5 cm and
0.5 rad per step), and the gripper (-1 open, +1 closed).

Batching (optional, for `--executor batched`): `act_batch(observations, tasks)
-> list of actions` serves several running episodes in one call, `tasks[i]`
being the TaskContext that `reset` got for the episode of `observations[i]`.
`reset` is called once per episode, before its first action; a policy keeps
each episode's state (action queue, history) by `task.slot`, which no two
running episodes share. An `act_batch(observations)` without the tasks cannot
tell episodes apart, and the batched executor refuses it.

Closing (optional): `close()` is called once, when the worker holding the
policy is done (connections, server processes, GPU memory). One that raises or
takes longer than 30 s is reported as a warning; the run's episodes are
recorded by then.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from evabench.errors import UserError, clip
from evabench.sim.render import Camera
from evabench.sim.scene import Observation

ENTRY_POINT_GROUP = "evabench.policies"
ACTION_DIM = 7


@dataclass(frozen=True)
class PolicyInterface:
    """What a policy observes and how its actions are executed."""

    cameras: tuple[Camera, ...] = ()
    """Cameras it sees ('agentview', 'wrist'), each at its own image size."""
    proprio: bool = True
    """End-effector pose, gripper and joint state."""
    privileged: bool = False
    """Object, fixture and region poses straight from the simulator (reference policies only)."""
    execute_steps: int | None = None
    """Of an action chunk, how many steps to execute before asking again (None: the whole chunk)."""
    deterministic: bool = True
    """Whether the same observations give the same actions (CPU inference, no sampling)."""


@dataclass(frozen=True)
class TaskContext:
    """What `reset` tells a policy about the episode to come."""

    suite: str
    task_id: int
    instruction: str
    goal: tuple[tuple[str, ...], ...]
    """The BDDL goal, e.g. (('on', 'akita_black_bowl_1', 'plate_1'),)."""
    seed: int
    """The episode's seed, for a policy that samples."""
    objects: tuple[str, ...] = ()
    fixtures: tuple[str, ...] = ()
    episode: str = ""
    """The episode's key in its run, e.g. '2-optimized/libero_spatial/00/patch/g001/0002' ('' outside a run)."""
    slot: int = 0
    """Where to keep this episode's state: among the episodes running at once, no two share a slot
    (0 .. n-1 under the batched executor, 0 otherwise). A reset with a slot starts a new episode there."""


@runtime_checkable
class Policy(Protocol):
    interface: PolicyInterface

    def reset(self, task: TaskContext) -> None: ...

    def act(self, observation: Observation) -> np.ndarray: ...


#: Why the batched executor refuses a policy whose act_batch takes no tasks.
OLD_ACT_BATCH = (
    "act_batch(observations) cannot tell its episodes apart (each would act with the state of the episode "
    "reset last); batching needs act_batch(observations, tasks), tasks[i] being the TaskContext reset for "
    "observations[i]'s episode, with per-episode state kept by tasks[i].slot (see evabench.policy)"
)


def act_batch_takes_tasks(policy: Any) -> bool:
    """Whether the policy's act_batch takes the episodes' tasks, act_batch(observations, tasks).

    One it cannot inspect is taken at its word: called with the tasks, a method that takes none raises.
    """
    import inspect

    try:
        parameters = inspect.signature(policy.act_batch).parameters.values()
    except (TypeError, ValueError):
        return True
    positional = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    if any(p.kind is inspect.Parameter.VAR_POSITIONAL for p in parameters):
        return True
    return sum(p.kind in positional for p in parameters) >= 2


@dataclass
class LoadedPolicy:
    """A policy with where it came from."""

    policy: Any
    entry: str
    how: str
    """'entry point', 'module' or 'file'."""
    kwargs: Mapping[str, Any] = field(default_factory=dict)


class PolicyLoadError(UserError):
    pass


def load_policy(entry: str, kwargs: Mapping[str, Any] | None = None, *, base: Path | None = None) -> LoadedPolicy:
    """Load a policy from an entry-point name, 'package.module:Class' or 'path/to/file.py:Class'.

    Relative file paths are taken from `base` (the submission's folder), and the file must lie inside it.
    """
    kwargs = dict(kwargs or {})
    tried: list[str] = []
    factory, how = _find(entry, base, tried)
    shown = clip(entry, 100)
    try:
        policy = factory(**kwargs)
    except Exception as exc:
        raise PolicyLoadError(
            f"policy '{shown}' ({how}) failed to start: {type(exc).__name__}: {clip(exc, 200)}"
        ) from exc
    missing = [name for name in ("interface", "reset", "act") if not hasattr(policy, name)]
    if missing:
        raise PolicyLoadError(f"policy '{shown}' ({how}) lacks {', '.join(missing)}; see evabench.policy.Policy")
    if not isinstance(policy.interface, PolicyInterface):
        raise PolicyLoadError(f"policy '{shown}': interface must be an evabench.policy.PolicyInterface")
    return LoadedPolicy(policy=policy, entry=entry, how=how, kwargs=kwargs)


def entry_file(entry: str, base: Path | None) -> Path | None:
    """The Python file a 'path/to/file.py:Class' entry names, or None for an entry point or a module.

    A relative path is taken from `base`; with a `base`, the file must lie inside it once symlinks are
    resolved (a submission carries its own code). Raises PolicyLoadError for a file that is outside,
    missing or not Python.
    """
    module_part, sep, _ = entry.rpartition(":")
    if not sep or not (module_part.endswith(".py") or "/" in module_part):
        return None
    shown = clip(module_part, 100)
    path = Path(module_part)
    if base is not None:
        from evabench.validation import path_inside

        path = path_inside(base, module_part)
        if path is None:
            raise PolicyLoadError(
                f"policy file {shown} is outside the submission folder {base} (symlinks resolved); keep it inside"
            )
    if path.suffix != ".py":
        raise PolicyLoadError(f"policy file {shown} is not a Python file (.py)")
    if not path.is_file():
        raise PolicyLoadError(f"policy file not found: {clip(str(path), 100)} (from '{clip(entry, 100)}')")
    return path


def _find(entry: str, base: Path | None, tried: list[str]) -> tuple[Any, str]:
    module_part, sep, attr = entry.rpartition(":")
    if not sep:
        points = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
        names = sorted(p.name for p in points)
        for point in points:
            if point.name == entry:
                try:
                    return point.load(), "entry point"
                except Exception as exc:
                    raise PolicyLoadError(
                        f"entry point '{entry}' ({point.value}) failed to import: {type(exc).__name__}: "
                        f"{clip(exc, 200)}"
                    ) from exc
        known = f"installed: {', '.join(names)}" if names else "none installed"
        raise PolicyLoadError(
            f"no policy '{clip(entry)}': not an entry point in group '{ENTRY_POINT_GROUP}' ({known}); "
            "use 'package.module:Class' or 'path/to/file.py:Class'"
        )
    path = entry_file(entry, base)
    if path is not None:
        name = f"evabench_plugin_{abs(hash(str(path.resolve())))}"
        spec = importlib.util.spec_from_file_location(name, path)
        if spec is None or spec.loader is None:
            raise PolicyLoadError(f"policy file {path} cannot be imported as a Python module")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except (Exception, SystemExit) as exc:  # a plugin's own error, or its sys.exit(), is its failure to load
            del sys.modules[name]
            raise PolicyLoadError(
                f"policy file {path} failed to import: {type(exc).__name__}: {clip(exc, 200)}"
            ) from exc
        how = "file"
    else:
        try:
            module = importlib.import_module(module_part)
        except Exception as exc:
            raise PolicyLoadError(
                f"cannot import module '{clip(module_part, 100)}': {type(exc).__name__}: {clip(exc, 200)}"
            ) from exc
        how = "module"
    try:
        return getattr(module, attr), how
    except AttributeError:
        public = sorted(n for n in vars(module) if not n.startswith("_") and isinstance(getattr(module, n), type))
        raise PolicyLoadError(
            f"'{clip(module_part, 100)}' has no '{clip(attr)}' (classes there: {', '.join(public) or 'none'})"
        ) from None


def as_action_chunk(value: Any) -> np.ndarray:
    """A policy's output as a (k, 7) float array; raises ValueError on a wrong shape or a non-finite value."""
    try:
        actions = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"action is not numeric: {exc}") from None
    if actions.ndim == 1:
        actions = actions[None, :]
    if actions.ndim != 2 or actions.shape[1] != ACTION_DIM or actions.shape[0] == 0:
        raise ValueError(f"action must have shape ({ACTION_DIM},) or (k, {ACTION_DIM}), got {np.shape(value)}")
    if not np.isfinite(actions).all():
        raise ValueError("action contains NaN or infinity")
    return actions


def task_context(suite: str, task_id: int, seed: int, *, episode: str = "", slot: int = 0) -> TaskContext:
    from evabench.sim import suites

    info = suites.task_info(suite, task_id)
    return TaskContext(
        suite=suite,
        task_id=task_id,
        instruction=info.instruction,
        goal=info.goal,
        seed=seed,
        objects=info.objects,
        fixtures=info.fixtures,
        episode=episode,
        slot=slot,
    )


def cameras_of(policy: Any) -> Sequence[Camera]:
    return tuple(policy.interface.cameras)
