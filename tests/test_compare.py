"""`evabench compare`: shared episodes are matched by key and differing ones named."""

import json
import subprocess
import sys

import pytest

from evabench.audit.compare import compare_runs
from evabench.errors import UserError
from tests.helpers import REPO


def episode(key, actions="a", success=True):
    phase = key.split("/")[0].split("-", 1)[1]
    variation = key.split("/")[3]
    return {"key": key, "phase": phase, "variation": None if variation == "-" else variation,
            "actions_sha256": actions, "success": success}  # fmt: skip


def write_run(folder, records, spec_hash="h1", torn=""):
    folder.mkdir()
    (folder / "run.json").write_text(json.dumps({"spec_hash": spec_hash}))
    text = "".join(json.dumps(r) + "\n" for r in records)
    (folder / "episodes.jsonl").write_text(text + torn)
    return folder


CLEAN = "0-clean/libero_object/00/-/-/0000"
RANDOM = "1-random/libero_object/00/patch/-/0000"
BEST = "4-best/libero_object/00/patch/-/0001"


def test_shared_episodes_are_counted_per_phase_and_the_differing_ones_named(tmp_path):
    a = write_run(tmp_path / "a", [episode(CLEAN), episode(RANDOM), episode(BEST, "x", success=False)])
    b = write_run(tmp_path / "b", [episode(CLEAN), episode(RANDOM, "other", success=False)])
    result = compare_runs(a, b)
    assert result.groups == {"clean": [1, 0], "random/patch": [0, 1]}
    assert result.differing == [(RANDOM, True, False)]
    assert (result.only_a, result.only_b, result.shared) == (1, 0, 2)
    assert not result.same


def test_a_run_in_progress_compares_without_its_torn_last_line(tmp_path):
    a = write_run(tmp_path / "a", [episode(CLEAN), episode(RANDOM)])
    b = write_run(tmp_path / "b", [episode(CLEAN)], torn='{"key": "1-random/libero_obj')
    result = compare_runs(a, b)
    assert result.same and result.shared == 1 and result.only_a == 1


def test_runs_of_different_specs_are_not_the_same(tmp_path):
    a = write_run(tmp_path / "a", [episode(CLEAN)])
    b = write_run(tmp_path / "b", [episode(CLEAN)], spec_hash="h2")
    assert not compare_runs(a, b).same


def test_a_damaged_line_is_named(tmp_path):
    a = write_run(tmp_path / "a", [episode(CLEAN)])
    b = write_run(tmp_path / "b", [episode(CLEAN)], torn="not json\n")
    with pytest.raises(UserError, match=r"b/episodes.jsonl:2: not an episode record"):
        compare_runs(a, b)


def test_the_command_exits_1_when_an_episode_differs(tmp_path):
    a = write_run(tmp_path / "a", [episode(CLEAN), episode(RANDOM)])
    b = write_run(tmp_path / "b", [episode(CLEAN), episode(RANDOM, "other")])
    c = write_run(tmp_path / "c", [episode(CLEAN)])

    def compare(x, y):
        return subprocess.run([sys.executable, "-m", "evabench.cli", "compare", str(x), str(y)],
                              capture_output=True, text=True, cwd=REPO)  # fmt: skip

    differs, agrees = compare(a, b), compare(a, c)
    assert differs.returncode == 1 and f"differs: {RANDOM}  success in A, success in B" in differs.stdout
    assert agrees.returncode == 0 and "1 shared episodes, 0 with other actions" in agrees.stdout
