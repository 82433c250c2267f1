"""One writer per run folder: a second process into a folder in use is refused, naming the holder."""

import os
import re
import signal
import subprocess
import sys
import time

import pytest

from evabench import records as rec
from evabench.errors import UserError
from evabench.files import lock_folder
from evabench.run import run_benchmark
from tests.conftest import REPO
from tests.test_resume import lines, start_run
from tests.test_run import GOOD, TINY

IN_USE = r"is in use by another evabench process \(PID (\d+)\)"


def cli(*args):
    return subprocess.run([sys.executable, "-m", "evabench.cli", *args], cwd=REPO, capture_output=True, text=True)


def test_a_folder_in_use_is_refused_naming_the_holder_and_left_as_it_was(tmp_path):
    out = tmp_path / "busy"
    out.mkdir()
    with lock_folder(out):
        with pytest.raises(UserError, match=IN_USE.replace(r"(\d+)", str(os.getpid()))):
            run_benchmark(TINY, GOOD, out, only="variation=patch", frames=False)
        with pytest.raises(UserError, match=IN_USE):
            run_benchmark(TINY, GOOD, out, only="variation=patch", frames=False, resume=True)
    assert sorted(p.name for p in out.iterdir()) == ["run.lock"]  # nothing recorded by the refused ones


@pytest.mark.slow
def test_a_second_process_is_refused_while_a_run_records_and_resumes_once_it_is_killed(tmp_path):
    out = tmp_path / "shared"
    first = start_run(out, "--only", "variation=patch", "--no-frames")
    deadline = time.time() + 120
    while lines(out / "episodes.jsonl") < 2 and time.time() < deadline and first.poll() is None:
        time.sleep(0.05)
    assert first.poll() is None, first.communicate()
    common = [str(TINY), "--submission", str(GOOD), "--out", str(out), "--only", "variation=patch", "--quiet"]
    for extra in (["--resume"], []):
        refused = cli("run", *common, *extra)
        assert refused.returncode == 2, refused.stderr
        assert refused.stderr.count("\n") == 1 and "Traceback" not in refused.stderr, refused.stderr
        assert re.search(IN_USE, refused.stderr).group(1) == str(first.pid)
    os.kill(first.pid, signal.SIGKILL)  # the lock dies with its process
    first.wait()
    resumed = cli("run", *common, "--resume", "--no-frames")
    assert resumed.returncode == 0, resumed.stderr
    keys = [r["key"] for r in rec.read_records(out / "episodes.jsonl")]
    assert len(keys) == len(set(keys)) == 20


@pytest.mark.slow
def test_of_two_fresh_runs_started_together_into_one_folder_one_records(tmp_path):
    out = tmp_path / "together"
    both = [start_run(out, "--only", "variation=patch", "--no-frames") for _ in range(2)]
    results = []
    for proc in both:
        _, err = proc.communicate()
        results.append((proc.returncode, err))
    assert sorted(code for code, _ in results) == [0, 2], results
    [refusal] = [err for code, err in results if code == 2]
    assert re.search(IN_USE, refusal) or "already holds a run" in refusal, refusal
    keys = [r["key"] for r in rec.read_records(out / "episodes.jsonl")]
    assert len(keys) == len(set(keys)) == 20
