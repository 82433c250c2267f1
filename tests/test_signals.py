"""SIGTERM and SIGINT, to the run's main process or to its whole process group, stop it in one line, no
traceback from any process, no worker left, and the folder resumes to the uninterrupted run's episodes."""

import os
import signal
import subprocess
import sys
import time

import pytest

from evabench.harness import records as rec
from tests.helpers import GOOD, REPO, TINY, alive, children_of, comparable, lines

ONLY = ["--only", "variation=patch", "--no-frames"]


def command(out, *extra):
    return [sys.executable, "-m", "evabench.cli", "run", str(TINY), "--submission", str(GOOD), "--out", str(out),
            "--quiet", *ONLY, *extra]  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("target", ["main", "group"])
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_stops_the_run_in_one_line_and_it_resumes(uninterrupted, tmp_path, signum, target):
    out = tmp_path / "signalled"
    # its own process group, as a terminal's foreground job is; SIGINT not ignored, whatever this shell's is
    proc = subprocess.Popen(
        ["env", "--default-signal=INT", *command(out, "--workers", "2")],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    deadline = time.time() + 120
    while lines(out / "episodes.jsonl") < 3 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    workers = children_of(proc.pid)
    assert proc.poll() is None and len(workers) >= 2
    if target == "group":
        os.killpg(proc.pid, signum)
    else:
        os.kill(proc.pid, signum)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, err
    assert err == f"error: interrupted; {out} keeps every finished episode: continue with --resume\n"
    deadline = time.time() + 20
    while any(alive(w) for w in workers) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(alive(w) for w in workers)

    before = lines(out / "episodes.jsonl")
    resumed = subprocess.run(command(out, "--resume"), cwd=REPO, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    keys = [r["key"] for r in rec.read_records(out / "episodes.jsonl")]
    assert before < len(keys) == len(set(keys)) == 20
    assert comparable(out / "episodes.jsonl") == comparable(uninterrupted / "episodes.jsonl")


CAUGHT_INSIDE_EXEC = """
import sys
from evabench.cli import leave
try:
    exec("raise KeyboardInterrupt")  # as a Ctrl-C landing in scipy's import, which cma makes mid-run
except KeyboardInterrupt:
    pass
leave(130) if sys.argv[1] == "leave" else sys.exit(130)
"""


def test_an_interrupt_caught_inside_exec_source_still_exits_with_the_status_the_cli_chose(tmp_path):
    """Why `python -m evabench.cli` ends through cli.leave: under `-m`, CPython 3.11 kills itself with SIGINT
    at exit once a KeyboardInterrupt was raised inside exec'd source text, caught or not (the signal test above
    failed so when its Ctrl-C landed in cma's import of scipy)."""
    (tmp_path / "caught.py").write_text(CAUGHT_INSIDE_EXEC)
    env = {**os.environ, "PYTHONPATH": str(REPO)}

    def status(how):
        return subprocess.run([sys.executable, "-m", "caught", how], cwd=tmp_path, env=env).returncode

    assert status("leave") == 130
    assert status("exit") == -signal.SIGINT, "CPython no longer kills itself here: cli.leave can go"


def test_a_ctrl_c_while_workers_start_is_raised_after_and_the_workers_never_receive_it():
    """What local worker processes are started within (signals.sigint_ignored_by_children): a SIGINT that
    arrives meanwhile is raised once the block ends (it used to be lost), and the process started in it has
    SIGINT blocked for life, so a Ctrl-C to the group does not reach it."""
    import re
    from pathlib import Path

    from evabench.harness.signals import sigint_ignored_by_children

    finished = False
    with pytest.raises(KeyboardInterrupt), sigint_ignored_by_children():
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C while it starts
        time.sleep(0.3)  # held, not raised in here
        finished = True
    assert finished
    try:
        time.sleep(1.0)  # the child is running Python by now
        status = Path(f"/proc/{child.pid}/status").read_text()
        blocked = int(re.search(r"SigBlk:\s*([0-9a-f]+)", status).group(1), 16)
        assert blocked & (1 << (signal.SIGINT - 1)), status
        os.kill(child.pid, signal.SIGINT)
        time.sleep(0.5)
        assert child.poll() is None  # not interrupted
    finally:
        child.kill()
        child.wait()
    assert signal.pthread_sigmask(signal.SIG_BLOCK, set()) == set()  # this process's mask as it was
