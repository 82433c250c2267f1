"""The static leaderboard: `evabench leaderboard --results leaderboard/ --out site/`.

Modules: `results` (loading a result folder and checking it holds up),
`reported` (published numbers, validated), `aggregate` (the numbers, with
pandas, from the episode records), `before_after` (a fine-tuned policy beside
its baseline), `plots` (matplotlib SVGs), `pages`
(jinja2 templates shipped in `templates/`), `build` (the site, written
deterministically). Importing this package is cheap; pandas, matplotlib and
jinja2 load only when a site is built.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

DEFAULT_SPECS = Path("benchmark_specs")

__all__ = ["build_site", "register"]


def register(subparsers) -> None:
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


def build_site(results: Path, out: Path, spec_folders: list[Path] | None = None):
    """Build the site from `results` into `out`; returns the build report (see `build.BuildReport`)."""
    from evabench.leaderboard import build

    return build.build_site(results, out, spec_folders or [DEFAULT_SPECS])
