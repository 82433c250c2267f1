"""A server that dies, freezes or is not there, for each of the three remote clients (openpi's protocol, vla-eval's,
an OpenVLA-style HTTP deploy server): one harness, one set of tests, each run against every stack's real server
process (tests/servers.py). What differs between the stacks is in `Stack`: the server's name in the messages, when
a chunked reply leaves steps to run, and how the reply after a cut-short call is known."""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest

from evabench.harness.episode import PolicyTimeout, call_with_timeout, run_episode
from evabench.policies.deploy import DeployServerPolicy
from evabench.policies.remote import RemoteConnectionError, RemotePolicy, RemoteTimeout
from evabench.policies.vlaeval import VlaEvalPolicy
from evabench.policy import task_context
from evabench.sim.render import Camera, Drawing
from evabench.sim.scene import LiberoScene
from tests.helpers import free_port
from tests.plugins.stateful import StatefulPolicy
from tests.servers import (
    TOY,
    FakeDeployServer,
    Server,
    VlaEvalServer,
    fake_observation,
    gripper_processed,
    reply_to,
    toy,
)

OPTIONS = {"connect_timeout": 3.0, "reply_timeout": 10.0, "retries": 1, "retry_delay": 0.2}
TASKS = [task_context("libero_spatial", 0, seed=s) for s in (5, 6, 7)]


class Stack:
    """One remote client and its server."""

    id: str
    server_name: str
    """How the client's messages name the server ("the {server_name} at {url}")."""
    size: int
    """The cameras' size the client is given."""
    kill_at_call: int
    """The act() call during which the test kills the server, and ..."""
    steps_when_killed: int
    """... the steps the episode has run by then (a chunk from an earlier reply runs out first)."""
    next_episode_says: str
    """What an episode started on the dead server's address says."""
    handshakes: bool
    """The client waits for the server's first message as it connects (so a frozen server refuses a new one)."""

    def start(self, tmp_path, port: int | None = None): ...
    def client(self, port: int, **options): ...
    def url(self, port: int) -> str: ...

    def reply(self, server, client, observation, task) -> np.ndarray:
        """What the server answers `client`'s first act(observation) after reset(task), worked out here."""

    def after_a_timeout(self, client) -> None:
        """What else holds once a reply timed out."""


class OpenPi(Stack):
    id, server_name, size, kill_at_call, steps_when_killed = "openpi", "policy server", 64, 2, 2
    next_episode_says, handshakes = "cannot reach the policy server", True

    def start(self, tmp_path, port=None):
        return Server(TOY, port or 0)

    def client(self, port, **options):
        return RemotePolicy(port=port, image_size=64, **{**OPTIONS, **options})

    def url(self, port):
        return f"ws://127.0.0.1:{port}"

    def reply(self, server, client, observation, task):
        local = toy()
        local.reset(task)
        return local.act(observation)


class VlaEval(Stack):
    id, server_name, size, kill_at_call, steps_when_killed = "vla-eval", "vla-eval server", 64, 2, 3
    next_episode_says, handshakes = "cannot start an episode on the vla-eval server", True

    def start(self, tmp_path, port=None):
        return VlaEvalServer(tmp_path, "stateful", port=port, params={"send_state": True})

    def client(self, port, **options):
        return VlaEvalPolicy(port=port, image_size=64, **{**OPTIONS, **options})

    def url(self, port):
        return f"ws://127.0.0.1:{port}"

    def after_a_timeout(self, client):
        with pytest.raises(RemoteConnectionError, match="no episode is open on connection 0"):
            client.act(fake_observation(0, self.size))  # the episode is over: its connection was dropped

    def reply(self, server, client, observation, task):
        local = StatefulPolicy()  # what the server runs, one per connection, reset with each episode
        local.reset(task)
        return local.act(observation)


class Deploy(Stack):
    id, server_name, size, kill_at_call, steps_when_killed = "deploy", "deploy server", 256, 3, 2
    next_episode_says, handshakes = "cannot reach the deploy server", False

    def start(self, tmp_path, port=None):
        return FakeDeployServer(tmp_path, port=port or 0)

    def client(self, port, **options):
        return DeployServerPolicy("openvla", port=port, **{**OPTIONS, **options})

    def url(self, port):
        return f"http://127.0.0.1:{port}/act"

    def reply(self, server, client, observation, task):
        # The fake server's reply is a pure function of the request; its log holds each request and reply.
        return gripper_processed(reply_to(server.log(), client.last_request["image"]))


