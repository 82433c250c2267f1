"""Sequential evaluation: when a task's clean, Random or Best episodes may stop, its failure rate decided.

A phase's episodes of one task are looked at in their plan order. After each block of them, the failure
rate's anytime-valid confidence interval is computed from the episodes so far; once it is no wider than
the rule's `width` (and `min_episodes` have run), the rest of the task's episodes in that phase are not
needed. A spec turns it on with `protocol.sequential` (evabench.spec.SequentialSettings); the drivers of
evabench.harness.run then issue such a phase up to one look at a time.

The interval is a confidence sequence: the beta-binomial mixture of Robbins (1970), as in Howard et al.,
"Time-uniform, nonparametric, nonasymptotic confidence sequences" (Annals of Statistics, 2021). Under any
true rate p, the chance that p ever leaves it, at any number of episodes, is at most `alpha` (Ville's
inequality), so stopping on it, whenever, keeps that coverage, where a fixed-n interval looked at after
every block would not.

The decision depends on the outcomes alone, in plan order, so it is replayable: `replay` applies a rule
to a run's recorded episodes and says how many each task's phase would have needed, and `misrecorded` says
where a run's recorded episodes are not the ones its rule asked for. An errored episode counts as a failure, as
the summary counts it.
"""

from __future__ import annotations

import functools
import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

#: The phases whose episodes measure one rate each (a task's clean scenes, or one configuration distribution).
SEQUENTIAL_PHASES = ("clean", "random", "best")

#: The mixture's prior on the failure rate: Jeffreys', Beta(1/2, 1/2).
PRIOR = (0.5, 0.5)


def _log_beta(a: float, b: float) -> float:
    return math.lgamma(a) + math.lgamma(b) - math.lgamma(a + b)


def _log_evidence(failures: int, n: int, p: float) -> float:
    """log of the mixture's likelihood ratio against the rate p, after `failures` of `n`."""
    a, b = PRIOR
    mixture = _log_beta(a + failures, b + n - failures) - _log_beta(a, b)
    at_p = (failures * math.log(p) if failures else 0.0) + ((n - failures) * math.log1p(-p) if n > failures else 0.0)
    return mixture - at_p


def confidence_sequence(failures: int, n: int, alpha: float) -> tuple[float, float]:
    """The rates not rejected at level `alpha` after `failures` of `n` episodes: an interval around failures/n."""
    if not 0 <= failures <= n:
        raise ValueError(f"failures must be within 0..{n}, got {failures}")
    if n == 0:
        return 0.0, 1.0
    threshold = math.log(1.0 / alpha)
    centre = failures / n

    def rejected(p: float) -> bool:
        return _log_evidence(failures, n, p) >= threshold

    def edge(inside: float, outside: float) -> float:
        for _ in range(60):  # bisection to ~1e-18: the evidence is convex in p, so one crossing per side
            mid = (inside + outside) / 2
            if rejected(mid):
                outside = mid
            else:
                inside = mid
        return inside

    low = 0.0 if failures == 0 else edge(centre, 0.0)
    high = 1.0 if failures == n else edge(centre, 1.0)
    return low, high


@functools.lru_cache(maxsize=65536)
def _width(failures: int, n: int, alpha: float) -> float:
    low, high = confidence_sequence(failures, n, alpha)
    return high - low


@dataclass(frozen=True)
class SequentialRule:
    """Stop a task's phase once its failure rate's anytime-valid interval is no wider than `width`."""

    width: float = 0.3
    """Widest interval (high - low) a stopped phase may report."""
    alpha: float = 0.05
    """1 - the interval's coverage, over every number of episodes at once."""
    min_episodes: int = 5
    block: int = 5
    """Episodes run between two looks (a worker pool runs a block at once)."""

    def __post_init__(self) -> None:
        if not 0 < self.width <= 1 or not 0 < self.alpha < 1 or self.min_episodes < 1 or self.block < 1:
            raise ValueError("width must be in (0, 1], alpha in (0, 1), min_episodes and block at least 1")

    def looks(self, planned: int) -> list[int]:
        """The episode counts at which a phase of `planned` episodes is looked at: every `block`-th from
        `min_episodes` on, and its last (where it ends in any case)."""
        out = [n for n in range(self.block, planned, self.block) if n >= self.min_episodes]
        return [*out, planned] if planned else []

    def decided(self, failures: int, n: int) -> bool:
        """Whether `failures` of `n` episodes leave an interval no wider than `width` (at a look: see `looks`)."""
        return n >= self.min_episodes and _width(failures, n, self.alpha) <= self.width

    def stop(self, failed: Sequence[bool], planned: int) -> int | None:
        """Where a phase of `planned` episodes whose first outcomes (in plan order) are `failed` ends: its first
        decided look, else its last episode; None while these outcomes reach no such look."""
        for n in self.looks(planned):
            if n > len(failed):
                return None
            if n == planned or self.decided(sum(map(bool, failed[:n])), n):
                return n
        return None

    def needed(self, failed: Sequence[bool]) -> int:
        """How many of these outcomes (in plan order) the phase needs: the first look at which it is decided,
        else all of them."""
        return self.stop(failed, len(failed)) or 0

    def fewest(self, planned: int) -> int:
        """The fewest episodes a phase of `planned` can stop at: its first look at which some outcomes are
        decided (no failure, or nothing but failures, give the narrowest interval), else all of them."""
        return next((n for n in self.looks(planned) if self.decided(0, n) or self.decided(n, n)), planned)

    def expected(self, planned: int, rate: float) -> float:
        """The mean episodes a phase of `planned` runs when each fails with probability `rate` (exact: the
        distribution of the failures so far is carried from look to look, the decided part taken off)."""
        if not 0 <= rate <= 1:
            raise ValueError(f"rate must be within 0..1, got {rate}")
        still = [1.0]  # probability of k failures so far, on the paths not yet stopped
        mean, done = 0.0, 0
        for n in self.looks(planned):
            for _ in range(n - done):
                still = [(still[k] if k < len(still) else 0.0) * (1 - rate)
                         + (still[k - 1] * rate if k else 0.0) for k in range(len(still) + 1)]  # fmt: skip
            done = n
            stopped = [k for k, p in enumerate(still) if p and (n == planned or self.decided(k, n))]
            mean += n * sum(still[k] for k in stopped)
            for k in stopped:
                still[k] = 0.0
        return mean


