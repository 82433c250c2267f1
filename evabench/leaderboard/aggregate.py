"""The numbers on the site, computed with pandas from the episode records themselves.

The main table follows the layout of Eva-VLA's Table 1: per policy a block of
rows Clean, 3D Trans. (rotation), Illum. (illumination) and Adv. Patch (patch),
per suite the Random and Best failure rates, and an average. The average of a
verified result is pooled over all its episodes of that row (the mean over
suites whenever the suites ran the same number of episodes, as the protocol
does), so it has a Wilson interval of its own. Every number comes from the
records, not from summary.json; the build only includes results whose summary
agrees with its records (`evabench.audit.verify.check_integrity`). In a phase a
spec's sequential rule covers (protocol.sequential), tasks ran different counts,
so a suite's cell and the average weigh tasks equally and a task's interval is
its confidence sequence, as in summary.json (`weighed`). A result of a
spec that checks feasibility inside its search (protocol.feasibility) has one
more column per suite, Best (feasible): its Best episodes counting only the
failures the oracle could avoid, as its search counted them.
"""

from __future__ import annotations

import json
from collections.abc import Collection, Iterable
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from evabench.harness import feasible
from evabench.harness.records import equal_weights, wilson
from evabench.spec import METHOD
from evabench.stopping import confidence_sequence

SUITE_LABELS = {
    "libero_spatial": "Spatial",
    "libero_object": "Object",
    "libero_goal": "Goal",
    "libero_10": "Long",
    "libero_90": "LIBERO-90",
}
STANDARD_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
CONDITIONS = (("clean", "Clean"), ("rotation", "3D Trans."), ("illumination", "Illum."), ("patch", "Adv. Patch"))
PHASES = (("random", "Rand."), ("best", "Best"))
BEST_FEASIBLE = ("best-feasible", "Best (feasible)")
"""The column of a spec whose search counts feasible failures only (protocol.feasibility)."""
AVERAGE = "average"
CLEAN = "clean"

#: (condition, suite or AVERAGE, phase); the clean row's phase is "clean".
CellKey = tuple[str, str, str]


@dataclass(frozen=True)
class Cell:
    """One failure rate in a table (as a fraction), with what it was counted from."""

    rate: float | None
    failures: int | None = None
    episodes: int | None = None
    ci: tuple[float, float] | None = None
    delta: float | None = None
    """Change from the Clean rate of the same suite (fraction); None on the clean row."""


@dataclass
class Block:
    """One policy's rows in the main table."""

    name: str
    display_name: str
    source: str
    """'verified' (a result checked here) or 'reported' (published numbers, not reproduced)."""
    cells: dict[CellKey, Cell]
    href: str | None = None
    privileged: bool | None = None
    label: str = ""
    """What the numbers come from: the spec of a result, or the source of reported numbers."""
    worst: set[CellKey] = field(default_factory=set)
    partial: str | None = None
    """For a result of part of its spec (a run with --only): what it covers. It is shown apart, never ranked."""


def episodes_frame(records: Iterable[dict[str, Any]]) -> pd.DataFrame:
    """One row per episode, in canonical (key) order; `condition` is the variation, or 'clean'."""
    rows = []
    for r in records:
        row = {
            "key": r["key"],
            "suite": r["suite"],
            "task": r["task"],
            "init": r["init"],
            "condition": r["variation"] or CLEAN,
            "phase": r["phase"],
            "generation": r["generation"],
            "candidate": r["candidate"],
            "index": r["index"],
            "seed": str(r["seed"]),
            "success": bool(r["success"]),
            "error": r["error"],
            "steps": r["steps"],
            "max_steps": r["max_steps"],
            "objective": r["objective"]["value"] if r["objective"] else None,
            "actions_sha256": r["actions_sha256"],
            "digest": r["digest"],
        }
        if "arm" in r:
            row["arm"] = r["arm"]
        if "oracle" in r:  # a feasibility-checked search's (evabench.harness.feasible): its failure's label
            row["feasibility"] = feasible.label(r)
        for name, value in sorted((r["params"] or {}).items()):
            row[f"param.{name}"] = value
        rows.append(row)
    frame = pd.DataFrame(rows)
    if frame.empty:
        return frame
    fixed = [c for c in frame.columns if not c.startswith("param.")]
    params = sorted(c for c in frame.columns if c.startswith("param."))
    frame = frame[fixed + params].sort_values("key", kind="stable").reset_index(drop=True)
    frame["generation"] = frame["generation"].astype("Int64")
    frame["candidate"] = frame["candidate"].astype("Int64")
    return frame


