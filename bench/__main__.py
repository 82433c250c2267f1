"""evabench's speed, side by side: `.venv/bin/python -m bench [--only SECTION ...] [--quick]`.

Every number is a ratio of two things measured in the same run, interleaved (A B A B ...) so that a
machine shared with other work slows both alike; medians throughout. The header names the machine,
its load, the GL renderer and the date, so a table can be read against its conditions. Sections:

  step      an evabench step against a bare LIBERO loop (OffScreenRenderEnv, the same actions),
            under the stock profile, the stock profile without anti-aliasing (the lite spec's), and fast
  reset     evabench's reset against LIBERO's hard reset (XML rebuild) and soft reset
  render    each render knob: its cost against the default and the image change it makes
  profiles  the fast render profile and each of its knobs alone: cost and image change, clean and lit
  batch     the visuomotor policy: a population of 10 in one act_batch against 10 act calls
  memory    resident memory of a worker's parts: imports, a scene's env and its GL context, the visuomotor
            policy, the shadow map's pass, 4 scenes (--memory-baseline COMMIT: the same from that commit)
  workers   a run of a small spec with 1 and 2 local workers, and on a local Ray cluster
  digests   what a record's digests cost per step (the simulator state's, and the observation's with both
            cameras) against a step + observe, and a replay step (physics, success check and state digest,
            no rendering) against a recorded one, stock and fast profile
  physics   a step's physics (no cameras: what a replay steps) as evabench takes it, MuJoCo's split step with the
            controller between its halves, against robosuite's substep loop (forward, controller, mj_step) in the
            same scene kind, the same actions; and whether the two end in the same state
  pins      version 3's pinned numerics and CPU-made sRGB mipmaps against version 2: a scene's build, a
            2-camera frame and a visuomotor act, each side in processes of its own, taken in turn
  feasible  the oracle inside the search (protocol.feasibility): a search's candidates on LIBERO-Spatial task 1
            (the ablation spec's rotation space) by the visuomotor-spatial policy, without the check and with
            it, two whole runs taken in turn: seconds per candidate, and the oracle's episode against the policy's
  demos     an oracle demonstration recorded whole against one keeping every 3rd step (`evabench demos --every
            3`: the cameras draw only at the kept steps), in one process, taken in turn
  records   schema validation of a committed result's records (what verify, the leaderboard build and
            add-result do to every line), with the fast path for long arrays against the full element walk
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

import evabench  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from evabench.numerics import PINS
from evabench.sim.render import PROFILES, STOCK_DRAWING, Camera, Drawing

REPO = Path(__file__).resolve().parents[1]
SECTIONS = ("step", "reset", "render", "profiles", "batch", "memory", "workers", "digests", "physics", "pins",
            "feasible", "demos", "records")  # fmt: skip
SUITE, TASK = "libero_object", 0
SIZE = 128


def interleaved(a: Callable[[], object], b: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median seconds per call of a and of b, called in turn (after one warm-up call each)."""
    a(), b()
    times_a, times_b = [], []
    for _ in range(repeats):
        for fn, times in ((a, times_a), (b, times_b)):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
    return statistics.median(times_a), statistics.median(times_b)


def row(label: str, seconds: float, base: float | None = None, note: str = "") -> None:
    ratio = f"x{seconds / base:6.2f}" if base else " " * 7
    print(f"  {label:52s} {seconds * 1e3:9.1f} ms  {ratio}  {note}")


