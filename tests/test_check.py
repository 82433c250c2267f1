import subprocess
import sys

import pytest

from evabench.check import FAIL, check_policy
from evabench.submission import load_submission
from tests.conftest import REPO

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


def test_batch_support_is_checked(submission_for):
    assert statuses(check_policy(submission_for("tests.plugins.faulty:BatchPolicy"), steps=2))["batch"] == "ok"
    assert statuses(check_policy(submission_for("tests.plugins.faulty:WrongBatchPolicy"), steps=2))["batch"] == FAIL


def test_wrong_shape_fails(submission_for):
    report = check_policy(submission_for("tests.plugins.faulty:WrongShapePolicy"), steps=2)
    assert statuses(report)["action"] == FAIL
    assert report.failed
