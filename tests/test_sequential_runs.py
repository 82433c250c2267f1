"""Sequential evaluation in the harness (protocol.sequential): the drivers stop a task's phase where the rule
says, on the recorded outcomes alone (so worker counts, completion orders and resumed runs make the same
decisions), the summary weighs tasks equally and says why each phase stopped, and verify refuses a run that
lacks an episode the rule needed or holds one past its stop.

Most tests drive the campaign with a scripted executor (outcomes chosen per episode, no simulator), so that
tasks can be clear-cut or close at will; a few run the toy policy for real (it fails every episode)."""

import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest

from evabench.audit.verify import verify_run
from evabench.harness import records as rec
from evabench.harness.run import Campaign, run_benchmark
from evabench.harness.summary import summarize
from evabench.harness.work import Outcome
from evabench.leaderboard import aggregate as agg
from evabench.leaderboard import before_after, build
from evabench.spec import load_spec
from evabench.stopping import confidence_sequence
from evabench.submission import load_submission
from tests.helpers import GOOD, REPO, ScriptedPool, comparable, forge

SEQUENTIAL = REPO / "tests" / "specs" / "sequential.yaml"
"""Two tasks, patch only, 8 Random and 8 Best episodes a task; looks every 2 from 2, width 0.6: a task that
never or always fails stops after 6, one that fails every other episode runs all 8."""


class Scripted(ScriptedPool):
    """A scripted pool: `fails(job)` says whether an episode fails ('error': errored)."""

    def __init__(self, fails, workers=1, seed=0):
        super().__init__(workers, seed)
        self.fails = fails

    def outcome(self, job):
        said = self.fails(job)
        if said == "error":
            return job.failed("policy raised ValueError: scripted")
        steps = 6 if said else 3
        return Outcome(not said, steps, None, np.zeros((steps, 7)), np.zeros((steps, 3)))


def close_on_task_1(job):
    """Task 0 never fails; task 1 fails every other episode (a rate of 0.5, never decided within 8)."""
    return job.task == 1 and job.index % 2 == 0


def run(outcome=close_on_task_1, spec=SEQUENTIAL, done=None, **executor):
    campaign = Campaign(load_spec(spec), done=done)
    pool = Scripted(outcome, **executor)
    return campaign.run(pool, lambda r: None), campaign, pool


def indices(records, task, phase):
    return sorted(r["index"] for r in records if (r["task"], r["phase"]) == (task, phase))


def without_digests(records):
    return sorted(({k: v for k, v in r.items() if k != "digest"} for r in records), key=lambda r: r["key"])


def counts(records):
    out = {}
    for r in records:
        out[(r["task"], r["phase"])] = out.get((r["task"], r["phase"]), 0) + 1
    return out


def test_a_clear_cut_task_stops_at_its_first_decided_look_and_a_close_one_runs_all():
    records, _, _ = run()
    assert counts(records) == {
        (0, "clean"): 2, (0, "random"): 6, (0, "optimized"): 3, (0, "best"): 6,
        (1, "clean"): 2, (1, "random"): 8, (1, "optimized"): 3, (1, "best"): 8,
    }  # fmt: skip
    assert indices(records, 0, "random") == indices(records, 0, "best") == list(range(6))  # the first six planned


def test_without_the_rule_every_planned_episode_runs(tmp_path):
    text = SEQUENTIAL.read_text()
    plain = tmp_path / "plain.yaml"
    plain.write_text(text.replace("  sequential: {phases: [random, best], width: 0.6, alpha: 0.05, min_episodes: 2, "
                                  "block: 2}\n", ""))  # fmt: skip
    shutil.copytree(REPO / "tests" / "specs" / "patches", tmp_path / "patches")
    assert load_spec(plain).protocol.sequential is None
    records, _, pool = run(spec=plain)
    assert counts(records)[(0, "random")] == counts(records)[(0, "best")] == 8
    assert len(pool.submitted) == len(records) == 2 * (2 + 8 + 3 + 8)


def test_only_the_phases_named_stop(tmp_path):
    edited = tmp_path / "random-only.yaml"
    edited.write_text(SEQUENTIAL.read_text().replace("phases: [random, best]", "phases: [random]"))
    shutil.copytree(REPO / "tests" / "specs" / "patches", tmp_path / "patches")
    records, _, _ = run(spec=edited)
    assert (counts(records)[(0, "random")], counts(records)[(0, "best")]) == (6, 8)


def test_an_errored_episode_counts_as_a_failure():
    """Task 1 fails its even episodes and errors on its odd ones: counted as failures, it fails every episode
    and stops at 6; were errors left out or counted as successes it would run all 8."""

    def outcome(job):
        return job.task == 1 and ("error" if job.index % 2 else True)

    records, _, _ = run(outcome)
    assert counts(records)[(1, "random")] == counts(records)[(1, "best")] == 6
    assert sum(1 for r in records if r["error"] and r["phase"] in ("random", "best")) == 2 * 3  # indices 1, 3, 5


