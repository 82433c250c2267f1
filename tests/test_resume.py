"""A killed run continues with --resume: nothing lost, nothing run or recorded twice, the same result."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

import pytest

from evabench.errors import UserError
from evabench.harness import records as rec
from evabench.harness.run import run_benchmark
from tests.helpers import GOOD, REPO, TINY, alive, children_of, comparable, lines, start_run


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    run_benchmark(TINY, GOOD, out, only="variation=patch")
    return out


@pytest.mark.slow
def test_kill_9_then_resume_gives_the_uninterrupted_run(reference, tmp_path):
    out = tmp_path / "killed"
    proc = start_run(out, "--only", "variation=patch")
    deadline = time.time() + 120
    while lines(out / "episodes.jsonl") < 7 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    before = lines(out / "episodes.jsonl")
    assert 7 <= before < 20, before  # killed mid-search (20 episodes in all)
    resumed = subprocess.run(
        [sys.executable, "-m", "evabench.cli", "run", str(TINY), "--submission", str(GOOD), "--out", str(out),
         "--only", "variation=patch", "--resume"],
        cwd=REPO, capture_output=True, text=True,
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr
    assert f"{before} episodes recorded" in resumed.stdout
    keys = [r["key"] for r in rec.read_records(out / "episodes.jsonl")]
    assert len(keys) == len(set(keys)) == 20
    assert comparable(out / "episodes.jsonl") == comparable(reference / "episodes.jsonl")
    a = json.loads((out / "summary.json").read_text())
    b = json.loads((reference / "summary.json").read_text())
    assert a["suites"] == b["suites"] and a["searches"] == b["searches"]


@pytest.mark.slow
def test_a_torn_last_line_is_dropped_and_rerun(reference, tmp_path):
    out = tmp_path / "torn"
    out.mkdir()
    (out / "run.json").write_bytes((reference / "run.json").read_bytes())
    text = (reference / "episodes.jsonl").read_text().splitlines(keepends=True)
    (out / "episodes.jsonl").write_text("".join(text[:5]) + text[5][: len(text[5]) // 2])
    run_benchmark(TINY, GOOD, out, only="variation=patch", resume=True)
    assert comparable(out / "episodes.jsonl") == comparable(reference / "episodes.jsonl")


def test_a_run_killed_while_filming_resumes_to_the_same_frames(reference, tmp_path):
    out = tmp_path / "filming"
    shutil.copytree(reference, out, ignore=shutil.ignore_patterns("summary.json"))  # no summary until filmed
    strips = sorted((out / "frames").iterdir())
    strips[0].write_bytes(strips[0].read_bytes()[:100])  # torn as it was written
    summary = run_benchmark(TINY, GOOD, out, only="variation=patch", resume=True)
    assert summary["frames"] == json.loads((reference / "summary.json").read_text())["frames"]
    assert [p.read_bytes() for p in strips] == [p.read_bytes() for p in sorted((reference / "frames").iterdir())]


def test_an_edited_record_is_refused(reference, tmp_path):
    out = tmp_path / "edited"
    out.mkdir()
    (out / "run.json").write_bytes((reference / "run.json").read_bytes())
    text = (reference / "episodes.jsonl").read_text().splitlines(keepends=True)
    text[2] = text[2].replace('"success":false', '"success":true')
    (out / "episodes.jsonl").write_text("".join(text[:4]))
    with pytest.raises(UserError, match=r"episodes.jsonl:3: content does not match its digest"):
        run_benchmark(TINY, GOOD, out, only="variation=patch", resume=True)


def test_a_changed_spec_is_refused_with_the_difference_named(reference, tmp_path):
    out = tmp_path / "changed"
    out.mkdir()
    manifest = json.loads((reference / "run.json").read_text())
    manifest["spec"]["protocol"]["random_episodes"] = 5
    manifest["spec_hash"] = "0" * 64
    (out / "run.json").write_text(json.dumps(manifest))
    with pytest.raises(UserError, match=r"changed since the run started: spec\.protocol\.random_episodes"):
        run_benchmark(TINY, GOOD, out, only="variation=patch", resume=True)


def test_a_new_run_refuses_a_used_folder(reference):
    with pytest.raises(UserError, match="already holds a run; continue it with --resume"):
        run_benchmark(TINY, GOOD, reference, only="variation=patch")


def test_an_unwritable_folder_is_a_clear_error(tmp_path):
    if os.geteuid() == 0:
        target = tmp_path / "file-not-folder"
        target.write_text("x")
        out = target / "run"
    else:
        tmp_path.chmod(0o500)
        out = tmp_path / "run"
    with pytest.raises(UserError, match="cannot write the run folder"):
        run_benchmark(TINY, GOOD, out)


@pytest.mark.slow
def test_a_full_disk_is_a_clear_error_and_the_run_folder_stays_usable(reference, tmp_path):
    """episodes.jsonl on /dev/full: every write fails with ENOSPC, as on a full disk."""
    out = tmp_path / "full"
    out.mkdir()
    (out / "episodes.jsonl").symlink_to("/dev/full")
    with pytest.raises(UserError, match=r"cannot write .*episodes.jsonl: No space left on device; .*--resume"):
        run_benchmark(TINY, GOOD, out, only="variation=patch")
    # room again: the same folder resumes and completes the run
    (out / "episodes.jsonl").unlink()
    run_benchmark(TINY, GOOD, out, only="variation=patch", resume=True)
    assert comparable(out / "episodes.jsonl") == comparable(reference / "episodes.jsonl")


@pytest.mark.slow
def test_workers_do_not_outlive_a_killed_run(tmp_path):
    out = tmp_path / "orphans"
    proc = start_run(out, "--workers", "2", "--only", "variation=patch")
    deadline = time.time() + 120
    while lines(out / "episodes.jsonl") < 3 and time.time() < deadline:
        time.sleep(0.1)
    children = children_of(proc.pid)
    assert len(children) >= 2
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 20
    while any(alive(c) for c in children) and time.time() < deadline:
        time.sleep(0.2)
    assert not any(alive(c) for c in children)


@pytest.mark.slow
def test_every_session_of_a_run_is_recorded_and_a_resume_on_another_cpu_model_is_named(
    reference, tmp_path, monkeypatch, capsys
):
    from evabench.audit.verify import verify_run
    from evabench.harness import summary as summaries
    from evabench.numerics import numbers_class

    here = summaries.cpu_model()
    fresh = json.loads((reference / "summary.json").read_text())["provenance"]
    [only] = fresh["sessions"]
    assert only["episodes_before"] == 0 and only["machine"]["cpu"] == here and only["started"] == fresh["started"]
    assert only["gl"] == fresh["gl"] and only["git"] == fresh["git"]

    # Begun on another machine (its CPU model is all that tells it apart here), killed after 5 episodes ...
    out = tmp_path / "moved"
    monkeypatch.setattr(summaries, "cpu_model", lambda: "Some Other CPU Model")
    unpinned = {**summaries.platform_class(), "pins": {}}  # a machine whose numbers are its CPU model's own
    monkeypatch.setattr(summaries, "platform_class", lambda: unpinned)
    run_benchmark(TINY, GOOD, out, only="variation=patch")
    monkeypatch.undo()
    (out / "summary.json").unlink()
    text = (out / "episodes.jsonl").read_text().splitlines(keepends=True)
    (out / "episodes.jsonl").write_text("".join(text[:5]))
    # ... and resumed on this one.
    capsys.readouterr()
    summary = run_benchmark(TINY, GOOD, out, only="variation=patch", resume=True)
    warning = capsys.readouterr().err
    first, second = summary["provenance"]["sessions"]
    assert "recorded so far on 'Some Other CPU Model'" in warning
    assert f"this machine is {numbers_class(second)!r}" in warning  # its CPU model, or the pinned class
    assert (first["machine"]["cpu"], first["episodes_before"]) == ("Some Other CPU Model", 0)
    assert (second["machine"]["cpu"], second["episodes_before"]) == (here, 5)
    assert summary["provenance"]["machine"]["cpu"] == here  # the rest of the provenance is the last session's
    assert comparable(out / "episodes.jsonl") == comparable(reference / "episodes.jsonl")

    report = verify_run(out, 3)
    assert report.recorded_cpu == "Some Other CPU Model"  # the summary's last machine is this one: not enough
    assert any(w.startswith("CPU: recorded on 'Some Other CPU Model'") for w in report.warnings)
    assert report.ok

    # and its page says so
    from evabench.leaderboard import build_site
    from evabench.leaderboard.results import add_result

    add_result(out, GOOD, tmp_path / "board", partial=True)
    build = build_site(tmp_path / "board", tmp_path / "site", [TINY.parent])
    assert build.clean, build.rejected
    [page] = (tmp_path / "site" / "policies").glob("*/good.html")
    text = " ".join(re.sub(r"<[^>]+>", " ", page.read_text()).split())
    assert f"Ran {first['started']} to {summary['provenance']['finished']}" in text  # from the first session on
    assert (f"Sessions resumed: from {first['started']} after 0 episodes, on Some Other CPU Model; "
            f"from {second['started']} after 5 episodes, on {here}") in text  # fmt: skip


@pytest.mark.slow
def test_a_run_folder_from_before_sessions_were_recorded_says_so_when_resumed(reference, tmp_path):
    from evabench.audit.verify import verify_run

    out = tmp_path / "old"
    out.mkdir()
    (out / "run.json").write_bytes((reference / "run.json").read_bytes())
    (out / "episodes.jsonl").write_text("".join((reference / "episodes.jsonl").read_text().splitlines(True)[:4]))
    summary = run_benchmark(TINY, GOOD, out, only="variation=patch", resume=True)
    first, second = summary["provenance"]["sessions"]
    assert first == {"episodes_before": 0, "unrecorded": True} and second["episodes_before"] == 4
    assert any("whose machine nobody recorded" in w for w in verify_run(out, 2).warnings)


@pytest.mark.slow
def test_a_torn_line_dropped_is_said_under_quiet_and_recorded_in_the_session(reference, tmp_path):
    out = tmp_path / "torn-quiet"
    out.mkdir()
    (out / "run.json").write_bytes((reference / "run.json").read_bytes())
    text = (reference / "episodes.jsonl").read_text().splitlines(keepends=True)
    torn = text[5][: len(text[5]) // 2]
    (out / "episodes.jsonl").write_text("".join(text[:5]) + torn)
    resumed = subprocess.run(
        [sys.executable, "-m", "evabench.cli", "run", str(TINY), "--submission", str(GOOD), "--out", str(out),
         "--only", "variation=patch", "--resume", "--quiet", "--no-frames"],
        cwd=REPO, capture_output=True, text=True,
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr
    repair = f"dropped the torn last line of episodes.jsonl ({len(torn)} bytes): its episode runs again"
    assert resumed.stderr == f"note: {out}: {repair}\n"
    sessions = [json.loads(line) for line in (out / "sessions.jsonl").read_text().splitlines()]
    assert sessions[-1]["repairs"] == [repair]
    assert comparable(out / "episodes.jsonl") == comparable(reference / "episodes.jsonl")


def test_a_refused_resume_leaves_the_file_exactly_as_it_was(reference, tmp_path):
    out = tmp_path / "garbage-and-torn"
    out.mkdir()
    (out / "run.json").write_bytes((reference / "run.json").read_bytes())
    text = (reference / "episodes.jsonl").read_text().splitlines(keepends=True)
    damaged = "".join(text[:2]) + "not json\n" + "".join(text[2:4]) + text[4][:40]  # garbage, and a torn last line
    (out / "episodes.jsonl").write_text(damaged)
    with pytest.raises(UserError, match=r"episodes.jsonl:3: not a JSON record"):
        run_benchmark(TINY, GOOD, out, only="variation=patch", resume=True)
    assert (out / "episodes.jsonl").read_text() == damaged
