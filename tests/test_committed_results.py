"""The results committed under leaderboard/ reproduce: CI re-runs a few recorded episodes of each.

The leaderboard build checks digests and aggregates but runs no policy; this is
where a committed number is tied to the code as it is now. Every committed
result's submission lives in submissions/<name>/, so each one can be re-run
here; a change that alters what a reference policy does (rendering, physics,
the episode loop, the weights) fails here until its results are re-run and
re-committed.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from evabench.audit.verify import verify_run
from evabench.leaderboard.results import check_result, load_specs, result_folders
from tests.helpers import REPO

LEADERBOARD = REPO / "leaderboard"
SAMPLE = 3
"""Episodes re-run per result: the sample takes one from each phase in turn (best, clean, optimized first)."""

COMMITTED = sorted(result_folders(LEADERBOARD))


def label(folder: Path) -> str:
    """'<spec name>/<submission name>', as results are filed."""
    return f"{folder.parent.name}/{folder.name}"


@pytest.fixture(scope="module")
def trusted_specs():
    specs, problems = load_specs([REPO / "benchmark_specs"])
    assert problems == []
    return specs


@pytest.fixture(scope="module")
def checked_result(trusted_specs):
    """folder -> (result, problems) of the build's checks, each committed result checked once per module."""
    cache: dict[Path, tuple] = {}

    def check(folder: Path):
        if folder not in cache:
            cache[folder] = check_result(folder, trusted_specs)
        return cache[folder]

    return check


def test_there_are_committed_results_to_re_run():
    assert {label(f) for f in COMMITTED} >= {
        "eva-libero-lite-clean/visuomotor",
        "eva-libero-lite/oracle",
        "eva-libero-lite/visuomotor",
        "eva-libero-lite-fast/visuomotor",
    }


@pytest.mark.slow
@pytest.mark.parametrize("folder", COMMITTED, ids=label)
def test_a_committed_result_reproduces(folder: Path, checked_result):
    result, problems = checked_result(folder)  # the build's checks, and the trusted spec it ran
    assert problems == []
    submission = REPO / "submissions" / folder.name
    assert submission.is_dir(), f"{folder}: no submissions/{folder.name}/ to re-run it with"
    report = verify_run(folder, SAMPLE, spec_path=result.spec.source, submission_path=submission)
    assert report.problems == []
    assert len(report.rows) == SAMPLE
    # Measured 2026-12-20: a result recorded on an Intel Xeon, re-run on an AMD EPYC with the same packages,
    # differs in the visuomotor policy's first action by about 1e-4, so its trajectories drift apart. Verify
    # then compares outcomes only (docs/reproducibility.md); on the recording CPU model, everything.
    assert report.ok, [(row["key"], row["same"]) for row in report.rows if not row["agree"]]


@pytest.mark.slow
def test_no_policy_is_evaluated_on_an_init_state_it_was_trained_on(checked_result):
    """The hold-out, over what is committed. A trained submission's train.json names the init states it saw per
    suite; none may be evaluated by a committed result of it, nor of its baseline (the before/after compares the
    two on the baseline's specs)."""
    import yaml

    checked = []
    for folder in sorted(p for p in (REPO / "submissions").iterdir() if (p / "train.json").is_file()):
        seen = json.loads((folder / "train.json").read_text()).get("init_states")
        if seen is None:  # trained before train.json recorded them (2026-12-20)
            continue
        baseline = yaml.safe_load((folder / "submission.yaml").read_text()).get("baseline")
        for result_folder in (f for f in COMMITTED if f.name in (folder.name, baseline)):
            result, problems = checked_result(result_folder)
            assert problems == []
            for suite in result.spec.suites:
                overlap = sorted(set(seen.get(suite.name, ())) & set(suite.init_states))
                assert overlap == [], (
                    f"{folder.name} trained on {suite.name} init states {overlap}, "
                    f"which {label(result_folder)} evaluates"
                )
            checked.append((folder.name, label(result_folder)))
    assert len([c for c in checked if c[0] == "visuomotor-at"]) >= 3, checked  # its baseline's lite results