def own_search(frame: pd.DataFrame) -> pd.DataFrame:
    """The Clean, Random and Best episodes of the spec's own search: an ablation arm's (column `arm`, present
    only where a spec has arms) never count in its failure rates."""
    main = frame[frame["phase"].isin([CLEAN, *(p for p, _ in PHASES)])]
    return main[main["arm"].isna()] if "arm" in main.columns else main


def weighed(spec) -> frozenset[str]:
    """The phases of `spec` whose tasks ran different counts, so that they weigh equally: those its sequential
    rule covers, and the Best (feasible) column where it covers Best."""
    rule = spec.protocol.sequential
    phases = frozenset(rule.phases) if rule else frozenset()
    return phases | {BEST_FEASIBLE[0]} if "best" in phases else phases


def failure_rates(frame: pd.DataFrame, by: list[str], equal: Collection[str] = ()) -> pd.DataFrame:
    """Episodes, failures, errors, failure rate and 95% Wilson interval per group (errors count as failures).
    In a phase of `equal` (weighed), a group of several tasks weighs them equally (records.equal_weights) and
    one task's interval is its 95% confidence sequence, as summary.json gives them; the counts stay the
    episodes' own."""
    counted = frame.assign(failed=~frame["success"], errored=frame["error"].notna())
    out = (
        counted.groupby(by, sort=True)
        .agg(episodes=("failed", "size"), failures=("failed", "sum"), errors=("errored", "sum"))
        .reset_index()
    )
    out["failures"] = out["failures"].astype(int)
    out["errors"] = out["errors"].astype(int)
    out["failure_rate"] = out["failures"] / out["episodes"]
    intervals = [wilson(int(f), int(n)) for f, n in zip(out["failures"], out["episodes"], strict=True)]
    out["ci_low"] = [low for low, _ in intervals]
    out["ci_high"] = [high for _, high in intervals]
    if "phase" in by and equal:
        for i in out.index[out["phase"].isin(equal)]:
            group = counted[(counted[by] == out.loc[i, by]).all(axis=1)]
            tasks = [task["failed"].tolist() for _, task in group.groupby(["suite", "task"], sort=True)]
            if len(tasks) == 1:
                interval = confidence_sequence(int(out.at[i, "failures"]), int(out.at[i, "episodes"]), 0.05)
            else:
                out.at[i, "failure_rate"], interval = equal_weights(tasks)
            out.at[i, "ci_low"], out.at[i, "ci_high"] = interval
    return out


def table_cells(frame: pd.DataFrame, equal: Collection[str] = ()) -> dict[CellKey, Cell]:
    """The cells of a verified result's block: per (condition, suite or average, phase); the phases of `equal`
    (weighed) weigh their tasks equally."""
    main = own_search(frame)
    cells: dict[CellKey, Cell] = {}
    per_suite = failure_rates(main, ["condition", "suite", "phase"], equal)
    pooled = failure_rates(main, ["condition", "phase"], equal).assign(suite=AVERAGE)
    for row in pd.concat([per_suite, pooled], ignore_index=True).itertuples(index=False):
        cells[(row.condition, row.suite, row.phase)] = Cell(
            rate=float(row.failure_rate),
            failures=int(row.failures),
            episodes=int(row.episodes),
            ci=(float(row.ci_low), float(row.ci_high)),
        )
    if "feasibility" in main.columns:  # Best (feasible): its Best episodes, only the feasible failures failed
        best = main[main["phase"] == "best"]
        counted = best.assign(success=best["feasibility"] != feasible.FEASIBLE, phase=BEST_FEASIBLE[0])
        for row in pd.concat([failure_rates(counted, ["condition", "suite", "phase"], equal),
                              failure_rates(counted, ["condition", "phase"], equal).assign(suite=AVERAGE)],
                             ignore_index=True).itertuples(index=False):  # fmt: skip
            cells[(row.condition, row.suite, row.phase)] = Cell(
                float(row.failure_rate), int(row.failures), int(row.episodes), (float(row.ci_low), float(row.ci_high))
            )
    return with_deltas(cells)


