"""A worker that dies, busy or idle, on any executor, is replaced, its job (if any) run again, and the run says so
in one line; a policy that fails to start stops the run before any episode, in the same one line whatever the
executor and worker count; a slow load says that it is loading."""

import multiprocessing.connection
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from evabench.harness import records as rec
from evabench.harness.run import run_benchmark
from tests.helpers import GOOD, REPO, TINY, alive, comparable, free_port


def toy_submission(tmp_path, name, entry, kwargs="{}"):
    """A copy of the good toy submission under another name, policy entry and kwargs."""
    sub = tmp_path / name
    sub.mkdir()
    text = (GOOD / "submission.yaml").read_text().replace("name: good", f"name: {name}")
    text = text.replace("tests.plugins.faulty:GoodPolicy", entry).replace("kwargs: {gain: 4.0}", f"kwargs: {kwargs}")
    (sub / "submission.yaml").write_text(text)
    return sub


def kill_idle_worker_after(monkeypatch, executor_class, episodes, pid_of):
    """After the `episodes`-th episode comes back, SIGKILL a worker that has no job, and wait until it is gone;
    returns the PIDs killed."""
    original = executor_class.next_completed
    killed, count = [], [0]

    def next_completed(self):
        out = original(self)
        count[0] += 1
        if count[0] == episodes:
            idle = [seat for seat in self.seats if seat.job is None]
            assert idle, "no worker idle here"
            pid = pid_of(self, idle[0])
            os.kill(pid, signal.SIGKILL)
            lane_process = getattr(idle[0], "process", None)
            if lane_process is not None:
                # Gone means every thread gone: its thread-group leader shows as a zombie while the others
                # still exit, and until they have, its pipe (the sentinel) stays open and waitpid waits.
                assert multiprocessing.connection.wait([lane_process.sentinel], 60), "the worker did not die"
            while alive(pid):
                time.sleep(0.05)
            killed.append(pid)
        return out

    monkeypatch.setattr(executor_class, "next_completed", next_completed)
    return killed


def warnings_in(err):
    assert "Traceback" not in err, err
    return [line for line in err.splitlines() if line.startswith("warning:")]


@pytest.mark.slow
@pytest.mark.parametrize("episodes", [3, 20], ids=["mid-run", "after-the-last"])
def test_a_worker_process_killed_between_episodes_is_replaced(uninterrupted, tmp_path, monkeypatch, capfd, episodes):
    from evabench.harness.executors.local import ProcessExecutor

    killed = kill_idle_worker_after(monkeypatch, ProcessExecutor, episodes, lambda executor, lane: lane.process.pid)
    run_benchmark(TINY, GOOD, tmp_path / "run", workers=2, only="variation=patch", frames=False)
    assert len(killed) == 1
    assert comparable(tmp_path / "run" / "episodes.jsonl") == comparable(uninterrupted / "episodes.jsonl")
    after = "nothing to run again" if episodes == 20 else "a fresh one takes its place"
    assert warnings_in(capfd.readouterr().err) == [
        f"warning: worker process {killed[0]} died (SIGKILL) between jobs"
        + (", after its last; nothing to run again" if episodes == 20 else f"; {after}")
    ]


@pytest.mark.slow
def test_a_ray_worker_killed_between_episodes_is_replaced(uninterrupted, tmp_path, monkeypatch, capfd):
    from evabench.harness.executors.ray import RayExecutor

    def pid_of(executor, slot):
        return executor.ray.get(slot.actor.started.remote())[0]

    killed = kill_idle_worker_after(monkeypatch, RayExecutor, 3, pid_of)
    run_benchmark(TINY, GOOD, tmp_path / "run", workers=2, executor="ray", only="variation=patch", frames=False)
    assert len(killed) == 1
    assert comparable(tmp_path / "run" / "episodes.jsonl") == comparable(uninterrupted / "episodes.jsonl")
    [line] = warnings_in(capfd.readouterr().err)
    assert line.startswith("warning: a Ray worker died before finishing ") and line.endswith(" runs again")


def cli_run(sub, out, *extra):
    return subprocess.run(
        [sys.executable, "-m", "evabench.cli", "run", str(TINY), "--submission", str(sub), "--out", str(out),
         "--quiet", "--only", "variation=patch", "--no-frames", *extra],
        cwd=REPO, capture_output=True, text=True,
    )  # fmt: skip


EXECUTORS = [("local", 1), ("local", 2), ("batched", 1), ("ray", 2)]