STACKS = [OpenPi(), VlaEval(), Deploy()]


@pytest.fixture(scope="module")
def scenes():
    """A LIBERO-Spatial scene per camera size, built when first asked for."""
    built: dict[int, LiberoScene] = {}

    def scene(size: int) -> LiberoScene:
        if size not in built:
            cameras = (Camera("agentview", size, size), Camera("wrist", size, size))
            built[size] = LiberoScene("libero_spatial", 0, cameras=cameras, drawing=Drawing(antialias=False))
        return built[size]

    yield scene
    for s in built.values():
        s.close()


@pytest.mark.slow
@pytest.mark.parametrize("stack", STACKS, ids=lambda s: s.id)
def test_a_killed_server_ends_the_episode_as_an_error_and_the_client_reconnects_to_a_new_one(stack, tmp_path, scenes):
    scene = scenes(stack.size)
    first = stack.start(tmp_path)
    port = first.port
    remote = stack.client(port)

    class KillsTheServer:
        interface = remote.interface
        calls = 0

        def reset(self, task):
            remote.reset(task)

        def act(self, observation):
            self.calls += 1
            if self.calls == stack.kill_at_call:
                first.kill()
            return remote.act(observation)

    began = time.monotonic()
    result = run_episode(scene, KillsTheServer(), TASKS[0], 0, max_steps=8, call_timeout=30)
    assert time.monotonic() - began < 20
    assert result.steps == stack.steps_when_killed and not result.success
    assert result.error.startswith("policy raised RemoteConnectionError: ")
    assert f"the {stack.server_name} at {stack.url(port)}" in result.error

    began = time.monotonic()  # the next episode fails at once, with a clear message
    again = run_episode(scene, remote, TASKS[1], 1, max_steps=4, call_timeout=30)
    assert again.steps == 0 and stack.next_episode_says in again.error
    assert time.monotonic() - began < 5

    second = stack.start(tmp_path, port)  # a server listens there again: the same client carries on
    try:
        back = run_episode(scene, remote, TASKS[1], 1, max_steps=3, call_timeout=30)
        assert back.error is None and back.steps == 3
    finally:
        second.kill()


@pytest.mark.parametrize("stack", STACKS, ids=lambda s: s.id)
def test_a_frozen_server_times_out_and_the_next_call_gets_its_own_reply(stack, tmp_path):
    frozen = stack.start(tmp_path)
    try:
        remote = stack.client(frozen.port, reply_timeout=1.5)
        remote.reset(TASKS[0])
        frozen.stop()
        began = time.monotonic()
        said = rf"no reply from the {stack.server_name} at {stack.url(frozen.port)} within 1.5 s \(reply_timeout\)"
        with pytest.raises(RemoteTimeout, match=said):
            remote.act(fake_observation(0, stack.size))
        assert time.monotonic() - began < 3
        stack.after_a_timeout(remote)
        if stack.handshakes:  # a new client waits for the frozen server's first message no longer than it may
            began = time.monotonic()
            refused = rf"cannot connect to the {stack.server_name} at .*\(2 attempt\(s\)"
            with pytest.raises(RemoteConnectionError, match=refused):
                stack.client(frozen.port, connect_timeout=1.0)
            assert time.monotonic() - began < 4

        # the episode loop's own call timeout (a signal) cuts a wait short too; once the server runs again, the
        # next episode's call gets its own reply, never the late one to the call that was cut short
        frozen.proc.send_signal(signal.SIGCONT)
        remote.reset(TASKS[1])
        frozen.stop()
        with pytest.raises(PolicyTimeout):
            call_with_timeout(lambda: remote.act(fake_observation(1, stack.size)), 0.5)
        frozen.proc.send_signal(signal.SIGCONT)
        remote.reset(TASKS[2])
        observation = fake_observation(2, stack.size)
        action = remote.act(observation)
        np.testing.assert_array_equal(action, stack.reply(frozen, remote, observation, TASKS[2]))
    finally:
        frozen.kill()


@pytest.mark.parametrize("stack", STACKS, ids=lambda s: s.id)
def test_nothing_listening_fails_fast_with_the_address(stack):
    port = free_port()
    began = time.monotonic()
    with pytest.raises(RemoteConnectionError, match=f"cannot connect to the {stack.server_name} at {stack.url(port)}"):
        stack.client(port)
    assert time.monotonic() - began < 2