def header() -> None:
    from evabench.sim.render import gl_strings

    gl = gl_strings() or {}
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())  # fmt: skip
    print(f"evabench bench, {dt.datetime.now(dt.UTC).isoformat(timespec='minutes')}")
    print(f"machine: {cpu}, {os.cpu_count()} CPUs; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"GL: {gl.get('renderer')}; {gl.get('version')}; MUJOCO_GL={os.environ.get('MUJOCO_GL')}")
    print(f"LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS')}; scene {SUITE} task {TASK}, cameras {SIZE}x{SIZE}")


def actions(n: int) -> np.ndarray:
    return np.random.default_rng(0).uniform(-0.5, 0.5, size=(n, 7))


# -- step ---------------------------------------------------------------------------------------------


def stock_env():
    """LIBERO's OffScreenRenderEnv as its users build it (agentview and wrist images), at init state 0."""
    from libero.libero.envs import OffScreenRenderEnv

    from evabench.sim import suites

    env = OffScreenRenderEnv(bddl_file_name=suites.task_info(SUITE, TASK).bddl_file,
                             camera_heights=SIZE, camera_widths=SIZE)  # fmt: skip
    env.seed(0)
    env.reset()
    env.set_init_state(suites.init_states(SUITE, TASK)[0])
    return env


def step_pair(drawing: Drawing, repeats: int) -> tuple[float, float]:
    """Seconds per step of evabench (step + observe) and of LIBERO's OffScreenRenderEnv.step, same actions;
    LIBERO's loop runs in a process of its own (bench/libero_loop.py says why), one step per line sent."""
    from evabench.sim.scene import LiberoScene

    loop = subprocess.Popen([sys.executable, "-m", "bench.libero_loop"], cwd=REPO, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)  # fmt: skip
    assert loop.stdout.readline().strip() == "ready", "LIBERO's loop did not start"
    scene = LiberoScene(SUITE, TASK, cameras=(Camera("agentview", SIZE, SIZE), Camera("wrist", SIZE, SIZE)),
                        drawing=drawing)  # fmt: skip
    scene.reset(0)
    stream = iter(np.tile(actions(50), (2 * repeats + 4, 1)))

    def ours():
        scene.step(next(stream))
        scene.observe()

    def theirs():
        loop.stdin.write("step\n")
        loop.stdin.flush()
        loop.stdout.readline()

    try:
        return interleaved(ours, theirs, repeats)
    finally:
        scene.close()
        loop.stdin.close()
        loop.wait(60)


def bench_step(repeats: int) -> None:
    print("\nstep: physics and both cameras' images, the same actions, against LIBERO's OffScreenRenderEnv.step")
    for drawing, name in ((STOCK_DRAWING, "stock profile"), (Drawing(antialias=False), "stock, no anti-aliasing"),
                          (PROFILES["fast"].drawing, "fast profile")):  # fmt: skip
        t_ours, t_theirs = step_pair(drawing, repeats)
        row(f"evabench step + observe, {name}", t_ours, t_theirs, f"of LIBERO's, {t_theirs * 1e3:.1f} ms beside it")


# -- reset --------------------------------------------------------------------------------------------


def bench_reset(repeats: int) -> None:
    from libero.libero.envs.env_wrapper import ControlEnv

    from evabench.sim import suites
    from evabench.sim.scene import LiberoScene

    info, state = suites.task_info(SUITE, TASK), suites.init_states(SUITE, TASK)[0]
    envs = {hard: ControlEnv(bddl_file_name=info.bddl_file, has_renderer=False, has_offscreen_renderer=False,
                             use_camera_obs=False, hard_reset=hard) for hard in (True, False)}  # fmt: skip

    def libero(hard):
        def reset():
            envs[hard].reset()
            envs[hard].set_init_state(state)

        return reset

    scene = LiberoScene(SUITE, TASK, cameras=(Camera("agentview", SIZE, SIZE), Camera("wrist", SIZE, SIZE)))
    hard, ours = interleaved(libero(True), lambda: scene.reset(1), max(3, repeats // 4))
    soft, ours_again = interleaved(libero(False), lambda: scene.reset(1), repeats)
    _, first_obs = interleaved(lambda: scene.reset(1), scene.observe, repeats)
    print("\nreset to an official init state (no observation)")
    row("LIBERO hard reset (rebuilds the XML)", hard)
    row("LIBERO soft reset", soft, hard, "of hard")
    row("evabench reset", statistics.median([ours, ours_again]), hard, f"of hard ({hard / ours:.0f}x faster)")
    row("evabench's first observation, apart (both cameras)", first_obs)
    scene.close()
    for env in envs.values():
        env.close()


# -- render knobs --------------------------------------------------------------------------------------


def knob(scene, apply: Callable[[bool], None]) -> Callable[[], dict]:
    """scene.observe with a knob turned (apply(False)) for the call, then back (apply(True))."""

    def observe():
        apply(False)
        try:
            return scene.observe().images
        finally:
            apply(True)

    return observe


def render_knobs(suite: str, repeats: int) -> None:
    import mujoco

    from evabench.sim import render
    from evabench.sim.scene import LiberoScene
    from evabench.spec import load_spec

    variations = load_spec(REPO / "benchmark_specs" / "smoke.yaml").variations
    cameras = (Camera("agentview", SIZE, SIZE), Camera("wrist", SIZE, SIZE))
    scene = LiberoScene(suite, TASK, variations=variations, cameras=cameras, drawing=Drawing(antialias=False))
    scene.reset(1)
    reference = scene.observe().images
    real_cull = render.cull_outside_view

    def culling(on):
        render.cull_outside_view = real_cull if on else (lambda view, shape: 0)

    def reflections(on):
        for renderer in scene.renderer._renderers.values():
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = on

    print(f" {suite}")
    for label, turned in (("frustum culling off (draw every geom)", knob(scene, culling)),
                          ("mirror reflections off", knob(scene, reflections))):  # fmt: skip
        t_default, t_knob = interleaved(scene.observe, turned, repeats)
        images = turned()
        change = ", ".join(f"{k} {np.abs(v.astype(int) - reference[k]).mean():.3f}" for k, v in images.items())
        row(label, t_knob, t_default, f"image change: {change} levels")
    lit = LiberoScene(suite, TASK, variations=variations, cameras=cameras, drawing=Drawing(antialias=False))
    lit.reset(1, "illumination", (0.05, -0.1, 0.15, 1.5))
    t_lit, t_clean = interleaved(lit.observe, scene.observe, repeats)
    row("default render of a clean step", t_clean)
    row("an illumination step (the added light's pass)", t_lit, t_clean, "of a clean one")
    stock = LiberoScene(suite, TASK, cameras=cameras, drawing=Drawing(antialias=True))
    stock.reset(1)
    t_stock, t_fast = interleaved(stock.observe, scene.observe, repeats)
    change = np.abs(stock.observe().images["agentview"].astype(int) - reference["agentview"]).mean()
    row("4x multisampling (the stock render)", t_stock, t_fast, f"of none; image change {change:.3f} levels")
    for opened in (scene, lit, stock):
        opened.close()


def bench_render(repeats: int) -> None:
    print("\nrender knobs: both cameras at a fixed state; cost against the default, and the image change")
    for suite in ("libero_object", "libero_spatial"):
        render_knobs(suite, repeats)


# -- profiles -----------------------------------------------------------------------------------------

#: Against the lite spec's drawing (the stock profile without anti-aliasing): the fast profile's knobs one
#: at a time, other mesh pitches, and the whole profile.
PROFILE_STEPS = (
    ("mirror reflections off", Drawing(antialias=False, reflections=False)),
    ("boxes of 4x4 quads (MuJoCo's default)", Drawing(antialias=False, box_quads=4)),
    *((f"meshes clustered at {mm:g} mm", Drawing(antialias=False, mesh_cell_mm=mm)) for mm in (2.0, 3.0, 4.0)),
    (f"the fast profile v{PROFILES['fast'].version}, all of it", PROFILES["fast"].drawing),
)


def profile_rows(suite: str, repeats: int) -> None:
    from evabench.sim.render import SceneRenderer
    from evabench.sim.scene import LiberoScene
    from evabench.spec import load_spec

    variations = load_spec(REPO / "benchmark_specs" / "smoke.yaml").variations
    cameras = (Camera("agentview", SIZE, SIZE), Camera("wrist", SIZE, SIZE))
    scene = LiberoScene(suite, TASK, variations=variations, cameras=cameras, drawing=Drawing(antialias=False))

    def drawn(renderer):
        return lambda: renderer.render(scene.data)

    stock = SceneRenderer(scene.model, cameras, drawing=STOCK_DRAWING, added_light=scene.added_light)
    print(f" {suite}")
    for state, reset in (("clean", (1,)), ("lit", (1, "illumination", (0.05, -0.1, 0.15, 1.5)))):
        scene.reset(*reset)
        base, truth = scene.renderer.render(scene.data), stock.render(scene.data)
        for label, drawing in PROFILE_STEPS:
            other = SceneRenderer(scene.model, cameras, drawing=drawing, added_light=scene.added_light)
            t_base, t_other = interleaved(drawn(scene.renderer), drawn(other), repeats)
            images = other.render(scene.data)
            lite = np.mean([np.abs(v.astype(int) - base[k]).mean() for k, v in images.items()])
            stocks = np.mean([np.abs(v.astype(int) - truth[k]).mean() for k, v in images.items()])
            row(f"{state}: {label}", t_other, t_base, f"image change {lite:.3f} levels ({stocks:.3f} from stock)")
            other.close()
    stock.close()
    scene.close()


def bench_profiles(repeats: int) -> None:
    print("\nrender profiles: both cameras at a fixed state, against the lite spec's drawing (stock, no")
    print("anti-aliasing); mean image change over both cameras, from it and from the stock profile's image")
    for suite in ("libero_object", "libero_spatial"):
        profile_rows(suite, repeats)


# -- batch --------------------------------------------------------------------------------------------


def bench_batch(repeats: int) -> None:
    from evabench.policy import task_context
    from evabench.sim.scene import LiberoScene
    from evabench.submission import load_submission

    policy = load_submission(REPO / "submissions" / "visuomotor").load_policy().policy
    with LiberoScene(SUITE, TASK, cameras=policy.interface.cameras) as scene:
        scene.reset(0)
        observations = []
        for i in range(10):
            scene.step(actions(10)[i])
            observations.append(scene.observe())
    tasks = [task_context(SUITE, TASK, seed=i, slot=i) for i in range(10)]
    for task in tasks:
        policy.reset(task)

    def one_by_one():
        for obs in observations:
            policy.act(obs)

    t_batch, t_single = interleaved(lambda: policy.act_batch(observations, tasks), one_by_one, repeats)
    print("\nthe visuomotor policy, a population of 10 observations")
    row("10 act calls", t_single)
    row("one act_batch of 10", t_batch, t_single, "of 10 calls")


# -- memory -------------------------------------------------------------------------------------------

MEMORY_PROBE = r"""
import json, sys
from pathlib import Path

submission, spec_path = Path(sys.argv[1]), Path(sys.argv[2])
out, notes = {}, {}


def rss():
    fields = dict(line.split(":", 1) for line in Path("/proc/self/status").read_text().splitlines())
    return int(fields["VmRSS"].split()[0]) / 1024


def mark(label):
    out.setdefault(label, rss())


import evabench

mark("interpreter + evabench")
import evabench.sim.render, evabench.sim.scene
from libero.libero.envs.env_wrapper import ControlEnv

mark("+ LIBERO, robosuite and MuJoCo imported")
# The first scene's build, split where its renderer is made: before it, the robosuite env with its MjModel and
# MjData; after it, the GL context with the textures and meshes uploaded.
renderer_init = evabench.sim.render.SceneRenderer.__init__


def hooked(self, model, *args, **kwargs):
    mark("+ one scene's robosuite env, MjModel and MjData")
    renderer_init(self, model, *args, **kwargs)
    mark("+ its renderer for both cameras (GL context, uploads)")


evabench.sim.render.SceneRenderer.__init__ = hooked
from evabench.policy import task_context
from evabench.sim.render import Camera
from evabench.sim.scene import LiberoScene
from evabench.spec import load_spec

spec = load_spec(spec_path)
cameras = (Camera("agentview", 128, 128), Camera("wrist", 128, 128))


def scene(task):
    made = LiberoScene("libero_object", task, variations=spec.variations, cameras=cameras)
    made.reset(0)
    made.observe()
    return made


scenes = [scene(0)]
mark("+ the scene built, one observation drawn")
m, d = scenes[0].model, scenes[0].data
pixels = [int(m.tex_width[t] * m.tex_height[t]) * (6 if m.tex_type[t] and m.tex_width[t] == m.tex_height[t] else 1)
          for t in range(m.ntex)]
notes["MjModel buffer (MiB)"] = m.nbuffer / 2**20
notes["  of it texture pixels (MiB)"] = m.tex_data.nbytes / 2**20
notes["  textures as llvmpipe stores them: RGBA + mipmaps (MiB)"] = sum(pixels) * 4 * 4 / 3 / 2**20
notes["MjData arena in use (MiB)"] = d.maxuse_arena / 2**20
import torch

mark("+ torch imported")
from evabench.submission import load_submission

policy = load_submission(submission).load_policy().policy
policy.reset(task_context("libero_object", 0, 0))
policy.act(scenes[0].observe())
mark("+ the visuomotor policy, one act")
illumination = scenes[0].variations["illumination"]
scenes[0].reset(0, "illumination", illumination.space.to_physical([0.0] * illumination.space.dim))
scenes[0].observe()
mark("+ a lit observation with shadows (the shadow map's pass)")
for task in (1, 2, 3):
    scenes.append(scene(task))
mark("+ 3 more scenes, one observation each (a worker's cache of 4)")
print(json.dumps({"rss": out, "notes": notes}))
"""

MEMORY_SPEC = REPO / "benchmark_specs" / "eva-libero-v1.yaml"


def memory_probe(tree: Path) -> dict:
    """What the probe measures with evabench imported from `tree` (run there: `python -c` looks first in its folder)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    args = [sys.executable, "-c", MEMORY_PROBE, str(REPO / "submissions" / "visuomotor"), str(MEMORY_SPEC)]
    out = subprocess.run(args, capture_output=True, text=True, timeout=1800, cwd=tree, env=env)
    if out.returncode != 0:
        raise RuntimeError(f"memory probe failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def bench_memory(repeats: int, baseline: str | None = None) -> None:
    """Resident memory as a worker's parts load; beside it, with `baseline`, the same from that commit's evabench."""
    columns = {"this tree": memory_probe(REPO)}
    if baseline:
        with tempfile.TemporaryDirectory(prefix="evabench-baseline-") as tree:
            archive = subprocess.run(["git", "archive", baseline, "evabench"], cwd=REPO, capture_output=True,
                                     check=True).stdout  # fmt: skip
            subprocess.run(["tar", "-x", "-C", tree], input=archive, check=True)
            columns[baseline] = memory_probe(Path(tree))
    print(f"\nresident memory (RSS, MiB) of a worker process as its parts load, one process, in order; scenes with"
          f" {MEMORY_SPEC.name}'s variations")  # fmt: skip
    print(f"  {'':62s}" + "".join(f"{name:>22s}" for name in columns))
    labels = list(next(iter(columns.values()))["rss"])
    previous = dict.fromkeys(columns, 0.0)
    for label in labels:
        cells = []
        for name, probe in columns.items():
            mib = probe["rss"][label]
            cells.append(f"{mib:9.0f} ({mib - previous[name]:+6.0f})")
            previous[name] = mib
        print(f"  {label:62s}" + "".join(f"{cell:>22s}" for cell in cells))
    for label in next(iter(columns.values()))["notes"]:
        print(f"  {label:62s}" + "".join(f"{probe['notes'][label]:>22.0f}" for probe in columns.values()))


# -- workers ------------------------------------------------------------------------------------------


def bench_workers(repeats: int) -> None:
    spec = REPO / "tests" / "specs" / "tiny.yaml"
    submission = REPO / "tests" / "plugins" / "toy_camera"
    runs = tempfile.mkdtemp(prefix="evabench-bench-")
    env = {**os.environ, "PYTHONPATH": str(REPO)}

    def run(*args: str) -> float:
        out = Path(runs) / str(len(os.listdir(runs)))
        start = time.perf_counter()
        # the whole command: start-up (each worker builds its scene) included, as a user waits for it
        subprocess.run([sys.executable, "-m", "evabench.cli", "run", str(spec), "--submission", str(submission),
                        "--out", str(out), "--no-frames", *args], check=True, capture_output=True, env=env,
                       cwd=REPO, timeout=3600)  # fmt: skip
        seconds = time.perf_counter() - start
        episodes = len((out / "episodes.jsonl").read_text().splitlines())
        return seconds / episodes

    print(f"\na whole run: {spec.relative_to(REPO)} (one task, 6-step episodes) with a toy camera policy;"
          " wall clock per episode, start-up included")  # fmt: skip

    def alternated(a: list[str], b: list[str], rounds: int) -> tuple[float, float]:
        """Median seconds per episode of the runs a and b, run in turn."""
        pairs = [(run(*a), run(*b)) for _ in range(rounds)]
        return statistics.median(x for x, _ in pairs), statistics.median(y for _, y in pairs)

    local_one, local_two = ["--workers", "1"], ["--workers", "2"]
    try:
        one, two = alternated(local_one, local_two, max(1, repeats // 10))
        row("local, 1 worker", one)
        row("local, 2 workers", two, one, "of 1 worker")
        ray_two, two_again = alternated([*local_two, "--executor", "ray"], local_two, 1)
        row("Ray (local cluster), 2 workers", ray_two, two_again, "of local, 2 workers")
    finally:
        shutil.rmtree(runs, ignore_errors=True)


# -- digests -------------------------------------------------------------------------------------------


def digest_rows(drawing: Drawing, name: str, repeats: int) -> None:
    from evabench.harness import records as rec
    from evabench.sim.scene import LiberoScene

    scene = LiberoScene(SUITE, TASK, cameras=(Camera("agentview", SIZE, SIZE), Camera("wrist", SIZE, SIZE)),
                        drawing=drawing)  # fmt: skip
    bare = LiberoScene(SUITE, TASK, cameras=())
    scene.reset(0)
    bare.reset(0)
    recorded_actions, replayed_actions = (iter(np.tile(actions(50), (4 * repeats + 8, 1))) for _ in range(2))
    seen = [scene.observe()]

    def recorded():
        scene.step(next(recorded_actions))
        seen[0] = scene.observe()
        scene.success()

    def replayed():
        bare.step(next(replayed_actions))
        bare.success()
        bare.state_digest()

    t_recorded, t_replayed = interleaved(recorded, replayed, repeats)
    t_state, t_observation = interleaved(scene.state_digest, lambda: rec.observation_digest(seen[0]), repeats)
    row(f"{name}: step + observe + success check", t_recorded)
    row("  the state's digest", t_state, t_recorded, f"of the step ({t_state * 1e6:.0f} us)")
    row("  the observation's digest (both cameras)", t_observation, t_recorded,
        f"of the step ({t_observation * 1e6:.0f} us)")  # fmt: skip
    row("  a replay step: physics, success, state digest", t_replayed, t_recorded, "of the recorded step")
    scene.close()
    bare.close()


def bench_digests(repeats: int) -> None:
    print("\ndigests: a record's per-step digests, and a replay step (no rendering) against a recorded step")
    for drawing, name in ((STOCK_DRAWING, "stock profile"), (PROFILES["fast"].drawing, "fast profile")):
        digest_rows(drawing, name, repeats)


# -- physics -------------------------------------------------------------------------------------------


def robosuite_step(scene, action) -> None:
    """A control step as robosuite's env.step takes it (less its observables): forward, controller, mj_step."""
    sim, env = scene.env.sim, scene.env
    policy_step = True
    for _ in range(scene._substeps):
        sim.forward()
        env._pre_action(np.asarray(action, dtype=np.float64), policy_step)
        sim.step()
        policy_step = False
        if scene._clock.update():
            scene._observe_now()
    env.timestep += 1
    env.cur_time += env.control_timestep
    env._post_process()
    scene.steps += 1


def bench_physics(repeats: int) -> None:
    from evabench.sim.scene import LiberoScene

    ours, theirs = LiberoScene(SUITE, TASK, cameras=()), LiberoScene(SUITE, TASK, cameras=())
    ours.reset(0)
    theirs.reset(0)
    streams = [iter(np.tile(actions(50), (4 * repeats + 8, 1))) for _ in range(2)]
    same = []

    def split():
        ours.step(next(streams[0]))

    def loop():
        robosuite_step(theirs, next(streams[1]))
        same.append(ours.state_digest() == theirs.state_digest())

    t_split, t_loop = interleaved(split, loop, repeats)
    print(f"\nphysics: a control step with no cameras (25 substeps), {SUITE} task {TASK}, the same actions both ways")
    row("robosuite's substep loop (forward, controller's forward, mj_step)", t_loop)
    row("evabench's (mj_step1, controller, mj_step2)", t_split, t_loop, "of robosuite's")
    print(f"  the same state after every step: {'yes' if all(same) else 'NO'} ({len(same)} steps)")
    ours.close()
    theirs.close()


# -- pins ----------------------------------------------------------------------------------------------

PINS_PROBE = r"""
import json, statistics, sys, time
from pathlib import Path
import evabench
from evabench import numerics
version, repeats, submission = int(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3])
if version >= 3:
    numerics.pin(may_restart=False)
from evabench.sim.render import PROFILE_VERSIONS, Camera
from evabench.sim.scene import LiberoScene
from evabench.submission import load_submission
from evabench.policy import task_context
policy = load_submission(submission).load_policy().policy
if version >= 3:
    numerics.pin_torch()
began = time.perf_counter()
scene = LiberoScene("libero_object", 0, cameras=policy.interface.cameras,
                    drawing=PROFILE_VERSIONS[("stock", version)].drawing)
build = time.perf_counter() - began
scene.reset(0)
policy.reset(task_context("libero_object", 0, seed=0))
frames, acts = [], []
for i in range(repeats):
    began = time.perf_counter(); seen = scene.observe(); frames.append(time.perf_counter() - began)
    began = time.perf_counter(); action = policy.act(seen); acts.append(time.perf_counter() - began)
    scene.step(action)
print(json.dumps({"build": build, "frame": statistics.median(frames), "act": statistics.median(acts),
                  "pinned": numerics.pinned()}))
"""


def bench_pins(repeats: int) -> None:
    clean = {k: v for k, v in os.environ.items() if k not in PINS}

    def probe(version: int) -> dict:
        env = {**clean, **(PINS if version >= 3 else {})}
        args = [sys.executable, "-c", PINS_PROBE, str(version), str(repeats), str(REPO / "submissions" / "visuomotor")]
        out = subprocess.run(args, capture_output=True, text=True, env=env, cwd=REPO, timeout=1800, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    rounds = max(2, repeats // 10)
    pairs = [(probe(3), probe(2)) for _ in range(rounds)]
    assert all(three["pinned"] and not two["pinned"] for three, two in pairs)
    print(f"\npinned numerics (stock profile v3) against v2, LIBERO-Object task 0 with the visuomotor policy's cameras;"
          f" {rounds} processes a side, in turn")  # fmt: skip
    for key, label in (("build", "a scene's build (v3: sRGB mipmaps on the CPU)"), ("frame", "a 2-camera frame"),
                       ("act", "a visuomotor act (v3: one torch thread, no oneDNN)")):  # fmt: skip
        three = statistics.median(p[key] for p, _ in pairs)
        two = statistics.median(q[key] for _, q in pairs)
        row(f"{label}, v2", two)
        row(f"{label}, v3 pinned", three, two, "of v2")


# -- feasible ------------------------------------------------------------------------------------------

FEASIBLE_SPEC = """\
name: bench-feasible
version: 1
seed: 20261217
render: {backend: egl, profile: fast, profile_version: 1}
suites:
  libero_spatial: {tasks: [1], init_states: {first: 2}, max_steps: 200}
variations:
  rotation:
    settle_steps: 10
    params:
      yaw: {low: -180, high: 180, unit: deg}
      pitch: {low: -90, high: 90, unit: deg}
      roll: {low: -180, high: 180, unit: deg}
protocol:
  wait_steps: 10
  random: {episodes_per_task: 0}
  optimized: {optimizer: cma, population: CANDIDATES, generations: 1, sigma0: 0.9}
  early_stopping: {enabled: false}
  evaluation: {episodes_per_task: 1}
"""
"""The ablation spec's task 1, init states and rotation space; one generation of candidates drawn as its fixed-large
arm draws them (sigma0 0.9, over most of the space), so that some fail and the oracle runs."""


def bench_feasible(repeats: int) -> None:
    """Two whole runs of the same candidates (the same seeds), without and with protocol.feasibility, in turn."""
    candidates = 8 if repeats >= 20 else 2
    submission = REPO / "submissions" / "visuomotor-spatial"
    runs = Path(tempfile.mkdtemp(prefix="evabench-bench-"))
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    text = FEASIBLE_SPEC.replace("CANDIDATES", str(candidates))
    specs = {"without": runs / "without.yaml", "with": runs / "with.yaml"}
    specs["without"].write_text(text)
    specs["with"].write_text(text + "  feasibility: {}\n")
    print(
        f"\nthe oracle inside the search: {candidates} candidates on libero_spatial task 1 (rotation, the "
        "ablation spec's space, 200-step limit, fast profile) by visuomotor-spatial, 1 worker; two runs in turn"
    )

    def run(name: str) -> tuple[float, list[dict]]:
        out = runs / name
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "evabench.cli", "run", str(specs[name]), "--submission",
                        str(submission), "--out", str(out), "--no-frames", "--quiet"], check=True,
                       capture_output=True, env=env, cwd=REPO, timeout=3600)  # fmt: skip
        seconds = time.perf_counter() - start
        records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
        return seconds, [r for r in records if r["phase"] == "optimized"]

    try:
        plain_wall, plain = run("without")
        checked_wall, checked = run("with")
    finally:
        shutil.rmtree(runs, ignore_errors=True)
    outcomes = [[(r["actions_sha256"], r["success"]) for r in side] for side in (plain, checked)]
    same = outcomes[0] == outcomes[1]
    policy = statistics.median(r["wall_seconds"] for r in plain)
    row("a candidate without the check (the policy's episode)", policy)
    with_oracle = statistics.median(r["wall_seconds"] + r["oracle_seconds"] for r in checked)
    row("a candidate with it (the policy's, then the oracle's)", with_oracle, policy, "of without")
    ran = [r for r in checked if r["oracle"] is not None]
    if ran:
        own = statistics.median(r["wall_seconds"] for r in ran)
        row("the oracle's episode, where it ran", statistics.median(r["oracle_seconds"] for r in ran), own,
            "of the policy's episode before it")  # fmt: skip
        steps = statistics.median(r["oracle"]["steps"] for r in ran)
        print(f"  the oracle ran after the {len(ran)} of {len(checked)} candidates that failed (a success needs "
              f"none) and solved {sum(r['oracle']['success'] for r in ran)}; median {steps:g} steps, the policy's "
              f"{statistics.median(r['steps'] for r in ran):g}")  # fmt: skip
    extra = sum(r["oracle_seconds"] for r in checked) / len(checked)
    print(
        f"  oracle time per candidate, failures or not: {extra * 1e3:.0f} ms; whole runs (start-up, clean and Best "
        f"included): {plain_wall:.0f} s without, {checked_wall:.0f} s with"
    )
    print(f"  the same candidates and policy episodes both ways: {'yes' if same else 'NO'}")


def bench_demos(repeats: int) -> None:
    """One oracle demonstration recorded whole and keeping every 3rd step (`evabench demos --every 3`), in turn,
    in one process (scenes built once): the kept steps are the whole one's at those indices."""
    import h5py

    from evabench.data import demos

    suite, task, init = "libero_spatial", 0, 10
    plan = demos.DemoPlan(suite=suite, tasks=(task,), inits=(init,), cameras=(Camera("agentview", SIZE, SIZE),
                          Camera("wrist", SIZE, SIZE)), max_steps=220, seed=0, noise=0.1, profile="fast",
                          profile_version=PROFILES["fast"].version)  # fmt: skip
    plans = {1: plan, 3: dataclasses.replace(plan, every=3)}
    collectors = {n: demos.Collector(p) for n, p in plans.items()}
    folder = Path(tempfile.mkdtemp(prefix="evabench-bench-"))
    job = demos.DemoJob(task, init)
    try:
        whole, third = interleaved(lambda: collectors[1].collect(job, folder / "1"),
                                   lambda: collectors[3].collect(job, folder / "3"), max(1, repeats // 5))  # fmt: skip
        with h5py.File(folder / "1" / demos.EPISODES_DIR / job.file, "r") as a, \
                h5py.File(folder / "3" / demos.EPISODES_DIR / job.file, "r") as b:  # fmt: skip
            same = all(np.array_equal(a["demo"][k][()][::3], b["demo"][k][()])
                       for k in ("actions", "states", "obs/agentview_rgb", "obs/eye_in_hand_rgb"))  # fmt: skip
            steps = int(a["demo"].attrs["num_samples"])
    finally:
        for collector in collectors.values():
            collector.close()
        shutil.rmtree(folder, ignore_errors=True)
    print(f"\na demonstration ({suite} task {task}, init state {init}, fast profile, 2 cameras {SIZE}x{SIZE}, "
          f"{steps} steps), one episode a call")  # fmt: skip
    row("every step kept (drawn)", whole)
    row("every 3rd step kept (--every 3)", third, whole, "of every step")
    print(
        f"  per step: {whole / steps * 1e3:.1f} ms against {third / steps * 1e3:.1f} ms; the kept steps the "
        f"whole one's, bit for bit: {'yes' if same else 'NO'}"
    )


# -- records -------------------------------------------------------------------------------------------


def bench_records(repeats: int) -> None:
    from evabench import validation

    result = REPO / "leaderboard" / "eva-libero-ablations-efficient" / "visuomotor-spatial"
    records = [json.loads(line) for line in (result / "episodes.jsonl").read_text().splitlines()]
    schema = validation.load_schema("episode.schema.json")
    walk = validation._Checked  # the same validator without the fast path: every element walked
    same = all(validation.schema_problems(r, schema) == [] and not list(walk(schema).iter_errors(r)) for r in records)

    def fast():
        for r in records:
            validation.schema_problems(r, schema)

    def full():
        for r in records:
            list(walk(schema).iter_errors(r))

    t_fast, t_full = interleaved(fast, full, max(3, repeats // 4))
    steps = sum(r["steps"] for r in records)
    print(f"\nrecords: schema validation of {len(records)} records ({steps} steps) of {result.parent.name}")
    row("the full element walk (jsonschema's items)", t_full)
    row("the fast path for plainly valid arrays", t_fast, t_full, "of the full walk")
    print(f"  per record: {t_full / len(records) * 1e3:.2f} ms against {t_fast / len(records) * 1e3:.2f} ms; "
          f"both find every record valid: {'yes' if same else 'NO'}")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=SECTIONS, default=list(SECTIONS))
    parser.add_argument("--repeats", type=int, default=20, help="calls of each side per measurement")
    parser.add_argument("--quick", action="store_true", help="5 repeats: a check that every section runs")
    parser.add_argument("--memory-baseline", metavar="COMMIT", help="memory: also measure this commit's evabench")
    args = parser.parse_args()
    repeats = 5 if args.quick else args.repeats
    header()
    for section in args.only:
        if section == "memory":
            bench_memory(repeats, args.memory_baseline)
        else:
            globals()[f"bench_{section}"](repeats)


if __name__ == "__main__":
    main()