@pytest.mark.slow
@pytest.mark.parametrize("entry", ["tests.plugins.faulty:BrokenConstructor", "tests.plugins.no_such_module:Policy"],
                         ids=["init-raises", "missing-import"])  # fmt: skip
def test_a_policy_that_fails_to_start_stops_the_run_in_the_same_line_on_every_executor(tmp_path, entry):
    from evabench.policy import PolicyLoadError
    from evabench.submission import load_submission

    sub = toy_submission(tmp_path, "broken", entry)
    with pytest.raises(PolicyLoadError) as loading:  # what loading it here says
        load_submission(sub).load_policy()
    for executor, workers in EXECUTORS:
        out = tmp_path / f"{executor}-{workers}"
        done = cli_run(sub, out, "--executor", executor, "--workers", str(workers))
        # one line, after the loading notice where the load took over LOADING_NOTICE_AFTER (a loaded machine)
        stderr = done.stderr.removeprefix("loading policy 'broken' ...\n")
        assert (done.returncode, stderr) == (2, f"error: {loading.value}\n"), (executor, workers, done.stderr)
        assert not out.exists()  # no episode, no run folder


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_a_slow_load_says_once_that_it_is_loading(tmp_path, monkeypatch, workers):
    """The policy loads once the notice is written (the marker it waits for is made by the notice's write)."""
    import io

    import evabench.harness.work

    marker = tmp_path / "noticed"

    class Stderr(io.StringIO):
        def write(self, text):
            if "loading policy" in text:
                marker.touch()
            return super().write(text)

    monkeypatch.setattr(evabench.harness.work, "LOADING_NOTICE_AFTER", 0.5)
    monkeypatch.setattr(sys, "stderr", Stderr())
    sub = toy_submission(tmp_path, "waiting", "tests.plugins.faulty:WaitingPolicy", f"{{marker: '{marker}'}}")
    run_benchmark(TINY, sub, tmp_path / "run", workers=workers, only="variation=patch", frames=False)
    assert sys.stderr.getvalue().count("loading policy") == 1
    assert "loading policy 'waiting' ...\n" in sys.stderr.getvalue()
    assert len(list(rec.read_records(tmp_path / "run" / "episodes.jsonl"))) == 20


CLEAN_ONLY = """name: clean-only
version: 1
seed: 7
render: {backend: egl, antialias: false}
suites:
  libero_spatial: {tasks: [0], init_states: {first: 2}, max_steps: 6}
variations: {}
protocol:
  wait_steps: 2
  random: {episodes_per_task: 2}
  optimized: {population: 3, generations: 2}
  evaluation: {episodes_per_task: 2}
"""


@pytest.mark.slow
def test_a_result_whose_every_episode_killed_its_workers_is_not_filed(tmp_path, capfd):
    from evabench.cli import main

    spec = tmp_path / "clean-only.yaml"
    spec.write_text(CLEAN_ONLY)
    sub = toy_submission(tmp_path, "killing", "tests.plugins.faulty:KillingPolicy")
    run_benchmark(spec, sub, tmp_path / "run", workers=2, frames=False)
    records = list(rec.read_records(tmp_path / "run" / "episodes.jsonl"))
    assert [r["error"] for r in records] == ["episode failed: its worker process died 2 times"] * 2
    deaths = warnings_in(capfd.readouterr().err)
    # one line per death naming its episode; its exit status where the pool reaped the process itself
    assert len(deaths) == 4 and all(
        re.search(r" (exited \(status 3\)|died) running 0-clean/", line) for line in deaths
    ), deaths
    results = tmp_path / "results"
    code = main(["add-result", str(tmp_path / "run"), "--submission", str(sub), "--results", str(results),
                 "--spec", str(spec), "--sample", "0"])  # fmt: skip
    err = capfd.readouterr().err
    assert code == 2 and not results.exists()
    assert err == (
        f"error: {tmp_path / 'run'}: each of its 2 episodes killed its worker process (its error: 'episode failed: "
        "its worker process died 2 times'), so it measures no policy and is not added; find what kills the "
        "worker, then run it again\n"
    )


def test_an_unreachable_ray_address_gives_up_in_one_line_within_its_timeout(tmp_path):
    port = free_port()
    done = cli_run(GOOD, tmp_path / "run", "--executor", "ray", "--workers", "2",
                   "--ray-address", f"127.0.0.1:{port}", "--ray-timeout", "1")  # fmt: skip
    assert done.returncode == 2 and not (tmp_path / "run").exists()
    assert done.stderr == (
        f"error: cannot reach the Ray cluster at 127.0.0.1:{port} within 1 s (Connection refused): is it running "
        "there? (wait longer with --ray-timeout)\n"
    )


