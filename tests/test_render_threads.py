"""Workers draw with their share of the CPUs, and the images do not depend on how many threads draw them."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from evabench.harness.work import share_the_cpus
from tests.helpers import REPO

FRAME_HASHES = r"""
import hashlib, json, os
from evabench.sim.render import STOCK_DRAWING, Camera
from evabench.sim.scene import LiberoScene
from evabench.spec import load_spec
spec = load_spec("benchmark_specs/smoke.yaml")
cameras = (Camera("agentview", 128, 128), Camera("wrist", 128, 128))
out = {}
with LiberoScene("libero_object", 0, variations=spec.variations, cameras=cameras, drawing=STOCK_DRAWING) as scene:
    for variation, params in ((None, None), ("illumination", (0.05, -0.1, 0.15, 1.5)), ("patch", (0.0, 0.1))):
        scene.reset(2, variation, params)
        for name, image in scene.observe().images.items():
            out[f"{variation}/{name}"] = hashlib.sha256(image.tobytes()).hexdigest()
print(json.dumps(out))
"""


@pytest.mark.slow
def test_images_are_the_same_drawn_in_one_thread_or_several():
    def hashes(threads: str | None) -> dict:
        env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
        if threads is not None:
            env["LP_NUM_THREADS"] = threads
        out = subprocess.run([sys.executable, "-c", FRAME_HASHES], capture_output=True, text=True, env=env,
                             cwd=REPO, timeout=600, check=True)  # fmt: skip
        return json.loads(out.stdout.strip().splitlines()[-1])

    default, alone, four = hashes(None), hashes("0"), hashes("4")
    assert len(default) == 6
    assert default == alone == four


def test_each_worker_gets_its_share_of_the_cpus_and_a_set_value_is_kept(monkeypatch):
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 16)
    share_the_cpus(1)
    assert "LP_NUM_THREADS" not in os.environ  # one worker: all of llvmpipe's threads
    share_the_cpus(4)
    assert os.environ["LP_NUM_THREADS"] == "3"  # 4 threads each: its own and 3 helpers
    monkeypatch.setenv("LP_NUM_THREADS", "5")
    share_the_cpus(2)
    assert os.environ["LP_NUM_THREADS"] == "5"
    monkeypatch.delenv("LP_NUM_THREADS")
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    share_the_cpus(2)
    assert os.environ["LP_NUM_THREADS"] == "0"