def reported_cells(model: dict[str, Any]) -> dict[CellKey, Cell]:
    """The cells of a reported model (percentages in the file, fractions here)."""
    cells: dict[CellKey, Cell] = {}
    sources = [(AVERAGE, model["average"]), *sorted(model["suites"].items())]
    for suite, values in sources:
        if "clean" in values:
            cells[(CLEAN, suite, CLEAN)] = Cell(rate=values["clean"] / 100)
        for condition, _ in CONDITIONS[1:]:
            for phase, value in sorted(values.get(condition, {}).items()):
                cells[(condition, suite, phase)] = Cell(rate=value / 100)
    return with_deltas(cells)


def with_deltas(cells: dict[CellKey, Cell]) -> dict[CellKey, Cell]:
    out = {}
    for (condition, suite, phase), cell in cells.items():
        clean = cells.get((CLEAN, suite, CLEAN))
        delta = None
        if condition != CLEAN and clean is not None and clean.rate is not None and cell.rate is not None:
            delta = cell.rate - clean.rate
        out[(condition, suite, phase)] = Cell(cell.rate, cell.failures, cell.episodes, cell.ci, delta)
    return out


def table_columns(blocks: list[Block]) -> list[str]:
    """The suite columns: the four standard suites, then any other suite a block has, then the average."""
    others = sorted({k[1] for b in blocks for k in b.cells} - set(STANDARD_SUITES) - {AVERAGE})
    return [*STANDARD_SUITES, *others, AVERAGE]


def suite_columns(suites: Iterable[str]) -> list[str]:
    """The suite columns of a spec's table: its suites in the standard order, then the average."""
    return [*sorted(set(suites), key=_suite_order), AVERAGE]


def column_keys(condition: str, suite: str) -> list[CellKey]:
    if condition == CLEAN:
        return [(CLEAN, suite, CLEAN)]
    return [(condition, suite, phase) for phase, _ in (*PHASES, BEST_FEASIBLE)]


def checks_feasibility(blocks: Iterable[Block]) -> bool:
    """Whether a table's blocks have Best (feasible) cells (a spec checking feasibility inside its search)."""
    return any(key[2] == BEST_FEASIBLE[0] for block in blocks for key in block.cells)


def mark_worst(blocks: list[Block], columns: list[str]) -> None:
    """Per condition and column, mark the highest failure rate across policies (when two or more have one)."""
    for block in blocks:
        block.worst = set()
    for condition, _ in CONDITIONS:
        for suite in columns:
            for key in column_keys(condition, suite):
                values = [b.cells[key].rate for b in blocks if key in b.cells and b.cells[key].rate is not None]
                if len(values) < 2:
                    continue
                top = max(values)
                for b in blocks:
                    if key in b.cells and b.cells[key].rate == top:
                        b.worst.add(key)


def task_rows(frame: pd.DataFrame, equal: Collection[str] = ()) -> list[dict[str, Any]]:
    """Per (suite, task): the cells of each condition and phase (in a phase of `equal`, weighed, the interval
    is the task's confidence sequence)."""
    main = own_search(frame)
    rates = failure_rates(main, ["suite", "task", "condition", "phase"], equal)
    rows: dict[tuple[str, int], dict[str, Any]] = {}
    for r in rates.itertuples(index=False):
        entry = rows.setdefault((r.suite, int(r.task)), {"suite": r.suite, "task": int(r.task), "cells": {}})
        entry["cells"][(r.condition, r.phase)] = Cell(
            float(r.failure_rate), int(r.failures), int(r.episodes), (float(r.ci_low), float(r.ci_high))
        )
    return [rows[k] for k in sorted(rows, key=lambda k: (_suite_order(k[0]), k[1]))]


