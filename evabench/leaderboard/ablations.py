"""The ablation tables of a result whose spec runs ablation arms, with the paper's numbers beside ours.

A spec's arms (see evabench.spec.Arm) fall into the paper's two ablation tables by what they change: a fixed
step size (or another learning-rate setting) goes into the step-size table, other early stopping into the
early-stopping table; random search goes into the equal-budget comparison, which the paper does not make.
The spec's own search is a row of every table. An arm's `paper` names the paper's configuration it stands
for; the paper's own method rows stand beside ours. The paper's numbers
(`leaderboard/reported/ablations/*.json`, schema `evabench.reported-ablations/1`) are shown as reported,
labelled with their source and setting, never as reproduced.
"""

from __future__ import annotations

import json
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from evabench.spec import METHOD, Arm, Spec

REPORTED_ABLATIONS = "evabench.reported-ablations/1"
#: The tables, in the order a page shows them: (id, title, what it asks).
TABLES = (
    ("step_size", "Step size: fixed against adapted",
     "The failure rate of the Best phase (episodes sampled from the final distribution) and the generations each "
     "search ran before its plateau rule stopped it (its convergence), mean over tasks."),
    ("early_stopping", "Early stopping against a fixed number of generations",
     "Best failure rate, generations run, and the search's own episode time per task (the episodes' wall time "
     "summed: one worker's time, whatever the pool)."),
    ("budget", "CMA-ES against random search at an equal budget",
     "The same number of candidate episodes per search: uniform samples against CMA-ES. Top: each search's k "
     "highest-scoring configurations run again on the evaluation init states. First failure: candidate "
     "episodes until the first failed one, median over tasks."),
)  # fmt: skip


#: Optuna's samplers an arm may search with, by the spec's name for them.
SAMPLERS = {"tpe": "TPE", "gp": "Gaussian-process"}


