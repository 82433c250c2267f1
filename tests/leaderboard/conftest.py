"""Leaderboards assembled from real runs of the tiny specs, and the site built from them.

The assembled leaderboard files results by spec: `tiny/good/` and `tiny/hostile/`
(one run, two submissions), `mini-smoke/good/` (the same policy on a second
spec) and the paper's numbers in `reported/`.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.leaderboard.helpers import GOOD, MINI, SPECS, TINY, assemble


@pytest.fixture(scope="session")
def finished_run(tmp_path_factory) -> Path:
    """A real run of tests/specs/tiny.yaml by the good toy policy (about a minute)."""
    from evabench.harness.run import run_benchmark

    out = tmp_path_factory.mktemp("leaderboard-run") / "run"
    run_benchmark(TINY, GOOD, out)
    return out


@pytest.fixture(scope="session")
def mini_run(tmp_path_factory) -> Path:
    """A real run of tests/specs/mini-smoke.yaml by the good toy policy (clean episodes only, seconds)."""
    from evabench.harness.run import run_benchmark

    out = tmp_path_factory.mktemp("leaderboard-mini-run") / "run"
    run_benchmark(MINI, GOOD, out)
    return out


@pytest.fixture(scope="session")
def results_dir(finished_run, mini_run, tmp_path_factory) -> Path:
    return assemble(finished_run, mini_run, tmp_path_factory.mktemp("leaderboard") / "leaderboard")


@pytest.fixture
def results_copy(results_dir, tmp_path) -> Path:
    """A copy of the leaderboard folder that a test may damage."""
    target = tmp_path / "leaderboard"
    shutil.copytree(results_dir, target)
    return target


@pytest.fixture(scope="session")
def site(results_dir, tmp_path_factory):
    """The site built from results_dir, and the build report."""
    from evabench.leaderboard import build_site

    out = tmp_path_factory.mktemp("site") / "site"
    report = build_site(results_dir, out, [SPECS])
    return out, report


@pytest.fixture(scope="session")
def committed_build(tmp_path_factory):
    """The site as leaderboard/ and benchmark_specs/ build it now, and the build report: built once for the tests
    that check the committed results (test_build) and the committed site/ (test_committed_site)."""
    from evabench.leaderboard import build_site
    from tests.helpers import REPO

    out = tmp_path_factory.mktemp("committed-site") / "site"
    report = build_site(REPO / "leaderboard", out, [REPO / "benchmark_specs"])
    return out, report
