"""The ablation tables of a policy page: a real run with arms, its numbers read back from the built HTML."""

from __future__ import annotations

import html
import json
import re
import shutil

import pytest

from evabench.harness import records as rec
from tests.helpers import REPO
from tests.leaderboard.helpers import GOOD, SPECS

ARMS = SPECS / "arms.yaml"
PAPER = REPO / "leaderboard" / "reported" / "ablations" / "eva-vla-ablations.json"


@pytest.fixture(scope="module")
def arms_run(tmp_path_factory):
    from evabench.harness.run import run_benchmark

    run = tmp_path_factory.mktemp("ablations") / "run"
    run_benchmark(ARMS, GOOD, run, frames=False)
    return run


@pytest.fixture(scope="module")
def built(arms_run):
    return site_of(arms_run)


def site_of(run, specs=SPECS, name="arms"):
    """The policy page of `run` (of spec `name`, in folder `specs`) added to a leaderboard of its own, with the
    paper's ablations beside."""
    from evabench.leaderboard import build_site
    from evabench.leaderboard.results import add_result

    root = run.parent
    board = root / "leaderboard"
    add_result(run, GOOD, board)
    (board / "reported" / "ablations").mkdir(parents=True)
    shutil.copyfile(PAPER, board / "reported" / "ablations" / PAPER.name)
    report = build_site(board, root / "site", [specs])
    assert report.clean and len(report.included) == 1, report
    page = (root / "site" / "policies" / name / "good.html").read_text()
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