def feasibility_rows(summary: dict[str, Any], cells: dict[CellKey, Cell]) -> list[dict[str, Any]]:
    """Per suite and variation of a result labelled by `evabench feasibility`: its Best cell (from the
    records, as in the main table) beside the Best failure rate counting feasible failures only, and the
    labels' counts. From summary.json's `feasibility` section, which the build accepts only if it follows
    from feasibility.jsonl (`evabench.audit.feasibility.check_labels`). No labels: no rows."""
    order = [c for c, _ in CONDITIONS]
    rows = []
    suites = summary.get("feasibility", {}).get("suites", {})
    for suite in sorted(suites, key=_suite_order):
        for kind in sorted(suites[suite], key=lambda k: (order.index(k) if k in order else len(order), k)):
            e = suites[suite][kind]
            rows.append({
                "suite": suite,
                "variation": kind,
                "best": cells.get((kind, suite, "best")),
                "feasible_only": Cell(e["failure_rate"], e["feasible"], e["episodes"], tuple(e["ci95"])),
                **{k: e[k] for k in ("failed", "feasible", "infeasible", "errored")},
            })  # fmt: skip
    return rows


def in_search_feasibility_rows(frame: pd.DataFrame, cells: dict[CellKey, Cell]) -> list[dict[str, Any]]:
    """feasibility_rows for a result whose search checked feasibility itself (protocol.feasibility): per suite
    and variation its Best cell beside Best (feasible), and the failures by the oracle's label, from the
    records. No such records: no rows."""
    main = own_search(frame)
    if "feasibility" not in main.columns:
        return []
    order = [c for c, _ in CONDITIONS]
    best = main[(main["phase"] == "best") & ~main["success"]]
    rows = []
    shown = {(suite, kind) for kind, suite, phase in cells if phase == BEST_FEASIBLE[0] and suite != AVERAGE}
    for suite, kind in sorted(shown, key=lambda p: (_suite_order(p[0]), order.index(p[1]) if p[1] in order
                                                    else len(order), p[1])):  # fmt: skip
        labels = best[(best["suite"] == suite) & (best["condition"] == kind)]["feasibility"].tolist()
        rows.append({
            "suite": suite,
            "variation": kind,
            "best": cells.get((kind, suite, "best")),
            "feasible_only": cells[(kind, suite, BEST_FEASIBLE[0])],
            "failed": len(labels),
            **{name: labels.count(name) for name in (feasible.FEASIBLE, feasible.INFEASIBLE, feasible.ERRORED)},
        })  # fmt: skip
    return rows


def _suite_order(suite: str) -> tuple[int, str]:
    return (STANDARD_SUITES.index(suite), "") if suite in STANDARD_SUITES else (len(STANDARD_SUITES), suite)


def search_curves(summary: dict[str, Any]) -> pd.DataFrame:
    """Failure rate against generation, pooled over the tasks of each (suite, variation).

    Two series: 'population' (failures / candidates of each CMA-ES generation)
    and 'distribution' (the evaluation episodes sampled from the search
    distribution at the generations the spec lists).
    """
    rows = []
    for s in summary["searches"]:
        for g in s["generations"]:
            if "failures" in g and "candidates" in g:
                rows.append((s["suite"], s["variation"], "population", g["generation"], g["failures"], g["candidates"]))
        for gen, rate in s["failure_rate_by_generation"].items():
            rows.append((s["suite"], s["variation"], "distribution", int(gen), rate["failures"], rate["episodes"]))
    return _pooled(rows, "generation")


def search_arm_curves(records: list[dict[str, Any]], checked: bool) -> tuple[pd.DataFrame, pd.DataFrame | None]:
    """Per search (the spec's own, named METHOD, and each ablation arm), the share of each generation's
    candidates that failed, pooled over the tasks of each (suite, variation): (failed, failed feasibly). The
    second is None unless the spec `checked` feasibility inside its searches, else counts the failures that
    count there (feasible.counts: the oracle avoided them at the same configuration). Empty where the run has
    no arm."""
    candidates = [r for r in records if r["phase"] == "optimized" and r.get("generation") is not None]
    if not any(r.get("arm") for r in candidates):
        return _pooled([], "generation"), None
    failed, real = [], []
    for r in candidates:
        key = (r["suite"], r["variation"], r.get("arm") or METHOD, r["generation"])
        failed.append((*key, int(not r["success"]), 1))
        real.append((*key, int(feasible.counts(r)), 1))
    return _pooled(failed, "generation"), _pooled(real, "generation") if checked else None


