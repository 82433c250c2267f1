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

from pathlib import Path

DEFAULT_SPECS = Path("benchmark_specs")

__all__ = ["DEFAULT_SPECS", "build_site"]


def build_site(results: Path, out: Path, spec_folders: list[Path] | None = None):
    """Build the site from `results` into `out`; returns the build report (see `build.BuildReport`)."""
    from evabench.leaderboard import build

    return build.build_site(results, out, spec_folders or [DEFAULT_SPECS])
