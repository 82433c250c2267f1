"""vla-eval's protocol on loopback: time per action against in-process (and against openpi's protocol to
`evabench serve`), raw against PNG images, and episodes per second with one connection and with one per
episode to a batching server.

Run: .venv/bin/python bench/remote_roundtrip.py [--repeats 60 --size 256 --steps 10 --latency 0.05]
Everything is measured in one run, side by side, and reported with ratios. The served policy is the
toy camera policy of the tests (it reads both images, so both sides do the same work); for the
episodes, the server's model also waits `--latency` seconds per forward pass, whatever the batch's
size, as a GPU-bound VLA does (0 measures the protocol alone).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import evabench  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from evabench.harness.episode import run_episode, run_episodes_batched
from evabench.policies.vlaeval import VlaEvalPolicy
from evabench.policy import task_context
from evabench.sim.render import Camera
from evabench.sim.scene import LiberoScene

REPO = Path(__file__).resolve().parents[1]

SERVER = r"""
import json, sys, threading, time
import numpy as np
from vla_eval.api import serve_background
from vla_eval.model_servers.predict import PredictModelServer
from evabench.policies.remote import axis_angle_to_quat, grip_quat, orient
from evabench.policy import TaskContext
from evabench.sim.scene import Observation
from tests.plugins.toy_policies import ToyCameraPolicy

config = json.loads(sys.argv[1])
batches = []


class Toy(PredictModelServer):
    def __init__(self):
        super().__init__(max_batch_size=config["max_batch_size"], max_wait_time=0.005)
        self.policies = {}

    def get_observation_params(self):
        return {"send_wrist_image": True, "send_state": True, "quat_no_antipodal": True}

    async def on_episode_start(self, cfg, ctx):
        await super().on_episode_start(cfg, ctx)
        task = cfg["task"]
        self.policies.setdefault(ctx.session_id, ToyCameraPolicy()).reset(
            TaskContext(suite=task["suite"], task_id=task["task_id"], instruction=task["name"], goal=(), seed=0))

    def act(self, obs, ctx):
        state = np.asarray(obs["states"], dtype=np.float64)
        hand = axis_angle_to_quat(state[3:6])
        proprio = {"eef_pos": state[:3], "eef_quat": hand, "grip_quat": grip_quat(hand), "gripper_qpos": state[6:]}
        images = {name: orient(image, "openpi") for name, image in obs["images"].items()}
        return {"actions": self.policies[ctx.session_id].act(Observation(images=images, proprio=proprio))}

    def predict(self, obs, ctx):
        return self.predict_batch([obs], [ctx])[0]

    def predict_batch(self, obs_batch, ctx_batch):
        time.sleep(config["latency"])  # one forward pass, whatever the batch's size
        batches.append(len(obs_batch))
        return [self.act(o, c) for o, c in zip(obs_batch, ctx_batch)]


handle = serve_background(Toy(), host="127.0.0.1", port=0)
print("listening", handle.port, flush=True)
for line in sys.stdin:  # any line: report the batch sizes seen so far
    print("batches", json.dumps(batches), flush=True)
