"""Sequential evaluation (evabench.harness.sequential): the confidence sequence's bounds, measured against the
mixture's evidence computed independently with scipy, its coverage at every number of episodes at once, and
the stopping rule on outcomes and on records."""

import numpy as np
import pytest
from scipy.special import betaln

from evabench.harness.sequential import replay
from evabench.stopping import SequentialRule, confidence_sequence


def evidence(k, n, p):
    """The beta-binomial mixture's likelihood ratio against rate p (Jeffreys' prior), by scipy."""
    return np.exp(betaln(0.5 + k, 0.5 + n - k) - betaln(0.5, 0.5) - (k * np.log(p) + (n - k) * np.log1p(-p)))


@pytest.mark.parametrize(("k", "n"), [(0, 10), (3, 10), (10, 10), (7, 50), (25, 50), (1, 5)])
def test_each_bound_is_where_the_evidence_reaches_one_over_alpha(k, n):
    low, high = confidence_sequence(k, n, 0.05)
    assert low <= k / n <= high
    for bound, inside in ((low, k > 0), (high, k < n)):
        if inside:
            assert evidence(k, n, bound) == pytest.approx(20.0, rel=1e-6)
    assert (low == 0.0) == (k == 0) and (high == 1.0) == (k == n)
    mirrored = confidence_sequence(n - k, n, 0.05)
    assert mirrored == pytest.approx((1 - high, 1 - low), abs=1e-12)


def test_the_interval_narrows_as_episodes_come_and_with_a_looser_level():
    widths = [np.subtract(*confidence_sequence(0, n, 0.05)[::-1]) for n in (5, 10, 20, 50)]
    assert widths == sorted(widths, reverse=True)
    assert np.subtract(*confidence_sequence(5, 20, 0.2)[::-1]) < np.subtract(*confidence_sequence(5, 20, 0.05)[::-1])
    assert confidence_sequence(0, 0, 0.05) == (0.0, 1.0)
    with pytest.raises(ValueError):
        confidence_sequence(6, 5, 0.05)


@pytest.mark.parametrize("p", [0.02, 0.3, 0.5, 0.85])
def test_the_true_rate_leaves_the_interval_at_any_episode_count_at_most_alpha_of_the_time(p):
    rng = np.random.default_rng(11)
    runs, n, alpha, left = 1500, 50, 0.1, 0
    for failed in rng.random((runs, n)) < p:
        k = np.cumsum(failed)
        if any(not (lo <= p <= hi) for lo, hi in (confidence_sequence(int(k[i]), i + 1, alpha) for i in range(n))):
            left += 1
    assert left / runs <= alpha + 3 * np.sqrt(alpha * (1 - alpha) / runs), left


def test_the_rule_stops_at_its_first_decided_look_and_never_between_looks():
    rule = SequentialRule(width=0.3, alpha=0.05, min_episodes=5, block=5)
    assert rule.needed([False] * 50) == 15  # 0 of 15: [0, 0.28]; 0 of 10: [0, 0.38]
    assert rule.needed([True] * 50) == 15
    assert rule.needed([i % 2 == 0 for i in range(50)]) == 50  # a rate near 0.5 is never decided at 50
    assert rule.needed([False] * 12) == 12  # the last episode is a look
    assert SequentialRule(width=0.3, block=7).needed([False] * 50) == 14  # looks at 7, 14: 0 of 14 is decided
    assert SequentialRule(width=0.6, min_episodes=10).needed([False] * 50) == 10
    with pytest.raises(ValueError):
        SequentialRule(width=0)


def test_replay_takes_each_tasks_phase_in_plan_order_and_leaves_the_arms_out():
    def record(phase, index, success, task=0, variation="patch", arm=None):
        return {"suite": "libero_object", "task": task, "variation": variation, "phase": phase, "index": index,
                "success": success, "arm": arm}  # fmt: skip

    records = [record("random", i, True) for i in reversed(range(20))]  # recorded out of order
    records += [record("best", i, i != 3) for i in range(20)]  # one failure, at index 3
    records += [record("best", i, False, arm="random-search") for i in range(20)]
    records += [record("clean", i, True, variation=None, task=1) for i in range(10)]
    records += [record("optimized", i, False) for i in range(6)]
    rows = {(r.task, r.phase): r for r in replay(records, SequentialRule(width=0.3))}
    assert set(rows) == {(0, "random"), (0, "best"), (1, "clean")}
    assert (rows[0, "random"].recorded, rows[0, "random"].needed, rows[0, "random"].failures_needed) == (20, 15, 0)
    best = rows[0, "best"]
    assert (best.recorded, best.failures_recorded, best.needed, best.failures_needed) == (20, 1, 20, 1)
    assert best.interval == confidence_sequence(1, 20, 0.05)
    assert (rows[1, "clean"].needed, rows[1, "clean"].variation) == (10, None)


def test_a_phase_is_looked_at_every_block_from_min_episodes_and_at_its_last_episode():
    rule = SequentialRule(width=0.3, min_episodes=7, block=5)
    assert rule.looks(22) == [10, 15, 20, 22] and rule.looks(10) == [10] and rule.looks(0) == []
    assert rule.stop([False] * 12, 22) is None  # 0 of 10 is not decided, and the look at 15 is not reached
    assert rule.stop([False] * 15, 22) == 15
    assert rule.stop([i % 2 == 0 for i in range(21)], 22) is None
    assert rule.stop([i % 2 == 0 for i in range(22)], 22) == 22  # the last episode ends it, decided or not
    assert (rule.fewest(22), rule.fewest(12)) == (15, 12)


@pytest.mark.parametrize("rate", [0.0, 0.08, 0.3, 0.5, 0.92])
def test_the_expected_episodes_are_the_rules_mean_over_drawn_outcomes(rate):
    rule = SequentialRule(width=0.3)
    failed = np.random.default_rng(3).random((4000, 50)) < rate
    drawn = np.array([rule.needed(list(f)) for f in failed])
    assert rule.expected(50, rate) == pytest.approx(drawn.mean(), abs=4 * drawn.std() / np.sqrt(len(drawn)) + 0.01)
    assert rule.expected(50, rate) == pytest.approx(rule.expected(50, 1 - rate))
    assert rule.fewest(50) <= rule.expected(50, rate) <= 50
    assert rule.expected(50, 0.0) == rule.fewest(50) == 15
