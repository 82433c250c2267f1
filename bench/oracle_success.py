"""Success of the reference policy `oracle` on clean LIBERO episodes (and, optionally, rotated starts).

    .venv/bin/python bench/oracle_success.py                      # the four suites, 10 tasks x 10 init states
    .venv/bin/python bench/oracle_success.py libero_spatial --inits 3
    .venv/bin/python bench/oracle_success.py libero_object --rotation --rotations 3

For each suite and task it builds `LiberoScene(suite, task)` (no variations, no
cameras), runs `evabench.harness.episode.run_episode` on init states 0..N-1 with the
suite's standard step limit, and prints per task the successes and mean steps,
and per suite the success rate, steps per episode and episodes per second
(scene building excluded). With --rotation it also runs rotated starts: the
rotation variation of benchmark_specs/smoke.yaml, a few fixed (yaw, pitch, roll)
triples on each of the first init states of every task that has an object to
rotate.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import evabench  # noqa: E402,F401  (MuJoCo's GL backend before mujoco is imported)
from evabench.harness.episode import run_episode  # noqa: E402
from evabench.policies.oracle import OraclePolicy  # noqa: E402
from evabench.policy import task_context  # noqa: E402
from evabench.sim.scene import LiberoScene  # noqa: E402
from evabench.sim.suites import DEFAULT_MAX_STEPS, suite_tasks  # noqa: E402

SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")

#: Rotated starts tried with --rotation, (yaw, pitch, roll) in degrees: a turn
#: about the vertical, a tip onto a side, a tip the other way with a turn, upside down.
ROTATIONS: tuple[tuple[float, float, float], ...] = (
    (90.0, 0.0, 0.0),
    (0.0, 90.0, 0.0),
    (45.0, 0.0, -90.0),
    (30.0, 60.0, 20.0),
    (0.0, 0.0, 180.0),
)


def run_suite(suite: str, inits: int, tasks: list[int] | None) -> tuple[int, int, int, float]:
    policy = OraclePolicy()
    max_steps = DEFAULT_MAX_STEPS[suite]
    total_ok = total_eps = total_steps = 0
    seconds = act_seconds = 0.0
    print(f"== {suite} (step limit {max_steps}, {inits} init states per task)", flush=True)
    for info in suite_tasks(suite):
        if tasks is not None and info.index not in tasks:
            continue
        scene = LiberoScene(suite, info.index)
        context = task_context(suite, info.index, seed=0)
        ok, steps, failed = 0, 0, []
        for init in range(min(inits, scene.num_init_states)):
            result = run_episode(scene, policy, context, init, max_steps=max_steps)
            seconds += result.wall_seconds
            act_seconds += result.act_seconds
            steps += result.steps
            ok += result.success
            if not result.success:
                failed.append(init if result.error is None else f"{init} ({result.error})")
        scene.close()
        n = min(inits, scene.num_init_states)
        total_ok, total_eps, total_steps = total_ok + ok, total_eps + n, total_steps + steps
        tail = f"  failed inits: {', '.join(map(str, failed))}" if failed else ""
        print(f"  task {info.index}: {ok}/{n}  mean steps {steps / n:6.1f}  {info.instruction}{tail}", flush=True)
    rate = total_ok / max(total_eps, 1)
    print(
        f"  {suite}: success {total_ok}/{total_eps} = {100 * rate:.1f}%  "
        f"steps/episode {total_steps / max(total_eps, 1):.1f}  episodes/s {total_eps / max(seconds, 1e-9):.3f}  "
        f"(policy {1000 * act_seconds / max(total_steps, 1):.1f} ms/step, "
        f"episode {1000 * seconds / max(total_steps, 1):.1f} ms/step)",
        flush=True,
    )
    return total_ok, total_eps, total_steps, seconds


def run_rotations(suite: str, inits: int, tasks: list[int] | None, count: int) -> tuple[int, int]:
    from evabench.spec import load_spec

    spec = load_spec(REPO / "benchmark_specs" / "smoke.yaml")
    setting = spec.variations["rotation"]
    policy = OraclePolicy()
    max_steps = DEFAULT_MAX_STEPS[suite]
    ok_all = n_all = 0
    per_rotation = {angles: [0, 0] for angles in ROTATIONS[:count]}
    print(f"== {suite} rotated starts ({count} rotations x {inits} init states per task)", flush=True)
    for info in suite_tasks(suite):
        if (tasks is not None and info.index not in tasks) or info.target_object is None:
            continue
        scene = LiberoScene(suite, info.index, variations=[setting])
        context = task_context(suite, info.index, seed=0)
        marks = []  # one per (rotation, init state), in that order
        for angles in ROTATIONS[:count]:
            for init in range(min(inits, scene.num_init_states)):
                result = run_episode(scene, policy, context, init, "rotation", list(angles), max_steps=max_steps)
                ok_all += result.success
                n_all += 1
                per_rotation[angles][0] += result.success
                per_rotation[angles][1] += 1
                marks.append("+" if result.success else "-")
        scene.close()
        print(
            f"  task {info.index}: {marks.count('+')}/{len(marks)}  {''.join(marks)}  ({info.target_object})",
            flush=True,
        )
    for (yaw, pitch, roll), (ok, n) in per_rotation.items():
        print(f"  yaw {yaw:5.0f} pitch {pitch:4.0f} roll {roll:5.0f}: {ok}/{n}", flush=True)
    print(f"  {suite} rotated: success {ok_all}/{n_all} = {100 * ok_all / max(n_all, 1):.1f}%", flush=True)
    return ok_all, n_all


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("suites", nargs="*", default=list(SUITES), help=f"default: {' '.join(SUITES)}")
    parser.add_argument("--inits", type=int, default=10, help="init states per task (the first N; default 10)")
    parser.add_argument("--tasks", type=str, default=None, help="comma-separated task indices (default all)")
    parser.add_argument("--rotation", action="store_true", help="also run rotated starts")
    parser.add_argument("--rotations", type=int, default=len(ROTATIONS), help="how many of the fixed rotations")
    parser.add_argument("--rotation-inits", type=int, default=2, help="init states per task for rotated starts")
    parser.add_argument("--skip-clean", action="store_true", help="only the rotated starts")
    args = parser.parse_args(argv)
    tasks = [int(t) for t in args.tasks.split(",")] if args.tasks else None
    unknown = [s for s in args.suites if s not in DEFAULT_MAX_STEPS]
    if unknown:
        parser.error(f"unknown suite(s) {', '.join(unknown)}; known: {', '.join(DEFAULT_MAX_STEPS)}")
    summary = []
    for suite in args.suites:
        if not args.skip_clean:
            ok, n, steps, seconds = run_suite(suite, args.inits, tasks)
            summary.append(
                f"{suite:15s} clean {ok:3d}/{n:3d} = {100 * ok / max(n, 1):5.1f}%  "
                f"steps/ep {steps / max(n, 1):6.1f}  ep/s {n / max(seconds, 1e-9):.3f}"
            )
        if args.rotation:
            ok, n = run_rotations(suite, args.rotation_inits, tasks, args.rotations)
            summary.append(f"{suite:15s} rotated {ok:3d}/{n:3d} = {100 * ok / max(n, 1):5.1f}%")
    print("== summary")
    for line in summary:
        print("  " + line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
