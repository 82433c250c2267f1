"""Before and after: a fine-tuned policy's result beside the result of the policy it was trained from.

A submission that names a `baseline` (another submission) and has a result on a spec the baseline has a result
on too, with the same spec hash, gets the comparison of the Eva-VLA paper's figure: per variation, the Clean,
Random and Best failure rates of both, with 95% Wilson intervals, from the same aggregate code as the main
table (pooled over the spec's suites, as its Avg. column; errored episodes count as failures). Every clean and
random episode's init state and parameters follow from the spec's seed and the episode's key, so those of two
policies on one spec are the same episodes, and are also compared pair by pair: the discordant pairs and the
exact McNemar test. Best episodes come from each policy's own search, so they are compared by rate only.
A baseline that cannot be compared (unknown, on another spec or spec hash, left out, a partial run) gives no
comparison and a note for the build report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from evabench.leaderboard import aggregate as agg
from evabench.leaderboard.results import Rejected, Result

PAIRED_PHASES = (agg.CLEAN, "random")
"""The phases whose episodes two policies share (same key, init state, parameters and seed)."""
SAME_EPISODE = ("suite", "task", "init", "variation", "phase", "seed", "params")
"""What two records with one key must agree on to be the same episode."""


@dataclass(frozen=True)
class Pairs:
    """The shared episodes of one row, by outcome in the baseline's run and in the fine-tuned one's."""

    pairs: int
    improved: int
    """Pairs where the baseline failed and the fine-tuned policy succeeded."""
    regressed: int
    """Pairs where the baseline succeeded and the fine-tuned policy failed."""

    @property
    def p_value(self) -> float:
        return mcnemar_exact(self.improved, self.regressed)


@dataclass(frozen=True)
class Row:
    """One row of the comparison: a condition (clean or a variation) and a phase, before and after."""

    condition: str
    phase: str
    """'clean', 'random' or 'best'."""
    before: agg.Cell | None
    after: agg.Cell | None
    before_errors: int
    after_errors: int
    pairs: Pairs | None
    """None for the Best phase, whose episodes are not shared."""

    @property
    def change(self) -> float | None:
        """After minus before (fraction)."""
        if self.before is None or self.after is None:
            return None
        return self.after.rate - self.before.rate


@dataclass(frozen=True)
class Comparison:
    """A fine-tuned result beside its baseline's on the same spec."""

    base: Result
    tuned: Result
    rows: tuple[Row, ...]
    unpaired: int
    """Clean and random episodes of either run without the same episode in the other (none for two whole runs)."""

    @property
    def errors(self) -> tuple[int, int]:
        """Errored episodes counted in the rows, before and after."""
        return sum(r.before_errors for r in self.rows), sum(r.after_errors for r in self.rows)

    def variations(self) -> list[tuple[str, list[Row]]]:
        """Per variation, its Clean, Random and Best rows (the clean row in each), as the figure groups them;
        for a spec of clean scenes only, the clean row alone."""
        clean = [r for r in self.rows if r.condition == agg.CLEAN]
        order = list(dict.fromkeys(r.condition for r in self.rows if r.condition != agg.CLEAN))
        if not order:
            return [(agg.CLEAN, clean)]
        return [(c, clean + [r for r in self.rows if r.condition == c]) for c in order]


def mcnemar_exact(improved: int, regressed: int) -> float:
    """The exact two-sided McNemar p-value: a binomial test of the discordant pairs against p = 1/2."""
    n = improved + regressed
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(improved, regressed) + 1))
    return min(1.0, 2 * tail / 2**n)


def text(c: Comparison) -> str:
    """The comparison as plain text, the site's table row for row (as `evabench leaderboard` prints it): each rate
    with its 95% Wilson interval and counts, the change in points, and for shared episodes the pairs, the
    discordant ones and the exact McNemar p."""
    from evabench.leaderboard import pages

    def rate(cell: agg.Cell | None, errors: int) -> str:
        if cell is None:
            return "—"
        errored = f", {errors} errored" if errors else ""
        return f"{pages.pct(cell.rate)}% [{pages.interval(cell)}] ({cell.failures}/{cell.episodes}{errored})"

    header = ["condition", "phase", "before", "after", "change", "pairs", "improved", "regressed", "McNemar p"]
    body = []
    for r in c.rows:
        paired = ["not paired", "", "", ""]
        if r.pairs is not None:
            paired = [str(r.pairs.pairs), str(r.pairs.improved), str(r.pairs.regressed), pages.p_value(r.pairs.p_value)]
        body.append([r.condition, r.phase, rate(r.before, r.before_errors), rate(r.after, r.after_errors),
                     pages.signed(r.change), *paired])  # fmt: skip
    widths = [max(len(row[i]) for row in [header, *body]) for i in range(len(header))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip() for row in [header, *body]]
    spec = c.tuned.spec
    title = (
        f"before and after: {c.tuned.name} against its baseline {c.base.name} on {spec.name} v{spec.version} "
        f"({spec.hash[:12]}); failure rates pooled over suites, improved = the baseline failed and this did not"
    )
    return "\n".join([title, *lines]) + "\n"  # fmt: skip


