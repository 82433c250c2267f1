"""`evabench demos`, `adversarial-data` and `train`: demonstrations and the learned reference policy."""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

from evabench.cli.common import pin_if
from evabench.data.adversarial import OVERSAMPLE, adversarial_plan
from evabench.data.demos import DemoPlan, collect, collect_plan, parse_cameras, parse_range, prepare, summarize
from evabench.errors import UserError
from evabench.policies.visuomotor.train import TrainConfig, file_digest, train
from evabench.sim.render import PROFILE_VERSIONS, PROFILES, Camera
from evabench.sim.scene import OBSERVATION_INSTANTS


def register(sub) -> None:
    register_demos(sub)
    register_adversarial(sub)
    register_train(sub)


def register_demos(subparsers) -> None:
    """Add `demos` to the `evabench` command's subparsers."""
    p = subparsers.add_parser("demos", help="record oracle demonstrations (or a DAgger round) as HDF5")
    p.add_argument("--plan", type=Path, metavar="FOLDER",
                   help="collect the plan in FOLDER/demos.json (e.g. written by adversarial-data) into FOLDER; "
                        "only --workers applies")  # fmt: skip
    p.add_argument("--suite")
    p.add_argument("--tasks", default="all", help="task indices, e.g. 0-9 or 0,3 (default: all)")
    p.add_argument("--inits", default="10-49", help="init-state indices (default: 10-49)")
    p.add_argument("--out", type=Path, help="folder for the files (resumes what is there)")
    p.add_argument("--cameras", default="agentview,wrist")
    p.add_argument("--size", type=int, default=128, help="image height and width (default: 128)")
    p.add_argument("--max-steps", type=int, help="step limit (default: the suite's)")
    p.add_argument("--wait-steps", type=int, default=10)
    p.add_argument("--antialias", action="store_true", help="multisampled rendering (match the evaluation spec)")
    p.add_argument("--profile", choices=sorted(PROFILES),
                   help="draw with this render profile (match the evaluation spec's render.profile)")  # fmt: skip
    p.add_argument("--profile-version", type=int,
                   help="its version (default: the current one; a folder begun under another needs that)")  # fmt: skip
    p.add_argument("--observed-at", choices=OBSERVATION_INSTANTS, default="robosuite",
                   help="when within a step the observation is taken (default: where LIBERO takes it)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise", type=float, default=0.0, help="std of noise on executed arm commands")
    p.add_argument("--learner", help="submission folder: collect a DAgger round with it acting")
    p.add_argument("--beta", type=float, default=0.0, help="DAgger: probability a step executes the expert's action")
    p.add_argument("--successes-only", action="store_true", help="leave failed episodes out of the task files")
    p.add_argument("--every", type=int, default=1, metavar="N",
                   help="keep every N-th step: the cameras draw only there, about 1/N of the drawing (not with "
                        "--learner)")  # fmt: skip
    p.add_argument("--workers", type=int, default=1)
    p.set_defaults(handler=cmd_demos)


def cmd_demos(args) -> int:
    from evabench.sim import suites

    if args.plan is not None:
        return collect_plan(args.plan, args.workers)
    if args.suite is None or args.out is None:
        raise UserError("demos: give --suite and --out, or --plan FOLDER")
    suites.require_known(args.suite)
    count = len(suites.suite_tasks(args.suite))
    tasks = tuple(range(count)) if args.tasks == "all" else parse_range(args.tasks, "--tasks")
    inits = parse_range(args.inits, "--inits")
    if any(not 0 <= t < count for t in tasks):
        raise UserError(f"--tasks: {args.suite} has tasks 0-{count - 1}")
    names = parse_cameras(args.cameras)
    if args.size < 8 or args.workers < 1 or args.noise < 0 or not 0 <= args.beta <= 1:
        raise UserError("--size must be at least 8, --workers at least 1, --noise >= 0, --beta in [0, 1]")
    if args.every < 1 or (args.every > 1 and args.learner):
        raise UserError("--every must be at least 1, and 1 with --learner: the learner acts on every step's images")
    if args.profile and args.antialias:
        raise UserError("--antialias: a render profile sets anti-aliasing itself; give --profile alone")
    if args.profile_version is not None and (args.profile, args.profile_version) not in PROFILE_VERSIONS:
        known = sorted(v for n, v in PROFILE_VERSIONS if n == args.profile)
        raise UserError(f"--profile-version: the {args.profile or '(no)'} profile has versions {known or 'none'}")
    learner_sha: tuple[tuple[str, str], ...] = ()
    if args.learner:
        from evabench.submission import load_submission

        learner_sha = load_submission(args.learner).weights
    plan = DemoPlan(
        suite=args.suite,
        tasks=tasks,
        inits=inits,
        cameras=tuple(Camera(name, args.size, args.size) for name in names),
        max_steps=args.max_steps or suites.DEFAULT_MAX_STEPS[args.suite],
        wait_steps=args.wait_steps,
        antialias=args.antialias,
        profile=args.profile,
        profile_version=(args.profile_version or PROFILES[args.profile].version) if args.profile else None,
        observed_at=args.observed_at,
        seed=args.seed,
        noise=args.noise,
        learner=str(args.learner) if args.learner else None,
        beta=args.beta,
        keep_failures=not args.successes_only,
        learner_sha256=learner_sha,
        every=args.every,
    )
    pin_if(plan.pinned)
    began = time.perf_counter()
    written = collect(plan, args.out, workers=args.workers)
    succeeded, steps = summarize(args.out, plan)
    kept = f" kept, one in {plan.every}" if plan.every > 1 else ""
    print(
        f"{len(plan.jobs())} episodes ({succeeded} succeeded, {steps} steps{kept}) in {len(written)} task files "
        f"under {args.out}; this call took {time.perf_counter() - began:.0f} s"
    )
    return 0


