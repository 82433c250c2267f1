"""`evabench adversarial-data RUN --out DIR`: the configurations a run's search found, as a demonstration plan.

For every search of a finished run (a task and variation), the plan lists the worst configurations the search
found and samples of its final distribution, each paired with an init state of the task that the run's spec
never evaluates (the hold-out: no evaluation init state reaches the training data, checked here). The oracle
then demonstrates each one in the varied scene (`evabench demos --plan DIR`, resumable like every collection):

- under a rotation it acts in the rotated scene, grasping the object as it lies; episodes it cannot finish are
  not kept, and the plan lists more configurations than it keeps so that a group can still fill up;
- it sees no camera, so under illumination and patch it acts exactly as in the clean scene from the same init
  state, and its episode is the clean trajectory seen under the adversarial visuals: the paper's paired
  example. Each such episode names its pair (the task and init state of the clean episode).

The configurations come only from the run given, so an evaluation that searches afresh (another run) does not
see them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from evabench.data.demos import DemoJob, DemoPlan
from evabench.errors import UserError
from evabench.search.optimizer import Distribution
from evabench.seeding import derive_rng
from evabench.sim import suites
from evabench.sim.render import Camera
from evabench.variations import make_variation

#: Listed configurations per kept demonstration of a group (the oracle fails some rotations).
OVERSAMPLE = 2


def adversarial_plan(run: Path, spec_path: Path | None, *, per_task: int, inits: tuple[int, ...] | None,
                     seed: int, oversample: int = OVERSAMPLE) -> DemoPlan:  # fmt: skip
    """The plan of demonstrations under the configurations the run `run` found (see the module's docstring)."""
    from evabench.audit.runfolder import load_run
    from evabench.spec import load_spec

    summary, manifest, _, problems = load_run(run)
    if problems:
        raise UserError(f"{run}: {problems[0]} (check it with evabench verify)")
    spec = load_spec(spec_path or manifest.get("spec_path") or "")
    if spec.hash != summary["spec"]["hash"]:
        raise UserError(f"{spec.source}: not the spec {run} ran (hash {spec.hash[:12]}, the run's "
                        f"{summary['spec']['hash'][:12]}); name the spec with --spec")  # fmt: skip
    searches = [s for s in summary["searches"] if s.get("final") and "cov" in s["final"]]
    if not searches:
        raise UserError(f"{run}: its summary holds no finished search to take configurations from")
    suite_names = {s["suite"] for s in searches}
    if len(suite_names) != 1:
        raise UserError(f"{run}: searches of several suites ({', '.join(sorted(suite_names))}); a plan holds one")
    suite = spec.suite(suite_names.pop())
    tasks = sorted({s["task"] for s in searches})
    available = min(suites.num_init_states(suite.name, t) for t in tasks)
    training = inits if inits is not None else tuple(i for i in range(available) if i not in suite.init_states)
    overlap = sorted(set(training) & set(suite.init_states))
    if overlap:
        raise UserError(f"--inits: {', '.join(map(str, overlap))} are init states the run evaluates; "
                        "demonstrations must come from others")  # fmt: skip
    if not training or max(training) >= available:
        raise UserError(f"--inits: {suite.name}'s tasks have init states 0-{available - 1}")
    cameras = tuple(Camera(name, h, w) for name, h, w in manifest["submission"]["cameras"])
    episodes = []
    for search in sorted(searches, key=lambda s: (s["task"], s["variation"])):
        episodes += _group(spec, search, per_task * oversample, training, seed)
    return DemoPlan(
        suite=suite.name,
        tasks=tuple(tasks),
        inits=tuple(sorted(training)),
        cameras=cameras,
        max_steps=suite.max_steps,
        wait_steps=spec.protocol.wait_steps,
        antialias=spec.render.antialias,
        observed_at=spec.render.observed_at,
        seed=seed,
        keep_failures=False,
        spec=str(spec.source),
        spec_hash=spec.hash,
        episodes=tuple(episodes),
        keep_per_group=per_task,
    )


def _group(spec, search: dict[str, Any], count: int, inits: tuple[int, ...], seed: int) -> list[DemoJob]:
    """`count` configurations of one search: its worst ones first, then samples of its final distribution."""
    suite, task, kind = search["suite"], search["task"], search["variation"]
    space = make_variation(spec.variations[kind]).space
    worst = [(tuple(float(w["params"][n]) for n in space.names), f"worst {w['key']}") for w in search["worst"]]
    worst = worst[:count]
    final = search["final"]
    dist = Distribution(np.array(final["center"]), np.array(final["cov"]), final.get("mapping", "clip"))
    rng = derive_rng(seed, "adversarial", suite, task, kind)
    sampled = [(tuple(float(v) for v in space.to_physical(z)), "final distribution")
               for z in dist.sample(rng, count - len(worst))]  # fmt: skip
    order = derive_rng(seed, "adversarial-inits", suite, task, kind).permutation(len(inits))
    return [
        DemoJob(task, int(inits[order[i % len(inits)]]), kind, params, source, i)
        for i, (params, source) in enumerate(worst + sampled)
    ]