"""


class Server:
    def __init__(self, max_batch_size: int, latency: float):
        config = json.dumps({"max_batch_size": max_batch_size, "latency": latency})
        self.proc = subprocess.Popen(
            [sys.executable, "-c", SERVER, config],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            cwd=REPO,
            env={**os.environ, "PYTHONPATH": str(REPO)},
        )
        line = self.proc.stdout.readline()
        if not line.startswith("listening "):
            raise RuntimeError(f"the server did not start: {line!r}")
        self.port = int(line.split()[1])

    def batches(self) -> list[int]:
        self.proc.stdin.write("report\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline().split(" ", 1)[1])

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait(10)


def timed(fn, repeats: int) -> float:
    """Median seconds per call (after two warm-up calls)."""
    for _ in range(2):
        fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def round_trips(size: int, repeats: int) -> None:
    sys.path.insert(0, str(REPO))  # the toy policy lives in the tests
    from tests.plugins.toy_policies import ToyCameraPolicy

    cameras = (Camera("agentview", size, size), Camera("wrist", size, size))
    with LiberoScene("libero_spatial", 0, cameras=cameras) as scene:
        scene.reset(0)
        scene.settle(10)
        observation = scene.observe()
    ctx = task_context("libero_spatial", 0, seed=0)
    local = ToyCameraPolicy()
    local.reset(ctx)
    results = {"in-process": timed(lambda: local.act(observation), repeats)}
    server = Server(max_batch_size=1, latency=0.0)
    try:
        frames = {}
        for image_format in ("raw", "png"):
            policy = VlaEvalPolicy(port=server.port, image_size=size, image_format=image_format)
            policy.reset(ctx)
            results[f"vla-eval, {image_format} images"] = timed(lambda p=policy: p.act(observation), repeats)
            from evabench.policies.vlaeval import pack

            frames[image_format] = len(pack("observation", policy.observation_payload(observation, ""), 1,
                                            image_format=image_format))  # fmt: skip
            policy.close()
    finally:
        server.close()
    results["openpi (evabench serve)"] = openpi_round_trip(observation, ctx, size, repeats)
    base = results["in-process"]
    print(f"\ntime per action, agentview + wrist {size}x{size} and the 8-D state, median of {repeats}:")
    for name, seconds in results.items():
        print(f"  {name:24s} {seconds * 1e3:8.2f} ms   x{seconds / base:7.1f} in-process")
    raw, png = results["vla-eval, raw images"], results["vla-eval, png images"]
    print(
        f"  png / raw: x{png / raw:.1f} time per action; frames of {frames['raw']:,} bytes raw, {frames['png']:,} png"
    )
    print(f"  loopback overhead per action: raw {(raw - base) * 1e3:.2f} ms, png {(png - base) * 1e3:.2f} ms")


def openpi_round_trip(observation, ctx, size: int, repeats: int) -> float:
    """The same toy policy behind `evabench serve`, over openpi's protocol (msgpack-numpy, raw images)."""
    from evabench.policies.remote import RemotePolicy

    serve = subprocess.Popen(
        [sys.executable, "-m", "evabench.serving.serve", "tests/plugins/toy_camera",
         "--host", "127.0.0.1", "--port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )  # fmt: skip
    try:
        for line in serve.stdout:
            if " on ws://127.0.0.1:" in line:
                port = int(line.split(" on ws://127.0.0.1:")[1].split()[0])
                break
        else:
            raise RuntimeError("evabench serve did not start")
        policy = RemotePolicy(port=port, cameras=("agentview", "wrist"), image_size=size)
        policy.reset(ctx)
        seconds = timed(lambda: policy.act(observation), repeats)
        policy.close()
        return seconds
    finally:
        serve.kill()
        serve.wait(10)


def episodes_per_second(size: int, steps: int, latency: float, episodes: int) -> None:
    cameras = (Camera("agentview", size, size), Camera("wrist", size, size))
    scenes = [LiberoScene("libero_spatial", 0, cameras=cameras) for _ in range(episodes)]
    server = Server(max_batch_size=episodes, latency=latency)
    try:
        policy = VlaEvalPolicy(port=server.port, image_size=size, send_wrist_image=True, execute_steps=1)
        jobs = [
            (task_context("libero_spatial", 0, seed=i, episode=f"bench/{i}"), i, None, None) for i in range(episodes)
        ]
        run_episode(scenes[0], policy, jobs[0][0], 0, max_steps=2)  # warm-up
        server.batches()
        start = time.perf_counter()
        for scene, (ctx, init, _, _) in zip(scenes, jobs, strict=True):
            result = run_episode(scene, policy, ctx, init, max_steps=steps)
            assert result.error is None, result.error
        one = time.perf_counter() - start
        alone = server.batches()
        start = time.perf_counter()
        results = run_episodes_batched(scenes, policy, jobs, max_steps=[steps] * episodes)
        many = time.perf_counter() - start
        assert all(r.error is None for r in results), [r.error for r in results]
        batched = server.batches()[len(alone) :]
        policy.close()
    finally:
        server.close()
        for scene in scenes:
            scene.close()
    print(f"\n{episodes} episodes of {steps} steps, agentview + wrist {size}x{size}, model latency "
          f"{latency * 1e3:.0f} ms per forward pass (max_batch_size {episodes}):")  # fmt: skip
    print(f"  1 connection, one episode after another  {episodes / one:6.2f} episodes/s  ({one:.2f} s)")
    print(f"  {episodes} connections, lockstep (batched)     {episodes / many:6.2f} episodes/s  ({many:.2f} s)")
    sizes = sorted(set(batched))
    print(f"  batched / one at a time: x{one / many:.2f}; batch sizes the model saw: {sizes} (mean "
          f"{statistics.mean(batched):.2f} over {len(batched)} forward passes)")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=60)
    parser.add_argument("--size", type=int, default=256, help="image height and width (vla-eval's LIBERO: 256)")
    parser.add_argument("--steps", type=int, default=10, help="steps per episode")
    parser.add_argument("--episodes", type=int, default=4, help="episodes, and connections when batched")
    parser.add_argument("--latency", type=float, default=0.05, help="model seconds per forward pass")
    args = parser.parse_args()
    round_trips(args.size, args.repeats)
    for latency in sorted({0.0, args.latency}):
        episodes_per_second(args.size, args.steps, latency, args.episodes)


if __name__ == "__main__":
    main()
