"""What a spec costs to run: the episodes and policy steps it plans, at most and at least, phase by phase;
what a result of it recorded; and the hours those steps take at a rate per step, measured from a result's own
records or given.

"At most" is every search running all its generations and every episode running to its step limit. "At least"
is every search stopped by early stopping at its earliest generation and every phase the spec's sequential rule
covers stopped at its earliest look (episodes still to their limit: a policy that succeeds ends its episodes
sooner, which only a result can say). Under a sequential rule a plan also says the episodes expected at a given
failure rate (the rule's exact mean, evabench.stopping.SequentialRule.expected): what a policy saves
depends on its tasks' rates, which the spec cannot know. The numbers come from the spec alone, so `evabench
plan` answers before anything runs; a result's records say what a policy actually took.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from evabench.spec import EarlyStopping, OptimizerSettings, Protocol, Spec, SuiteSettings


@dataclass
class Tally:
    """Episodes and the policy steps they take (a step is one action the policy chose, waits not counted)."""

    episodes: int = 0
    steps: int = 0
    seconds: float = 0.0
    """Wall-clock seconds (a result's, one worker's time; a plan's are worked out from a rate)."""

    def add(self, episodes: int, steps: int, seconds: float = 0.0) -> None:
        self.episodes += episodes
        self.steps += steps
        self.seconds += seconds


def label(phase: str, arm: str | None) -> str:
    """A row of the cost table: the phase, with the ablation arm it belongs to ('optimized@random')."""
    return f"{phase}@{arm}" if arm else phase


def earliest_generations(settings: OptimizerSettings, stopping: EarlyStopping) -> int:
    """The fewest generations a search can run: early stopping looks at two windows of generations, and
    never before its min_generations (evabench.search.PlateauStopper); a search with restarts begins that
    count again at each restart and stops only once it has none left."""
    if not stopping.enabled:
        return settings.generations
    return min(settings.generations, (settings.restarts + 1) * max(stopping.min_generations, 2 * stopping.window))


def search_episodes(protocol: Protocol) -> list[tuple[str, int, int]]:
    """(row, episodes at most, episodes at least) of one (task, variation): its random episodes, the spec's own
    search and what measures it, then each ablation arm's search. Mirrors the drivers of evabench.harness.run."""
    p = protocol
    n = p.evaluation_episodes
    rows: list[tuple[str, int, int]] = [("random", p.random_episodes, fewest(p, "random", p.random_episodes))]
    for arm, settings, stopping in p.searches():
        most, least = settings.generations, earliest_generations(settings, stopping)
        rows.append((label("optimized", arm), settings.population * most, settings.population * least))
        if arm is None and p.ablation_generations:
            reached = [g for g in p.ablation_generations if g <= most]
            surely = [g for g in p.ablation_generations if g <= least]
            rows.append(("ablation-generation", n * len(reached), n * len(surely)))
        if settings.has_distribution:  # random search and Optuna's samplers have none to sample Best from
            rows.append((label("best", arm), n, fewest(p, "best", n, arm)))
        if arm is None and p.ablation_scale_ratios:
            rows.append(("ablation-scale", n * len(p.ablation_scale_ratios), n * len(p.ablation_scale_ratios)))
        if p.ablation_top_k:
            rows.append((label("top", arm), n, n))
    return rows


def fewest(protocol: Protocol, phase: str, planned: int, arm: str | None = None) -> int:
    """The fewest of a task's `planned` episodes of `phase` that run: its earliest look where the spec's
    sequential rule covers it, else all."""
    rule = protocol.sequential
    return rule.rule.fewest(planned) if rule and rule.covers(phase, arm) else planned


@dataclass
class Plan:
    """The episodes and policy steps a spec (or the part of it a selection keeps) plans."""

    spec: Spec
    tasks: int = 0
    searches: int = 0
    """(task, variation) pairs searched."""
    most: dict[str, Tally] = field(default_factory=dict)
    least: dict[str, Tally] = field(default_factory=dict)
    sequential: Counter[int] = field(default_factory=Counter)
    """How many tasks' phases the spec's sequential rule may stop early, by their planned episodes."""

    @classmethod
    def of(cls, spec: Spec, searched: Iterable[tuple[SuiteSettings, int, list[str]]]) -> Plan:
        """The plan of `searched`: (suite, task, the variations searched on it), as evabench.harness.run plans them."""
        plan = cls(spec)
        p = spec.protocol
        rows = search_episodes(p)
        covered = [(row, n) for row, n in (("random", p.random_episodes), ("best", p.evaluation_episodes))
                   if p.sequential and p.sequential.covers(row) and n]  # fmt: skip
        for suite, _task, variations in searched:
            plan.tasks += 1
            inits = len(suite.init_states)
            plan._add("clean", inits, fewest(p, "clean", inits), suite.max_steps)
            if p.sequential and p.sequential.covers("clean"):
                plan.sequential[inits] += 1
            for _ in variations:
                plan.searches += 1
                for row, most, least in rows:
                    plan._add(row, most, least, suite.max_steps)
                plan.sequential.update(n for _, n in covered)
        return plan

    def sequential_episodes(self, rate: float | None = None) -> float:
        """Episodes of the phases the sequential rule covers: all planned (`rate` None), or expected when each of
        them fails with probability `rate` (the same on every task)."""
        if rate is None:
            return sum(n * count for n, count in self.sequential.items())
        rule = self.spec.protocol.sequential.rule
        return sum(count * rule.expected(n, rate) for n, count in self.sequential.items())

    def expected_episodes(self, rate: float) -> float:
        """Episodes expected, every search at its most, when each episode of a phase the sequential rule covers
        fails with probability `rate`."""
        return self.episodes - self.sequential_episodes() + self.sequential_episodes(rate)

    def _add(self, row: str, most: int, least: int, max_steps: int) -> None:
        self.most.setdefault(row, Tally()).add(most, most * max_steps)
        self.least.setdefault(row, Tally()).add(least, least * max_steps)

    @property
    def oracle(self) -> Tally | None:
        """The oracle's episodes and steps at most, where the spec checks feasibility inside its search
        (protocol.feasibility): one after every failed episode with a variation, each at most to its step limit,
        so at most one for each such episode the plan holds, and none where they all succeed. Its steps are
        simulator steps drawing nothing, not the policy's, so they are outside `steps`. None: no check."""
        if self.spec.protocol.feasibility is None:
            return None
        return total({row: t for row, t in self.most.items() if row != "clean"})

    @property
    def episodes(self) -> int:
        """Episodes at most."""
        return total(self.most).episodes

    @property
    def steps(self) -> int:
        """Policy steps at most."""
        return total(self.most).steps

    @property
    def fewest_episodes(self) -> int:
        return total(self.least).episodes


def total(rows: dict[str, Tally]) -> Tally:
    """The rows of a cost table added up."""
    out = Tally()
    for t in rows.values():
        out.add(t.episodes, t.steps, t.seconds)
    return out


def recorded(records: Iterable[dict[str, Any]]) -> dict[str, Tally]:
    """What a run's records took, by row of the cost table."""
    rows: dict[str, Tally] = {}
    for r in records:
        rows.setdefault(label(r["phase"], r.get("arm")), Tally()).add(1, r["steps"], r.get("wall_seconds") or 0.0)
    return rows


def recorded_oracle(records: Iterable[dict[str, Any]]) -> Tally:
    """The oracle's episodes, steps and seconds that a feasibility-checked run's records hold (an episode whose
    oracle did not run, a success's or one that never started, counts none)."""
    out = Tally()
    for r in records:
        oracle = r.get("oracle")
        if oracle is not None and r.get("oracle_seconds"):
            out.add(1, oracle["steps"], r["oracle_seconds"])
    return out


def seconds_per_step(rows: dict[str, Tally]) -> float | None:
    """A result's measured rate: its episodes' wall-clock time (scene resets, waits and drawing included) per
    policy step, one worker's time. None when it recorded no steps."""
    whole = total(rows)
    return whole.seconds / whole.steps if whole.steps else None


def hours(steps: int, rate: float, workers: int = 1) -> float:
    """Wall-clock hours for `steps` policy steps at `rate` seconds each, shared by `workers` equal workers."""
    return steps * rate / 3600 / workers
