"""Replay: every recorded episode's actions stepped again with no policy and no rendering give its record; a
result resealed with evabench's own functions after outcomes were flipped or actions edited is caught, each
changed episode named."""

import subprocess
import sys

import numpy as np
import pytest

from evabench.audit.replay import recorded_actions, replay_records
from evabench.audit.verify import flip_statement, verify_run
from evabench.harness import records as rec
from evabench.harness.run import run_benchmark
from tests.forgery import reseal
from tests.helpers import GOOD, REPO, TINY

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """The tiny spec's whole protocol (rotation, with its settling, and patch) by the state-only toy policy."""
    out = tmp_path_factory.mktemp("replayed")
    run_benchmark(TINY, GOOD, out)
    return out


def records_of(run):
    return list(rec.read_records(run / "episodes.jsonl"))


def test_every_record_keeps_its_exact_actions_and_a_digest_per_step(finished):
    records = records_of(finished)
    assert {r["phase"] for r in records} >= {"clean", "random", "optimized", "best"}
    for r in records:
        actions = np.array(r["actions"], dtype=np.float64).reshape(-1, 7)
        assert len(actions) == r["steps"] and rec.actions_sha256(actions) == r["actions_sha256"]  # lossless
        assert recorded_actions(r)[1] is None  # read as written
        assert len(r["states"]) == r["steps"] + 1 and len(set(r["states"])) > 1
        assert len(r["observations"]) == r["steps"]  # the toy acts every step, one action at a time


def test_replaying_every_episode_gives_each_record_bit_for_bit(finished):
    records = records_of(finished)
    rows = replay_records(TINY, records, workers=2)
    assert [row.key for row in rows] == [r["key"] for r in records]
    assert all(row.identical for row in rows), [row for row in rows if not row.identical]
    rotated = [r for r in records if r["variation"] == "rotation"]
    assert rotated and all(r["applied"] for r in rotated)  # the settled pose is compared too


def test_verify_replay_is_verified_and_says_what_it_compared(finished):
    out = subprocess.run(
        [sys.executable, "-m", "evabench.cli", "verify", str(finished), "--replay", "--sample", "0",
         "--workers", "1"],
        capture_output=True, text=True, timeout=900, cwd=REPO,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    n = len(records_of(finished))
    assert f"{n} of {n} episodes replayed from their actions" in out.stdout
    assert out.stdout.rstrip().endswith(f"verified: {n} episodes replayed from their actions, every one identical")


def test_flipped_outcomes_resealed_are_named_by_replay(copy):
    def flip(records):  # in phases no later search step depends on, so that the forger need not re-run any
        failed = [r for r in records if not r["success"] and r["phase"] in ("clean", "random", "best")]
        chosen = [failed[0], failed[3], failed[-1]]
        for r in chosen:
            r["success"] = True
        return {r["key"] for r in chosen}

    changed = reseal(copy, flip, TINY, GOOD)
    report = verify_run(copy, 0, replay=True, workers=1)
    assert not report.ok
    named = {p.split(": ")[1] for p in report.problems}
    assert named == changed, report.problems
    assert all("its actions give failure at step 6" in p for p in report.problems)
    assert report.flips["replayed"] == [(True, False)] * 3  # each recorded a success that its actions do not give
    assert flip_statement(report.flips["replayed"], "replayed").startswith(
        "3 outcomes replayed differ from the record: 0 recorded failures succeed now, 3 recorded successes fail now"
    )


@pytest.mark.parametrize(
    "up, down, p, verdict",
    [(1, 0, 1.0, "consistent with"), (2, 2, 1.0, "consistent with"), (5, 0, 0.0625, "consistent with"),
     (6, 0, 0.03125, "not consistent with"), (0, 7, 0.015625, "not consistent with"), (9, 3, 0.146, "consistent with")],
)  # fmt: skip
def test_outcome_flips_are_counted_each_way_with_the_exact_sign_test(up, down, p, verdict):
    """p = P(a split at least as uneven | each flip either way at 1/2), summed from the binomial here: 9 to 3 is
    2 * (1 + 12 + 66 + 220) / 4096 = 0.146."""
    flips = [(False, True)] * up + [(True, False)] * down
    line = flip_statement(flips, "re-run")
    assert f": {up} recorded failure" in line and f", {down} recorded success" in line
    assert f"has probability {p:.3g} where each flip" in line
    assert line.endswith(f": {verdict} numeric noise at the 5% level")
    assert flip_statement([], "re-run") is None


def test_edited_actions_resealed_are_named_by_replay(copy):
    def nudge(records):
        final = [r for r in records if r["phase"] in ("random", "best", "ablation-scale")]
        chosen = [final[0], final[4], final[-1]]
        for r in chosen:
            r["actions"][2][0] += 0.25  # one coordinate of one step
        return {r["key"] for r in chosen}

    changed = reseal(copy, nudge, TINY, GOOD)
    report = verify_run(copy, 0, replay=True, workers=1)
    assert not report.ok
    assert {p.split(": ")[1] for p in report.problems} == changed, report.problems
    assert all("its recorded states do not follow from its actions from step 3" in p for p in report.problems)