def register_adversarial(subparsers) -> None:
    p = subparsers.add_parser(
        "adversarial-data", help="write a demonstration plan from the configurations a run's search found"
    )
    p.add_argument("run", type=Path, help="a finished run folder")
    p.add_argument("--out", type=Path, required=True, help="folder for the plan (then: evabench demos --plan OUT)")
    p.add_argument("--per-task", type=int, default=20, help="demonstrations kept per task and variation (20)")
    p.add_argument("--oversample", type=int, default=OVERSAMPLE,
                   help=f"configurations listed per kept demonstration ({OVERSAMPLE})")  # fmt: skip
    p.add_argument("--inits", help="init states to demonstrate from (default: every one the run's spec leaves out)")
    p.add_argument("--spec", type=Path, help="the run's spec file (default: the path its run.json names)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(handler=cmd_adversarial_data)


def cmd_adversarial_data(args) -> int:
    if args.per_task < 1 or args.oversample < 1:
        raise UserError("--per-task and --oversample must be at least 1")
    inits = parse_range(args.inits, "--inits") if args.inits else None
    plan = adversarial_plan(args.run, args.spec, per_task=args.per_task, inits=inits, seed=args.seed,
                            oversample=args.oversample)  # fmt: skip
    todo = prepare(plan, args.out)
    groups: dict[tuple[int, str], int] = {}
    for job in plan.episodes:
        groups[(job.task, job.variation)] = groups.get((job.task, job.variation), 0) + 1
    print(
        f"{args.out / 'demos.json'}: {len(plan.episodes)} configurations in {len(groups)} (task, variation) "
        f"groups from {args.run}, at most {plan.keep_per_group} kept per group; {len(todo)} still to collect"
    )
    print(f"collect them with: evabench demos --plan {args.out} --workers 2")
    return 0


def register_train(subparsers) -> None:
    """Add `train` to the `evabench` command's subparsers."""
    p = subparsers.add_parser("train", help="train the visuomotor reference policy on demonstration folders")
    p.add_argument("demos", type=Path, nargs="+", metavar="DEMOS", help="folders written by `evabench demos`")
    p.add_argument("--out", type=Path, required=True, help="folder for policy.pt and the loss curve")
    p.add_argument("--init", type=Path, help="start from these weights (e.g. the previous DAgger round's)")
    p.add_argument("--cameras", default="agentview,wrist")
    defaults = TrainConfig()
    for name, value in asdict(defaults).items():
        if isinstance(value, bool):
            continue
        p.add_argument(f"--{name.replace('_', '-')}", type=type(value), default=value)
    p.add_argument("--successes-only", action="store_true", help="train on successful episodes only")
    p.set_defaults(handler=cmd_train)


def cmd_train(args) -> int:
    values = {name: getattr(args, name) for name in asdict(TrainConfig()) if name != "include_failures"}
    config = TrainConfig(**values, include_failures=not args.successes_only)
    if config.epochs < 1 or config.batch_size < 1 or config.threads < 1 or config.lr <= 0:
        raise UserError("--epochs, --batch-size and --threads must be at least 1, --lr positive")
    from evabench.data.demos import parse_cameras

    cameras = parse_cameras(args.cameras)
    weights = train(args.demos, args.out, config, cameras=cameras, init=args.init)
    print(f"wrote {weights} (sha256 {file_digest([weights])})")
    return 0
