"""The `evabench` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from evabench import __version__
from evabench.errors import SpecError, UserError, clip

STANDARD_SPEC = Path("benchmark_specs/eva-libero-v1.yaml")
#: An error line is one line of at most this many characters, whatever the input echoed into it.
MAX_ERROR_LINE = 1000


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "handler"):
        parser.print_help()
        return 2
    try:
        return args.handler(args) or 0
    except SpecError as exc:
        for line in exc.lines():
            print(f"error: {clip(line, MAX_ERROR_LINE)}", file=sys.stderr)
        return exc.exit_code
    except UserError as exc:
        print(f"error: {clip(exc, MAX_ERROR_LINE)}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="evabench", description=__doc__)
    parser.add_argument("--version", action="version", version=f"evabench {__version__}")
    sub = parser.add_subparsers(metavar="COMMAND")

    p = sub.add_parser("validate", help="check benchmark specs")
    p.add_argument("specs", nargs="+", type=Path, metavar="SPEC")
    p.set_defaults(handler=cmd_validate)

    p = sub.add_parser("ls", help="list suites, tasks and variations (with a spec's bounds)")
    p.add_argument("spec", nargs="?", type=Path, metavar="SPEC", help=f"default: {STANDARD_SPEC}")
    p.add_argument("--suite", help="only this suite")
    p.set_defaults(handler=cmd_ls)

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

    p = sub.add_parser("run", help="run a spec's protocol for a submission")
    p.add_argument("spec", type=Path, metavar="SPEC")
    p.add_argument("--submission", type=Path, required=True, help="submissions/<name> folder")
    p.add_argument("--out", type=Path, required=True, help="run folder (episodes.jsonl, summary.json)")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument(
        "--executor", choices=["local", "batched", "ray"], default="local",
        help="local processes (default), batched (one act_batch call per step for a generation), or ray",
    )  # fmt: skip
    p.add_argument("--ray-address", help="an existing Ray cluster (default: start a local one)")
    p.add_argument("--ray-timeout", type=float, help="seconds to wait for --ray-address to answer (default 30)")
    p.add_argument("--only", help="part of the spec, e.g. suite=libero_spatial,variation=patch")
    p.add_argument("--quiet", action="store_true", help="no live progress line")
    p.add_argument("--resume", action="store_true", help="continue the run in --out where it stopped")
    p.add_argument("--no-frames", action="store_true", help="skip filming each search's worst episode")
    p.set_defaults(handler=cmd_run)

    p = sub.add_parser("verify", help="check a run's integrity and re-run a sample of its episodes")
    p.add_argument("run", type=Path, metavar="RUN", help="a run folder (runs/<name>)")
    p.add_argument("--sample", type=int, default=8, help="episodes to re-run (0: integrity only)")
    p.add_argument("--seed", type=int, default=0, help="which episodes are sampled")
    p.add_argument("--spec", type=Path, help="the spec file (default: the one the run names)")
    p.add_argument("--submission", type=Path, help="the submission (default: the one the run names)")
    p.add_argument(
        "--replay", action="store_true",
        help="also replay every episode from its recorded actions, with no policy and no rendering",
    )  # fmt: skip
    p.add_argument("--workers", type=int, help="processes for --replay (default: one per CPU)")
    p.set_defaults(handler=cmd_verify)

    p = sub.add_parser(
        "feasibility", help="re-run the oracle on each failed Best episode of a run: feasible or infeasible"
    )
    p.add_argument("run", type=Path, metavar="RUN", help="a finished run folder")
    p.add_argument("--oracle", type=Path, default=Path("submissions/oracle"), help="default: submissions/oracle")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--spec", type=Path, help="the spec file (default: the one the run names)")
    p.add_argument("--quiet", action="store_true", help="no live progress line")
    p.add_argument(
        "--retry-errored", action="store_true", help="run again the labels whose oracle re-run errored (e.g. timed out)"
    )
    p.set_defaults(handler=cmd_feasibility)

    p = sub.add_parser("compare", help="the episodes two runs of a spec share: same actions, or which differ")
    p.add_argument("run_a", type=Path, metavar="RUN_A", help="a run folder")
    p.add_argument("run_b", type=Path, metavar="RUN_B", help="another run of the same spec (finished or not)")
    p.set_defaults(handler=cmd_compare)

    p = sub.add_parser("add-result", help="verify a finished run and copy it into the leaderboard's results")
    p.add_argument("run", type=Path, metavar="RUN")
    p.add_argument("--submission", type=Path, required=True, help="submissions/<name> folder")
    p.add_argument("--results", type=Path, default=Path("leaderboard"), help="default: leaderboard/")
    p.add_argument("--sample", type=int, default=4, help="episodes verify re-runs first (0: integrity only)")
    p.add_argument("--spec", type=Path, help="the spec file (default: the one the run names)")
    p.add_argument(
        "--partial", action="store_true",
        help="add a run of part of the spec (--only); the site shows it apart, labelled, and never ranks it",
    )  # fmt: skip
    p.set_defaults(handler=cmd_add_result)

    p = sub.add_parser(
        "check-result", help="check a result filed from elsewhere: integrity, trusted spec, every episode replayed"
    )
    p.add_argument("result", type=Path, metavar="RESULT", help="a result folder, leaderboard/<spec>/<name>")
    p.add_argument(
        "--specs", type=Path, action="append", metavar="DIR",
        help="folder of trusted specs, matched by hash (repeatable; default: benchmark_specs)",
    )  # fmt: skip
    p.add_argument("--partial", action="store_true", help="the result is filed as partial (part of the spec)")
    p.add_argument("--workers", type=int, help="processes replaying episodes (default: one per CPU)")
    p.set_defaults(handler=cmd_check_result)

    p = sub.add_parser("check-policy", help="run a policy on real LIBERO observations and report conformance")
    p.add_argument("submission", type=Path, metavar="SUBMISSION", help="submissions/<name> folder")
    p.add_argument("--suite", default="libero_spatial")
    p.add_argument("--task", type=int, default=0)
    p.add_argument("--steps", type=int, default=5)
    p.set_defaults(handler=cmd_check_policy)

    from evabench import adversarial, demos, serve
    from evabench.leaderboard import register as register_leaderboard
    from evabench.policies.visuomotor import train

    serve.register(sub)
    register_leaderboard(sub)
    demos.register(sub)
    adversarial.register(sub)
    train.register(sub)
    return parser


def cmd_run(args: argparse.Namespace) -> int:
    from evabench.run import run_benchmark
    from evabench.summary import table

    use_backend_of(args.spec)
    if args.workers < 1:
        raise UserError("--workers must be at least 1")
    summary = run_benchmark(
        args.spec,
        args.submission,
        args.out,
        workers=args.workers,
        executor=args.executor,
        address=args.ray_address,
        ray_timeout=args.ray_timeout,
        only=args.only,
        progress=not args.quiet,
        argv=sys.argv,
        resume=args.resume,
        frames=not args.no_frames,
    )
    print(table(summary))
    print(f"wrote {args.out / 'episodes.jsonl'} ({summary['episodes']} episodes) and {args.out / 'summary.json'}")
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    from evabench.verify import print_report, verify_run

    if args.workers is not None and args.workers < 1:
        raise UserError("--workers must be at least 1")
    report = verify_run(args.run, args.sample, args.seed, args.spec, args.submission, replay=args.replay,
                        workers=args.workers)  # fmt: skip
    print_report(report, args.run)
    return 0 if report.ok else 1


def cmd_feasibility(args: argparse.Namespace) -> int:
    from evabench.feasibility import LABELS_FILE, label_run, oracle_errored, read_labels, table
    from evabench.verify import manifest_path, parse_json, read_run_file

    if args.workers < 1:
        raise UserError("--workers must be at least 1")
    manifest = parse_json(read_run_file(args.run, "run.json"), str(args.run / "run.json"))
    if not isinstance(manifest, dict):
        raise UserError(f"{args.run / 'run.json'}: not a run manifest (expected a JSON object)")
    use_backend_of(args.spec or manifest_path(args.run, manifest, "spec_path"))
    summary = label_run(
        args.run,
        args.oracle,
        workers=args.workers,
        spec_path=args.spec,
        progress=not args.quiet,
        argv=sys.argv,
        retry_errored=args.retry_errored,
    )
    print(table(summary))
    labels = summary["feasibility"]["labels"]
    print(f"wrote {args.run / LABELS_FILE} ({labels} labels) and its section of {args.run / 'summary.json'}")
    errored = sum(map(oracle_errored, read_labels(args.run / LABELS_FILE)[0]))
    if errored:
        print(f"note: the oracle's re-run errored in {errored} (see their 'error'); run again with --retry-errored "
              "to retry them")  # fmt: skip
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from evabench.compare import compare_runs, print_comparison

    result = compare_runs(args.run_a, args.run_b)
    print_comparison(result, args.run_a, args.run_b)
    return 0 if result.same else 1


def cmd_add_result(args: argparse.Namespace) -> int:
    from evabench.leaderboard.results import add_result, check_filable
    from evabench.verify import print_report, verify_run

    coverage = check_filable(args.run, args.partial, args.spec)  # before re-running anything
    report = verify_run(args.run, args.sample, spec_path=args.spec, submission_path=args.submission)
    print_report(report, args.run)
    if not report.ok:
        raise UserError(f"{args.run} did not verify; not added to {args.results}")
    target = add_result(args.run, args.submission, args.results, partial=args.partial, spec_path=args.spec)
    if coverage.complete:
        print(f"added {target}")
    else:
        print(f"added {target} as a partial result, shown apart and not ranked ({coverage.describe()})")
    return 0


def cmd_check_result(args: argparse.Namespace) -> int:
    from evabench.leaderboard.filed import check_filed, print_check
    from evabench.leaderboard.results import load_specs

    if args.workers is not None and args.workers < 1:
        raise UserError("--workers must be at least 1")
    if not (args.result / "summary.json").is_file():
        raise UserError(f"{args.result}: not a result folder (no summary.json)")
    specs, warnings = load_specs(args.specs or [Path("benchmark_specs")])
    for warning in warnings:
        print(f"warning: {warning}", file=sys.stderr)
    check = check_filed(args.result, specs, partial=args.partial, workers=args.workers)
    print_check(check)
    return 0 if check.ok else 1


def cmd_check_policy(args: argparse.Namespace) -> int:
    from evabench import suites
    from evabench.check import run_check
    from evabench.submission import load_submission

    suites.require_known(args.suite)
    if not 0 <= args.task < len(suites.suite_tasks(args.suite)):
        raise UserError(f"task {args.task} out of range for {args.suite}")
    if args.steps < 1:
        raise UserError("--steps must be at least 1")
    return run_check(load_submission(args.submission), suite=args.suite, task=args.task, steps=args.steps)


def cmd_validate(args: argparse.Namespace) -> int:
    from evabench.spec import load_spec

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
        print(
            f"ok: {path}: {spec.name} v{spec.version}, {len(spec.suites)} suite(s), {n_tasks} task(s), "
            f"variations {', '.join(spec.variations) or 'none (clean only)'}, hash {spec.hash[:12]}"
        )
    return 2 if failed else 0


def cmd_ls(args: argparse.Namespace) -> int:
    from evabench import suites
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


def cmd_preview(args: argparse.Namespace) -> int:
    from evabench.preview import contact_sheet, preview_frames, random_params
    from evabench.render import Camera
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
    image.save(args.out)
    for frame in frames:
        print(f"{frame.label}  {frame.applied}" if frame.applied else frame.label)
    print(f"wrote {args.out}")
    return 0


def use_backend_of(spec_path: Path) -> None:
    """Render with the spec's backend: set MUJOCO_GL from it, or refuse a different one the user set.

    Runs before anything imports MuJoCo, which reads MUJOCO_GL once.
    """
    import os

    import evabench
    from evabench.validation import load_yaml

    raw = load_yaml(spec_path)
    render = raw.get("render") if isinstance(raw, dict) else None
    wanted = render.get("backend", "egl") if isinstance(render, dict) else "egl"
    active = os.environ.get("MUJOCO_GL", "")
    if active == wanted:
        return
    if not evabench.GL_CHOSEN_BY_USER and "mujoco" not in sys.modules:
        os.environ["MUJOCO_GL"] = os.environ["PYOPENGL_PLATFORM"] = str(wanted)
        return
    raise UserError(f"{spec_path} renders with {wanted} but MUJOCO_GL={active}; run with MUJOCO_GL={wanted}")


def _single(frame) -> object:
    from PIL import Image

    return Image.fromarray(frame.image)


if __name__ == "__main__":
    sys.exit(main())