def comparisons(results: list[Result], rejected: list[Rejected]) -> tuple[dict[str, Comparison], list[str]]:
    """Each fine-tuned result's comparison, by its key, and a note for every baseline that gives none.

    `results` are the accepted results, `rejected` those left out (a baseline left out is named as such).
    """
    found: dict[str, Comparison] = {}
    notes = []
    for tuned in sorted(results, key=lambda r: r.key):
        name = tuned.submission.baseline
        if name is None:
            continue
        base, note = find_baseline(tuned, name, results, rejected)
        if base is None:
            notes.append(f"{tuned.key}: no before-and-after comparison: baseline '{name}' {note}")
            continue
        try:
            found[tuned.key] = compare(base, tuned)
        except Exception as exc:  # a comparison that cannot be made must not take the site down
            notes.append(f"{tuned.key}: no before-and-after comparison with '{name}': {type(exc).__name__}: {exc}")
    return found, notes


def find_baseline(
    tuned: Result, name: str, results: list[Result], rejected: list[Rejected]
) -> tuple[Result | None, str]:
    """The baseline's result on the same spec (same hash) as `tuned`, or None and why there is none."""
    spec = tuned.spec
    same_name = [r for r in results if r.name == name]
    base = next((r for r in same_name if r.spec.hash == spec.hash), None)
    if base is not None:
        if base.partial or tuned.partial:
            which = " and ".join(what for what, r in (("the baseline's", base), ("this", tuned)) if r.partial)
            return None, f"is on this spec, but {which} result is partial: only whole runs are compared"
        return base, ""
    if any(r.name == f"{spec.name}/{name}" for r in rejected):
        return None, f"has a result on {spec.name}, but it was left out of the site (see its reasons)"
    other = next((r for r in same_name if r.spec.name == spec.name), None)
    if other is not None:
        return None, (
            f"ran {spec.name} v{other.spec.version} (hash {other.spec.hash[:12]}), not this result's "
            f"v{spec.version} (hash {spec.hash[:12]}): not the same episodes"
        )
    if same_name:
        elsewhere = ", ".join(sorted({r.spec.name for r in same_name}))
        return None, f"has no result on {spec.name} (only on {elsewhere})"
    return None, "is not the name of any submission with a result here (check the name)"


def compare(base: Result, tuned: Result) -> Comparison:
    """The rows of `tuned` against `base`, two results of one spec (same hash)."""
    if base.spec.hash != tuned.spec.hash:
        raise ValueError(f"{base.key} and {tuned.key} ran specs of different hashes")
    before = _rates(base.records, agg.weighed(base.spec))
    after = _rates(tuned.records, agg.weighed(tuned.spec))
    pairs, unpaired = _pairs(base.records, tuned.records)
    rows = []
    for condition, _ in agg.CONDITIONS:
        if condition != agg.CLEAN and condition not in tuned.spec.variations:
            continue
        phases = [agg.CLEAN] if condition == agg.CLEAN else [p for p, _ in agg.PHASES]
        for phase in phases:
            key = (condition, phase)
            if key not in before and key not in after:
                continue
            b, a = before.get(key, (None, 0)), after.get(key, (None, 0))
            paired = pairs.get(key, Pairs(0, 0, 0)) if phase in PAIRED_PHASES else None
            rows.append(Row(condition, phase, b[0], a[0], b[1], a[1], paired))
    return Comparison(base, tuned, tuple(rows), unpaired)


def _rates(records: list[dict[str, Any]], equal: frozenset[str]) -> dict[tuple[str, str], tuple[agg.Cell, int]]:
    """Per (condition, phase): the failure rate over suites, as the main table's Avg. column (pooled, or with
    tasks weighing equally in a phase of `equal`), and the errored episodes it counts."""
    frame = agg.own_search(agg.episodes_frame(records))
    out = {}
    for row in agg.failure_rates(frame, ["condition", "phase"], equal).itertuples(index=False):
        cell = agg.Cell(float(row.failure_rate), int(row.failures), int(row.episodes),
                        (float(row.ci_low), float(row.ci_high)))  # fmt: skip
        out[(row.condition, row.phase)] = (cell, int(row.errors))
    return out


def _shared(records: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The records of the spec's own clean and random episodes, by key (an ablation arm's are not counted)."""
    return {r["key"]: r for r in records if r["phase"] in PAIRED_PHASES and r.get("arm") is None}


def _pairs(base: list[dict[str, Any]], tuned: list[dict[str, Any]]) -> tuple[dict[tuple[str, str], Pairs], int]:
    """Per (condition, phase), the pairs of the same episode in both runs; and the episodes left unpaired."""
    first, second = _shared(base), _shared(tuned)
    counts: dict[tuple[str, str], list[int]] = {}
    paired = 0
    for key in sorted(first.keys() & second.keys()):
        x, y = first[key], second[key]
        if any(x[f] != y[f] for f in SAME_EPISODE):
            continue
        paired += 1
        entry = counts.setdefault((x["variation"] or agg.CLEAN, x["phase"]), [0, 0, 0])
        entry[0] += 1
        entry[1] += not x["success"] and y["success"]
        entry[2] += x["success"] and not y["success"]
    unpaired = len(first) + len(second) - 2 * paired
    return {k: Pairs(*v) for k, v in counts.items()}, unpaired