@dataclass
class Row:
    name: str
    """`METHOD` or the arm's name."""
    settings: str
    entry: dict[str, Any]
    """The summary's arms entry of this search (see evabench.harness.summary.arms_table)."""
    paper: dict[str, Any] | None = None
    feasible: dict[str, Any] | None = None
    """Its Best rate counting feasible failures only, where known: from the oracle's labels inside the search
    (protocol.feasibility: its arms entry's `best.feasible`), else from `evabench feasibility`'s (the summary's
    `feasibility.arms`)."""
    budget: int | None = None
    """The generations its search may run."""

    @property
    def generations(self) -> float | None:
        """Generations run, mean over tasks."""
        values = list(self.entry["generations"].values())
        return statistics.fmean(values) if values else None

    @property
    def stopped(self) -> str:
        """How many of its tasks' searches the plateau rule ended before their budget ('' where none did): a rule
        that fires after the last generation saved nothing."""
        generations = self.entry["generations"]
        early = [flag and (self.budget is None or generations[task] < self.budget)
                 for task, flag in self.entry["stopped_early"].items()]  # fmt: skip
        return f"stopped early in {sum(early)} of {len(early)}" if any(early) else ""

    @property
    def restarted(self) -> str:
        """How often a search with restarts began again, over its tasks ('' for a search without restarts)."""
        if "restarts" not in self.entry:
            return ""
        counts = list(self.entry["restarts"].values())
        return f"restarted {sum(counts)} time{'' if sum(counts) == 1 else 's'} in {len(counts)} tasks"

    @property
    def minutes(self) -> float | None:
        """The search's episodes' own wall time per task, in minutes."""
        tasks = len(self.entry["generations"])
        return self.entry["wall_seconds"] / 60 / tasks if tasks else None

    @property
    def first_failure(self) -> str:
        """The median over tasks of the candidate episodes to the first failure; a task without one ranks last."""
        return self._median_first("first_failure")

    @property
    def first_feasible_failure(self) -> str:
        """As first_failure, to the first failure the oracle could avoid (a feasibility-checked search's)."""
        return self._median_first("first_feasible_failure") if "first_feasible_failure" in self.entry else "—"

    def _median_first(self, key: str) -> str:
        values = list(self.entry[key].values())
        if not values:
            return "—"
        found = sorted(v for v in values if v is not None)
        missing = len(values) - len(found)
        middle = (found + [None] * missing)[(len(values) - 1) // 2]
        per_task = self.entry["episodes"] // len(values)
        text = f"{middle}" if middle is not None else f"none in {per_task}"
        return text + (f" (none in {missing} of {len(values)} tasks)" if missing else "")


@dataclass
class Table:
    id: str
    title: str
    note: str
    suite: str
    variation: str
    rows: list[Row] = field(default_factory=list)
    paper_source: dict[str, Any] | None = None
    paper_setting: str = ""
    in_search: bool = False
    """Whether the spec's search checked feasibility itself (protocol.feasibility), so that the feasible-only
    column is its own Best (feasible) and the equal-budget table gives each search's first feasible failure."""

    @property
    def labelled(self) -> bool:
        """Whether the oracle labelled its searches' Best failures (a column of feasible failures only)."""
        return any(row.feasible for row in self.rows)


def load_paper_ablations(folder: Path) -> tuple[list[dict[str, Any]], list[tuple[str, list[str]]]]:
    """The reported ablation documents in `folder` (schema `REPORTED_ABLATIONS`), and for every other JSON file
    there its name (`ablations/<file>`) and what is wrong with it: not JSON, another schema, a part missing."""
    documents, rejected = [], []
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else ():
        try:
            document = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            rejected.append((f"ablations/{path.name}", [f"not readable JSON: {exc}"]))
            continue
        problems = _ablation_problems(document)
        if problems:
            rejected.append((f"ablations/{path.name}", problems))
        else:
            documents.append(document)
    return documents, rejected


def _ablation_problems(document: Any) -> list[str]:
    if not isinstance(document, dict):
        return ["not a JSON object"]
    if document.get("schema") != REPORTED_ABLATIONS:
        return [f"schema: {document.get('schema')!r}, not {REPORTED_ABLATIONS!r}"]
    problems = []
    source = document.get("source")
    if not isinstance(source, dict) or not isinstance(source.get("short"), str):
        problems.append("source: an object with a 'short' name of the paper is needed")
    if not isinstance(document.get("setting"), str):
        problems.append("setting: a sentence saying what the paper measured is needed")
    tables = document.get("tables")
    if not isinstance(tables, dict):
        return [*problems, "tables: an object of tables (step_size, early_stopping, budget) is needed"]
    for name, rows in tables.items():
        if not isinstance(rows, list) or not all(isinstance(r, dict) and isinstance(r.get("configuration"), str)
                                                 for r in rows):  # fmt: skip
            problems.append(f"tables.{name}: a list of rows, each with a 'configuration', is needed")
    return problems


def table_of(arm: Arm, spec: Spec) -> str:
    """Which table an arm belongs in, by what it changes against the spec's own search."""
    own = spec.protocol.optimized
    if not arm.optimized.has_distribution or arm.optimized.restarts != own.restarts:
        return "budget"
    if not arm.optimized.adapt_sigma or arm.optimized.lr_adapt != own.lr_adapt:
        return "step_size"
    if arm.early_stopping != spec.protocol.early_stopping:
        return "early_stopping"
    return "other"


def settings_text(optimized, early_stopping) -> str:
    """A search's settings in a few words: optimizer, step size, budget, early stopping."""
    if optimized.optimizer == "random":
        step = "uniform samples"
    elif optimized.optimizer in SAMPLERS:
        step = f"Optuna's {SAMPLERS[optimized.optimizer]} sampler"
    elif not optimized.adapt_sigma:
        step = f"sigma fixed at {optimized.sigma0:g}"
    elif optimized.lr_adapt:
        step = f"sigma0 {optimized.sigma0:g}, learning-rate adaptation"
    else:
        step = f"sigma0 {optimized.sigma0:g}, adapted"
    if optimized.restarts:
        step += f", up to {optimized.restarts} restart{'s' if optimized.restarts > 1 else ''}"
    stop = "early stopping" if early_stopping.enabled else "all generations"
    if optimized.restarts:
        stop = "restarts where early stopping would stop"
    budget = f"{optimized.population} x {optimized.generations}"
    return f"{optimized.optimizer}: {step}; {budget}; {stop}"


def ablation_tables(summary: dict[str, Any], spec: Spec, paper: list[dict[str, Any]]) -> list[Table]:
    """Per suite and variation, the tables the spec's arms fill (none where the spec has no arms)."""
    arms = {a.name: a for a in spec.protocol.ablation_arms}
    if not arms or "arms" not in summary:
        return []
    reported = paper[0] if paper else None
    labelled = summary.get("feasibility", {}).get("arms", {})
    in_search = spec.protocol.feasibility is not None
    method_row = {tid: _paper_row(reported, tid, None) for tid, _, _ in TABLES}
    out = []
    for suite, variations in summary["arms"].items():
        for variation, searches in variations.items():
            feasible = {name: (entry["best"] or {}).get("feasible") for name, entry in searches.items()} if in_search \
                else labelled.get(suite, {}).get(variation, {})  # fmt: skip
            for tid, title, note in TABLES:
                members = [name for name in searches if name in arms and table_of(arms[name], spec) == tid]
                if not members:
                    continue
                if tid == "budget":
                    title, note = budget_wording([budget_member(arms[name].optimized) for name in members])
                table = Table(tid, title, note, suite, variation, in_search=in_search)
                if reported is not None:
                    table.paper_source, table.paper_setting = reported["source"], reported["setting"]
                own = spec.protocol
                table.rows.append(Row(METHOD, settings_text(own.optimized, own.early_stopping), searches[METHOD],
                                      method_row[tid], feasible.get(METHOD), own.optimized.generations))  # fmt: skip
                for name in members:
                    arm = arms[name]
                    table.rows.append(Row(name, settings_text(arm.optimized, arm.early_stopping), searches[name],
                                          _paper_row(reported, tid, arm.paper), feasible.get(name),
                                          arm.optimized.generations))  # fmt: skip
                if not any(row.paper for row in table.rows):
                    table.paper_source = None
                out.append(table)
    return out


#: The searches of the equal-budget table, by budget_member's name for them.
BUDGET_MEMBERS = {"random": "random search", "restarts": "CMA-ES with restarts",
                  **{o: f"Optuna's {name} sampler" for o, name in SAMPLERS.items()}}  # fmt: skip


def budget_member(optimized) -> str:
    """What an equal-budget table's search is: its optimizer, or 'restarts' for CMA-ES with restarts."""
    return "restarts" if optimized.restarts else optimized.optimizer


def budget_wording(members: list[str]) -> tuple[str, str]:
    """The equal-budget table's title and note, naming the searches it holds beside CMA-ES (by budget_member)."""
    title, note = next((t, n) for tid, t, n in TABLES if tid == "budget")
    named = [BUDGET_MEMBERS[m] for m in dict.fromkeys(members)]
    if named == ["random search"]:
        return title, note
    others = named[0] if len(named) == 1 else ", ".join(named[:-1]) + " and " + named[-1]
    return (f"CMA-ES against {others} at an equal budget",
            note.replace("uniform samples against CMA-ES", f"{others} against CMA-ES"))  # fmt: skip


def _paper_row(reported: dict[str, Any] | None, table: str, configuration: str | None) -> dict[str, Any] | None:
    """The paper's row of `table` for a configuration, or its method's row where configuration is None."""
    if reported is None:
        return None
    for row in reported["tables"].get(table, []):
        if (configuration is None and row.get("method")) or row["configuration"] == configuration:
            return row
    return None