@pytest.mark.parametrize(("workers", "seed"), [(2, 1), (3, 7), (8, 2)])
def test_any_worker_count_and_completion_order_gives_the_same_episodes(workers, seed):
    one, _, _ = run()
    many, _, pool = run(workers=workers, seed=seed)
    assert pool.finished != sorted(pool.finished, key=pool.submitted.index)  # they did finish out of order
    assert without_digests(many) == without_digests(one)


@pytest.mark.parametrize("cut", [3, 9, 13, 17, 24, 31])
def test_a_run_killed_after_any_episode_resumes_to_the_same_decisions(cut):
    """A killed run holds the episodes that finished first (here in a 3-worker pool's order): resumed, the
    drivers replay them, run only the others, and stop where the uninterrupted run stopped."""
    whole, _, pool = run(workers=3, seed=4)
    by_key = {r["key"]: r for r in whole}
    kept = {k: by_key[k] for k in pool.finished[:cut]}
    resumed, _, again = run(done=kept, workers=2, seed=9)
    assert not set(again.submitted) & set(kept)  # nothing recorded runs twice
    assert sorted(r["key"] for r in resumed) == sorted(by_key)
    assert len(again.submitted) == len(whole) - cut


def test_the_summary_weighs_tasks_equally_and_says_why_each_phase_stopped():
    records, campaign, _ = run()
    spec = load_spec(SEQUENTIAL)
    summary = summarize(records, spec, load_submission(GOOD), campaign.logs, {})
    suite = summary["suites"]["libero_spatial"]
    random = suite["variations"]["patch"]["random"]
    assert (random["episodes"], random["failures"]) == (14, 4)
    assert random["failure_rate"] == pytest.approx((0 / 6 + 4 / 8) / 2)  # not the pooled 4 / 14
    assert random["weighting"] == "tasks"
    effective = 2**2 / (1 / 6 + 1 / 8)
    assert random["ci95"] == pytest.approx(list(rec.wilson(0.25 * effective, effective)))
    task1 = suite["tasks"]["1"]["patch"]["random"]
    assert task1["ci95"] == pytest.approx(list(confidence_sequence(4, 8, 0.05)))  # valid where the rule stopped
    assert "weighting" not in suite["clean"] and suite["clean"] == rec.rate([r for r in records if r["phase"] ==
                                                                             "clean"])  # fmt: skip
    section = summary["sequential"]
    assert section["rule"] == {"phases": ["random", "best"], "width": 0.6, "alpha": 0.05, "min_episodes": 2,
                               "block": 2}  # fmt: skip
    assert (section["planned"], section["episodes"]) == (32, 28)
    rows = {(p["task"], p["phase"]): p for p in section["phases"]}
    assert [(p["task"], p["phase"]) for p in section["phases"]] == [(0, "random"), (0, "best"), (1, "random"),
                                                                    (1, "best")]  # fmt: skip
    assert rows[(0, "random")] | {"interval": None} == {
        "suite": "libero_spatial", "task": 0, "variation": "patch", "phase": "random", "planned": 8,
        "episodes": 6, "failures": 0, "interval": None, "stopped": "decided",
    }  # fmt: skip
    assert (rows[(1, "best")]["episodes"], rows[(1, "best")]["stopped"]) == (8, "budget")


def test_equal_counts_give_the_pooled_rate_and_interval():
    """Where every task ran as many episodes, the equal weights are the pooled rate's, and so is the interval."""
    records, campaign, _ = run(lambda job: job.task == 1)  # both tasks decided at 6
    summary = summarize(records, load_spec(SEQUENTIAL), load_submission(GOOD), campaign.logs, {})
    best = summary["suites"]["libero_spatial"]["variations"]["patch"]["best"]
    pooled = rec.rate([r for r in records if r["phase"] == "best"])
    assert best["failure_rate"] == pytest.approx(pooled["failure_rate"]) == 0.5
    assert best["ci95"] == pytest.approx(pooled["ci95"])


# --- real runs of the toy policy, which fails every episode -------------------------------------------


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("sequential")
    run_benchmark(SEQUENTIAL, GOOD, out, frames=False)
    return out


def test_a_real_run_stops_each_phase_where_the_rule_says_and_verifies(finished):
    records = list(rec.read_records(finished / "episodes.jsonl"))
    assert {k: v for k, v in counts(records).items() if k[1] in ("random", "best")} == {
        (0, "random"): 6, (0, "best"): 6, (1, "random"): 6, (1, "best"): 6,
    }  # fmt: skip
    summary = json.loads((finished / "summary.json").read_text())
    rec.check_summary(summary, "summary.json")  # its `sequential` and weighted rates follow the schema
    assert [p["stopped"] for p in summary["sequential"]["phases"]] == ["decided"] * 4
    report = verify_run(finished, 0)
    assert report.ok, report.problems


@pytest.mark.slow
def test_two_worker_processes_record_the_same_episodes(finished, tmp_path):
    run_benchmark(SEQUENTIAL, GOOD, tmp_path / "two", workers=2, frames=False)
    assert comparable(tmp_path / "two" / "episodes.jsonl") == comparable(finished / "episodes.jsonl")


