"""Leaderboards assembled from real runs of the tiny specs, and the site built from them.

The assembled leaderboard files results by spec: `tiny/good/` and `tiny/hostile/`
(one run, two submissions), `mini-smoke/good/` (the same policy on a second
spec) and the paper's numbers in `reported/`.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml

from tests.helpers import REPO

TINY = REPO / "tests" / "specs" / "tiny.yaml"
MINI = REPO / "tests" / "specs" / "mini-smoke.yaml"
GOOD = REPO / "tests" / "plugins" / "submissions" / "good"
SPECS = REPO / "tests" / "specs"
REPORTED = REPO / "leaderboard" / "reported" / "eva-vla-table1.json"
HOSTILE_NAME = "<script>alert(1)</script>"
HOSTILE_NOTES = '<img src=x onerror="alert(2)">'
HOSTILE_LINK = 'https://example.org/"><script>alert(3)</script>'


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


def add_hostile(spec_folder: Path) -> Path:
    """The good result again under a submission whose text is hostile HTML (same policy, same episodes)."""
    target = spec_folder / "hostile"
    shutil.copytree(spec_folder / "good", target)
    meta = yaml.safe_load((target / "submission.yaml").read_text())
    meta.update(name="hostile", display_name=HOSTILE_NAME, notes=HOSTILE_NOTES, authors=["<b>bold</b> & co"])
    meta["links"] = {"paper": HOSTILE_LINK}
    (target / "submission.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    summary = json.loads((target / "summary.json").read_text())
    summary["submission"].update(name="hostile", display_name=HOSTILE_NAME)
    (target / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n")
    manifest = json.loads((target / "run.json").read_text())
    manifest["submission"]["name"] = "hostile"
    (target / "run.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return target


def assemble(finished_run: Path, mini_run: Path, folder: Path) -> Path:
    """leaderboard/: tiny/good, tiny/hostile, mini-smoke/good and the paper's reported numbers."""
    from evabench.leaderboard.results import add_result

    add_hostile(add_result(finished_run, GOOD, folder).parent)
    add_result(mini_run, GOOD, folder)
    (folder / "reported").mkdir()
    shutil.copyfile(REPORTED, folder / "reported" / REPORTED.name)
    return folder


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


def board_id(spec: Path) -> str:
    """The id of a spec's table section on the index page (and of its entry on the about page)."""
    from evabench.spec import load_spec

    return f"spec-{load_spec(spec).hash[:12]}"


def board(html: str, section_id: str) -> str:
    """The HTML of one section of the index page."""
    start = html.index(f'<section class="board" id="{section_id}"')
    return html[start : html.index("</section>", start)]
