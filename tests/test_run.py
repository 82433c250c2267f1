"""The protocol end to end on a tiny spec with a fast state-only toy policy."""

import json
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest

from evabench.harness import records as rec
from evabench.harness.run import run_benchmark
from tests.helpers import GOOD, REPO, TINY, comparable


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    summary = run_benchmark(TINY, GOOD, out)
    return out, summary


@pytest.mark.slow
def test_every_phase_runs_with_its_budget(tiny_run):
    out, summary = tiny_run
    records = list(rec.read_records(out / "episodes.jsonl"))
    counts = Counter((r["variation"], r["phase"]) for r in records)
    assert counts[(None, "clean")] == 2
    for kind in ("rotation", "patch"):
        assert counts[(kind, "random")] == 2
        assert counts[(kind, "optimized")] == 3 * 2  # population x generations (no early stop this short)
        assert counts[(kind, "best")] == 2
        assert counts[(kind, "ablation-generation")] == 2 * 2  # generations 0 and 2
        assert counts[(kind, "ablation-scale")] == 2 * 2  # ratios 1 and 4
    assert summary["episodes"] == len(records) == sum(counts.values())


def test_records_and_summary_follow_their_schemas(tiny_run):
    out, summary = tiny_run
    for r in rec.read_records(out / "episodes.jsonl"):
        rec.check_record(r, r["key"])
    rec.check_summary(json.loads((out / "summary.json").read_text()), "summary.json")
    assert summary["provenance"]["packages"]["mujoco"] == "3.17.0"
    assert summary["spec"]["name"] == "tiny"


def test_records_carry_what_reruns_and_plots_need(tiny_run):
    out, _ = tiny_run
    records = {r["key"]: r for r in rec.read_records(out / "episodes.jsonl")}
    clean = [r for r in records.values() if r["phase"] == "clean"]
    assert all(len(r["actions"]) == r["steps"] == 6 for r in clean)
    optimized = [r for r in records.values() if r["phase"] == "optimized"]
    for r in optimized:
        assert set(r["params"]) == ({"yaw", "pitch", "roll"} if r["variation"] == "rotation" else {"x", "y"})
        assert all(-1 <= v <= 1 for v in r["params_normalized"])
        assert r["objective"]["aligned_steps"] == 6 and r["objective"]["failed"]
        assert len(r["eef"]) == 7
    rotated = [r for r in optimized if r["variation"] == "rotation"]
    assert all(r["applied"]["object"] == "akita_black_bowl_1" and "pose_settled" in r["applied"] for r in rotated)


def test_each_record_names_the_instruction_the_policy_got_which_is_liberos_own(tiny_run):
    from libero.libero import benchmark

    out, _ = tiny_run
    records = list(rec.read_records(out / "episodes.jsonl"))
    for r in records:
        task = benchmark.get_benchmark_dict()[r["suite"]]().get_task(r["task"])
        assert r["instruction"] == task.language, r["key"]  # the same under every variation: no ids leak into it


def test_summary_logs_each_generation_and_the_final_distribution(tiny_run):
    _, summary = tiny_run
    searches = {(s["variation"]): s for s in summary["searches"]}
    for kind, dim in (("rotation", 3), ("patch", 2)):
        s = searches[kind]
        assert [g["generation"] for g in s["generations"]] == [0, 1]
        first = s["generations"][0]["sampled_from"]
        assert first["mean"] == [0.0] * dim  # mu0
        assert len(first["cov_physical"]) == dim
        assert s["final"]["generations"] == 2
        assert set(s["failure_rate_by_generation"]) == {"0", "2"}
        assert len(s["worst"]) == 3


def test_failure_rates_follow_from_the_episodes(tiny_run):
    out, summary = tiny_run
    records = list(rec.read_records(out / "episodes.jsonl"))
    patch_random = [r for r in records if r["variation"] == "patch" and r["phase"] == "random"]
    entry = summary["suites"]["libero_spatial"]["variations"]["patch"]["random"]
    assert entry["episodes"] == len(patch_random)
    assert entry["failures"] == sum(not r["success"] for r in patch_random)
    assert entry["ci95"] == list(rec.wilson(entry["failures"], entry["episodes"]))


