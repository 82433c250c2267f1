"""One whole episode in evabench and the same actions in stock LIBERO, each in a process of its own.

    python -m tests.stock_episode evabench SUITE TASK INIT OUT.npz [--version 1]
    python -m tests.stock_episode stock SUITE TASK INIT ACTIONS.npz OUT.npz

`evabench` drives the oracle in a clean evabench scene (the stock profile) and keeps, step by step, the
actions, what the policy was handed and whether the task had succeeded (`--version`: under that version of
the stock profile; version 1 observed at the step's end and drew boxes of 32x32 quads). `stock` builds LIBERO's own
`OffScreenRenderEnv` as LIBERO's evaluation scripts build it, given evabench's fixture layout (stock draws
fixtures from the global generator at every reset), sets the same official init state and steps the same
actions, keeping what its `step` returned. Separate processes, because robosuite draws in whichever GL context
is current. tests/test_fidelity.py compares the two files.
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator, Mapping

import numpy as np

SIZE = 128
#: evabench's camera and proprioception names, with stock's.
CAMERAS = {"agentview": "agentview_image", "wrist": "robot0_eye_in_hand_image"}
PROPRIO = {
    "eef_pos": "robot0_eef_pos",
    "eef_quat": "robot0_eef_quat",
    "gripper_qpos": "robot0_gripper_qpos",
    "joint_pos": "robot0_joint_pos",
    "joint_vel": "robot0_joint_vel",
}
#: The episode stops this many steps after success, or at this many steps.
AFTER_SUCCESS, MAX_STEPS = 3, 400


def _save(path: str, steps: list[dict[str, np.ndarray]], **extra: np.ndarray) -> None:
    arrays = {key: np.stack([step[key] for step in steps]) for key in steps[0]}
    np.savez_compressed(path, **arrays, **extra)


def evabench_episode(suite: str, task: int, init: int, out: str, version: int) -> None:
    from evabench.policies.oracle import OraclePolicy
    from evabench.policy import as_action_chunk, task_context
    from evabench.sim.render import PROFILE_VERSIONS, Camera
    from evabench.sim.scene import LiberoScene

    cameras = [Camera(name, SIZE, SIZE) for name in CAMERAS]
    profile = PROFILE_VERSIONS[("stock", version)]
    with LiberoScene(suite, task, cameras=cameras, drawing=profile.drawing, observed_at=profile.observed_at) as scene:
        scene.reset(init)
        oracle = OraclePolicy()
        oracle.reset(task_context(suite, task, seed=0))
        seen = scene.observe(privileged=True)
        steps, actions, done_at = [], [], None
        for t in range(MAX_STEPS):
            action = np.asarray(as_action_chunk(oracle.act(seen))[0], dtype=np.float64)
            scene.step(action)
            seen = scene.observe(privileged=True)
            succeeded = scene.success()
            actions.append(action)
            steps.append(_step(seen.images, seen.proprio, succeeded, {k: v["pos"] for k, v in seen.objects.items()}))
            if succeeded and done_at is None:
                done_at = t
            if done_at is not None and t >= done_at + AFTER_SUCCESS:
                break
        names = sorted(scene.fixture_poses)
        poses = [scene.fixture_poses[n] for n in names]
        _save(
            out,
            steps,
            actions=np.stack(actions),
            fixture_names=np.array(names),
            fixture_pos=np.array([p for p, _ in poses]),
            fixture_quat=np.array([q for _, q in poses]),
        )


def _step(images, proprio, succeeded, objects) -> dict[str, np.ndarray]:
    step = {f"image_{name}": np.asarray(images[name]) for name in CAMERAS}
    step.update({f"proprio_{name}": np.asarray(proprio[name], dtype=np.float64) for name in PROPRIO})
    step.update({f"object_{name}": np.asarray(pos, dtype=np.float64) for name, pos in objects.items()})
    step["success"] = np.array(bool(succeeded))
    return step


@contextlib.contextmanager
def stock_env(bddl_file: str, fixtures: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> Iterator:
    """Stock LIBERO's `OffScreenRenderEnv` as its evaluation scripts build it, seeded and reset, with the fixtures
    (name: position, quaternion) placed where evabench places them; closed after."""
    from libero.libero.envs import OffScreenRenderEnv

    env = OffScreenRenderEnv(bddl_file_name=bddl_file, camera_heights=SIZE, camera_widths=SIZE)
    try:
        env.seed(0)
        env.reset()
        inner = env.env
        for name, (pos, quat) in fixtures.items():
            body = inner.obj_body_id[name]
            inner.sim.model.body_pos[body] = pos
            inner.sim.model.body_quat[body] = quat
        yield env
    finally:
        env.close()


def stock_images(obs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """robosuite's camera observations by evabench's camera names, upright (robosuite's are upside down)."""
    return {name: np.flipud(obs[theirs]) for name, theirs in CAMERAS.items()}


def stock_episode(suite: str, task: int, init: int, recorded: str, out: str) -> None:
    from evabench.sim import suites

    ours = np.load(recorded)
    names = [str(name) for name in ours["fixture_names"]]
    fixtures = dict(zip(names, zip(ours["fixture_pos"], ours["fixture_quat"], strict=True), strict=True))
    with stock_env(suites.task_info(suite, task).bddl_file, fixtures) as env:
        env.set_init_state(suites.init_states(suite, task)[init])
        objects = [key[len("object_") :] for key in ours.files if key.startswith("object_")]
        steps = []
        for action in ours["actions"]:
            obs, _, done, _ = env.step(action)
            proprio = {name: obs[theirs] for name, theirs in PROPRIO.items()}
            steps.append(
                _step(stock_images(obs), proprio, done, {n: obs[f"{n}_pos"] for n in objects if f"{n}_pos" in obs})
            )
        _save(out, steps)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("side", choices=["evabench", "stock"])
    parser.add_argument("suite")
    parser.add_argument("task", type=int)
    parser.add_argument("init", type=int)
    parser.add_argument("files", nargs="+")
    parser.add_argument("--version", type=int, default=2)
    args = parser.parse_args()
    if args.side == "evabench":
        evabench_episode(args.suite, args.task, args.init, args.files[0], args.version)
    else:
        stock_episode(args.suite, args.task, args.init, *args.files)


if __name__ == "__main__":
    main()
