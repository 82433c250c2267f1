import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from tests.helpers import REPO, SMOKE


def evabench(*args, env=None):
    return subprocess.run(
        [sys.executable, "-m", "evabench.cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=REPO,
        env={**os.environ, **(env or {})},
    )


def test_ls_lists_suites_tasks_and_variation_bounds():
    out = evabench("ls", SMOKE)
    assert out.returncode == 0, out.stderr
    text = out.stdout
    assert "libero_spatial: 10 tasks, step limit 120, init states 0-1" in text
    assert "pick up the alphabet soup and place it in the basket  [rotates: alphabet_soup_1]" in text
    assert "sigma           [0.08, 0.3] m" in text
    assert "yaw             [-180, 180] deg" in text


def test_ls_of_the_standard_spec_marks_tasks_without_a_rotation():
    out = evabench("ls", "--suite", "libero_goal")
    assert out.returncode == 0, out.stderr
    assert "open the middle drawer of the cabinet  [rotates: (no movable object" in out.stdout
    assert "step limit 300" in out.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["--variation", "illumination", "--params", "x=0.1"], "missing y, sigma, intensity"),
        (["--variation", "illumination", "--params", "x=5,y=0,sigma=0.1,intensity=1"], "outside the spec's bounds"),
        (["--variation", "glow", "--params", "x=0"], "variation 'glow' is not in smoke.yaml"),
        (["--task", "7"], "task 7 is not in smoke.yaml's libero_spatial"),
        (["--camera", "top"], "unknown camera 'top'"),
        (["--variation", "patch"], "needs --params or --random K"),
    ],
)
def test_preview_rejects_bad_input_without_a_traceback(args, message, tmp_path):
    out = evabench("preview", SMOKE, "--suite", "libero_spatial", *args, "--out", tmp_path / "x.png")
    assert out.returncode == 2
    assert message in out.stderr
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "x.png").exists()


def test_preview_refuses_a_backend_other_than_the_specs(tmp_path):
    out = evabench(
        "preview", SMOKE, "--suite", "libero_spatial", "--out", tmp_path / "x.png", env={"MUJOCO_GL": "osmesa"}
    )
    assert out.returncode == 2
    assert "renders with egl but MUJOCO_GL=osmesa" in out.stderr


@pytest.mark.slow
def test_preview_writes_what_the_policy_sees(tmp_path):
    clean, lit = tmp_path / "clean.png", tmp_path / "lit.png"
    common = ["--suite", "libero_spatial", "--task", "0", "--init", "0", "--size", "64"]
    assert evabench("preview", SMOKE, *common, "--out", clean).returncode == 0
    out = evabench(
        "preview", SMOKE, *common, "--variation", "illumination", "--params",
        "x=0.1,y=0.2,sigma=0.15,intensity=1.5", "--out", lit,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    a, b = np.asarray(Image.open(clean)), np.asarray(Image.open(lit))
    assert a.shape == b.shape == (64, 64, 3)
    assert (b.astype(int) - a).sum() > 0 and (b >= a).all()


@pytest.mark.slow
def test_preview_random_writes_a_contact_sheet_reproducibly(tmp_path):
    args = ["--suite", "libero_object", "--variation", "patch", "--random", "3", "--size", "48", "--camera", "wrist"]
    first = evabench("preview", SMOKE, *args, "--out", tmp_path / "a.png")
    second = evabench("preview", SMOKE, *args, "--out", tmp_path / "b.png")
    assert first.returncode == 0, first.stderr
    assert first.stdout.splitlines()[:3] == second.stdout.splitlines()[:3]  # same samples from the spec's seed
    assert len([line for line in first.stdout.splitlines() if line.startswith("x=")]) == 3
    sheet = Image.open(tmp_path / "a.png")
    assert sheet.width == 3 * 48 and sheet.height > 48
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