@pytest.mark.slow
def test_same_spec_and_seed_give_the_same_episodes(tiny_run, tmp_path):
    out, _ = tiny_run
    run_benchmark(TINY, GOOD, tmp_path / "again")
    assert comparable(out / "episodes.jsonl") == comparable(tmp_path / "again" / "episodes.jsonl")


@pytest.mark.slow
def test_only_runs_part_of_a_spec(tmp_path):
    summary = run_benchmark(TINY, GOOD, tmp_path / "part", only="variation=patch")
    kinds = {r["variation"] for r in rec.read_records(tmp_path / "part" / "episodes.jsonl")}
    assert kinds == {None, "patch"}
    assert set(summary["suites"]["libero_spatial"]["variations"]) == {"patch"}


def test_provenance_names_the_code_the_run_began_with(tmp_path, monkeypatch):
    """A run takes hours; the commit checked out when it ends may not be the one that ran."""
    from evabench.harness import summary as summary_module

    commits = iter(["commit-at-start", "commit-later"])
    monkeypatch.setattr(summary_module, "code_version", lambda: {"commit": next(commits), "dirty": False})
    summary = run_benchmark(TINY, GOOD, tmp_path / "part", only="variation=patch", frames=False)
    assert summary["provenance"]["git"] == {"commit": "commit-at-start", "dirty": False}


def test_wilson_interval():
    low, high = rec.wilson(5, 10)
    assert low == pytest.approx(0.2366, abs=1e-3) and high == pytest.approx(0.7634, abs=1e-3)
    assert rec.wilson(0, 10)[0] == 0.0 and rec.wilson(10, 10)[1] == pytest.approx(1.0)


def same_frames(a, index_a, b, index_b) -> bool:
    """Two folders' frame indexes are the same and not empty, and so are their strips, byte for byte."""
    files = [entry[role]["file"] for entry in index_a for role in ("worst", "clean")]
    return bool(index_a) and index_a == index_b and all((a / f).read_bytes() == (b / f).read_bytes() for f in files)


@pytest.mark.slow
def test_two_worker_processes_give_the_same_episodes_and_frames(tiny_run, tmp_path):
    out, summary = tiny_run
    two = run_benchmark(TINY, GOOD, tmp_path / "two", workers=2)
    assert comparable(out / "episodes.jsonl") == comparable(tmp_path / "two" / "episodes.jsonl")
    assert same_frames(out, summary["frames"], tmp_path / "two", two["frames"])  # filmed by the two workers


@pytest.mark.slow
def test_a_dying_worker_is_replaced_and_nothing_is_recorded_twice(tmp_path, capfd):
    sub = tmp_path / "dying"
    sub.mkdir()
    text = (GOOD / "submission.yaml").read_text().replace("name: good", "name: dying")
    text = text.replace("tests.plugins.faulty:GoodPolicy", "tests.plugins.faulty:DyingPolicy")
    text = text.replace("kwargs: {gain: 4.0}", f"kwargs: {{marker: '{tmp_path / 'marker'}'}}")
    (sub / "submission.yaml").write_text(text)
    run_benchmark(TINY, sub, tmp_path / "run", workers=2, only="variation=patch")
    keys = [r["key"] for r in rec.read_records(tmp_path / "run" / "episodes.jsonl")]
    assert len(keys) == len(set(keys)) == 2 + 2 + 6 + 2 + 4 + 4
    assert (tmp_path / "marker").exists()
    assert not any(r["error"] for r in rec.read_records(tmp_path / "run" / "episodes.jsonl"))
    err = capfd.readouterr().err
    [said] = [line for line in err.splitlines() if line.startswith("warning:")]  # the one line, no traceback
    assert " exited (status 3) running " in said and said.endswith("; a fresh one takes its place and runs it again")
    assert "Traceback" not in err


