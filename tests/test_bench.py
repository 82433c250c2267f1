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
