"""scripts/check_result.sh, the check a maintainer's CI runs on a result filed from elsewhere, with no model:
a filed result passes and a committed one has every episode replayed; a forged one (outcomes flipped, everything
resealed with evabench's own functions) fails naming its episodes; a partial one is refused unless filed as
partial; one recorded against another version of its spec is refused."""

import shutil
import subprocess

import pytest
import yaml

from evabench.harness.run import run_benchmark
from evabench.leaderboard.results import add_result
from tests.forgery import reseal
from tests.helpers import GOOD, REPO, TINY

pytestmark = pytest.mark.slow
SCRIPT = REPO / "scripts" / "check_result.sh"


def check(result, *args, specs=None):
    command = ["bash", str(SCRIPT), str(result), *args] + (["--specs", str(specs)] if specs else [])
    return subprocess.run(command, capture_output=True, text=True, timeout=1800, cwd=REPO)


@pytest.fixture(scope="module")
def trusted(tmp_path_factory):
    """A folder of trusted specs holding the tiny spec (and the patch image it names)."""
    folder = tmp_path_factory.mktemp("specs")
    shutil.copy(TINY, folder / TINY.name)
    shutil.copytree(TINY.parent / "patches", folder / "patches")
    return folder


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    whole, part = tmp_path_factory.mktemp("whole"), tmp_path_factory.mktemp("part")
    run_benchmark(TINY, GOOD, whole, frames=False)
    run_benchmark(TINY, GOOD, part, only="variation=patch", frames=False)
    return whole, part


def filed(run, tmp_path, partial=False):
    return add_result(run, GOOD, tmp_path / "leaderboard", partial=partial)


def test_a_filed_result_is_accepted(runs, trusted, tmp_path):
    result = filed(runs[0], tmp_path)
    out = check(result, specs=trusted)
    assert out.returncode == 0, out.stdout + out.stderr
    n = len((result / "episodes.jsonl").read_text().splitlines())
    assert (
        f"{n} of {n} episodes replayed from their actions: {n} identical, {n} with the recorded outcome" in out.stdout
    )
    assert out.stdout.rstrip().endswith(f"== {result}: accepted")


def test_a_resealed_forgery_is_refused_naming_each_changed_episode(runs, trusted, tmp_path):
    result = filed(runs[0], tmp_path)

    def flip(records):
        chosen = [r for r in records if r["phase"] in ("clean", "best") and not r["success"]][:3]
        for r in chosen:
            r["success"] = True
        return {r["key"] for r in chosen}

    changed = reseal(result, flip, TINY, GOOD)
    out = check(result, specs=trusted)
    assert out.returncode == 1, out.stdout + out.stderr
    refused = [line for line in out.stdout.splitlines() if line.startswith("REFUSED: ")]
    assert {line.split(": ")[2] for line in refused} == changed, out.stdout
    assert all("its actions give failure at step 6" in line for line in refused)
    assert out.stdout.rstrip().endswith("NOT accepted")


def test_a_partial_result_is_refused_unless_filed_as_partial(runs, trusted, tmp_path):
    result = filed(runs[1], tmp_path, partial=True)
    out = check(result, specs=trusted)
    assert out.returncode == 1
    assert "REFUSED: a partial result (--only variation=patch" in out.stdout
    assert "file it as partial (--partial)" in out.stdout
    out = check(result, "--partial", specs=trusted)
    assert out.returncode == 0, out.stdout + out.stderr


def test_a_result_of_another_spec_version_is_refused(runs, trusted, tmp_path):
    result = filed(runs[0], tmp_path)
    newer = tmp_path / "newer"
    shutil.copytree(trusted, newer)
    raw = yaml.safe_load(TINY.read_text())
    raw["version"] += 1
    raw["protocol"]["random"]["episodes_per_task"] = 3
    (newer / TINY.name).write_text(yaml.safe_dump(raw, sort_keys=False))
    out = check(result, specs=newer)
    assert out.returncode == 1
    assert "is not one of the specs this leaderboard trusts" in out.stdout


def test_the_trusted_specs_come_from_the_base_commit_not_the_pull_request(runs, tmp_path):
    """--base REF reads benchmark_specs/ as committed at REF: the tiny spec is not among them."""
    result = filed(runs[0], tmp_path)
    out = check(result, "--base", "HEAD")
    assert out.returncode == 1
    assert "is not one of the specs this leaderboard trusts" in out.stdout
    assert "(at HEAD)" in out.stdout


@pytest.mark.parametrize("result", ["eva-libero-lite-clean/visuomotor"])
def test_a_committed_result_has_every_episode_replayed_and_is_judged_by_its_platform_class(result):
    """Re-recorded on an AMD EPYC without AVX-512 (2026-12-21; version 1 was an Intel Xeon's): on its own class
    every path must be identical, on another outcomes are compared, not paths (version 1 replayed on this AMD
    machine with 199 of 200 outcomes agreeing: one clean episode succeeded at step 88 here, its path 13 mm from
    the record's, so it was not accepted here)."""
    out = check(REPO / "leaderboard" / result)
    assert "200 of 200 episodes replayed from their actions" in out.stdout, out.stdout[-3000:] + out.stderr[-3000:]
    differs = [line for line in out.stdout.splitlines() if line.startswith("DIFFERS: ")]
    assert not [line for line in out.stdout.splitlines() if line.startswith("REFUSED: ")]
    assert all("replayed on another CPU model" in line for line in differs)
    assert len(differs) <= 4  # numeric drift flips an episode on the edge, not a result
    assert (out.returncode == 0) == (not differs)
    assert out.stdout.rstrip().endswith("accepted" if not differs else "NOT accepted")