@pytest.mark.slow
def test_cli_run_prints_the_table(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "evabench.cli", "run", str(TINY), "--submission", str(GOOD),
         "--out", str(tmp_path / "cli"), "--only", "variation=patch", "--quiet"],
        capture_output=True, text=True, cwd=REPO,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "libero_spatial" in out.stdout and "patch" in out.stdout and "Wilson" in out.stdout
    again = subprocess.run(
        [sys.executable, "-m", "evabench.cli", "run", str(TINY), "--submission", str(GOOD),
         "--out", str(tmp_path / "cli"), "--quiet"],
        capture_output=True, text=True, cwd=REPO,
    )  # fmt: skip
    assert again.returncode == 2 and "already holds a run" in again.stderr


@pytest.mark.slow
def test_ray_executor_on_a_local_cluster_gives_the_same_episodes_and_frames(tiny_run, tmp_path):
    out, one = tiny_run
    summary = run_benchmark(TINY, GOOD, tmp_path / "ray", workers=2, executor="ray")
    assert summary["provenance"]["executor"] == {"kind": "ray", "workers": 2}
    assert comparable(out / "episodes.jsonl") == comparable(tmp_path / "ray" / "episodes.jsonl")
    assert same_frames(out, one["frames"], tmp_path / "ray", summary["frames"])


def test_the_worst_episode_of_each_search_is_filmed_beside_its_clean_pair(tiny_run):
    from PIL import Image

    out, summary = tiny_run
    films = {f["variation"]: f for f in summary["frames"]}
    assert set(films) == {"rotation", "patch"}
    for kind, film in films.items():
        search = next(s for s in summary["searches"] if s["variation"] == kind)
        assert film["worst"]["key"] == search["worst"][0]["key"]
        assert film["clean"]["key"].startswith("0-clean/")
        for role in ("worst", "clean"):
            assert film[role]["reproduced"]
            strip = Image.open(out / film[role]["file"])
            assert strip.height == 128 and strip.width == 128 * 7  # 6 steps: frames at 0..6


@pytest.mark.slow
def test_filming_reports_each_episode_it_films(tiny_run, tmp_path):
    from evabench.harness.executors import InlineExecutor
    from evabench.harness.frames import film_worst
    from evabench.harness.work import WorkerConfig

    out, summary = tiny_run
    executor = InlineExecutor(WorkerConfig(spec_path=TINY, submission_path=GOOD))
    seen = []
    try:
        index, failures = film_worst(tmp_path, list(rec.read_records(out / "episodes.jsonl")), summary, executor,
                                     progress=lambda filmed, total: seen.append((filmed, total)))  # fmt: skip
    finally:
        executor.close()
    assert seen == [(0, 4), (1, 4), (2, 4), (3, 4), (4, 4)]  # two searches: each worst episode and its clean pair
    assert failures == []
    assert same_frames(tmp_path, index, out, summary["frames"])


def test_a_strip_that_fails_is_reported_and_the_others_are_filmed(tiny_run, tmp_path, monkeypatch):
    from evabench.harness import frames
    from evabench.harness.executors import InlineExecutor
    from evabench.harness.work import WorkerConfig

    out, summary = tiny_run
    rotation = next(f for f in summary["frames"] if f["variation"] == "rotation")
    film = frames.film

    def faulty(worker, record, spec):
        if record["key"] == rotation["worst"]["key"]:
            raise RuntimeError("the scene broke")
        return film(worker, record, spec)

    monkeypatch.setattr(frames, "film", faulty)
    executor = InlineExecutor(WorkerConfig(spec_path=TINY, submission_path=GOOD))
    try:
        index, failures = frames.film_worst(tmp_path, list(rec.read_records(out / "episodes.jsonl")), summary, executor)
    finally:
        executor.close()
    assert failures == [f"no frames of {rotation['worst']['key']}: filming failed: RuntimeError: the scene broke"]
    patch = [entry for entry in summary["frames"] if entry["variation"] == "patch"]
    assert same_frames(tmp_path, index, out, patch)  # the rotation search is left out, whole
    assert not (tmp_path / rotation["worst"]["file"]).exists()


