import subprocess
import sys

import pytest

from evabench.check import FAIL, check_policy
from evabench.submission import load_submission
from tests.helpers import REPO

SUBMISSIONS = REPO / "tests" / "plugins" / "submissions"


def statuses(report):
    return {f.check: f.status for f in report.findings}


def test_check_policy_cli_passes_a_good_policy():
    out = subprocess.run(
        [sys.executable, "-m", "evabench.cli", "check-policy", str(SUBMISSIONS / "good"), "--steps", "3"],
        capture_output=True, text=True, cwd=REPO,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    for expected in ["observes", "no camera; proprio yes; privileged state no", "action shape   (7,)",
                     "determinism", "identical actions", "passed"]:  # fmt: skip
        assert expected in out.stdout


def test_check_policy_cli_fails_on_nan():
    out = subprocess.run(
        [sys.executable, "-m", "evabench.cli", "check-policy", str(SUBMISSIONS / "nan"), "--steps", "4"],
        capture_output=True, text=True, cwd=REPO,
    )  # fmt: skip
    assert out.returncode == 1
    assert "FAIL  action" in out.stdout and "NaN or infinity" in out.stdout


def test_check_policy_cli_fails_a_submission_that_lies():
    out = subprocess.run(
        [sys.executable, "-m", "evabench.cli", "check-policy", str(SUBMISSIONS / "liar")],
        capture_output=True, text=True, cwd=REPO,
    )  # fmt: skip
    assert out.returncode == 1
    assert "FAIL  load" in out.stdout and "privileged" in out.stdout


@pytest.fixture
def submission_for(tmp_path):
    def make(entry):
        folder = tmp_path / "sub"
        folder.mkdir(exist_ok=True)
        text = (SUBMISSIONS / "good" / "submission.yaml").read_text()
        text = text.replace("tests.plugins.faulty:GoodPolicy", entry).replace("kwargs: {gain: 4.0}", "kwargs: {}")
        (folder / "submission.yaml").write_text(text.replace("name: good", "name: sub"))
        return load_submission(folder)

    return make


def test_stochastic_policy_declared_deterministic_fails(submission_for):
    report = check_policy(submission_for("tests.plugins.faulty:StochasticPolicy"), steps=3)
    assert statuses(report)["determinism"] == FAIL


@pytest.mark.slow
def test_batch_support_is_checked(submission_for):
    assert statuses(check_policy(submission_for("tests.plugins.faulty:BatchPolicy"), steps=2))["batch"] == "ok"
    assert statuses(check_policy(submission_for("tests.plugins.faulty:WrongBatchPolicy"), steps=2))["batch"] == FAIL


def test_wrong_shape_fails(submission_for):
    report = check_policy(submission_for("tests.plugins.faulty:WrongShapePolicy"), steps=2)
    assert statuses(report)["action"] == FAIL
    assert report.failed


def test_each_check_is_a_public_function_a_plugin_author_can_call():
    from evabench import check_actions, check_determinism, check_interface
    from tests.plugins.faulty import ChunkPolicy, NaNPolicy

    chunky = ChunkPolicy()
    acted = check_actions(chunky, steps=6)
    assert not acted.failed, acted.lines()
    assert statuses(acted)["action shape"] == "ok"
    # executed as a run executes it: 2 of each chunk of 4, so 6 steps take 3 calls
    assert [f.detail for f in acted.findings if f.check == "action shape"] == ["chunks of 4 x 7"]
    calls = []
    chunky.act = lambda observation, act=chunky.act: calls.append(1) or act(observation)
    assert not check_determinism(chunky, steps=6).failed and len(calls) == 2 * 3
    assert "chunks executed 2" in check_interface(chunky).findings[0].detail
    bad = check_actions(NaNPolicy(), steps=4)
    assert bad.failed and statuses(bad)["action"] == FAIL


def test_check_policy_closes_the_policy(tmp_path, submission_for):
    submission = submission_for("tests.plugins.faulty:ClosingPolicy")
    text = (submission.folder / "submission.yaml").read_text()
    (submission.folder / "submission.yaml").write_text(text.replace("kwargs: {}", f"kwargs: {{folder: '{tmp_path}'}}"))
    report = check_policy(load_submission(submission.folder), steps=3)
    assert not report.failed, report.lines()
    assert [p.read_text() for p in tmp_path.glob("closed-*")] == ["1"]


def test_the_plugin_api_is_one_import_and_loads_nothing_heavy():
    script = (
        "import sys, evabench\n"
        "assert 'mujoco' not in sys.modules and 'torch' not in sys.modules\n"
        "from evabench import ACTION_DIM, Camera, Observation, Policy, PolicyInterface, TaskContext\n"
        "import evabench.policy, evabench.sim.render, evabench.sim.scene\n"
        "assert (Observation, PolicyInterface, Camera) == "
        "(evabench.sim.scene.Observation, evabench.policy.PolicyInterface, evabench.sim.render.Camera)\n"
        "assert set(evabench.__all__) >= {'Camera', 'Observation', 'PolicyInterface', 'TaskContext', 'Policy'}\n"
        "assert all(getattr(evabench, name) is not None for name in evabench.__all__)\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.stdout.strip() == "ok", out.stderr
