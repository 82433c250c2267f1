"""Episodes on a Ray cluster: one actor per worker, each holding the policy and its scenes.

`pip install '.[ray]'`. Without --ray-address a local cluster is started for
the run and stopped after it. Each actor is handed its jobs one at a time, by
task (executors/routing.py), so its scenes are rarely rebuilt. An actor that
dies, busy or idle, is replaced, its job run once more and stderr says so in
one line; a job that kills two actors is recorded as an error. The actors load
the policy before any episode: one that does not load stops the run with its
one line.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from typing import Any

from evabench.errors import UserError
from evabench.harness.executors.local import CLOSE_TIMEOUT, INTERRUPTED_CLOSE_TIMEOUT
from evabench.harness.executors.routing import Dispatch, Seat, hand_out
from evabench.harness.work import (
    Job,
    WorkerConfig,
    WorkerNotStarted,
    WorkerState,
    loading_notice,
    share_the_cpus,
    start_worker,
)


class _ActorWorker:
    def __init__(self, config: WorkerConfig, workers_here: int):
        share_the_cpus(workers_here)
        self.worker, self.error = start_worker(config)  # never raises: a failed start is said by `started`

    def started(self) -> tuple[int, str | None]:
        """The actor's process, and why its policy did not load (None: it did)."""
        return os.getpid(), self.error

    def run(self, job: Job) -> tuple[Any, WorkerState]:
        if self.worker is None:
            raise WorkerNotStarted(self.error)
        return job.run_on(self.worker), self.worker.state()

    def close(self) -> None:
        if self.worker is not None:
            self.worker.close()


class _Slot(Seat):
    def __init__(self, actor, builds_before: int = 0):
        super().__init__(builds_before)
        self.actor = actor
        self.ref = None


CONNECT_TIMEOUT = 30.0
"""Seconds to wait for a --ray-address to answer before giving up (run --ray-timeout)."""


def wait_for(address: str, timeout: float) -> None:
    """Return once a Ray cluster answers at a 'host:port' address (ray://host:port too); a UserError after
    `timeout` seconds. Ray itself retries an address that does not answer for minutes, warning every few
    seconds, and an address where something else listens just as long.

    "Answers" is more than a listening port: Ray's GCS and its client server are gRPC servers, which reply to
    HTTP/2's connection preface with a SETTINGS frame at once; anything else listening there does not. (With
    RAY_USE_TLS the preface would be refused by the TLS layer, so only the port is checked.)"""
    import socket
    import time

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():  # 'auto' and the like: Ray finds the cluster
        return
    tls = os.environ.get("RAY_USE_TLS", "0").lower() in ("1", "true")
    deadline = time.monotonic() + timeout
    while True:
        wait = max(0.1, min(2.0, deadline - time.monotonic()))
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=wait) as conn:
                if tls or speaks_grpc(conn, wait):
                    return
                reason = "something listens there, but it does not answer as a Ray cluster (a gRPC server) does"
        except OSError as exc:
            reason = exc.strerror or str(exc) or type(exc).__name__
        if time.monotonic() >= deadline:
            raise UserError(
                f"cannot reach the Ray cluster at {address} within {timeout:g} s ({reason}): is it running there? "
                "(wait longer with --ray-timeout)"
            )
        time.sleep(0.5)


HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])
"""HTTP/2's client connection preface, then an empty SETTINGS frame (RFC 9113, sections 3.4 and 6.5)."""


def speaks_grpc(conn, timeout: float) -> bool:
    """Whether the peer of a connected socket replies to HTTP/2's preface with a SETTINGS frame (type 4) within
    `timeout` seconds, as every gRPC server does before anything else."""
    import time

    conn.sendall(HTTP2_PREFACE)
    header = b""
    deadline = time.monotonic() + timeout
    while len(header) < 9:
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        conn.settimeout(left)
        try:
            chunk = conn.recv(9 - len(header))
        except OSError:  # a timeout included
            return False
        if not chunk:
            return False
        header += chunk
    return header[3] == 4


def join(ray, address: str, timeout: float) -> None:
    """ray.init on the cluster at `address`, in one line if it fails: unreachable, or authentication refused
    (Ray's core writes its own warning to stderr first; it is kept only when joining succeeds)."""
    wait_for(address, timeout)
    try:
        with _stderr_kept_if_it_succeeds():
            ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False)
    except ray.exceptions.AuthenticationError:
        raise UserError(f"the Ray cluster at {address} refused this process's authentication: {auth_hint()}") from None
    except (ConnectionError, RuntimeError, ValueError) as exc:
        from evabench.harness.work import last_line

        raise UserError(f"cannot join the Ray cluster at {address}: {last_line(exc)}") from None