def scale_curves(summary: dict[str, Any], ratios: tuple[float, ...]) -> pd.DataFrame:
    """Failure rate against the ratio by which the final covariance is scaled, pooled over tasks."""
    rows = []
    for s in summary["searches"]:
        for index, rate in s["failure_rate_by_scale_index"].items():
            i = int(index)
            if i < len(ratios):
                rows.append((s["suite"], s["variation"], "scale", ratios[i], rate["failures"], rate["episodes"]))
    return _pooled(rows, "ratio")


def _pooled(rows: list[tuple], x: str) -> pd.DataFrame:
    columns = ["suite", "variation", "series", x, "failures", "episodes"]
    frame = pd.DataFrame(rows, columns=columns)
    if frame.empty:
        return frame.assign(failure_rate=[], ci_low=[], ci_high=[])
    out = frame.groupby(["suite", "variation", "series", x], sort=True)[["failures", "episodes"]].sum().reset_index()
    out["failure_rate"] = out["failures"] / out["episodes"]
    intervals = [wilson(int(f), int(n)) for f, n in zip(out["failures"], out["episodes"], strict=True)]
    out["ci_low"] = [low for low, _ in intervals]
    out["ci_high"] = [high for _, high in intervals]
    return out


def worst_configurations(summary: dict[str, Any], spec) -> list[dict[str, Any]]:
    """The worst configurations each search found, in physical units, worst (highest objective) first."""
    out = []
    for s in summary["searches"]:
        bounds = spec.variations[s["variation"]].params
        for w in s["worst"]:
            values = w["params"] or {}
            params = [{"name": b.name, "value": values[b.name], "unit": b.unit} for b in bounds if b.name in values]
            out.append({**w, "suite": s["suite"], "task": s["task"], "variation": s["variation"], "params": params})
    return sorted(out, key=lambda w: (-w["objective"], w["key"]))


def worst_pairs(summary: dict[str, Any], records: list[dict[str, Any]]) -> dict[str, tuple[dict, dict | None]]:
    """Per variation, the worst episode found and the clean episode from the same init state."""
    by_key = {r["key"]: r for r in records}
    clean = {(r["suite"], r["task"], r["init"]): r for r in records if r["phase"] == CLEAN}
    pairs: dict[str, tuple[dict, dict | None]] = {}
    worst = {}
    for s in summary["searches"]:
        for w in s["worst"]:
            best = worst.get(s["variation"])
            if best is None or (-w["objective"], w["key"]) < (-best["objective"], best["key"]):
                worst[s["variation"]] = w
    for variation in sorted(worst):
        record = by_key.get(worst[variation]["key"])
        if record is not None:
            pairs[variation] = (record, clean.get((record["suite"], record["task"], record["init"])))
    return pairs


def episodes_csv(frame: pd.DataFrame) -> str:
    return frame.to_csv(index=False, lineterminator="\n")


def summary_csv(cells: dict[CellKey, Cell]) -> str:
    rows = [
        {
            "condition": condition,
            "suite": suite,
            "phase": phase,
            "episodes": cell.episodes,
            "failures": cell.failures,
            "failure_rate": cell.rate,
            "ci95_low": cell.ci[0] if cell.ci else None,
            "ci95_high": cell.ci[1] if cell.ci else None,
            "change_from_clean": cell.delta,
        }
        for (condition, suite, phase), cell in sorted(cells.items())
    ]
    return pd.DataFrame(rows).to_csv(index=False, lineterminator="\n")


def canonical(value: Any) -> str:
    """Stable JSON for data files the build writes."""
    return json.dumps(value, indent=1, sort_keys=True, ensure_ascii=False) + "\n"
