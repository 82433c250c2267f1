"""Round trip per action to an OpenVLA-style deploy server over HTTP on loopback, against the same work in-process.

Run: .venv/bin/python bench/http_roundtrip.py [--calls 40]
The server is the tests' fake deploy server (FastAPI + json-numpy + uvicorn, as vla-scripts/deploy.py builds
its own) in a subprocess; its "model" is a few numpy reductions, so what is measured is the protocol and the
client's image processing, never a model. In-process does the same: the preset's request (image
processing), the same reductions, the same gripper post-processing, no wire. Everything is measured in one
run on a real LIBERO frame, side by side, with ratios.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import evabench  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from evabench.policies import deploy
from evabench.policy import task_context
from evabench.sim.render import Camera
from evabench.sim.scene import LiberoScene

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo's tests/, for their fake server
from tests.test_deploy_http import FakeDeployServer  # noqa: E402

COLUMNS = ("processing", "codec", "in-process", "http", "http, new connection")


def timed(fn, calls: int) -> float:
    """Median seconds per call, after one warm-up call."""
    fn()
    samples = []
    for _ in range(calls):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def fake_model(request: dict, chunk: bool) -> object:
    """The fake server's reductions (tests/test_deploy_http.py SERVER_SCRIPT), in-process."""
    images = [v for v in request.values() if isinstance(v, np.ndarray) and v.ndim == 3]
    level = float(np.mean([im.mean() for im in images])) / 255
    grip = (sum(int(im.sum()) for im in images) % 11) / 10
    robot = request.get("state")
    lean = 0.0 if robot is None else float(np.tanh(robot[0]))
    action = np.array([level - 0.5, len(str(request.get("instruction", ""))) / 200, lean, -0.1, 0.05, 0.0, grip])
    if chunk:
        return [np.concatenate([action[:6] * (1 - k / 8), [0.5]]).astype(np.float32) for k in range(8)]
    return action


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=40)
    args = parser.parse_args()

    cameras = (Camera("agentview", 256, 256), Camera("wrist", 256, 256))
    with LiberoScene("libero_spatial", 0, cameras=cameras) as scene:
        scene.reset(0)
        observation = scene.observe()
    task = task_context("libero_spatial", 0, seed=0)

    cases = [
        ("openvla", "action", {}, "1 image 224 (JPEG, Lanczos3, crop), 1 action"),
        ("openvla-oft", "chunk", {}, "2 images 224 (JPEG, Lanczos3) + state, chunk of 8"),
        ("generic", "action", {"render_size": 256, "image_size": 256}, "1 raw image 256, no processing, 1 action"),
    ]
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        server = FakeDeployServer(Path(folder))
        try:
            for preset, mode, overrides, what in cases:
                server.mode(mode)
                policy = deploy.DeployServerPolicy(preset, port=server.port, **overrides)
                policy.reset(task)
                request = policy.preset.request(observation, task)
                actions_per_call = len(np.atleast_2d(policy.act(observation)))
                body = deploy.dumps(request, separators=(",", ":")).encode()

                def in_process(policy=policy, mode=mode):
                    policy.actions(fake_model(policy.preset.request(observation, task), mode == "chunk"))

                def cold(policy=policy):
                    policy.close()  # a new TCP connection for the call
                    policy.act(observation)

                rows.append(
                    {
                        "case": f"{preset}: {what}",
                        "per": actions_per_call,
                        "bytes": len(body),
                        "processing": timed(lambda p=policy: p.preset.request(observation, task), args.calls),
                        "codec": timed(lambda r=request: deploy.loads(deploy.dumps(r)), args.calls),
                        "in-process": timed(in_process, args.calls),
                        "http": timed(lambda p=policy: p.act(observation), args.calls),
                        "http, new connection": timed(cold, args.calls),
                    }
                )
                policy.close()
        finally:
            server.kill()

    print(f"median of {args.calls} calls, ms per call (codec: the request encoded and decoded, by client and server)")
    for row in rows:
        per = row["per"]
        print(f"{row['case']}: {row['bytes'] / 1e3:.0f} kB per request, {per} action(s) per call")
        cells = " | ".join(f"{c} {row[c] * 1e3:.2f}" for c in COLUMNS)
        wire = (row["http"] - row["in-process"]) * 1e3
        print(f"  {cells} | http / in-process {row['http'] / row['in-process']:.2f}x")
        print(f"  per action: in-process {row['in-process'] * 1e3 / per:.2f}, http {row['http'] * 1e3 / per:.2f}, "
              f"wire overhead {wire:.2f} per call, {wire / per:.2f} per action")  # fmt: skip


if __name__ == "__main__":
    main()
