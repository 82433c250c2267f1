"""What the leaderboard tests share besides their fixtures (tests/leaderboard/conftest.py): the inputs, reading a
built page, the leaderboard command in this process, and the browser."""

from __future__ import annotations

import argparse
import json
import re
import shutil
from pathlib import Path

import yaml

from evabench.cli.results import register_leaderboard
from tests.helpers import REPO

TINY = REPO / "tests" / "specs" / "tiny.yaml"


MINI = REPO / "tests" / "specs" / "mini-smoke.yaml"


GOOD = REPO / "tests" / "plugins" / "submissions" / "good"


SPECS = REPO / "tests" / "specs"


REPORTED = REPO / "leaderboard" / "reported" / "eva-vla-table1.json"


HOSTILE_NAME = "<script>alert(1)</script>"


HOSTILE_NOTES = '<img src=x onerror="alert(2)">'


HOSTILE_LINK = 'https://example.org/"><script>alert(3)</script>'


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


def board_id(spec: Path) -> str:
    """The id of a spec's table section on the index page (and of its entry on the about page)."""
    from evabench.spec import load_spec

    return f"spec-{load_spec(spec).hash[:12]}"


def board(html: str, section_id: str) -> str:
    """The HTML of one section of the index page."""
    start = html.index(f'<section class="board" id="{section_id}"')
    return html[start : html.index("</section>", start)]


INCLUDED = ["mini-smoke/good", "tiny/good", "tiny/hostile"]


def cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="evabench")
    register_leaderboard(parser.add_subparsers())
    args = parser.parse_args(argv)
    return args.handler(args)


def names(report) -> tuple[list[str], dict[str, list[str]]]:
    """The included results and the rejected ones (with their problems), each as `<spec>/<submission>`."""
    return [r.key for r in report.included], {r.name: r.problems for r in report.rejected}


def shown(html: str) -> list[str]:
    """The display names of the blocks of a page or section, in order."""
    return re.findall(r'<tbody class="block [a-z]+" data-source="[a-z]+" data-name="([^"]*)"', html)


CHROMIUM = Path("/usr/bin/chromium")


ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]  # fmt: skip
