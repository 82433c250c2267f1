"""Anytime-valid stopping for a failure rate: its confidence sequence, and the rule that stops a task's phase
once that interval is narrow enough.

The interval is a confidence sequence: the beta-binomial mixture of Robbins (1970), as in Howard et al.,
"Time-uniform, nonparametric, nonasymptotic confidence sequences" (Annals of Statistics, 2021). Under any
true rate p, the chance that p ever leaves it, at any number of episodes, is at most `alpha` (Ville's
inequality), so stopping on it, whenever, keeps that coverage, where a fixed-n interval looked at after
every block would not. Pure arithmetic on counts: specs (evabench.spec.SequentialSettings) build the rule,
and evabench.harness.sequential applies it to episodes and records.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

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
