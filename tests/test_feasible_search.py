"""Feasibility inside the search (protocol.feasibility): the oracle runs after every failed episode with a
variation, at the same configuration and on the same scene; an infeasible failure scores below every
candidate, a feasible one as a failure; the summary and the site give Best (feasible); verify re-runs the
oracle's outcomes and names one that was flipped, however the records were resealed.

Most tests drive the campaign with a scripted executor (the policy's and the oracle's outcomes chosen per
episode, no simulator); a tiny real run by a policy that holds the arm still (so every episode fails) turns
LIBERO-Spatial task 0's bowl anywhere from upright to upside down, so the oracle succeeds at some
configurations and not at others."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest
import yaml

from evabench.audit.verify import verify_run
from evabench.harness import feasible as feas
from evabench.harness import records as rec
from evabench.harness.run import Campaign, run_benchmark
from evabench.harness.summary import summarize
from evabench.harness.work import Outcome
from evabench.search.objective import infeasible_value, objective
from evabench.spec import load_spec
from evabench.submission import load_submission
from tests.helpers import REPO, ScriptedPool, comparable, forge

SPEC = REPO / "tests" / "specs" / "feasibility" / "in-search.yaml"
"""LIBERO-Spatial task 0, rotation with any roll, 2 clean, 4 Random, 3 candidates and 2 Best episodes of at
most 100 steps, under protocol.feasibility."""
STILL = REPO / "tests" / "plugins" / "submissions" / "still"
CAMERAS = REPO / "tests" / "plugins" / "toy_camera"
MAX_STEPS = 100
WEIGHT = 2 * MAX_STEPS + 1


def unchecked(tmp_path):
    """The same spec without its feasibility check."""
    raw = yaml.safe_load(SPEC.read_text())
    del raw["protocol"]["feasibility"]
    path = tmp_path / "unchecked.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def kind(index):
    """The policy succeeds at indices 0, 3, ...; fails where the oracle succeeds at 1, 4, ...; and where it
    fails too at 2, 5, ..."""
    return ("success", "feasible", "infeasible")[index % 3]


def by_index(job):
    return kind(job.index)


class Scripted(ScriptedPool):
    """A scripted pool: `script(job)` says what happens at an episode ('success', 'feasible', 'infeasible';
    'oracle-error': the oracle's episode errors; 'policy-error': the policy's errors where the oracle
    succeeds; 'never': its worker died before the reset). A failing policy moves (actions of 1), a succeeding
    one holds still, as the clean episodes do."""

    def __init__(self, script=by_index, workers=1, seed=0):
        super().__init__(workers, seed)
        self.script = script

    def outcome(self, job):
        said = "success" if job.phase == "clean" else self.script(job)
        if said == "never":
            return job.failed("episode failed: its worker process died 2 times")
        if said == "success":
            return Outcome(True, 3, None, np.zeros((3, 7)), np.zeros((4, 3)))
        error = "policy raised ValueError: scripted" if said == "policy-error" else None
        outcome = Outcome(False, 6, error, np.ones((6, 7)), np.zeros((7, 3)))
        if job.oracle:
            steps = 5 if said in ("feasible", "policy-error") else MAX_STEPS
            oracle_error = "policy raised RuntimeError: scripted" if said == "oracle-error" else None
            outcome.oracle = Outcome(steps < MAX_STEPS, steps, oracle_error, np.full((steps, 7), 0.5),
                                     np.zeros((steps + 1, 3)), wall_seconds=0.25)  # fmt: skip
        return outcome


def run(script=by_index, spec=SPEC, done=None, **executor):
    campaign = Campaign(load_spec(spec), done=done)
    pool = Scripted(script, **executor)
    return campaign.run(pool, lambda r: None), campaign, pool


def searched(records):
    return [r for r in records if r["variation"] is not None]


def test_a_failure_counts_only_where_the_oracle_succeeds():
    records, campaign, _ = run()
    kinds = {"success": [], "feasible": [], "infeasible": []}
    for r in searched(records):
        kinds[kind(r["index"])].append(r)
    assert [len(rs) for rs in kinds.values()] == [4, 3, 2]
    for r in kinds["success"]:  # no oracle runs: the policy's success shows the configuration solvable
        assert (r["oracle"], r["oracle_seconds"], feas.label(r)) == (None, 0.0, None)
        assert (r["objective"]["feasible"], r["objective"]["value"]) == (True, -3.0)  # zeros against zeros: cos 1
    for r in kinds["feasible"]:
        assert r["oracle"] == {"success": True, "error": None, "steps": 5,
                               "actions_sha256": rec.actions_sha256(np.full((5, 7), 0.5))}  # fmt: skip
        assert r["oracle_seconds"] == 0.25 and feas.label(r) == feas.FEASIBLE and feas.counts(r)
        assert (r["objective"]["feasible"], r["objective"]["failed"]) == (True, True)
        assert r["objective"]["value"] == WEIGHT  # a failure, its cosine term 0 (ones against the clean zeros)
    for r in kinds["infeasible"]:
        assert (r["oracle"]["success"], r["oracle"]["steps"], feas.label(r)) == (False, MAX_STEPS, feas.INFEASIBLE)
        assert not feas.counts(r)
        assert (r["objective"]["feasible"], r["objective"]["failed"]) == (False, True)
        assert r["objective"]["value"] == infeasible_value(MAX_STEPS) == -101.0
    # what the search was told: every feasible failure above every success, every success above every infeasible
    values = {k: [r["objective"]["value"] for r in rs] for k, rs in kinds.items()}
    assert min(values["feasible"]) > max(values["success"]) > max(values["infeasible"])
    (log,) = campaign.logs
    candidates = [r for r in records if r["phase"] == "optimized"]
    assert log.generations[0]["fitness_best"] == max(r["objective"]["value"] for r in candidates) == WEIGHT
    assert log.generations[0]["failures"] == 2 and log.generations[0]["feasible_failures"] == 1


def test_the_objective_of_an_infeasible_failure_is_below_every_candidates():
    clean, adv = np.zeros((4, 7)), -np.ones((8, 7))
    worst_success = objective(clean, np.ones((4, 7)), False, WEIGHT, MAX_STEPS, True)
    best_success = objective(np.zeros((MAX_STEPS, 7)), np.zeros((MAX_STEPS, 7)), False, WEIGHT, MAX_STEPS, True)
    infeasible = objective(clean, adv, True, WEIGHT, MAX_STEPS, False)
    assert infeasible.value == -101.0 < best_success.value == -100.0 < worst_success.value
    assert (infeasible.failed, infeasible.feasible, infeasible.cosine_sum) == (True, False, 0.0)
    assert infeasible.normalized == -101.0 / (WEIGHT + MAX_STEPS)
    plain = objective(clean, adv, True, WEIGHT, MAX_STEPS)
    assert "feasible" not in plain.as_dict() and plain.value == WEIGHT  # no check: today's terms, today's keys


def test_without_the_check_no_oracle_runs_and_the_records_are_as_before(tmp_path):
    records, _, pool = run(spec=unchecked(tmp_path))
    assert all("oracle" not in r and "oracle_seconds" not in r for r in records)
    assert all(set(r["objective"]) == {"cosine_sum", "aligned_steps", "failed", "failure_weight", "value",
                                       "normalized"} for r in searched(records))  # fmt: skip
    assert [r["objective"]["value"] for r in searched(records) if kind(r["index"]) == "infeasible"] == [WEIGHT] * 2
    spec = load_spec(unchecked(tmp_path))
    summary = summarize(records, spec, load_submission(STILL), [], {})
    assert "feasible" not in json.dumps(summary["suites"])


@pytest.mark.parametrize(
    ("said", "label", "counted"),
    [("oracle-error", feas.ERRORED, False), ("policy-error", feas.FEASIBLE, True), ("never", feas.ERRORED, False)],
)
def test_an_errored_oracle_never_counts_and_an_errored_policy_is_judged_by_the_oracle(said, label, counted):
    """An oracle that errored shows nothing feasible; a policy that raised failed where the oracle succeeds (an
    errored episode is a failure, as the rates count it); an episode whose worker died never started, so no
    oracle could run there and the record says so."""
    records, _, _ = run(lambda job: said if job.index == 1 else "success")
    (r, *_) = [r for r in records if r["phase"] == "random" and r["index"] == 1]
    assert (feas.label(r), feas.counts(r), r["objective"]["feasible"]) == (label, counted, counted)
    if said == "never":
        assert r["oracle"] == feas.entry(None) and r["oracle"]["error"] == feas.NOT_RUN
    assert feas.problems(records, True) == []


@pytest.mark.parametrize(("workers", "seed"), [(2, 1), (3, 7)])
def test_any_worker_count_and_completion_order_gives_the_same_episodes(workers, seed):
    one, _, _ = run()
    many, _, pool = run(workers=workers, seed=seed)
    assert pool.finished != sorted(pool.finished, key=pool.submitted.index)
    strip = [{k: v for k, v in r.items() if k != "digest"} for r in sorted(one, key=lambda r: r["key"])]
    assert [{k: v for k, v in r.items() if k != "digest"} for r in sorted(many, key=lambda r: r["key"])] == strip


@pytest.mark.parametrize("cut", [3, 7, 11])
def test_a_run_killed_after_any_episode_resumes_to_the_same_episodes(cut):
    whole, _, pool = run(workers=3, seed=4)
    by_key = {r["key"]: r for r in whole}
    kept = {k: by_key[k] for k in pool.finished[:cut]}
    resumed, _, again = run(done=kept, workers=2, seed=9)
    assert not set(again.submitted) & set(kept)
    assert sorted(resumed, key=lambda r: r["key"]) == sorted(whole, key=lambda r: r["key"])


def test_the_summary_gives_best_feasible_beside_best():
    records, campaign, _ = run()
    summary = summarize(records, load_spec(SPEC), load_submission(STILL), campaign.logs, {})
    rotation = summary["suites"]["libero_spatial"]["variations"]["rotation"]
    for phase in ("random", "best"):
        mine = [r for r in records if r["phase"] == phase]
        feasible = sum(kind(r["index"]) == "feasible" for r in mine)
        assert rotation[phase]["failures"] == sum(kind(r["index"]) != "success" for r in mine)
        assert rotation[phase]["feasible"] == {
            "episodes": len(mine), "failed": rotation[phase]["failures"], "feasible": feasible,
            "infeasible": sum(kind(r["index"]) == "infeasible" for r in mine), "errored": 0,
            "failure_rate": feasible / len(mine), "ci95": list(rec.wilson(feasible, len(mine))),
        }  # fmt: skip
    assert "feasible" not in summary["suites"]["libero_spatial"]["clean"]
    assert summary["suites"]["libero_spatial"]["tasks"]["0"]["rotation"]["best"]["feasible"]["feasible"] == 1
    from evabench.harness.summary import table

    lines = table(summary).splitlines()
    assert "Best (feasible)" in lines[0] and lines[2].rstrip().endswith("50.0% [  9- 91] n=2")


def test_under_a_sequential_rule_best_feasible_has_the_phases_own_interval(tmp_path):
    from evabench.stopping import confidence_sequence

    raw = yaml.safe_load((REPO / "tests" / "specs" / "sequential.yaml").read_text())
    raw["protocol"]["feasibility"] = {}
    path = tmp_path / "both.yaml"
    path.write_text(yaml.safe_dump(raw))
    shutil.copytree(REPO / "tests" / "specs" / "patches", tmp_path / "patches")
    records, campaign, _ = run(lambda job: "feasible" if job.task == 1 else "infeasible", spec=path)
    summary = summarize(records, load_spec(path), load_submission(STILL), campaign.logs, {})
    suite = summary["suites"]["libero_spatial"]
    task = suite["tasks"]["1"]["patch"]["best"]["feasible"]
    assert task["ci95"] == pytest.approx(list(confidence_sequence(task["feasible"], task["episodes"], 0.05)))
    best = suite["variations"]["patch"]["best"]["feasible"]
    assert best["weighting"] == "tasks" and best["failure_rate"] == pytest.approx(0.5)  # task 0: 0, task 1: 1


# --- real runs ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """The in-search spec run by the still policy (about a minute on 2 busy cores)."""
    out = tmp_path_factory.mktemp("in-search") / "run"
    run_benchmark(SPEC, STILL, out, frames=False)
    return out


def records_of(run_folder):
    return {r["key"]: r for r in rec.read_records(run_folder / "episodes.jsonl")}


def test_a_real_run_labels_its_failures_and_scores_them_so(finished):
    records = records_of(finished)
    labelled = [r for r in records.values() if r["variation"] is not None]
    assert all(not r["success"] and r["oracle"] is not None for r in labelled)  # still fails every episode
    labels = {feas.label(r) for r in labelled}
    assert labels == {feas.FEASIBLE, feas.INFEASIBLE}
    for r in labelled:
        value = r["objective"]["value"]
        if feas.label(r) == feas.FEASIBLE:
            assert r["oracle"]["steps"] < MAX_STEPS and value == -r["objective"]["cosine_sum"] + WEIGHT
        else:
            assert r["oracle"]["steps"] == MAX_STEPS and value == infeasible_value(MAX_STEPS)
        assert r["oracle_seconds"] > 0
    summary = json.loads((finished / "summary.json").read_text())
    rec.check_summary(summary, "summary.json")
    assert summary["suites"]["libero_spatial"]["variations"]["rotation"]["random"]["feasible"]["infeasible"] >= 1


def test_the_oracle_in_the_search_is_the_one_evabench_feasibility_runs(finished, tmp_path):
    """The post-hoc labels of the run's failed Best episodes (a worker whose policy is the oracle, on scenes of
    its own) give each the outcome, steps and actions the search recorded."""
    from evabench.audit.feasibility import LABELS_FILE, label_run, read_labels

    run_folder = tmp_path / "run"
    shutil.copytree(finished, run_folder)
    label_run(run_folder, REPO / "submissions" / "oracle")
    labels, problems = read_labels(run_folder / LABELS_FILE)
    records = records_of(run_folder)
    assert not problems and labels
    for line in labels:
        oracle = records[line["key"]]["oracle"]
        assert (line["success"], line["steps"], line["actions_sha256"]) == (
            oracle["success"], oracle["steps"], oracle["actions_sha256"])  # fmt: skip


@pytest.mark.slow
def test_the_oracle_draws_nothing_and_sees_none_of_the_policys_episode(tmp_path):
    """In the worker of a policy that looks at two cameras, the oracle's episode after the policy's (the same
    scene) draws no frame, and steps through the same states and actions as the oracle alone in a fresh worker
    whose scenes have no camera."""
    from evabench.harness.run import Campaign
    from evabench.harness.work import Worker, WorkerConfig

    spec = load_spec(SPEC)
    suite = spec.suites[0]
    job = Campaign(spec).job(suite, 0, "rotation", "random", 0, 1, z=np.array([0.1, -0.2, 0.15]))
    looking = Worker(WorkerConfig(spec_path=SPEC, submission_path=CAMERAS))
    alone = Worker(WorkerConfig(spec_path=SPEC, submission_path=STILL))
    try:
        scene = looking.scene(suite.name, 0)
        drawn = []
        render = scene.renderer.render
        scene.renderer.render = lambda data: drawn.append(1) or render(data)
        policy = looking.episode(looking.policy, None, job)
        frames = len(drawn)
        after = looking.run_oracle(job)
        assert frames > 0 and len(drawn) == frames  # the policy's episode drew; the oracle's did not
        fresh = alone.run_oracle(job)
    finally:
        looking.close()
        alone.close()
    assert policy.observations != after.observations
    assert (after.success, after.steps, after.states, after.observations) == (
        fresh.success, fresh.steps, fresh.states, fresh.observations)  # fmt: skip
    assert rec.actions_sha256(after.actions) == rec.actions_sha256(fresh.actions)


@pytest.mark.slow
def test_two_worker_processes_record_the_same_episodes(finished, tmp_path):
    run_benchmark(SPEC, STILL, tmp_path / "two", workers=2, frames=False)
    assert comparable(tmp_path / "two" / "episodes.jsonl") == comparable(finished / "episodes.jsonl")


@pytest.mark.slow
def test_the_batched_executor_records_the_same_oracle_outcomes(tmp_path):
    """Episodes run in lockstep on copies of a task's scene, each failure's oracle on its own copy, as one at a
    time on one scene (a policy whose act_batch acts as act does)."""
    batch = REPO / "tests" / "plugins" / "submissions" / "batch"
    run_benchmark(SPEC, batch, tmp_path / "one", frames=False)
    run_benchmark(SPEC, batch, tmp_path / "batched", executor="batched", frames=False)
    one = comparable(tmp_path / "one" / "episodes.jsonl")
    assert comparable(tmp_path / "batched" / "episodes.jsonl") == one
    assert any(r.get("oracle") for r in one)


@pytest.mark.slow
def test_a_real_run_cut_mid_search_resumes_to_the_same_episodes(finished, tmp_path):
    """The run folder as a kill leaves it after the Random episodes: the candidates and Best run again, their
    oracle with them, and come out the same."""
    out = tmp_path / "cut"
    out.mkdir()
    (out / "run.json").write_bytes((finished / "run.json").read_bytes())
    lines = (finished / "episodes.jsonl").read_text().splitlines(keepends=True)
    (out / "episodes.jsonl").write_text("".join(line for line in lines if json.loads(line)["phase"] in
                                                ("clean", "random")))  # fmt: skip
    run_benchmark(SPEC, STILL, out, resume=True, frames=False)
    assert comparable(out / "episodes.jsonl") == comparable(finished / "episodes.jsonl")


def made_feasible(key):
    """The infeasible failure `key` relabelled feasible, its objective recomputed as the run would have."""

    def edit(records):
        clean = {r["init"]: np.array(r["actions"]).reshape(-1, 7) for r in records if r["phase"] == "clean"}
        for r in records:
            if r["key"] == key:
                r["oracle"] = dict(r["oracle"], success=True, steps=r["oracle"]["steps"] - 30)
                r["objective"] = objective(clean[r["init"]], np.array(r["actions"]).reshape(-1, 7), True, WEIGHT,
                                           MAX_STEPS, feas.feasible(r)).as_dict()  # fmt: skip
        return records

    return edit


@pytest.mark.slow
def test_verify_reruns_the_oracle_and_names_a_flipped_label(finished, copy):
    """A Random failure the oracle could not avoid, relabelled feasible (Random feeds no search, so the
    campaign replays as it ran): the records and summary hold together, and only the oracle's re-run tells."""
    key = next(k for k, r in sorted(records_of(finished).items())
               if r["phase"] == "random" and feas.label(r) == feas.INFEASIBLE)  # fmt: skip
    assert verify_run(finished, 0).ok
    forge(copy, SPEC, STILL, made_feasible(key))
    integrity = verify_run(copy, 0)
    assert integrity.ok, integrity.problems  # resealed and summed up again: the records alone cannot tell
    report = verify_run(copy, 9)  # the run's 9 oracle outcomes, every one re-run
    assert (f"episodes.jsonl: {key}: its oracle outcome (feasible) is not what the oracle does at its "
            "configuration now (infeasible)") in report.problems  # fmt: skip
    rows = {row["key"]: row for row in report.label_rows}
    assert not rows[key]["agree"] and all(row["agree"] for k, row in rows.items() if k != key)
    assert not report.ok


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda rs: [{k: v for k, v in r.items() if k != "oracle"} if r["phase"] == "best" and r["index"] == 0
                     else r for r in rs],
         "has no oracle entry, which the spec's feasibility check records for every episode with a variation"),
        (lambda rs: [dict(r, objective=dict(r["objective"], feasible=not r["objective"]["feasible"]))
                     if r["phase"] == "best" and r["index"] == 0 else r for r in rs],
         "its objective's 'feasible' is not what its oracle outcome says"),
    ],
    ids=["no-oracle-entry", "objective-disagrees"],
)  # fmt: skip
def test_verify_names_a_record_whose_oracle_entry_cannot_be_so(copy, edit, message):
    forge(copy, SPEC, STILL, edit)
    key = "4-best/libero_spatial/00/rotation/-/0000"
    assert f"episodes.jsonl: {key}: {message}" in verify_run(copy, 0).problems


