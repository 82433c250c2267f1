"""Sequential evaluation: when a task's clean, Random or Best episodes may stop, its failure rate decided.

A phase's episodes of one task are looked at in their plan order. After each block of them, the failure
rate's anytime-valid confidence interval is computed from the episodes so far; once it is no wider than
the rule's `width` (and `min_episodes` have run), the rest of the task's episodes in that phase are not
needed. A spec turns it on with `protocol.sequential` (evabench.spec.SequentialSettings); the drivers of
evabench.harness.run then issue such a phase up to one look at a time.

The interval and the rule are evabench.stopping's (pure arithmetic on counts); this module applies them to a
run's episodes.

The decision depends on the outcomes alone, in plan order, so it is replayable: `replay` applies a rule
to a run's recorded episodes and says how many each task's phase would have needed, and `misrecorded` says
where a run's recorded episodes are not the ones its rule asked for. An errored episode counts as a failure, as
the summary counts it.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from evabench.stopping import SequentialRule, confidence_sequence

#: The phases whose episodes measure one rate each (a task's clean scenes, or one configuration distribution).
SEQUENTIAL_PHASES = ("clean", "random", "best")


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
