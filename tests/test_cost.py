"""`evabench plan`: the episodes and policy steps a spec plans, held against what real runs of it recorded (the
committed results' own records), and the hours they cost at a rate measured from those records or given."""

from __future__ import annotations

import re

import pytest

from evabench.cli import main
from evabench.harness import cost
from evabench.harness.records import read_records
from evabench.harness.run import Campaign, Selection
from evabench.spec import load_spec
from tests.helpers import REPO

LEADERBOARD = REPO / "leaderboard"
SPECS = REPO / "benchmark_specs"


def committed(result: str):
    spec_name, _ = result.split("/")
    return load_spec(SPECS / f"{spec_name}.yaml"), list(read_records(LEADERBOARD / result / "episodes.jsonl"))


def by_row(records) -> dict[str, list[dict]]:
    rows: dict[str, list[dict]] = {}
    for r in records:
        rows.setdefault(f"{r['phase']}@{r['arm']}" if r.get("arm") else r["phase"], []).append(r)
    return rows


@pytest.mark.parametrize("result", ["eva-libero-lite/visuomotor", "eva-libero-lite-clean/visuomotor"])
def test_a_spec_without_early_stopping_plans_the_episodes_its_run_recorded(result):
    spec, records = committed(result)
    plan = Campaign(spec).plan()
    rows = by_row(records)
    assert {row: t.episodes for row, t in plan.most.items()} == {row: len(rs) for row, rs in rows.items()}
    assert plan.fewest_episodes == plan.episodes == len(records)
    for row, rs in rows.items():  # every episode within its step limit, so no row past the plan's steps
        assert all(r["steps"] <= spec.suite(r["suite"]).max_steps for r in rs)
        assert sum(r["steps"] for r in rs) <= plan.most[row].steps


def test_early_stopping_leaves_each_search_between_its_fewest_and_its_most_episodes():
    """The ablation spec stops its searches early, except the arms that run all generations: each row of the
    committed run is within the plan's bounds, those arms exactly at the most, and some search did stop early."""
    spec, records = committed("eva-libero-ablations/visuomotor-spatial")
    plan = Campaign(spec).plan()
    rows = {row: len(rs) for row, rs in by_row(records).items()}
    assert set(rows) == set(plan.most)
    for row, n in rows.items():
        assert plan.least[row].episodes <= n <= plan.most[row].episodes, row
    for arm in ("all-generations", "random-search"):
        assert rows[f"optimized@{arm}"] == plan.most[f"optimized@{arm}"].episodes
    assert rows["optimized"] < plan.most["optimized"].episodes
    assert plan.fewest_episodes <= len(records) < plan.episodes


def test_a_selection_plans_its_part():
    spec = load_spec(SPECS / "eva-libero-lite.yaml")
    plan = Campaign(spec, Selection.parse("variation=patch,task=3", spec)).plan()
    p = spec.protocol
    assert (plan.tasks, plan.searches) == (1, 1)
    assert plan.episodes == 10 + p.random_episodes + p.optimized.population * p.optimized.generations + (
        p.evaluation_episodes
    )
    assert plan.steps == plan.episodes * 200


def numbers(line: str) -> list[float]:
    return [float(n.replace(",", "")) for n in re.findall(r"\d[\d,]*\.?\d*", line)]


def test_plan_prints_each_row_and_the_hours_at_the_rate_its_result_measured(capsys):
    code = main(["plan", str(SPECS / "eva-libero-lite.yaml"), "--submission", "visuomotor",
                 "--results", str(LEADERBOARD), "--workers", "2", "--price-per-hour", "3"])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0, out
    records = list(read_records(LEADERBOARD / "eva-libero-lite" / "visuomotor" / "episodes.jsonl"))
    steps, seconds = sum(r["steps"] for r in records), sum(r["wall_seconds"] for r in records)
    lines = {line.split()[0]: line for line in out.splitlines() if line}
    assert numbers(lines["total"]) == [700, 140_000, 700, 700, steps]
    assert numbers(lines["optimized"]) == [360, 72_000, 360, 360, sum(r["steps"] for r in records
                                                                      if r["phase"] == "optimized")]  # fmt: skip
    rate = seconds / steps
    assert f"rate: {rate:.3g} s per policy step, measured over " in out
    assert f"at most {140_000 * rate / 3600 / 2:,.1f} h; as recorded {seconds / 3600 / 2:,.1f} h" in out
    assert f"cost at 3 per worker-hour: at most {140_000 * rate / 3600 * 3:,.2f}" in out


