"""`evabench run`, `verify`, `feasibility` and `compare`: making a run and checking what it recorded."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from evabench.cli.common import pin_as_recorded, use_backend_of
from evabench.errors import UserError


def register(sub) -> None:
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


def cmd_run(args: argparse.Namespace) -> int:
    from evabench.harness.run import run_benchmark
    from evabench.harness.summary import table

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
    from evabench.audit.verify import print_report, verify_run

    if args.workers is not None and args.workers < 1:
        raise UserError("--workers must be at least 1")
    pin_as_recorded(args.run)
    report = verify_run(args.run, args.sample, args.seed, args.spec, args.submission, replay=args.replay,
                        workers=args.workers)  # fmt: skip
    print_report(report, args.run)
    return 0 if report.ok else 1


def cmd_feasibility(args: argparse.Namespace) -> int:
    from evabench.audit.feasibility import LABELS_FILE, label_run, oracle_errored, read_labels, table
    from evabench.audit.runfolder import parse_json, read_run_file, spec_path_of

    if args.workers < 1:
        raise UserError("--workers must be at least 1")
    manifest = parse_json(read_run_file(args.run, "run.json"), str(args.run / "run.json"))
    if not isinstance(manifest, dict):
        raise UserError(f"{args.run / 'run.json'}: not a run manifest (expected a JSON object)")
    summary_file = args.run / "summary.json"
    summary = parse_json(summary_file.read_text(), str(summary_file)) if summary_file.is_file() else None
    use_backend_of(args.spec or spec_path_of(args.run, manifest, summary))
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
    from evabench.audit.compare import compare_runs, print_comparison

    result = compare_runs(args.run_a, args.run_b)
    print_comparison(result, args.run_a, args.run_b)
    return 0 if result.same else 1