def test_the_site_shows_best_feasible_as_a_column_of_its_own(finished, tmp_path):
    """The spec's table gets a Best (feasible) column per suite, marked as found by a feasibility-aware search,
    counted from the records; the policy page a section with the post-hoc labels' presentation."""
    from evabench.leaderboard import build_site
    from evabench.leaderboard.results import add_result

    board = tmp_path / "leaderboard"
    add_result(finished, STILL, board)
    report = build_site(board, tmp_path / "site", [SPEC.parent])
    assert report.clean and len(report.included) == 1, report
    index = (tmp_path / "site" / "index.html").read_text()
    best = [r for r in records_of(finished).values() if r["phase"] == "best"]
    feasible = sum(feas.label(r) == feas.FEASIBLE for r in best)
    assert index.count('title="found by a feasibility-aware search') == 2  # Spatial and the average
    assert 'data-sort="libero_spatial|best-feasible">Best (feasible)</button>' in index
    cell = re.search(r'data-key="rotation\|libero_spatial\|best-feasible" data-value="([^"]*)"', index)
    assert float(cell.group(1)) == feasible / len(best)
    assert (
        'colspan="3" scope="colgroup">Spatial' in index and "found by a feasibility-aware search (the spec's" in index
    )
    page = (tmp_path / "site" / "policies" / "in-search" / "still.html").read_text()
    section = page[page.index('<section id="feasibility-in-search">') : page.index('<section id="tasks">')]
    assert "Best (feasible), found by a feasibility-aware search" in section
    cells = [re.sub(r"<[^>]+>", "", c) for c in re.findall(r"<td[^>]*>(.*?)</td>", section)]
    labels = [feas.label(r) for r in best if not r["success"]]
    assert cells[4:] == [str(len(labels)), str(labels.count(feas.FEASIBLE)), str(labels.count(feas.INFEASIBLE)),
                         str(labels.count(feas.ERRORED))]  # fmt: skip
    assert 'id="feasibility"' not in page  # no post-hoc labels: that section stays away


