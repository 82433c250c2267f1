"""`evabench validate`, `ls`, `plan` and `preview`: the specs, what they hold, what they cost to run, and what a
variation looks like."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from evabench.cli.common import MAX_ERROR_LINE, use_backend_of
from evabench.errors import SpecError, UserError, clip

STANDARD_SPEC = Path("benchmark_specs/eva-libero-v1.yaml")


def register(sub) -> None:
    p = sub.add_parser("validate", help="check benchmark specs")
    p.add_argument("specs", nargs="+", type=Path, metavar="SPEC")
    p.set_defaults(handler=cmd_validate)

    p = sub.add_parser("ls", help="list suites, tasks and variations (with a spec's bounds)")
    p.add_argument("spec", nargs="?", type=Path, metavar="SPEC", help=f"default: {STANDARD_SPEC}")
    p.add_argument("--suite", help="only this suite")
    p.set_defaults(handler=cmd_ls)

    p = sub.add_parser("plan", help="the episodes, policy steps and hours a spec costs, at most and as recorded")
    p.add_argument("spec", type=Path, metavar="SPEC")
    p.add_argument("--only", help="the part of the spec to plan, as for run (suite=...,task=...,variation=...)")
    p.add_argument("--submission", metavar="NAME", help="compare with its result of this spec under --results")
    p.add_argument("--results", type=Path, default=Path("leaderboard"), help="filed results (default: leaderboard)")
    p.add_argument("--run", type=Path, metavar="DIR", help="compare with this run folder (finished or not)")
    p.add_argument(
        "--seconds-per-step",
        type=float,
        metavar="S",
        help="the rate to cost at (default: measured from the result or run compared with)",
    )
    p.add_argument("--workers", type=int, default=1, help="equal workers sharing the episodes (default 1)")
    p.add_argument("--price-per-hour", type=float, metavar="P", help="what an hour of one worker's machine costs")
    p.set_defaults(handler=cmd_plan)

    p = sub.add_parser("preview", help="render what the policy would see under a variation")
    p.add_argument("spec", type=Path, metavar="SPEC")
    p.add_argument("--suite", required=True)
    p.add_argument("--task", type=int, default=0)
    p.add_argument("--init", type=int, default=0, help="init-state index")
    p.add_argument("--variation", help="rotation, illumination or patch (default: clean)")
    p.add_argument("--params", help="physical values, e.g. x=0.1,y=0.2,sigma=0.15,intensity=1.5")
    p.add_argument("--random", type=int, metavar="K", help="K parameter vectors from the spec's bounds and seed")
    p.add_argument("--camera", default="agentview", help="agentview (default) or wrist")
    p.add_argument("--size", type=int, default=256, help="image height and width (default 256)")
    p.add_argument("--out", type=Path, required=True, help="PNG to write")
    p.set_defaults(handler=cmd_preview)


def cmd_validate(args: argparse.Namespace) -> int:
    from evabench.spec import OBSERVED_AT_WORDS, load_spec

    failed = 0
    for path in args.specs:
        try:
            spec = load_spec(path)
        except SpecError as exc:
            failed += 1
            for line in exc.lines():
                print(f"error: {clip(line, MAX_ERROR_LINE)}", file=sys.stderr)
            continue
        n_tasks = sum(len(s.tasks) for s in spec.suites)
        render = spec.render
        print(
            f"ok: {path}: {spec.name} v{spec.version}, {len(spec.suites)} suite(s), {n_tasks} task(s), "
            f"variations {', '.join(spec.variations) or 'none (clean only)'}, "
            f"{render.profile} profile v{render.profile_version} ({OBSERVED_AT_WORDS[render.observed_at]}"
            f"{'; numerics pinned to x86-64-v3' if render.pinned else ''}), "
            f"hash {spec.hash[:12]}"
        )
    return 2 if failed else 0


def cmd_ls(args: argparse.Namespace) -> int:
    from evabench.sim import suites
    from evabench.spec import load_spec
    from evabench.variations import PARAMETERS

    spec_path = args.spec or (STANDARD_SPEC if STANDARD_SPEC.is_file() else None)
    spec = load_spec(spec_path) if spec_path else None
    names = [s.name for s in spec.suites] if spec else list(suites.KNOWN_SUITES)
    if args.suite:
        suites.require_known(args.suite)
        names = [args.suite]
    if spec:
        print(f"spec {spec.name} v{spec.version} ({spec_path}), hash {spec.hash[:12]}\n")
    print("SUITES")
    for name in names:
        chosen = spec.suite(name) if spec and name in [s.name for s in spec.suites] else None
        steps = chosen.max_steps if chosen else suites.DEFAULT_MAX_STEPS[name]
        tasks = suites.suite_tasks(name)
        inits = f", init states {_ranges(chosen.init_states)}" if chosen else ""
        print(f"  {name}: {len(tasks)} tasks, step limit {steps}{inits}")
        for t in tasks:
            if chosen and t.index not in chosen.tasks:
                continue
            target = t.target_object or "(no movable object: rotation does not apply)"
            print(f"    {t.index:2d}  {t.instruction}  [rotates: {target}]")
    print("\nVARIATIONS")
    for kind, params in PARAMETERS.items():
        settings = spec.variations.get(kind) if spec else None
        extra = ""
        if settings is not None:
            options = {k: v for k, v in vars(settings).items() if k not in ("params", "kind", "image")}
            extra = "  (" + ", ".join(f"{k}={v}" for k, v in options.items()) + ")"
        print(f"  {kind}{extra}")
        bounds = {b.name: b for b in settings.params} if settings else {}
        for name, unit in params:
            b = bounds.get(name)
            where = f"[{b.low:g}, {b.high:g}]" if b else "(bounds set by a spec)"
            print(f"    {name:10s} {where:>16s} {unit}")
    return 0


def _ranges(indices: tuple[int, ...]) -> str:
    if indices == tuple(range(indices[0], indices[0] + len(indices))):
        return f"{indices[0]}-{indices[-1]}" if len(indices) > 1 else str(indices[0])
    return ",".join(map(str, indices))


def cmd_plan(args: argparse.Namespace) -> int:
    from evabench.harness import cost
    from evabench.harness.run import Campaign, Selection
    from evabench.spec import load_spec

    spec = load_spec(args.spec)
    campaign = Campaign(spec, Selection.parse(args.only, spec))
    campaign.check_selection()
    plan = campaign.plan()
    if args.workers < 1:
        raise UserError(f"--workers must be at least 1 (got {args.workers})")
    for name in ("seconds_per_step", "price_per_hour"):
        value = getattr(args, name)
        if value is not None and not 0 < value < float("inf"):
            raise UserError(f"--{name.replace('_', '-')} must be a positive number (got {value})")
    if args.submission and args.run:
        raise UserError("give --submission or --run, not both")
    folder, same_spec = _compared_with(args, spec)
    records = list(_records(folder)) if folder else []
    rows = cost.recorded(records)
    shown = rows if same_spec else None  # another spec's episodes are not this plan's rows: only its rate counts

    print(f"{spec.name} v{spec.version} ({args.spec}), hash {spec.hash[:12]}"
          + (f", --only {args.only}" if args.only else ""))  # fmt: skip
    print(f"{plan.tasks} task(s), {plan.searches} searched (task, variation) pair(s); a step is one action of the "
          "policy (waits not counted)")  # fmt: skip
    print(f"{'':24s} {'at most':>21s} {'at least':>10s}" + (f"   {'recorded':>21s}" if shown is not None else ""))
    print(f"{'phase':24s} {'episodes':>10s} {'steps':>10s} {'episodes':>10s}"
          + (f"   {'episodes':>10s} {'steps':>10s}" if shown is not None else ""))  # fmt: skip
    totals = cost.Tally(plan.episodes, plan.steps), plan.fewest_episodes, cost.total(rows)
    for row, most in [*plan.most.items(), ("total", totals[0])]:
        least = plan.least[row].episodes if row != "total" else totals[1]
        line = f"{row:24s} {most.episodes:>10,d} {most.steps:>10,d} {least:>10,d}"
        if shown is not None:
            got = shown.get(row, cost.Tally()) if row != "total" else totals[2]
            line += f"   {got.episodes:>10,d} {got.steps:>10,d}"
        print(line)
    if plan.fewest_episodes < plan.episodes:
        stops = ["every search stopped by early stopping at its earliest generation"] if any(
            plan.least[r].episodes < plan.most[r].episodes for r in plan.most if r.startswith("optimized")
        ) else []  # fmt: skip
        stops += ["every phase the sequential rule covers stopped at its earliest look"] if plan.sequential else []
        print(f"at least: {' and '.join(stops)}")
    if plan.oracle is not None:
        line = (f"oracle (protocol.feasibility): at most {plan.oracle.episodes:,d} episodes, {plan.oracle.steps:,d} "
                "of its steps (it draws nothing), one after each failed episode with a variation, none where all "
                "succeed; not in the policy's steps and times")  # fmt: skip
        if shown is not None:
            ran = cost.recorded_oracle(records)
            line += f"; recorded {ran.episodes:,d} episodes, {ran.steps:,d} steps, {ran.seconds / 3600:.2f} h"
        print(line)
    if plan.sequential:
        _print_sequential(spec, plan)

    recorded = totals[2]
    rate = args.seconds_per_step or (cost.seconds_per_step(rows) if rows else None)
    if rate is None:
        print("time: give --seconds-per-step, or --submission/--run to measure it from a result's records")
        return 0
    if args.seconds_per_step:
        print(f"rate: {rate:.3g} s per policy step (given)")
    else:
        of = "" if same_spec else f", a result of another spec ({folder.parent.name})"
        print(
            f"rate: {rate:.3g} s per policy step, measured over {folder}'s {recorded.steps:,d} steps{of} "
            f"({recorded.seconds / 3600:.1f} h of one worker's episode time, resets and drawing included)"
        )
    workers = f"{args.workers} workers" if args.workers > 1 else "one worker"
    most = cost.hours(plan.steps, rate, args.workers)
    as_recorded = f"; as recorded {recorded.seconds / 3600 / args.workers:,.1f} h" if shown is not None else ""
    print(f"time at that rate ({workers}): at most {most:,.1f} h{as_recorded}")
    if args.price_per_hour is not None:
        price = most * args.workers * args.price_per_hour
        print(f"cost at {args.price_per_hour:g} per worker-hour: at most {price:,.2f}")
    return 0


SEQUENTIAL_RATES = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5)
"""The failure rates at which `plan` says what a sequential rule is expected to save (it saves alike at r and 1 - r)."""


def _print_sequential(spec, plan) -> None:
    """What the spec's sequential rule is expected to save: the rule's exact mean episodes at a few failure rates,
    since what it saves depends on the policy's tasks' rates, which the spec does not know."""
    settings = spec.protocol.sequential
    print(f"sequential ({', '.join(settings.phases)}): a task's phase stops once its failure rate's "
          f"{1 - settings.alpha:.0%} confidence sequence is at most {settings.width:g} wide, looked at every "
          f"{settings.block} episodes from {settings.min_episodes}")  # fmt: skip
    covered = plan.sequential_episodes()
    print(f"episodes expected, every search at its most (of the {covered:,.0f} in the phases the rule covers), "
          "where every task's episodes fail at a rate of:")  # fmt: skip
    for rate in SEQUENTIAL_RATES:
        expected, theirs = plan.expected_episodes(rate), plan.sequential_episodes(rate)
        rates = f"{rate:g}" if rate == 0.5 else f"{rate:g} or {1 - rate:g}"
        print(f"  {rates:13s} {expected:>10,.0f} ({1 - expected / plan.episodes:.0%} fewer than at most; "
              f"{theirs:,.0f} of those {covered:,.0f}, {1 - theirs / covered:.0%} fewer)")  # fmt: skip
    print("a policy whose tasks are clear-cut saves most; one whose rates sit near 0.5 saves nothing")


def _compared_with(args: argparse.Namespace, spec) -> tuple[Path | None, bool]:
    """The run or filed result `plan` compares with, and whether it ran this very spec (same hash). A
    submission without a result of this spec is compared with one of its results of another spec (its rate
    per step says what the policy's steps cost)."""
    if args.run:
        folder = args.run
        if not (folder / "run.json").is_file():
            raise UserError(f"{folder} is not a run folder (it has no run.json)")
    elif args.submission:
        folder = args.results / spec.name / args.submission
        if not (folder / "run.json").is_file():
            filed = sorted(p.parent for p in args.results.glob(f"*/{args.submission}/run.json"))
            if not filed:
                raise UserError(f"{args.submission} has no result filed under {args.results}")
            folder = filed[0]
    else:
        return None, False
    return folder, json.loads((folder / "run.json").read_text()).get("spec_hash") == spec.hash


def _records(folder: Path):
    from evabench.harness.records import read_records

    return read_records(folder / "episodes.jsonl")


def cmd_preview(args: argparse.Namespace) -> int:
    from evabench.files import atomic_file
    from evabench.sim.preview import contact_sheet, preview_frames, random_params
    from evabench.sim.render import Camera
    from evabench.spec import load_spec
    from evabench.variations import make_variation

    use_backend_of(args.spec)
    spec = load_spec(args.spec)
    if args.suite not in [s.name for s in spec.suites]:
        raise UserError(
            f"suite '{args.suite}' is not in {args.spec.name} (it has {', '.join(s.name for s in spec.suites)})"
        )
    suite = spec.suite(args.suite)
    if args.task not in suite.tasks:
        raise UserError(f"task {args.task} is not in {args.spec.name}'s {args.suite} (tasks {_ranges(suite.tasks)})")
    if args.camera not in ("agentview", "wrist"):
        raise UserError(f"unknown camera '{args.camera}' (choose agentview or wrist)")
    if args.size < 16 or args.size > 1024:
        raise UserError(f"--size must be between 16 and 1024 (got {args.size})")
    if args.variation and args.variation not in spec.variations:
        raise UserError(
            f"variation '{args.variation}' is not in {args.spec.name} (it has {', '.join(spec.variations)})"
        )
    if (args.params or args.random) and not args.variation:
        raise UserError("--params and --random need --variation")
    if args.params and args.random:
        raise UserError("give either --params or --random, not both")
    if args.variation and not (args.params or args.random):
        raise UserError(f"--variation {args.variation} needs --params or --random K")
    if args.random is not None and not 1 <= args.random <= 64:
        raise UserError(f"--random must be between 1 and 64 (got {args.random})")

    params = []
    if args.params:
        params = [make_variation(spec.variations[args.variation]).space.parse(args.params)]
    elif args.random:
        params = random_params(spec, args.suite, args.task, args.variation, args.random)
    camera = Camera(args.camera, args.size, args.size)
    frames = preview_frames(spec, args.suite, args.task, args.init, args.variation, params, camera)
    image = contact_sheet(frames) if args.random else _single(frames[0])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(args.out, "wb") as f:  # a PNG whole, or the old file
        image.save(f, format="PNG")
    for frame in frames:
        print(f"{frame.label}  {frame.applied}" if frame.applied else frame.label)
    print(f"wrote {args.out}")
    return 0


def _single(frame) -> object:
    from PIL import Image

    return Image.fromarray(frame.image)
