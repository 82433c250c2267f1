"""Sequential evaluation: when a task's Random or evaluation episodes may stop, its failure rate decided.

A phase's episodes of one task are looked at in their plan order. After each block of them, the failure
rate's anytime-valid confidence interval is computed from the episodes so far; once it is no wider than
the rule's `width` (and `min_episodes` have run), the rest of the task's episodes in that phase are not
needed. The interval is a confidence sequence: the beta-binomial mixture of Robbins (1970), as in Howard
et al., "Time-uniform, nonparametric, nonasymptotic confidence sequences" (Annals of Statistics, 2021).
Under any true rate p, the chance that p ever leaves it, at any number of episodes, is at most `alpha`
(Ville's inequality), so stopping on it, whenever, keeps that coverage, where a fixed-n interval looked
at after every block would not.

The decision depends on the outcomes alone, in plan order, so it is replayable: `replay` applies a rule
to a run's recorded episodes and says how many each task's phase would have needed.
"""

from __future__ import annotations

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

    def needed(self, failed: Sequence[bool]) -> int:
        """How many of these outcomes (in plan order) the phase needs: the first look at which it is decided,
        else all of them."""
        failures = 0
        for n, outcome in enumerate(failed, start=1):
            failures += bool(outcome)
            if n >= self.min_episodes and (n % self.block == 0 or n == len(failed)):
                low, high = confidence_sequence(failures, n, self.alpha)
                if high - low <= self.width:
                    return n
        return len(failed)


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


def replay(records: Iterable[dict[str, Any]], rule: SequentialRule) -> list[Replayed]:
    """The rule on a run's recorded Random and Best episodes, task by task (the spec's own search only: the
    ablation arms' phases are left out). Errored episodes count as failures, as the summary counts them."""
    groups: dict[tuple[str, int, str | None, str], list[tuple[int, bool]]] = defaultdict(list)
    for r in records:
        if r.get("phase") in SEQUENTIAL_PHASES and not r.get("arm"):
            key = (r["suite"], r["task"], r.get("variation"), r["phase"])
            groups[key].append((int(r["index"]), not r.get("success", False)))
    out = []
    for (suite, task, variation, phase), episodes in sorted(groups.items(), key=lambda kv: str(kv[0])):
        failed = [f for _, f in sorted(episodes)]
        n = rule.needed(failed)
        k = sum(failed[:n])
        out.append(Replayed(suite, task, variation, phase, len(failed), n, sum(failed), k,
                            confidence_sequence(k, n, rule.alpha)))  # fmt: skip
    return out