def test_a_spec_without_the_check_has_no_such_column(finished):
    from evabench.leaderboard.aggregate import BEST_FEASIBLE, PHASES, episodes_frame, table_cells
    from evabench.leaderboard.build import spec_phases
    from tests.helpers import TINY

    assert spec_phases(load_spec(TINY)) == PHASES and spec_phases(load_spec(SPEC)) == (*PHASES, BEST_FEASIBLE)
    plain = [
        {k: v for k, v in r.items() if k not in ("oracle", "oracle_seconds")} for r in records_of(finished).values()
    ]
    assert not any(key[2] == BEST_FEASIBLE[0] for key in table_cells(episodes_frame(plain)))
    assert "feasibility" not in episodes_frame(plain).columns


def test_plan_bounds_the_oracle_by_the_episodes_with_a_variation_and_counts_what_it_ran(tmp_path, capsys):
    """`evabench plan`: at most one oracle episode, to its step limit, for each planned episode with a variation
    (none without the check); against a run, the oracle episodes, steps and time its records hold."""
    from evabench.cli import main
    from evabench.harness import cost

    records, campaign, _ = run()
    plan = campaign.plan()
    assert plan.oracle.episodes == len(searched(records)) == 9
    assert plan.oracle.steps == 9 * MAX_STEPS
    assert Campaign(load_spec(unchecked(tmp_path))).plan().oracle is None
    ran = [r for r in searched(records) if not r["success"]]
    assert cost.recorded_oracle(records) == cost.Tally(
        len(ran), sum(r["oracle"]["steps"] for r in ran), 0.25 * len(ran)
    )
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "run.json").write_text(json.dumps({"spec_hash": campaign.spec.hash}))
    rec.write_sorted(folder / "episodes.jsonl", records)
    assert main(["plan", str(SPEC), "--run", str(folder)]) == 0
    out = capsys.readouterr().out
    steps = sum(r["oracle"]["steps"] for r in ran)
    assert f"oracle (protocol.feasibility): at most 9 episodes, {9 * MAX_STEPS:,d} of its steps" in out
    assert f"recorded {len(ran)} episodes, {steps:,d} steps, 0.00 h" in out
    assert main(["plan", str(unchecked(tmp_path))]) == 0
    assert "oracle (protocol.feasibility)" not in capsys.readouterr().out
