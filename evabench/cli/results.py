"""`evabench add-result`, `check-result` and `leaderboard`: filing results and building the site from them."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from evabench.cli.common import pin_as_recorded, pin_for_checks
from evabench.errors import UserError
from evabench.leaderboard import DEFAULT_SPECS


def register(sub) -> None:
    register_leaderboard(sub)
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


def cmd_add_result(args: argparse.Namespace) -> int:
    from evabench.audit.verify import print_report, verify_run
    from evabench.leaderboard.results import add_result, check_filable

    pin_as_recorded(args.run)  # first: checking the coverage plans the run's searches (Optuna's GP differs unpinned)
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
    pin_as_recorded(args.result)
    specs, warnings = load_specs(args.specs or [Path("benchmark_specs")])
    for warning in warnings:
        print(f"warning: {warning}", file=sys.stderr)
    check = check_filed(args.result, specs, partial=args.partial, workers=args.workers)
    print_check(check)
    return 0 if check.ok else 1


def register_leaderboard(subparsers) -> None:
    """Add the `leaderboard` subcommand to the CLI's subparsers."""
    p = subparsers.add_parser("leaderboard", help="build the static leaderboard site from accepted results")
    p.add_argument(
        "--results", type=Path, required=True, help="folder of accepted results, <spec>/<submission>/ (leaderboard/)"
    )
    p.add_argument("--out", type=Path, required=True, help="folder to write the site into (site/)")
    p.add_argument(
        "--specs",
        type=Path,
        action="append",
        metavar="DIR",
        help=f"folder of the specs results are checked against, by hash (repeatable; default: {DEFAULT_SPECS})",
    )
    p.add_argument("--strict", action="store_true", help="exit 1 when a result or reported file is left out")
    p.set_defaults(handler=cmd_leaderboard)


def cmd_leaderboard(args: argparse.Namespace) -> int:
    from evabench.leaderboard import before_after
    from evabench.leaderboard.build import build_site

    pin_for_checks()
    report = build_site(args.results, args.out, args.specs or [DEFAULT_SPECS])
    for warning in report.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    for result in report.included:
        s = result.summary["spec"]
        part = f", partial (shown apart, not ranked): {result.coverage.describe()}" if result.partial else ""
        spec = f"{s['name']} v{s['version']} ({s['hash'][:12]})"
        print(f"included {result.key}: {spec}, {len(result.records)} episodes{part}")
    for comparison in report.compared.values():
        print(before_after.text(comparison), end="")
    for table in report.reported:
        print(f"reported {table.file}: {len(table.models)} models from {table.source['short']} (not reproduced)")
    for rejected in report.rejected:
        for problem in rejected.problems:
            print(f"left out {args.results / rejected.name}: {problem}", file=sys.stderr)
    for file, problems in report.reported_rejected:
        for problem in problems:
            print(f"left out {args.results / 'reported' / file}: {problem}", file=sys.stderr)
    left_out = len(report.rejected) + len(report.reported_rejected)
    print(f"wrote {report.files} files into {args.out} ({left_out} left out); open {args.out / 'index.html'}")
    return 1 if args.strict and left_out else 0
