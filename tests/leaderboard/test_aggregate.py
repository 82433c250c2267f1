"""The numbers on the site are those the episode records give, counted independently here."""

from __future__ import annotations

import json
import re
from collections import Counter

import pytest

from evabench.harness import records as rec
from evabench.leaderboard import aggregate as agg
from tests.leaderboard.helpers import TINY, board, board_id


@pytest.fixture(scope="module")
def records(finished_run):
    return list(rec.read_records(finished_run / "episodes.jsonl"))


@pytest.fixture(scope="module")
def summary(finished_run):
    return json.loads((finished_run / "summary.json").read_text())


def counted(records, condition, phase, suite=None, task=None) -> tuple[int, int]:
    """(failures, episodes) of the records of a condition and phase (one suite or task, or all), without pandas."""
    chosen = [
        r
        for r in records
        if (r["variation"] or "clean") == condition
        and r["phase"] == phase
        and suite in (None, agg.AVERAGE, r["suite"])
        and task in (None, r["task"])
    ]
    return sum(1 for r in chosen if not r["success"]), len(chosen)


@pytest.mark.slow
def test_table_cells_equal_counts_from_the_episodes(records):
    cells = agg.table_cells(agg.episodes_frame(records))
    expected = {}
    for r in records:
        if r["phase"] in ("clean", "random", "best"):
            for suite in (r["suite"], agg.AVERAGE):
                expected[(r["variation"] or "clean", suite, r["phase"])] = None
    assert set(cells) == set(expected) and cells
    for condition, suite, phase in expected:
        failures, episodes = counted(records, condition, phase, suite)
        cell = cells[(condition, suite, phase)]
        assert (cell.failures, cell.episodes) == (failures, episodes)
        assert cell.rate == failures / episodes
        assert cell.ci == pytest.approx(rec.wilson(failures, episodes))


def test_table_cells_agree_with_the_summary(records, summary):
    cells = agg.table_cells(agg.episodes_frame(records))
    for suite, entry in summary["suites"].items():
        clean = cells[("clean", suite, "clean")]
        assert (clean.failures, clean.episodes) == (entry["clean"]["failures"], entry["clean"]["episodes"])
        for kind, phases in entry["variations"].items():
            for phase, rate in phases.items():
                cell = cells[(kind, suite, phase)]
                assert (cell.failures, cell.episodes) == (rate["failures"], rate["episodes"])
                assert list(cell.ci) == rate["ci95"]


def test_change_from_clean_is_the_difference_of_the_rates(records):
    cells = agg.table_cells(agg.episodes_frame(records))
    for (condition, suite, _), cell in cells.items():
        if condition == "clean":
            assert cell.delta is None
        else:
            assert cell.delta == pytest.approx(cell.rate - cells[("clean", suite, "clean")].rate)


def test_per_task_rows_count_each_task(records):
    rows = agg.task_rows(agg.episodes_frame(records))
    assert [(row["suite"], row["task"]) for row in rows] == sorted({(r["suite"], r["task"]) for r in records})
    for row in rows:
        for (condition, phase), cell in row["cells"].items():
            failures, episodes = counted(records, condition, phase, row["suite"], row["task"])
            assert (cell.failures, cell.episodes) == (failures, episodes)


def test_search_curves_pool_the_summarys_generations(summary):
    curves = agg.search_curves(summary)
    for (suite, variation, series, generation), group in curves.groupby(["suite", "variation", "series", "generation"]):
        searches = [s for s in summary["searches"] if (s["suite"], s["variation"]) == (suite, variation)]
        if series == "population":
            entries = [g for s in searches for g in s["generations"] if g["generation"] == generation]
            expected = (sum(g["failures"] for g in entries), sum(g["candidates"] for g in entries))
        else:
            entries = [s["failure_rate_by_generation"][str(generation)] for s in searches]
            expected = (sum(e["failures"] for e in entries), sum(e["episodes"] for e in entries))
        assert (int(group["failures"].iloc[0]), int(group["episodes"].iloc[0])) == expected
    assert set(curves["series"]) == {"population", "distribution"}


def test_episodes_csv_has_one_row_per_record(records):
    text = agg.episodes_csv(agg.episodes_frame(records))
    lines = text.splitlines()
    assert len(lines) == len(records) + 1
    assert lines[0].startswith("key,suite,task,init,condition,phase")
    assert Counter(line.split(",")[5] for line in lines[1:]) == Counter(r["phase"] for r in records)


def test_reported_cells_are_fractions_with_changes_from_clean():
    model = {"average": {"clean": 4.0, "rotation": {"random": 35.0, "best": 86.0}}, "suites": {}}
    cells = agg.reported_cells(model)
    assert cells[("clean", "average", "clean")].rate == pytest.approx(0.04)
    assert cells[("rotation", "average", "best")].delta == pytest.approx(0.82)
    assert cells[("rotation", "average", "best")].ci is None


def test_the_worst_value_of_each_column_is_marked():
    def block(name, clean, best):
        cells = {("clean", "average", "clean"): agg.Cell(clean), ("patch", "average", "best"): agg.Cell(best)}
        return agg.Block(name, name, "verified", cells)

    a, b, c = block("a", 0.1, 0.5), block("b", 0.3, 0.5), block("c", 0.2, None)
    agg.mark_worst([a, b, c], ["average"])
    assert b.worst == {("clean", "average", "clean"), ("patch", "average", "best")}
    assert a.worst == {("patch", "average", "best")} and c.worst == set()
    alone = block("alone", 0.9, 0.9)
    agg.mark_worst([alone], ["average"])
    assert alone.worst == set()


def test_the_built_table_shows_the_numbers_from_the_episodes(site, records):
    out, _ = site
    html = board((out / "index.html").read_text(), board_id(TINY))
    body = html[html.index('data-name="A well-behaved toy policy"') :]
    body = body[: body.index("</tbody>")]
    cells = agg.table_cells(agg.episodes_frame(records))
    shown = dict(re.findall(r'data-key="([^"]+)" data-value="([^"]*)"', body))
    for (condition, suite, phase), cell in cells.items():
        key = f"clean|{suite}|random clean|{suite}|best" if condition == "clean" else f"{condition}|{suite}|{phase}"
        assert float(shown[key]) == pytest.approx(cell.rate)
        assert f"{100 * cell.rate:.1f}" in body
