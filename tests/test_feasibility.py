"""`evabench feasibility RUN`: the oracle re-runs each failed Best episode and labels it feasible or not.

Two tiny runs of LIBERO-Spatial task 0 by a policy that holds the arm still (so every episode fails): in
one the bowl is turned by a few degrees (tests/specs/feasibility/feasible.yaml), which leaves the task
solvable; in the other it is turned upside down (infeasible.yaml), which the oracle cannot grasp. What
the oracle does there is checked here on a scene of the test's own, in raw simulator state.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest

from evabench.errors import UserError
from evabench.harness import records as rec
from tests.helpers import REPO

SPECS = REPO / "tests" / "specs" / "feasibility"
FEASIBLE = SPECS / "feasible.yaml"
INFEASIBLE = SPECS / "infeasible.yaml"
SUBMISSIONS = REPO / "tests" / "plugins" / "submissions"
STILL = SUBMISSIONS / "still"
STILL_ERRING = SUBMISSIONS / "still-erring"
ORACLE = REPO / "submissions" / "oracle"
ERRING_KEY = "4-best/libero_spatial/00/rotation/-/0001"
"""The Best episode in which still-erring raises."""
BOWL, PLATE = "akita_black_bowl_1", "plate_1"


def lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def best_records(run: Path) -> dict[str, dict]:
    return {r["key"]: r for r in rec.read_records(run / "episodes.jsonl") if r["phase"] == "best"}


def comparable(labels: list[dict]) -> list[dict]:
    return sorted(({k: v for k, v in line.items() if k not in ("wall_seconds", "digest")} for line in labels),
                  key=lambda line: line["key"])  # fmt: skip


@pytest.fixture(scope="module")
def unlabelled(tmp_path_factory):
    """The two finished runs, not labelled: {'feasible': folder, 'infeasible': folder} (about a minute)."""
    from evabench.harness.run import run_benchmark

    runs = {}
    for name, spec, submission in (("feasible", FEASIBLE, STILL_ERRING), ("infeasible", INFEASIBLE, STILL)):
        runs[name] = tmp_path_factory.mktemp(name) / "run"
        run_benchmark(spec, submission, runs[name], frames=False)
    return runs


def labelled_copy(unlabelled, name: str, target: Path, **options) -> Path:
    from evabench.audit.feasibility import label_run

    shutil.copytree(unlabelled[name], target)
    label_run(target, ORACLE, **options)
    return target


@pytest.fixture(scope="module")
def feasible(unlabelled, tmp_path_factory):
    return labelled_copy(unlabelled, "feasible", tmp_path_factory.mktemp("labelled") / "feasible")


@pytest.fixture(scope="module")
def infeasible(unlabelled, tmp_path_factory):
    """Labelled by two worker processes."""
    return labelled_copy(unlabelled, "infeasible", tmp_path_factory.mktemp("labelled") / "infeasible", workers=2)


def oracle_in_raw_state(record: dict, spec_path: Path) -> dict:
    """The oracle on a scene of this test's own, at the record's configuration, judged from MuJoCo's data:
    whether LIBERO's goal held, and the bowl's pose (tilt of its up axis at the start, where it ended)."""
    from evabench.policies.oracle import OraclePolicy
    from evabench.policy import task_context
    from evabench.sim.scene import LiberoScene
    from evabench.spec import load_spec

    spec = load_spec(spec_path)
    scene = LiberoScene(record["suite"], record["task"], variations=spec.variations)
    try:
        oracle = OraclePolicy()
        params = [record["params"][name] for name in ("yaw", "pitch", "roll")]
        scene.reset(record["init"], record["variation"], params)
        scene.settle(record["wait_steps"])
        bowl = scene.env.obj_body_id[BOWL]
        plate = scene.env.obj_body_id[PLATE]
        up_at_start = float(scene.data.xmat[bowl].reshape(3, 3)[2, 2])
        oracle.reset(task_context(record["suite"], record["task"], record["seed"], episode=record["key"]))
        goal, steps = False, 0
        while steps < record["max_steps"] and not goal:
            scene.step(np.asarray(oracle.act(scene.observe(privileged=True)), dtype=float).reshape(7))
            steps += 1
            goal = bool(scene.env._check_success())
        offset = scene.data.xpos[bowl] - scene.data.xpos[plate]
        return {"goal": goal, "steps": steps, "up_at_start": up_at_start, "offset": offset.copy()}
    finally:
        scene.close()


def wilson_by_hand(k: int, n: int) -> list[float]:
    z = 1.959964
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [max(0.0, centre - half), min(1.0, centre + half)]


@pytest.mark.slow
def test_a_failure_under_a_small_rotation_is_feasible(feasible):
    labels = {line["key"]: line for line in lines(feasible / "feasibility.jsonl")}
    records = best_records(feasible)
    assert set(labels) == {k for k, r in records.items() if not r["success"]} == set(records)  # all Best fail
    key = "4-best/libero_spatial/00/rotation/-/0000"
    assert labels[key]["label"] == "feasible" and labels[key]["rerun"] and labels[key]["success"]
    raw = oracle_in_raw_state(records[key], FEASIBLE)
    assert raw["goal"] and raw["steps"] == labels[key]["steps"] < records[key]["max_steps"]
    assert np.linalg.norm(raw["offset"][:2]) < 0.05 and raw["offset"][2] > 0  # the bowl ended on the plate
    assert raw["up_at_start"] > 0.95  # upright, turned a few degrees


@pytest.mark.slow
def test_a_failure_with_the_bowl_upside_down_is_infeasible(infeasible):
    labels = lines(infeasible / "feasibility.jsonl")
    records = best_records(infeasible)
    assert [line["key"] for line in labels] == sorted(records)
    assert {line["label"] for line in labels} == {"infeasible"}
    for line in labels:
        record = records[line["key"]]
        assert line["rerun"] and line["success"] is False and line["steps"] == record["max_steps"]
        raw = oracle_in_raw_state(record, INFEASIBLE)
        assert not raw["goal"] and raw["steps"] == record["max_steps"]
        assert raw["up_at_start"] < -0.95  # the bowl lay upside down
        assert np.linalg.norm(raw["offset"][:2]) > 0.05  # and never reached the plate


@pytest.mark.slow
def test_an_errored_episode_is_labelled_errored_and_not_re_run(feasible):
    label = next(line for line in lines(feasible / "feasibility.jsonl") if line["key"] == ERRING_KEY)
    assert best_records(feasible)[ERRING_KEY]["error"]
    assert label["label"] == "errored" and not label["rerun"]
    assert label["success"] is None and label["steps"] == 0 and label["actions_sha256"] is None
    assert "told to fail" in label["error"]


@pytest.mark.slow
def test_an_oracle_that_errors_labels_errored_not_infeasible(unlabelled, tmp_path):
    from evabench.audit.feasibility import label_run

    run = tmp_path / "run"
    shutil.copytree(unlabelled["infeasible"], run)
    label_run(run, SUBMISSIONS / "nan")  # returns NaN from its third call on
    labels = lines(run / "feasibility.jsonl")
    assert len(labels) == 2
    for line in labels:
        assert line["label"] == "errored" and line["rerun"] and "NaN" in line["error"], line
    entry = json.loads((run / "summary.json").read_text())["feasibility"]["suites"]["libero_spatial"]["rotation"]
    assert (entry["errored"], entry["infeasible"], entry["feasible"]) == (2, 0, 0)


@pytest.mark.slow
def test_retry_errored_runs_again_only_the_oracles_errored_re_runs(unlabelled, feasible, tmp_path, capsys):
    from evabench.cli import main

    fault = tmp_path / "fault"
    oracle = tmp_path / "flaky-oracle"
    oracle.mkdir()
    text = (ORACLE / "submission.yaml").read_text().replace("name: oracle", "name: flaky-oracle")
    text = text.replace("entry: evabench.policies.oracle:OraclePolicy",
                        f"entry: tests.plugins.faulty:FlakyOraclePolicy\n  kwargs: {{fault: '{fault}'}}")  # fmt: skip
    (oracle / "submission.yaml").write_text(text)
    run = tmp_path / "run"
    shutil.copytree(unlabelled["feasible"], run)
    fault.write_text("on")
    assert main(["feasibility", str(run), "--oracle", str(oracle), "--quiet"]) == 0
    first = {line["key"]: line for line in lines(run / "feasibility.jsonl")}
    re_run = {key for key, line in first.items() if line["rerun"]}
    assert re_run and all(first[k]["label"] == "errored" and "a passing fault" in first[k]["error"] for k in re_run)
    assert first[ERRING_KEY]["label"] == "errored" and not first[ERRING_KEY]["rerun"]  # the policy's own error
    assert f"errored in {len(re_run)} (see their 'error'); run again with --retry-errored" in capsys.readouterr().out

    fault.unlink()
    assert main(["feasibility", str(run), "--oracle", str(oracle), "--quiet"]) == 0  # without the flag: kept
    assert {line["key"]: line for line in lines(run / "feasibility.jsonl")} == first
    assert "--retry-errored" in capsys.readouterr().out
    assert main(["feasibility", str(run), "--oracle", str(oracle), "--quiet", "--retry-errored"]) == 0
    assert "--retry-errored" not in capsys.readouterr().out
    again = {line["key"]: line for line in lines(run / "feasibility.jsonl")}
    assert again[ERRING_KEY] == first[ERRING_KEY]
    # what the real oracle labels, as the module's labelled run has it (the flaky one's name aside)
    reference = {line["key"]: line for line in lines(feasible / "feasibility.jsonl")}
    assert {k: line["label"] for k, line in again.items()} == {k: line["label"] for k, line in reference.items()}
    assert {k: line["actions_sha256"] for k, line in again.items()} == {
        k: line["actions_sha256"] for k, line in reference.items()
    }
    summary = json.loads((run / "summary.json").read_text())
    assert (
        summary["feasibility"]["suites"] == json.loads((feasible / "summary.json").read_text())["feasibility"]["suites"]
    )
    from evabench.audit.verify import verify_run

    assert verify_run(run, 0).ok


@pytest.mark.slow
def test_the_summary_counts_feasible_failures_only(unlabelled, feasible, infeasible):
    for run, name in ((feasible, "feasible"), (infeasible, "infeasible")):
        summary = json.loads((run / "summary.json").read_text())
        before = json.loads((unlabelled[name] / "summary.json").read_text())
        assert {k: v for k, v in summary.items() if k != "feasibility"} == before  # nothing else changed
        labels = lines(run / "feasibility.jsonl")
        n = len(best_records(run))
        counts = {kind: sum(line["label"] == kind for line in labels) for kind in ("feasible", "infeasible", "errored")}
        entry = summary["feasibility"]["suites"]["libero_spatial"]["rotation"]
        assert entry["episodes"] == n == 2 and entry["failed"] == len(labels) == 2
        assert {k: entry[k] for k in counts} == counts
        assert entry["failure_rate"] == counts["feasible"] / n
        assert entry["ci95"] == pytest.approx(wilson_by_hand(counts["feasible"], n))
        assert summary["feasibility"]["labels"] == 2
    feasible_entry = json.loads((feasible / "summary.json").read_text())["feasibility"]["suites"]
    assert feasible_entry["libero_spatial"]["rotation"]["failure_rate"] == 0.5  # 1 feasible, 1 errored, of 2


@pytest.mark.slow
def test_a_killed_labelling_resumes_without_losing_or_repeating_a_label(unlabelled, infeasible, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(unlabelled["infeasible"], run)
    command = [sys.executable, "-m", "evabench.cli", "feasibility", str(run), "--oracle", str(ORACLE), "--quiet"]
    proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    path = run / "feasibility.jsonl"
    deadline = time.time() + 300
    while len(lines(path)) < 1 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert len(lines(path)) == 1  # killed between the two labels
    second = (infeasible / "feasibility.jsonl").read_text().splitlines()[1]
    with path.open("a") as f:
        f.write(second[: len(second) // 2])  # and as if torn while writing the second
    resumed = subprocess.run(command, cwd=REPO, capture_output=True, text=True)  # --quiet: the repair is said
    assert resumed.returncode == 0, resumed.stderr
    torn = len(second) // 2
    assert resumed.stderr == f"note: {path}: dropped its torn last line ({torn} bytes): that label is made again\n"
    assert comparable(lines(path)) == comparable(lines(infeasible / "feasibility.jsonl"))
    report = _verify(run)
    assert not report.problems


def _verify(run: Path):
    from evabench.audit.verify import verify_run

    return verify_run(run, 0)


def _edit_line(path: Path, number: int, edit, reseal: bool = False) -> None:
    text = path.read_text().splitlines()
    line = json.loads(text[number])
    edit(line)
    if reseal:  # an editor who also recomputes the line's digest
        line = rec.seal({k: v for k, v in line.items() if k not in ("schema", "digest")}, line["schema"])
    text[number] = rec.canonical_json(line)
    path.write_text("\n".join(text) + "\n")


def _edit_summary(run: Path, edit) -> None:
    summary = json.loads((run / "summary.json").read_text())
    edit(summary)
    (run / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n")


def _flip(line: dict) -> None:
    line.update(label="infeasible" if line["label"] == "feasible" else "feasible")


def _flip_outcome(line: dict) -> None:
    _flip(line)
    line.update(success=not line["success"])


def _entry(summary: dict) -> dict:
    return summary["feasibility"]["suites"]["libero_spatial"]["rotation"]


TAMPERING = {
    "edited label": (lambda run: _edit_line(run / "feasibility.jsonl", 0, _flip), "does not match its digest"),
    "resealed label": (
        lambda run: _edit_line(run / "feasibility.jsonl", 0, _flip, reseal=True),
        "does not follow from the oracle's outcome",
    ),
    "resealed outcome": (
        lambda run: _edit_line(run / "feasibility.jsonl", 0, _flip_outcome, reseal=True),
        "feasibility.labels_sha256 does not match",
    ),
    "removed label": (
        lambda run: (run / "feasibility.jsonl").write_text(
            (run / "feasibility.jsonl").read_text().splitlines()[0] + "\n"
        ),
        "1 failed Best episodes unlabelled",
    ),
    "edited rate": (
        lambda run: _edit_summary(run, lambda s: _entry(s).update(failure_rate=0.0)),
        "feasibility.suites does not follow",
    ),
    "no section": (lambda run: _edit_summary(run, lambda s: s.pop("feasibility")), "labelling not finished"),
    "no labels": (lambda run: (run / "feasibility.jsonl").unlink(), "feasibility.jsonl is missing"),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(TAMPERING))
def test_tampered_labels_are_detected(feasible, tmp_path, name):
    tamper, message = TAMPERING[name]
    run = tmp_path / "run"
    shutil.copytree(feasible, run)
    assert not _verify(run).problems
    tamper(run)
    problems = _verify(run).problems
    assert any(message in p for p in problems), problems


@pytest.mark.slow
def test_labelling_refuses_an_edited_label_file(feasible, tmp_path):
    from evabench.audit.feasibility import label_run

    run = tmp_path / "run"
    shutil.copytree(feasible, run)
    _edit_line(run / "feasibility.jsonl", 0, _flip)
    with pytest.raises(UserError, match="does not match its digest"):
        label_run(run, ORACLE)


@pytest.mark.slow
def test_a_labelled_result_shows_feasible_failures_beside_best(feasible, unlabelled, tmp_path):
    from evabench.leaderboard import build_site
    from evabench.leaderboard.results import add_result

    results = tmp_path / "results"
    add_result(feasible, STILL_ERRING, results)
    add_result(unlabelled["infeasible"], STILL, results)
    report = build_site(results, tmp_path / "site", [SPECS])
    assert not report.rejected, report.rejected
    page = (tmp_path / "site" / "policies" / "feasible" / "still-erring.html").read_text()
    assert "Best, feasible failures only" in page
    row = page[page.index('<section id="feasibility">') :]
    assert ">100.0</td>" in row and ">50.0</td>" in row  # Best, and Best counting the one feasible failure
    assert (tmp_path / "site" / "data" / "feasible" / "still-erring" / "feasibility.jsonl").is_file()
    plain = (tmp_path / "site" / "policies" / "infeasible" / "still.html").read_text()
    assert "feasible failures" not in plain  # an unlabelled result's page is as before


@pytest.mark.slow
def test_a_result_with_a_tampered_label_is_left_out_of_the_site(feasible, tmp_path):
    from evabench.leaderboard import build_site
    from evabench.leaderboard.results import add_result

    results = tmp_path / "results"
    target = add_result(feasible, STILL_ERRING, results)
    _edit_line(target / "feasibility.jsonl", 0, _flip)
    report = build_site(results, tmp_path / "site", [SPECS])
    assert [r.name for r in report.rejected] == ["feasible/still-erring"]
    assert any("does not match its digest" in p for p in report.rejected[0].problems)


@pytest.mark.slow
def test_the_oracle_worker_builds_its_scenes_without_a_camera_and_renders_nothing(unlabelled, monkeypatch):
    import evabench.sim.render
    import evabench.sim.scene
    from evabench.harness.work import Worker, WorkerConfig, job_from
    from evabench.spec import load_spec

    def refuse(*args, **kwargs):
        raise AssertionError("rendered")

    for module, name in ((mujoco, "Renderer"), (mujoco, "GLContext"), (mujoco, "MjrContext"),
                         (evabench.sim.render, "SceneRenderer"), (evabench.sim.scene, "SceneRenderer")):  # fmt: skip
        monkeypatch.setattr(module, name, refuse)
    record = best_records(unlabelled["infeasible"])["4-best/libero_spatial/00/rotation/-/0000"]
    worker = Worker(WorkerConfig(spec_path=INFEASIBLE, submission_path=ORACLE))
    try:
        outcome = worker.run(job_from({**record, "max_steps": 5}, load_spec(INFEASIBLE)))
        assert outcome.error is None and outcome.steps == 5
        assert worker.scene("libero_spatial", 0).renderer is None
    finally:
        worker.close()


def test_an_unfinished_run_is_a_one_line_error(tmp_path):
    (tmp_path / "run").mkdir()
    result = subprocess.run([sys.executable, "-m", "evabench.cli", "feasibility", str(tmp_path / "run")],
                            cwd=REPO, capture_output=True, text=True)  # fmt: skip
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    assert "not a finished run" in result.stderr and "Traceback" not in result.stderr


@pytest.mark.slow
def test_verify_re_runs_a_sample_of_the_labels_with_their_oracle(feasible, tmp_path):
    from evabench.audit.verify import verify_run

    report = verify_run(feasible, 1)
    assert report.ok and [row["key"] for row in report.label_rows] == ["4-best/libero_spatial/00/rotation/-/0000"]
    assert report.label_rows[0]["agree"]
    run = tmp_path / "run"  # labels and summary rewritten consistently, with a step count the oracle did not take
    shutil.copytree(feasible, run)
    _edit_line(run / "feasibility.jsonl", 0, lambda line: line.update(steps=line["steps"] + 1), reseal=True)
    labels = lines(run / "feasibility.jsonl")
    _edit_summary(run, lambda s: s["feasibility"].update(labels_sha256=_digest_of(labels)))
    report = verify_run(run, 1)
    assert not report.problems and not report.ok
    assert report.label_rows[0]["same"] == {"success": True, "steps": False, "actions_sha256": True}


def _digest_of(labels: list[dict]) -> str:
    import hashlib

    return hashlib.sha256(
        "\n".join(line["digest"] for line in sorted(labels, key=lambda x: x["key"])).encode()
    ).hexdigest()


def test_resuming_a_labelled_run_keeps_its_labels_section(feasible, tmp_path, capsys):
    from evabench.audit.feasibility import label_run
    from evabench.audit.verify import verify_run
    from evabench.harness.run import run_benchmark

    run = tmp_path / "run"
    shutil.copytree(feasible, run)
    before = json.loads((run / "summary.json").read_text())["feasibility"]
    summary = run_benchmark(FEASIBLE, STILL_ERRING, run, resume=True, frames=False)
    assert summary["feasibility"] == before
    assert json.loads((run / "summary.json").read_text())["feasibility"] == before
    assert verify_run(run, 0).problems == []

    # One label lost: the section cannot stand, the run says why, and the other labels stay for the relabelling.
    kept = (run / "feasibility.jsonl").read_text().splitlines(keepends=True)[1:]
    (run / "feasibility.jsonl").write_text("".join(kept))
    capsys.readouterr()
    summary = run_benchmark(FEASIBLE, STILL_ERRING, run, resume=True, frames=False)
    assert "feasibility" not in summary
    assert "no feasibility section (1 failed Best episodes unlabelled)" in capsys.readouterr().out
    assert (run / "feasibility.jsonl").read_text() == "".join(kept)
    again = label_run(run, ORACLE)["feasibility"]
    for changed in ("provenance", "labels_sha256"):  # a new labelling, and the relabelled line's wall time
        again.pop(changed), before.pop(changed)
    assert again == before
    assert comparable(lines(run / "feasibility.jsonl")) == comparable(lines(feasible / "feasibility.jsonl"))
