"""What several test files share: the repository's paths, the tiny spec and the toy submission most tests run,
records compared without their timings, the order test files run in, a free port, and stopping server
processes. Fixtures stay in conftest.py; a test file imports from here, never from conftest or from another test
file."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from evabench.harness import records as rec

REPO = Path(__file__).resolve().parents[1]
SPECS = REPO / "benchmark_specs"
SMOKE = SPECS / "smoke.yaml"
STANDARD = SPECS / "eva-libero-v1.yaml"
TINY = REPO / "tests" / "specs" / "tiny.yaml"
"""A minimal protocol: one task, two init states, a few six-step episodes per phase."""
GOOD = REPO / "tests" / "plugins" / "submissions" / "good"
"""A fast, state-only, deterministic toy submission."""


#: The test files that take longest, longest first: the seconds each took in a full run on 2 cores with 2 test
#: workers (2026-12-21: test_run 734, test_committed_results 652, test_check_result 581, the leaderboard tests 516,
#: test_verify 373, test_resume 349, test_feasibility 324, test_files 266, test_vlaeval 248, test_signals 218; the
#: rest under 190 each). Run first, so that no long file starts when the other worker is nearly done.
LONGEST_FIRST = (
    "test_check_result", "test_run", "test_committed_results", "leaderboard", "test_verify", "test_resume",
    "test_feasibility", "test_files", "test_vlaeval", "test_signals", "test_full_disk", "test_batching",
    "test_deploy_http", "test_replay", "test_reproducibility", "test_culling", "test_worker_deaths", "test_demos",
)  # fmt: skip


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on (as of now)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def comparable(path: Path) -> list[dict]:
    """Records without their timing fields (and the digest that covers them)."""
    drop = (*rec.TIMING_FIELDS, "digest")
    return [{k: v for k, v in r.items() if k not in drop} for r in rec.read_records(path)]


def freeze(proc: subprocess.Popen) -> None:
    """SIGSTOP a server process and wait until it is stopped (the signal is delivered asynchronously)."""
    proc.send_signal(signal.SIGSTOP)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        with open(f"/proc/{proc.pid}/stat") as stat:
            if stat.read().rsplit(")", 1)[1].split()[0] in ("T", "t"):
                return
        time.sleep(0.01)
    pytest.fail("the server did not stop")


def kill(proc: subprocess.Popen) -> None:
    """Kill a server process, frozen or not, and reap it."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGCONT)
        proc.kill()
    proc.wait(10)


def start_run(out, *extra):
    """`evabench run` of the tiny spec on the good plugin into `out`, as a process (--quiet), its output piped."""
    return subprocess.Popen(
        [sys.executable, "-m", "evabench.cli", "run", str(TINY), "--submission", str(GOOD), "--out", str(out),
         "--quiet", *extra],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def lines(path):
    """Lines in a file (0 when it does not exist yet)."""
    return path.read_text().count("\n") if path.exists() else 0


def children_of(pid):
    """The PIDs of the processes whose parent is `pid`, from /proc."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def alive(pid):
    """`pid` runs (a zombie does not count)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def cli(*args):
    """`evabench ARGS` as a process in the repository, its output captured."""
    return subprocess.run([sys.executable, "-m", "evabench.cli", *args], cwd=REPO, capture_output=True, text=True)


def tree(folder):
    """Every file under `folder`: its path relative to `folder` -> its bytes."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def add_result(run, results, *wrapper):
    """`evabench add-result` of `run` (the good plugin, --sample 0 --partial) into `results`, run under `wrapper`
    (e.g. strace) when given."""
    return subprocess.run(
        [*wrapper, sys.executable, "-m", "evabench.cli", "add-result", str(run), "--submission", str(GOOD),
         "--results", str(results), "--sample", "0", "--partial"],
        cwd=REPO, capture_output=True, text=True,
    )  # fmt: skip


def forge(run_folder, spec_path, submission_path, edit):
    """Edit a run's records with `edit(records)`, then reseal them and rebuild the summary with evabench's own
    functions (the search logs replayed from the untouched records), as a dishonest filer would."""
    import json

    from evabench.audit.verify import _Replay
    from evabench.harness.run import Campaign
    from evabench.harness.summary import records_digest, summarize
    from evabench.spec import load_spec
    from evabench.submission import load_submission

    spec = load_spec(spec_path)
    original = list(rec.read_records(run_folder / "episodes.jsonl"))
    campaign = Campaign(spec, done={r["key"]: r for r in original})
    campaign.run(_Replay(), lambda r: None)
    records = [{k: v for k, v in r.items() if k not in ("schema", "digest")} for r in original]
    records = [rec.seal(r) for r in edit(records)]
    rec.write_sorted(run_folder / "episodes.jsonl", records)
    summary = json.loads((run_folder / "summary.json").read_text())
    again = summarize(records, spec, load_submission(submission_path), campaign.logs, summary["provenance"])
    assert again["records_sha256"] == records_digest(records)
    (run_folder / "summary.json").write_text(json.dumps(again, indent=1, sort_keys=True) + "\n")


class ScriptedPool:
    """An executor without a simulator: episodes finish in an order drawn from `seed` among the `workers` oldest
    submitted, as a pool would, each with the outcome a subclass's `outcome(job)` gives."""

    def __init__(self, workers=1, seed=0):
        import numpy as np

        self.workers = workers
        self.rng = np.random.default_rng(seed)
        self.queue, self.submitted, self.finished = [], [], []

    def submit(self, job):
        self.queue.append(job)
        self.submitted.append(job.key)

    def next_completed(self):
        job = self.queue.pop(int(self.rng.integers(min(self.workers, len(self.queue)))))
        self.finished.append(job.key)
        return job, self.outcome(job)

    def outcome(self, job):
        raise NotImplementedError