def test_a_given_rate_costs_a_spec_no_result_ran(capsys):
    """eva-libero-v1 has no result here: its plan is worked out from the spec (early stopping at its earliest
    gives the fewest), and the hours from the rate given."""
    spec = load_spec(SPECS / "eva-libero-v1.yaml")
    plan = Campaign(spec).plan()
    code = main(["plan", str(SPECS / "eva-libero-v1.yaml"), "--seconds-per-step", "0.5"])
    out = capsys.readouterr().out
    assert code == 0
    assert "rate: 0.5 s per policy step (given)" in out
    assert f"at most {plan.steps * 0.5 / 3600:,.1f} h" in out
    earliest = cost.earliest_generations(spec.protocol.optimized, spec.protocol.early_stopping)
    assert earliest < spec.protocol.optimized.generations
    assert plan.least["optimized"].episodes == plan.searches * spec.protocol.optimized.population * earliest


def test_a_submission_without_a_result_of_the_spec_is_costed_at_its_rate_on_another(capsys):
    code = main(["plan", str(SPECS / "eva-libero-v1.yaml"), "--submission", "oracle", "--results", str(LEADERBOARD)])
    out = capsys.readouterr().out
    assert code == 0
    assert "a result of another spec (eva-libero-lite)" in out
    assert "recorded" not in out.splitlines()[2]  # another spec's episodes are not this plan's rows


@pytest.mark.parametrize(
    "args, message",
    [
        (["--workers", "0"], "error: --workers must be at least 1 (got 0)"),
        (["--seconds-per-step", "-1"], "error: --seconds-per-step must be a positive number (got -1.0)"),
        (["--seconds-per-step", "nan"], "error: --seconds-per-step must be a positive number (got nan)"),
        (["--submission", "nobody"], "error: nobody has no result filed under"),
        (["--run", "benchmark_specs"], "error: benchmark_specs is not a run folder (it has no run.json)"),
        (["--run", "x", "--submission", "y"], "error: give --submission or --run, not both"),
        (["--only", "variation=wind"], "error: --only: variation 'wind' is not in eva-libero-lite.yaml"),
    ],
)
def test_plan_refuses_what_it_cannot_cost_in_one_line(args, message, capsys, monkeypatch):
    monkeypatch.chdir(REPO)
    code = main(["plan", "benchmark_specs/eva-libero-lite.yaml", *args])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith(message) and err.count("\n") == 1, err


def test_a_sequential_rule_plans_its_earliest_looks_at_least_and_says_what_it_is_expected_to_save(capsys):
    """tests/specs/sequential.yaml: 2 tasks of 8 Random and 8 Best episodes, the earliest look that can stop
    them at 6; clean runs in full. The expected episodes at a rate are the rule's exact mean, per phase."""
    path = REPO / "tests" / "specs" / "sequential.yaml"
    spec = load_spec(path)
    plan = Campaign(spec).plan()
    assert {row: (t.episodes, plan.least[row].episodes) for row, t in plan.most.items()} == {
        "clean": (4, 4), "random": (16, 12), "optimized": (6, 6), "best": (16, 12)
    }  # fmt: skip
    assert plan.expected_episodes(0.0) == plan.expected_episodes(1.0) == plan.fewest_episodes == 34
    rule = spec.protocol.sequential.rule
    assert plan.expected_episodes(0.3) == pytest.approx(42 - 4 * (8 - rule.expected(8, 0.3)))
    assert main(["plan", str(path)]) == 0
    out = capsys.readouterr().out
    assert "at least: every phase the sequential rule covers stopped at its earliest look" in out
    line = next(line for line in out.splitlines() if line.strip().startswith("0.3 or 0.7"))
    expected, theirs = plan.expected_episodes(0.3), plan.sequential_episodes(0.3)
    assert plan.sequential_episodes() == 32
    assert numbers(line) == [0.3, 0.7, round(expected), round(100 * (1 - expected / 42)), round(theirs), 32,
                             round(100 * (1 - theirs / 32))]  # fmt: skip
    assert main(["plan", str(SPECS / "eva-libero-lite.yaml")]) == 0
    assert "sequential" not in capsys.readouterr().out