@pytest.mark.parametrize("listener", ["silent", "http1"])
def test_an_address_where_something_else_listens_gives_up_in_one_line_within_its_timeout(tmp_path, listener):
    """A port that accepts connections but is no Ray cluster: one that never says a word, and a web server that
    answers HTTP/1. Ray itself would retry either for minutes."""
    import socket
    import threading

    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    held = []

    def serve():
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            held.append(conn)
            if listener == "http1":
                conn.recv(1024)
                conn.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")

    threading.Thread(target=serve, daemon=True).start()
    try:
        began = time.monotonic()
        done = cli_run(GOOD, tmp_path / "run", "--executor", "ray", "--workers", "2",
                       "--ray-address", f"127.0.0.1:{port}", "--ray-timeout", "2")  # fmt: skip
        assert time.monotonic() - began < 30  # the command's own start-up included
    finally:
        server.close()
        for conn in held:
            conn.close()
    assert done.returncode == 2 and not (tmp_path / "run").exists()
    assert done.stderr == (
        f"error: cannot reach the Ray cluster at 127.0.0.1:{port} within 2 s (something listens there, but it does "
        "not answer as a Ray cluster (a gRPC server) does): is it running there? (wait longer with --ray-timeout)\n"
    )


@pytest.fixture
def token_cluster(tmp_path):
    """A real Ray head with token authentication, its own HOME holding its token; stopped with its process
    group (`ray stop` would stop every Ray cluster on the machine)."""
    import socket

    home = tmp_path / "head-home"
    home.mkdir()
    env = {**os.environ, "HOME": str(home), "RAY_AUTH_MODE": "token"}
    ray = str(Path(sys.executable).parent / "ray")
    subprocess.run([ray, "get-auth-token", "--generate"], env=env, check=True, capture_output=True, timeout=60)
    port = free_port()
    head = subprocess.Popen(
        [ray, "start", "--head", f"--port={port}", "--num-cpus=1", "--include-dashboard=false",
         "--disable-usage-stats", "--block"],
        env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.time() + 120
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert head.poll() is None and time.time() < deadline, "the Ray head did not start"
                time.sleep(0.3)
        yield port, home
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        head.wait(timeout=60)


COPY = ("copy the cluster's token (`ray get-auth-token` on its head node) to ~/.ray/auth_token or point "
        "RAY_AUTH_TOKEN_PATH at it")  # fmt: skip


@pytest.mark.slow
def test_a_refused_ray_authentication_says_in_one_line_what_to_set(token_cluster, tmp_path, monkeypatch):
    """Against a cluster with token authentication: no token, another token, and authentication turned off here.
    Ray's own warning (its core writes one to stderr first) is not shown."""
    port, head_home = token_cluster
    nobody, stranger = tmp_path / "no-token", tmp_path / "other-token"
    nobody.mkdir()
    (stranger / ".ray").mkdir(parents=True)
    (stranger / ".ray" / "auth_token").write_text("0" * 64)
    (stranger / ".ray").chmod(0o700)
    (stranger / ".ray" / "auth_token").chmod(0o600)
    refused = f"error: the Ray cluster at 127.0.0.1:{port} refused this process's authentication: "
    cases = [
        (nobody, {}, f"this process has no token: {COPY}; or, if the cluster runs without token authentication, "
                     "set RAY_AUTH_MODE=disabled"),
        (stranger, {}, f"this process's token (~/.ray/auth_token) is not the cluster's: {COPY}; or, if the "
                       "cluster runs without token authentication, set RAY_AUTH_MODE=disabled"),
        (nobody, {"RAY_AUTH_MODE": "disabled"}, f"the cluster uses tokens and this process has "
                                                f"RAY_AUTH_MODE=disabled: unset it and {COPY}"),
    ]  # fmt: skip
    monkeypatch.delenv("RAY_AUTH_MODE", raising=False)
    for n, (home, env, hint) in enumerate(cases):
        monkeypatch.setenv("HOME", str(home))
        for name, value in env.items():
            monkeypatch.setenv(name, value)
        out = tmp_path / f"run{n}"
        done = cli_run(GOOD, out, "--executor", "ray", "--ray-address", f"127.0.0.1:{port}", "--ray-timeout", "30")
        assert (done.returncode, done.stderr) == (2, refused + hint + "\n"), done.stderr
        assert not out.exists()
