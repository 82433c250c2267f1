"""The benchmark command runs (its numbers are read by people, never asserted: these machines are noisy)."""

import re
import subprocess
import sys

import pytest

from tests.helpers import REPO


@pytest.mark.slow
def test_the_bench_command_runs_and_prints_its_conditions_and_ratios():
    out = subprocess.run([sys.executable, "-m", "bench", "--quick", "--only", "reset", "batch"],
                         capture_output=True, text=True, cwd=REPO, timeout=900)  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    assert "GL: " in out.stdout and "load average" in out.stdout
    assert "LIBERO hard reset" in out.stdout and "one act_batch of 10" in out.stdout
    assert len(re.findall(r"x\s*\d+\.\d\d  of ", out.stdout)) >= 3  # each compared row prints its ratio


@pytest.mark.slow
def test_the_pins_section_compares_pinned_processes_with_plain_ones_and_frames_py_prints_a_time():
    out = subprocess.run([sys.executable, "-m", "bench", "--quick", "--only", "pins"],
                         capture_output=True, text=True, cwd=REPO, timeout=900)  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    for label in ("a scene's build", "a 2-camera frame", "a visuomotor act"):
        assert re.search(rf"{label}.*v3 pinned .* x\s*\d+\.\d\d  of v2", out.stdout), out.stdout
    frames = subprocess.run([sys.executable, "bench/frames.py", "--frames", "2"], capture_output=True, text=True,
                            cwd=REPO, timeout=600)  # fmt: skip
    assert frames.returncode == 0 and float(frames.stdout.strip()) > 0, frames.stderr