@pytest.mark.slow
def test_a_worker_evicting_scenes_gives_the_episodes_of_a_fresh_one():
    """A camera policy's episodes do not depend on which scenes the worker closed before."""
    from evabench.harness.work import EpisodeJob, Worker, WorkerConfig

    def job(task):
        return EpisodeJob(key=f"0-clean/libero_spatial/{task:02d}/-/-/0000", suite="libero_spatial", task=task,
                          init=0, variation=None, phase="clean", index=0, seed=3, max_steps=4)  # fmt: skip

    config = WorkerConfig(spec_path=TINY, submission_path=REPO / "tests" / "plugins" / "toy_camera")
    worker = Worker(config)
    worker.cache_size = 2
    try:
        first = worker.run(job(0))
        worker.run(job(1))
        worker.run(job(0))
        worker.run(job(2))  # evicts task 1's scene while task 0's is the one drawn last
        again = worker.run(job(0))
    finally:
        worker.close()
    assert first.error is None and first.steps == 4
    assert np.array_equal(first.actions, again.actions)


@pytest.mark.slow
def test_batched_executor_gives_the_unbatched_episodes_and_frames(tmp_path):
    batch_sub = REPO / "tests" / "plugins" / "submissions" / "batch"
    inline = run_benchmark(TINY, batch_sub, tmp_path / "inline", only="variation=patch")
    batched = run_benchmark(TINY, batch_sub, tmp_path / "batched", only="variation=patch", executor="batched")
    assert comparable(tmp_path / "inline" / "episodes.jsonl") == comparable(tmp_path / "batched" / "episodes.jsonl")
    assert same_frames(tmp_path / "inline", inline["frames"], tmp_path / "batched", batched["frames"])


def test_progress_on_a_terminal_redraws_one_line_and_elsewhere_writes_plain_lines_now_and_then():
    import io

    from evabench.harness.console import StatusLine

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    log, terminal = io.StringIO(), Terminal()
    plain, live = StatusLine(log, every=0.5, plain_every=30), StatusLine(terminal, every=0.5, plain_every=30)
    for t in (0, 0.2, 10, 31, 31.7, 40):
        plain.show(f"at {t}", now=t)
        live.show(f"at {t}", now=t)
    plain.end()
    live.end()
    assert log.getvalue() == "at 0\nat 31\nat 40\n"  # the first, one per 30 s, and the last
    assert terminal.getvalue() == "\rat 0\x1b[K\rat 10\x1b[K\rat 31\x1b[K\rat 31.7\x1b[K\rat 40\x1b[K\n"


@pytest.mark.slow
def test_progress_into_a_log_has_no_carriage_returns_or_escape_codes(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "evabench.cli", "run", str(TINY), "--submission", str(GOOD),
         "--out", str(tmp_path / "logged"), "--only", "variation=patch"],
        capture_output=True, text=True, cwd=REPO,  # stderr a pipe, not a terminal
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "\r" not in out.stderr and "\x1b" not in out.stderr
    lines = out.stderr.splitlines()
    progress = [line for line in lines if line.startswith("[")]
    episodes = 2 + 2 + 6 + 2 + 4 + 4
    assert progress[0].startswith("[1/") and progress[-1].startswith(f"[{episodes}/"), lines
    assert len(progress) <= 3  # the first, the last, and any 30 s apart (this run takes seconds)
    filming = [line for line in lines if line.startswith("filming")]
    assert filming[-1] == "filming each search's worst episode and its clean pair: 2/2", lines


def closing_submission(tmp_path, fault=""):
    sub = tmp_path / f"closing{fault}"
    sub.mkdir()
    marks = tmp_path / f"marks{fault}"
    marks.mkdir()
    text = (GOOD / "submission.yaml").read_text().replace("name: good", f"name: closing{fault}")
    text = text.replace("tests.plugins.faulty:GoodPolicy", "tests.plugins.faulty:ClosingPolicy")
    text = text.replace("kwargs: {gain: 4.0}", f"kwargs: {{folder: '{marks}', fault: '{fault}'}}")
    (sub / "submission.yaml").write_text(text)
    return sub, marks