@contextlib.contextmanager
def _stderr_kept_if_it_succeeds():
    """File descriptor 2 (where native code writes) goes to a temporary file; what it holds is written to
    stderr after the block if the block succeeds, and dropped if it raises."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield
        except BaseException:
            os.dup2(saved, 2)
            raise
        else:
            os.dup2(saved, 2)
            held.seek(0)
            sys.stderr.flush()
            os.write(2, held.read())
        finally:
            os.close(saved)


COPY_TOKEN = (
    "copy the cluster's token (`ray get-auth-token` on its head node) to ~/.ray/auth_token or point "
    "RAY_AUTH_TOKEN_PATH at it"
)


def auth_hint() -> str:
    """What to set after a refused authentication, from what this process has: Ray cannot say whether the
    cluster wants a token this process lacks, or wants none while this process sends one."""
    if os.environ.get("RAY_AUTH_MODE", "") == "disabled":
        return f"the cluster uses tokens and this process has RAY_AUTH_MODE=disabled: unset it and {COPY_TOKEN}"
    token = token_source()
    have = f"this process's token ({token}) is not the cluster's" if token else "this process has no token"
    return f"{have}: {COPY_TOKEN}; or, if the cluster runs without token authentication, set RAY_AUTH_MODE=disabled"


def token_source() -> str | None:
    """Where Ray would read this process's token from (None: nowhere)."""
    if os.environ.get("RAY_AUTH_TOKEN"):
        return "RAY_AUTH_TOKEN"
    path = os.environ.get("RAY_AUTH_TOKEN_PATH")
    if path:
        return path if os.path.isfile(path) else None
    default = os.path.expanduser("~/.ray/auth_token")
    return "~/.ray/auth_token" if os.path.isfile(default) else None


class RayExecutor(Dispatch):
    def __init__(self, config: WorkerConfig, workers: int, address: str | None = None,
                 timeout: float = CONNECT_TIMEOUT):  # fmt: skip
        try:
            import ray
        except ImportError:
            raise UserError("the ray executor needs Ray: pip install '.[ray]'") from None
        self.ray = ray
        self.owns_cluster = not ray.is_initialized() and address is None
        if not ray.is_initialized():
            if address:
                join(ray, address, timeout)
            else:
                # "local": a cluster of its own, never one that `ray start` left running on this machine
                ray.init(
                    address="local",
                    include_dashboard=False,
                    log_to_driver=False,
                    configure_logging=False,
                    num_cpus=workers,
                )
        self.config = config
        from evabench import numerics

        # A pinned run's actors start with the pins set (on a cluster that was started unpinned too).
        pinned = {"runtime_env": {"env_vars": dict(numerics.PINS)}} if numerics.pinned() else {}
        self.actor_class = ray.remote(num_cpus=1, max_restarts=0, **pinned)(_ActorWorker)
        self.workers_here = workers if self.owns_cluster else 1  # on a cluster of its own, all on this machine
        super().__init__([_Slot(self.actor_class.remote(config, self.workers_here)) for _ in range(workers)])
        with loading_notice(config):
            answers = [slot.actor.started.remote() for slot in self.seats]
            ray.wait(answers, num_returns=len(answers))
        for answer in answers:
            try:
                _, failure = ray.get(answer)
            except ray.exceptions.RayActorError:
                failure = "a Ray worker died while loading the policy"
            if failure:
                self.close()
                raise UserError(failure)

    def next_completed(self) -> tuple[Job, Any]:
        ray = self.ray
        while not self.done:
            for slot, job in hand_out(self.seats, self.queue):
                self.began(job)
                slot.ref = slot.actor.run.remote(job)
            running = {slot.ref: slot for slot in self.seats if slot.job is not None}
            (ref,), _ = ray.wait(list(running), num_returns=1)
            slot = running[ref]
            job, slot.job, slot.ref = slot.job, None, None
            try:
                result, slot.state = ray.get(ref)
            except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError):
                # whether it died running the job or idle before it, Ray does not say: the job runs again
                self.replace(slot, _Slot(self.actor_class.remote(self.config, self.workers_here), slot.builds))
                if self.lost(job, "its Ray worker"):
                    then = f"{job.key} runs again"
                else:
                    then = f"{job.key}, the second to die on it, is an error"
                print(f"warning: a Ray worker died before finishing {job.key}; a fresh one takes its place and "
                      f"{then}", file=sys.stderr, flush=True)  # fmt: skip
            except WorkerNotStarted as exc:  # a fresh actor whose policy no longer loads
                raise UserError(str(exc)) from None
            else:
                self.done.append((job, result))
        return self.done.popleft()

    def close(self, interrupted: bool = False) -> None:
        """As ProcessExecutor.close: `interrupted` gives the idle actors seconds to close, and kills the rest."""
        closing = [slot.actor.close.remote() for slot in self.seats if slot.job is None]
        if closing:
            timeout = INTERRUPTED_CLOSE_TIMEOUT if interrupted else CLOSE_TIMEOUT
            self.ray.wait(closing, num_returns=len(closing), timeout=timeout)
        for slot in self.seats:
            self.ray.kill(slot.actor)
        if self.owns_cluster:
            self.ray.shutdown()