@pytest.mark.slow
def test_a_real_run_cut_mid_phase_resumes_to_the_same_episodes(finished, tmp_path):
    """The run folder as a kill leaves it: every clean and candidate episode, and the first 3 of each Random
    and Best phase (mid-block: the rule looks at 2, 4, 6)."""
    out = tmp_path / "cut"
    out.mkdir()
    (out / "run.json").write_bytes((finished / "run.json").read_bytes())
    lines = (finished / "episodes.jsonl").read_text().splitlines(keepends=True)
    kept = [line for line in lines if json.loads(line)["phase"] in ("clean", "optimized") or json.loads(line)[
            "index"] < 3]  # fmt: skip
    (out / "episodes.jsonl").write_text("".join(kept))
    run_benchmark(SEQUENTIAL, GOOD, out, resume=True, frames=False)
    assert comparable(out / "episodes.jsonl") == comparable(finished / "episodes.jsonl")


def lacking(records):
    """Task 1's Best episodes from index 4 left out: 4 failures of 4, where the rule had not stopped (0 of 4:
    [0, 0.66] is wider than 0.6)."""
    return [r for r in records if not (r["task"] == 1 and r["phase"] == "best" and r["index"] >= 4)]


def past_the_stop(records):
    """Two successes added past where task 0's Random phase stopped, which lower its failure rate."""
    last = next(r for r in records if (r["task"], r["phase"], r["index"]) == (0, "random", 5))
    return records + [dict(last, index=i, key=last["key"].replace("/0005", f"/{i:04d}"), success=True) for i in (6, 7)]


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lacking, "episodes.jsonl: libero_spatial task 1 patch best phase: lacks episode 4 of the 8 planned, which "
                  "the sequential rule needed (it had not stopped after the 4 before it)"),
        (past_the_stop, "episodes.jsonl: libero_spatial task 0 patch random phase: holds 2 episode(s) past the "
                        "sequential rule's stop after 6 of 8 (6 failed: [0.474, 1.000] is at most 0.6 wide), from "
                        "index 6"),
    ],
    ids=["lacking", "past-the-stop"],
)  # fmt: skip
def test_verify_names_the_task_and_phase_of_a_doctored_episode_set(copy, edit, message):
    forge(copy, SEQUENTIAL, GOOD, edit)
    assert message in verify_run(copy, 0).problems


def test_verify_names_an_edited_sequential_section(copy):
    summary = json.loads((copy / "summary.json").read_text())
    summary["sequential"]["phases"][0]["stopped"] = "budget"
    (copy / "summary.json").write_text(json.dumps(summary))
    assert (
        "summary.json: 'sequential' does not follow from the episodes (the summary was edited)"
        in verify_run(copy, 0).problems
    )


def test_the_site_weighs_tasks_as_the_summary_does():
    """The site's suite and average cells, its per-task intervals and a before/after comparison's rates, counted
    from the records, are the summary's: tasks weighing equally where they ran different counts (not the pooled
    4 / 14), a task's interval its confidence sequence; a phase the rule does not cover stays pooled."""
    records, campaign, _ = run()
    spec = load_spec(SEQUENTIAL)
    summary = summarize(records, spec, load_submission(GOOD), campaign.logs, {})
    suite = summary["suites"]["libero_spatial"]
    frame = agg.episodes_frame(records)
    assert agg.weighed(spec) == {"random", "best", agg.BEST_FEASIBLE[0]}
    cells = agg.table_cells(frame, agg.weighed(spec))
    for phase in ("random", "best"):
        rate = suite["variations"]["patch"][phase]
        for column in ("libero_spatial", agg.AVERAGE):  # one suite: the average is the suite's
            cell = cells[("patch", column, phase)]
            assert (cell.episodes, cell.failures) == (rate["episodes"], rate["failures"])
            assert cell.rate == pytest.approx(rate["failure_rate"]) and cell.ci == pytest.approx(tuple(rate["ci95"]))
    assert cells[("patch", "libero_spatial", "random")].rate == pytest.approx(0.25)
    pooled = agg.table_cells(frame)[("patch", "libero_spatial", "random")]
    assert pooled.rate == pytest.approx(4 / 14) and pooled.ci == pytest.approx(rec.wilson(4, 14))
    assert cells[(agg.CLEAN, "libero_spatial", agg.CLEAN)] == agg.table_cells(frame)[(agg.CLEAN, "libero_spatial",
                                                                                      agg.CLEAN)]  # fmt: skip
    tasks = {row["task"]: row["cells"] for row in agg.task_rows(frame, agg.weighed(spec))}
    for task in (0, 1):
        rate = suite["tasks"][str(task)]["patch"]["random"]
        assert tasks[task][("patch", "random")].ci == pytest.approx(tuple(rate["ci95"]))
    assert tasks[1][("patch", "random")].ci == pytest.approx(confidence_sequence(4, 8, 0.05))
    result = SimpleNamespace(records=records, spec=spec, name="toy", key="sequential/toy", partial=False,
                             submission=load_submission(GOOD))  # fmt: skip
    assert build.verified_block(result).cells == cells
    compared = before_after.compare(result, result)
    row = next(r for r in compared.rows if (r.condition, r.phase) == ("patch", "random"))
    assert row.before.rate == pytest.approx(0.25)