@pytest.mark.slow
@pytest.mark.parametrize("executor, workers", [("local", 1), ("local", 2), ("batched", 1), ("ray", 2)])
def test_every_worker_closes_its_policy_once(tmp_path, executor, workers):
    sub, marks = closing_submission(tmp_path)
    if executor == "batched":
        text = (sub / "submission.yaml").read_text()
        (sub / "submission.yaml").write_text(text.replace(":ClosingPolicy", ":ClosingBatchPolicy"))
    run_benchmark(TINY, sub, tmp_path / "run", workers=workers, executor=executor, only="variation=patch")
    closed = sorted(p.read_text() for p in marks.glob("closed-*"))
    assert closed == ["1"] * workers  # one file per worker process (the inline worker: this one), each closed once


@pytest.mark.slow
@pytest.mark.parametrize("fault", ["raise", "hang"])
def test_a_policy_whose_close_fails_loses_no_episode(tmp_path, fault, monkeypatch, capfd):
    import evabench.harness.work

    monkeypatch.setattr(evabench.harness.work, "POLICY_CLOSE_TIMEOUT", 2.0)
    sub, marks = closing_submission(tmp_path, fault)
    summary = run_benchmark(TINY, sub, tmp_path / "run", only="variation=patch", frames=False)
    records = list(rec.read_records(tmp_path / "run" / "episodes.jsonl"))
    assert len(records) == 2 + 2 + 6 + 2 + 4 + 4 and not any(r["error"] for r in records)
    assert summary["suites"] and list(marks.glob("closed-*"))
    expected = "close() raised RuntimeError: close exploded" if fault == "raise" else "did not return within 2 s"
    assert expected in capfd.readouterr().err


def test_the_eta_counts_what_is_left_at_its_step_limit():
    import io

    from evabench.harness.console import Progress

    shown = Progress(10, stream=io.StringIO())
    shown.started = 0.0
    for steps in (50, 70):  # two short successes: 120 + 2 x 10 wait steps in 14 s, 10 steps a second
        shown.update({"phase": "clean", "success": True, "steps": steps, "max_steps": 200, "wait_steps": 10})
    line = shown.line(now=14.0)
    assert line.startswith("[2/10] 0.14 ep/s  ETA 00:02:48 (at most)")  # 8 left x 210 steps / 10 a second
    assert "clean FR 0% (2)" in line
    plain = Progress(10, stream=io.StringIO(), already=4)  # records without steps: the episode rate
    plain.started = 0.0
    plain.update({"phase": "demos", "success": False})
    assert plain.line(now=3600.0).startswith("[1/6] 0.00 ep/s  ETA 05:00:00 (at most)  demos FR 100% (1)")
    assert Progress(2, stream=io.StringIO()).line(now=1e9).split()[3:5] == ["ETA", "--:--:--"]


def test_the_summary_lists_searches_in_plan_order_whatever_order_episodes_finish_in(tiny_run):
    """With several workers a search begins when its random episodes are in, which depends on timing; an
    executor that finishes the newest episode first begins the spec's last search first."""
    from evabench.harness.executors.local import InlineExecutor
    from evabench.harness.run import Campaign
    from evabench.harness.summary import summarize
    from evabench.harness.work import WorkerConfig
    from evabench.spec import load_spec
    from evabench.submission import load_submission

    class NewestFirst(InlineExecutor):
        def __init__(self, config):
            super().__init__(config)
            self.stack, self.order = [], []

        def submit(self, job):
            self.stack.append(job)

        def pending(self):
            return len(self.stack)

        def next_completed(self):
            job = self.stack.pop()
            self.order.append(job.key)
            return job, job.run_on(self.worker)

    out, summary = tiny_run
    spec, submission = load_spec(TINY), load_submission(GOOD)
    executor = NewestFirst(WorkerConfig(spec_path=TINY, submission_path=GOOD))
    campaign = Campaign(spec)
    try:
        records = campaign.run(executor, lambda r: None)
    finally:
        executor.close()
    started = [k.split("/")[3] for k in executor.order if k.startswith("2-optimized")]
    assert started[0] == "patch" and started[-1] == "rotation"  # the spec's second search ran first
    again = summarize(records, spec, submission, campaign.logs, summary["provenance"])
    assert [(s["task"], s["variation"]) for s in again["searches"]] == [(0, "rotation"), (0, "patch")]
    assert again["searches"] == summary["searches"] and again["suites"] == summary["suites"]