@pytest.fixture(scope="module")
def labelled(arms_run, tmp_path_factory):
    """The arms run with every failed Best episode labelled, feasible and infeasible in turn (labels written
    as `evabench feasibility` writes them; no oracle is run: what is tested is how they are counted and shown)."""
    from types import SimpleNamespace

    from evabench.audit import feasibility as feas

    run = tmp_path_factory.mktemp("labelled") / "run"
    shutil.copytree(arms_run, run)
    records = list(rec.read_records(run / "episodes.jsonl"))
    oracle = {"name": "oracle", "sha256": "0" * 64}
    labels = [
        feas.label(r, oracle, SimpleNamespace(error=None, success=i % 2 == 0, steps=6, actions=[[0.0] * 7],
                                              wall_seconds=0.1))
        for i, r in enumerate(feas.best_failures(records))
    ]  # fmt: skip
    rec.write_sorted(run / feas.LABELS_FILE, labels)
    summary = json.loads((run / "summary.json").read_text())
    summary["feasibility"] = feas.section(records, labels, oracle, {"command": []})
    (run / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n")
    return records, {line["key"]: line["label"] for line in labels}, site_of(run)[1]


def feasible_shown(best: list[dict], labels: dict[str, str]) -> str:
    feasible = sum(labels.get(r["key"]) == "feasible" for r in best)
    low, high = rec.wilson(feasible, len(best))
    return f"{100 * feasible / len(best):.1f}% [{100 * low:.1f}–{100 * high:.1f}]"


@pytest.mark.slow
def test_the_feasibility_table_counts_the_specs_own_best_episodes_only(labelled):
    records, labels, page = labelled
    own = phase(records, None, "best")
    arms_best = [r for r in records if r.get("arm") and r["phase"] == "best"]
    assert own and arms_best and all(not r["success"] for r in own + arms_best)  # the tiny protocol always fails
    (row,) = rows(page, "feasibility").values()
    _, best, feasible_only, failed, feasible, infeasible, errored = row
    assert best == shown(own).split("%")[0]  # this table gives the interval in its cells' titles
    assert feasible_only == feasible_shown(own, labels).split("%")[0]
    assert int(failed) == len(own)
    assert int(feasible) == sum(labels[r["key"]] == "feasible" for r in own)
    assert int(infeasible) == sum(labels[r["key"]] == "infeasible" for r in own)


@pytest.mark.slow
def test_each_searchs_best_feasible_failures_stand_beside_its_best_in_the_ablation_tables(labelled):
    records, labels, page = labelled
    step = rows(page, "ablation-step_size-libero_spatial-patch")
    for name, arm in (("method", None), ("fixed-large", "fixed-large")):
        best = phase(records, arm, "best")
        assert step[name][1] == shown(best)
        assert step[name][2] == feasible_shown(best, labels)
    budget = rows(page, "ablation-budget-libero_spatial-patch")
    assert budget["random-search"][5] == "—"  # random search has no Best phase, so nothing to label


@pytest.mark.slow
def test_an_unlabelled_result_has_no_feasible_column(built):
    _, page = built
    assert "Best, feasible failures only" not in page


def test_a_reported_ablation_file_that_cannot_be_used_is_left_out_by_name(tmp_path, capsys):
    import argparse

    from evabench.cli.results import cmd_leaderboard
    from evabench.leaderboard.ablations import load_paper_ablations

    folder = tmp_path / "leaderboard" / "reported" / "ablations"
    folder.mkdir(parents=True)
    shutil.copyfile(PAPER, folder / PAPER.name)
    good = json.loads(PAPER.read_text())
    (folder / "torn.json").write_text(PAPER.read_text()[:200])
    (folder / "other.json").write_text(json.dumps(dict(good, schema="evabench.reported-ablations/2")))
    (folder / "rows.json").write_text(json.dumps(dict(good, tables={"step_size": [{"failure_rate": 34.0}]})))
    (folder / "bare.json").write_text(json.dumps({"schema": good["schema"]}))

    documents, rejected = load_paper_ablations(folder)
    assert documents == [good]
    why = dict(rejected)
    assert sorted(why) == ["ablations/bare.json", "ablations/other.json", "ablations/rows.json", "ablations/torn.json"]
    assert why["ablations/torn.json"][0].startswith("not readable JSON")
    assert why["ablations/other.json"] == [
        "schema: 'evabench.reported-ablations/2', not 'evabench.reported-ablations/1'"
    ]
    assert why["ablations/rows.json"] == ["tables.step_size: a list of rows, each with a 'configuration', is needed"]
    assert [p.split(":")[0] for p in why["ablations/bare.json"]] == ["source", "setting", "tables"]

    args = argparse.Namespace(results=tmp_path / "leaderboard", out=tmp_path / "site", specs=[SPECS], strict=True)
    assert cmd_leaderboard(args) == 1  # --strict: a file left out fails the build, which still writes the site
    err = capsys.readouterr().err
    assert f"left out {folder / 'other.json'}: schema: " in err and (tmp_path / "site" / "index.html").is_file()


@pytest.fixture(scope="module")
def checked_in_search(tmp_path_factory):
    """The arms spec with feasibility checked inside its searches (protocol.feasibility), run for real: the
    oracle runs after each failed episode with a variation (the toy policy fails every one)."""
    import yaml

    from evabench.harness.run import run_benchmark

    root = tmp_path_factory.mktemp("in-search")
    raw = yaml.safe_load(ARMS.read_text())
    raw["name"], raw["protocol"]["feasibility"] = "arms-checked", {}
    specs = root / "specs"
    shutil.copytree(SPECS / "patches", specs / "patches")
    spec = specs / "arms-checked.yaml"
    spec.write_text(yaml.safe_dump(raw, sort_keys=False))
    run = root / "run"
    run_benchmark(spec, GOOD, run, frames=False)
    records, page = site_of(run, specs, "arms-checked")
    return records, json.loads((run / "summary.json").read_text()), page


def feasible_failures_shown(episodes: list[dict]) -> str:
    from evabench.harness import feasible

    counted = sum(feasible.counts(r) for r in episodes)
    low, high = rec.wilson(counted, len(episodes))
    return f"{100 * counted / len(episodes):.1f}% [{100 * low:.1f}–{100 * high:.1f}]"


@pytest.mark.slow
def test_a_search_that_checks_feasibility_shows_each_arms_best_feasible_and_first_feasible_failure(
    checked_in_search,
):
    """Each arm's Best (feasible), counted here from its Best episodes' oracle entries, and the equal-budget
    table's first feasible failure per search, from its candidates in the order the search asked for them."""
    from evabench.harness import feasible

    records, summary, page = checked_in_search
    table = page[page.index('id="ablation-step_size-libero_spatial-patch"') :]
    assert table[: table.index("</thead>")].count("Best (feasible), found by a feasibility-aware search") == 1
    step = rows(page, "ablation-step_size-libero_spatial-patch")
    for name, arm in (("method", None), ("fixed-large", "fixed-large")):
        best = phase(records, arm, "best")
        assert step[name][1] == shown(best)
        assert step[name][2] == feasible_failures_shown(best)
    budget = rows(page, "ablation-budget-libero_spatial-patch")
    for name, arm in (("method", None), ("random-search", "random-search")):
        ordered = sorted(phase(records, arm, "optimized"), key=lambda r: (r["generation"], r["candidate"]))
        first = next((i + 1 for i, r in enumerate(ordered) if feasible.counts(r)), None)
        assert budget[name][-1] == (str(first) if first else "none in 6 (none in 1 of 1 tasks)")
        assert summary["arms"]["libero_spatial"]["patch"][name]["first_feasible_failure"] == {"0": first}
    assert budget["random-search"][5] == "—"  # no Best phase: nothing to count
    for name, arm in (("method", None), ("random-search", "random-search")):  # Top: its failures' labels beside it
        top = phase(records, arm, "top")
        failed = [r for r in top if not r["success"]]
        real = sum(bool(r["oracle"]["success"]) for r in failed)
        assert budget[name][3] == shown(top) + (f" ({real} of {len(failed)} failures feasible)" if failed else "")


def test_a_plateau_rule_that_fires_after_the_last_generation_did_not_stop_the_search_early():
    """The summary flags a search the rule ended; one it ended after its last generation saved nothing, and the
    tables do not call it stopped early (eva-libero-ablations v2: the method's task 6 ran all 10)."""
    from evabench.leaderboard.ablations import Row

    entry = {"generations": {"1": 6, "2": 6, "6": 10}, "stopped_early": {"1": True, "2": True, "6": True}}
    assert Row("method", "", entry, budget=10).stopped == "stopped early in 2 of 3"
    assert Row("method", "", {**entry, "stopped_early": {"1": False, "2": False, "6": True}}, budget=10).stopped == ""


@pytest.mark.slow
def test_every_search_has_its_curve_of_failed_candidates_by_generation_counted_from_the_records(arms_run, built):
    from evabench.leaderboard.aggregate import search_arm_curves
    from evabench.spec import METHOD

    records, page = built
    assert "Every search, generation by generation" in page
    src = "../../data/arms/good/plots/arms-libero_spatial-patch.svg"
    assert f'<img src="{src}"' in page
    svg = (arms_run.parent / "site" / "data" / "arms" / "good" / "plots" / "arms-libero_spatial-patch.svg").read_text()
    candidates = [r for r in records if r["phase"] == "optimized" and r["variation"] == "patch"]
    searches = {r.get("arm") or METHOD for r in candidates}
    assert len(searches) >= 2 and all(f">{name}<" in svg for name in searches), searches
    failed, feasible = search_arm_curves(records, checked=False)
    assert feasible is None  # the arms spec checks no feasibility
    for search in searches:
        for generation in sorted({r["generation"] for r in candidates}):
            those = [r for r in candidates if (r.get("arm") or METHOD) == search and r["generation"] == generation]
            row = failed[(failed.series == search) & (failed.generation == generation) & (failed.variation == "patch")]
            if not those:
                assert row.empty
                continue
            assert (int(row.failures.iloc[0]), int(row.episodes.iloc[0])) == (
                sum(not r["success"] for r in those),
                len(those),
            )


def test_a_feasibility_aware_run_s_curves_count_only_the_failures_the_oracle_avoided():
    from evabench.leaderboard.aggregate import search_arm_curves
    from evabench.spec import METHOD

    folder = REPO / "leaderboard" / "eva-libero-ablations-optimizers" / "visuomotor-spatial"
    records = list(rec.read_records(folder / "episodes.jsonl"))
    failed, feasible = search_arm_curves(records, checked=True)
    assert feasible is not None
    candidates = [r for r in records if r["phase"] == "optimized"]
    assert {r.get("arm") or METHOD for r in candidates} == set(feasible.series) == set(failed.series)
    for (search, generation), row in feasible.set_index(["series", "generation"]).iterrows():
        those = [r for r in candidates if (r.get("arm") or METHOD) == search and r["generation"] == generation]
        oracle_succeeded = [r for r in those if not r["success"] and r["oracle"]["success"]]
        assert (row.failures, row.episodes) == (len(oracle_succeeded), len(those))
    assert feasible.failures.sum() < failed.failures.sum()