@dataclass(frozen=True)
class Replayed:
    """A rule applied to one task's recorded phase."""

    suite: str
    task: int
    variation: str | None
    phase: str
    recorded: int
    needed: int
    failures_recorded: int
    failures_needed: int
    interval: tuple[float, float]


Phase = tuple[str, int, str | None, str]
"""One task's phase: (suite, task, variation or None, phase)."""


def by_phase(
    records: Iterable[dict[str, Any]], phases: Iterable[str] = SEQUENTIAL_PHASES
) -> dict[Phase, dict[int, bool]]:
    """The recorded episodes of these phases, task by task, as index -> failed, the spec's own only (an
    ablation arm's are left out). An errored episode failed, as the summary counts it."""
    phases = set(phases)
    groups: dict[Phase, dict[int, bool]] = defaultdict(dict)
    for r in records:
        if r.get("phase") in phases and not r.get("arm"):
            groups[(r["suite"], r["task"], r.get("variation"), r["phase"])][int(r["index"])] = not r.get("success")
    return groups


def planned(spec, suite: str, phase: str) -> int:
    """The episodes a spec plans for one task's `phase` in `suite` (evabench.harness.run's drivers)."""
    if phase == "clean":
        return len(spec.suite(suite).init_states)
    return {"random": spec.protocol.random_episodes, "best": spec.protocol.evaluation_episodes}[phase]


@dataclass(frozen=True)
class Decision:
    """What one task's phase of a run ran under the rule, from its records (the summary's `sequential`)."""

    suite: str
    task: int
    variation: str | None
    phase: str
    planned: int
    episodes: int
    failures: int
    interval: tuple[float, float]
    """The confidence sequence at the rule's alpha, after the episodes that ran."""
    stopped: str
    """'decided' (the interval reached the rule's width; any episodes left were not run) or 'budget' (every
    planned episode ran, and it did not)."""

    def as_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "interval": list(self.interval)}


def _plan_order(phase: Phase) -> tuple:
    suite, task, variation, name = phase
    return suite, task, variation or "", SEQUENTIAL_PHASES.index(name)


def decisions(records: Iterable[dict[str, Any]], spec, rule: SequentialRule, phases: Iterable[str]) -> list[Decision]:
    """The rule's decision on every task's phase of these `phases` that a run of `spec` recorded, task by task."""
    out = []
    groups = sorted(by_phase(records, phases).items(), key=lambda kv: _plan_order(kv[0]))
    for (suite, task, variation, phase), failed in groups:
        n, k = len(failed), sum(failed.values())
        out.append(Decision(suite, task, variation, phase, planned(spec, suite, phase), n, k,
                            confidence_sequence(k, n, rule.alpha),
                            "decided" if rule.decided(k, n) else "budget"))  # fmt: skip
    return out


def misrecorded(failed: dict[int, bool], rule: SequentialRule, planned: int) -> str | None:
    """What is wrong with one task's recorded phase (index -> failed) under the rule: an episode it needed is
    missing, or episodes past where it stops are held; None where they are exactly the ones it asks for."""
    ran: list[bool] = []
    for n in rule.looks(planned):
        missing = [i for i in range(len(ran), n) if i not in failed]
        if missing:
            return (f"lacks episode {missing[0]} of the {planned} planned, which the sequential rule needed (it had "
                    f"not stopped after the {len(ran)} before it)")  # fmt: skip
        ran += [failed[i] for i in range(len(ran), n)]
        if n == planned or rule.decided(sum(ran), n):
            past = sorted(i for i in failed if i >= n)
            if not past:
                return None
            low, high = confidence_sequence(sum(ran), n, rule.alpha)
            return (
                f"holds {len(past)} episode(s) past the sequential rule's stop after {n} of {planned} ({sum(ran)} "
                f"failed: [{low:.3f}, {high:.3f}] is at most {rule.width:g} wide), from index {past[0]}"
            )
    return f"holds {len(failed)} episode(s) where none is planned" if failed else None


def replay(records: Iterable[dict[str, Any]], rule: SequentialRule) -> list[Replayed]:
    """The rule on a run's recorded clean, Random and Best episodes, task by task (the spec's own search only:
    the ablation arms' phases are left out). Errored episodes count as failures, as the summary counts them."""
    out = []
    for (suite, task, variation, phase), episodes in sorted(by_phase(records).items(), key=lambda kv: str(kv[0])):
        failed = [f for _, f in sorted(episodes.items())]
        n = rule.needed(failed)
        k = sum(failed[:n])
        out.append(Replayed(suite, task, variation, phase, len(failed), n, sum(failed), k,
                            confidence_sequence(k, n, rule.alpha)))  # fmt: skip
    return out
