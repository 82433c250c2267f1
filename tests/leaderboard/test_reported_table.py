"""The paper's Table 1, whole: the committed reported file is the script's output from the paper's CSV, and every
cell of it is on the built site, per suite and averaged, for all four models."""

from __future__ import annotations

import importlib.util
import re

import pytest

from tests.helpers import REPO
from tests.leaderboard.helpers import REPORTED

SCRIPT = REPO / "scripts" / "reported_from_csv.py"
CSV = REPO.parent / "shared" / "paper" / "eva-vla-table1.csv"
COLUMNS = {"libero_spatial": "libero_spatial", "libero_object": "libero_object", "libero_goal": "libero_goal",
           "libero_10": "libero_10", "avg": "average"}  # fmt: skip


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("reported_from_csv", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def rows(script):
    assert CSV.is_file(), f"{CSV}: the paper's Table 1 (shared/paper/ beside the repository) is missing"
    return script.read_rows(CSV)


def test_the_committed_file_is_what_the_script_makes_from_the_csv(script, rows):
    assert REPORTED.read_text(encoding="utf-8") == script.render(rows), (
        f"{REPORTED.relative_to(REPO)} is not what {SCRIPT.relative_to(REPO)} makes from {CSV}: "
        f"run .venv/bin/python {SCRIPT.relative_to(REPO)} and commit the result"
    )


def test_the_csv_has_every_cell_of_table_1(rows):
    models = {r["model"] for r in rows}
    assert models == {"OpenVLA", "OpenVLA-OFT", "UniVLA", "pi0.5"}
    assert len(rows) == 4 * 5 * 4  # models x (four suites and Avg) x (clean and three variations)


def test_every_cell_is_on_the_site(site, rows):
    out, _ = site
    html = (out / "index.html").read_text()
    start = html.index('<section class="board" id="reported"')
    section = html[start : html.index("</section>", start)]
    display = {"pi0.5": "π0.5"}
    seen = 0
    for row in rows:
        name = display.get(row["model"], row["model"])
        body = section[section.index(f'data-name="{name}"') :]
        body = body[: body.index("</tbody>")]
        suite = COLUMNS[row["suite"]]
        phases = [("clean", row["random"])] if row["variation"] == "clean" else [
            ("random", row["random"]), ("best", row["best"])
        ]  # fmt: skip
        for phase, value in phases:
            key = f"{row['variation']}|{suite}|{phase}"
            if phase == "clean":
                key = f"clean|{suite}|random clean|{suite}|best"
            cell = re.search(rf'<td class="num[^"]*"[^>]* data-key="{re.escape(key)}" data-value="([^"]*)"[^>]*>'
                             rf'<span class="v">([^<]*)</span>', body)  # fmt: skip
            assert cell, (name, key)
            assert cell.group(2) == f"{float(value):.1f}" and float(cell.group(1)) == pytest.approx(float(value) / 100)
            seen += 1
    assert seen == 4 * 5 * 7
    assert "n/a" not in section and "could not be sourced" not in section
    assert "reported by the paper, not reproduced here" in section and "Table 1" in section
