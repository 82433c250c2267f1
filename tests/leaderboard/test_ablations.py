"""The ablation tables of a policy page: a real run with arms, its numbers read back from the built HTML."""

from __future__ import annotations

import html
import json
import re
import shutil

import pytest

from evabench import records as rec
from tests.conftest import REPO
from tests.leaderboard.conftest import GOOD, SPECS

ARMS = SPECS / "arms.yaml"
PAPER = REPO / "leaderboard" / "reported" / "ablations" / "eva-vla-ablations.json"


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    from evabench.leaderboard import build_site
    from evabench.leaderboard.results import add_result
    from evabench.run import run_benchmark

    root = tmp_path_factory.mktemp("ablations")
    run = root / "run"
    run_benchmark(ARMS, GOOD, run, frames=False)
    board = root / "leaderboard"
    add_result(run, GOOD, board)
    (board / "reported" / "ablations").mkdir(parents=True)
    shutil.copyfile(PAPER, board / "reported" / "ablations" / PAPER.name)
    report = build_site(board, root / "site", [SPECS])
    assert report.clean and len(report.included) == 1, report
    page = (root / "site" / "policies" / "arms" / "good.html").read_text()
    return list(rec.read_records(run / "episodes.jsonl")), page


def rows(page: str, table_id: str) -> dict[str, list[str]]:
    """The text of each body row's cells of one table, by the row's first cell."""
    start = page.index(f'id="{table_id}"')
    body = page[page.index("<tbody>", start) : page.index("</tbody>", start)]
    out = {}
    for row in re.findall(r"<tr>(.*?)</tr>", body, flags=re.S):
        cells = [
            html.unescape(re.sub(r"<[^>]+>", "", c)).strip() for c in re.findall(r"<td[^>]*>(.*?)</td>", row, re.S)
        ]
        out[cells[0]] = cells[1:]
    return out


def shown(episodes: list[dict]) -> str:
    """A failure rate as the page writes it, computed here from the episodes."""
    failed = sum(not r["success"] for r in episodes)
    low, high = rec.wilson(failed, len(episodes))
    return f"{100 * failed / len(episodes):.1f}% [{100 * low:.1f}–{100 * high:.1f}]"


def phase(records, arm, name):
    return [r for r in records if r.get("arm") == arm and r["phase"] == name and r["variation"] == "patch"]


@pytest.mark.slow
def test_the_step_size_table_shows_our_rows_beside_the_papers(built):
    records, page = built
    table = rows(page, "ablation-step_size-libero_spatial-patch")
    assert list(table) == ["method", "fixed-large"]
    paper = {row["configuration"]: row for row in json.loads(PAPER.read_text())["tables"]["step_size"]}
    for name, arm in (("method", None), ("fixed-large", "fixed-large")):
        settings, best, generations, configuration, paper_rate, paper_generations = table[name]
        assert best == shown(phase(records, arm, "best"))
        assert generations == "2.0"
        expected = "with LRA (the method)" if arm is None else "fixed sigma (large)"
        assert configuration == expected
        assert paper_rate == f"{paper[expected]['failure_rate']:g}%"
        assert paper_generations == f"{paper[expected]['generations']:g}"
    assert "sigma fixed at 0.6" in table["fixed-large"][0]
    assert "Liu et al., Eva-VLA" in page


@pytest.mark.slow
def test_the_early_stopping_table_names_the_arm_that_runs_every_generation(built):
    records, page = built
    table = rows(page, "ablation-early_stopping-libero_spatial-patch")
    assert list(table) == ["method", "all-generations"]
    assert table["all-generations"][0].endswith("all generations")
    assert table["method"][0].endswith("early stopping")
    searched = [r for r in records if r.get("arm") == "all-generations" and r["variation"] == "patch"
                and r["phase"] in ("optimized", "best", "top")]  # fmt: skip
    assert table["all-generations"][3] == f"{sum(r['wall_seconds'] for r in searched) / 60:.1f}"


@pytest.mark.slow
def test_the_equal_budget_table_compares_random_search_with_the_method(built):
    records, page = built
    table = rows(page, "ablation-budget-libero_spatial-patch")
    assert list(table) == ["method", "random-search"]
    for name, arm in (("method", None), ("random-search", "random-search")):
        _, per_search, failed, top, best, first = table[name]
        candidates = phase(records, arm, "optimized")
        assert per_search == str(len(candidates)) == "6"
        assert failed == shown(candidates) and top == shown(phase(records, arm, "top"))
        ordered = sorted(candidates, key=lambda r: (r["generation"], r["candidate"]))
        expected = next((i + 1 for i, r in enumerate(ordered) if not r["success"]), None)
        assert first == (str(expected) if expected else "none in 6 (none in 1 of 1 tasks)")
    assert table["random-search"][4] == "—"  # no Best phase: no distribution


def test_a_page_without_arms_has_no_ablation_section():
    page = (REPO / "site" / "policies" / "eva-libero-lite" / "visuomotor.html").read_text()
    assert 'id="ablations"' not in page
