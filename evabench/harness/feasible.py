"""Feasibility inside the search (protocol.feasibility): which failures are the policy's own.

After every failed episode with a variation, the worker runs the privileged
oracle at the same configuration (task, init state, variation parameters, seed,
step limit and settling), on the same scene reset the same way, drawing
nothing; the record keeps its outcome. A failure is *feasible* where the
oracle succeeds, *infeasible* where it fails too, *errored* where its episode
errored or could not run. Only feasible failures count: in the objective an
infeasible or errored failure scores below every other candidate (the search
is turned away from configurations that no policy could solve), and Best
(feasible) counts feasible failures only. A policy's success needs no oracle:
it shows the configuration feasible by itself.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from evabench.harness import records as rec

#: The oracles a spec may name (protocol.feasibility.oracle), each a policy entry that observes no camera.
ORACLES = {"scripted": "evabench.policies.oracle:OraclePolicy"}
FEASIBLE, INFEASIBLE, ERRORED = "feasible", "infeasible", "errored"
NOT_RUN = "the oracle did not run: the policy's episode never started"
"""An oracle entry's error where the policy's episode was never reset (its worker died, or its scene failed)."""


def load_oracle(name: str) -> Any:
    """A fresh instance of the oracle `name` (ORACLES). It runs without a call timeout: it is evabench's own,
    deterministic code, and a label must not depend on how loaded the machine was."""
    from evabench.policy import load_policy

    return load_policy(ORACLES[name]).policy


def started(outcome) -> bool:
    """Whether an episode was reset and settled (its first end-effector position recorded), so that the
    oracle can be run at its configuration; not so for one whose worker died or whose scene failed."""
    return len(outcome.eef) > 0


def entry(outcome) -> dict[str, Any]:
    """What a record keeps of the oracle's episode (`outcome`, a work.Outcome; None: it did not run): enough
    for verify to run it again and compare."""
    if outcome is None:
        return {"success": False, "error": NOT_RUN, "steps": 0, "actions_sha256": None}
    return {
        "success": bool(outcome.success),
        "error": outcome.error,
        "steps": int(outcome.steps),
        "actions_sha256": rec.actions_sha256(outcome.actions),
    }


def label(record: dict[str, Any]) -> str | None:
    """A failed record's feasibility: FEASIBLE, INFEASIBLE or ERRORED; None for a success, a clean episode
    or a record of a spec without the option (no oracle entry)."""
    oracle = record.get("oracle")
    if record["success"] or oracle is None:
        return None
    if oracle["error"] is not None:
        return ERRORED
    return FEASIBLE if oracle["success"] else INFEASIBLE


def counts(record: dict[str, Any]) -> bool:
    """Whether a record's failure counts: every failure without the option, a feasible one with it."""
    if record["success"]:
        return False
    return "oracle" not in record or label(record) == FEASIBLE


def feasible(record: dict[str, Any]) -> bool | None:
    """The objective's `feasible` term of a non-clean record under the option: whether the configuration is
    shown solvable (by the policy's own success, or the oracle's); None without the option."""
    if "oracle" not in record:
        return None
    return record["success"] or label(record) == FEASIBLE


def rate(records: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """Episodes, failures by label, and the failure rate counting feasible failures only, with its Wilson
    interval (the shape of the post-hoc labels' rate, audit.feasibility.section)."""
    records = list(records)
    n = len(records)
    labels = [label(r) for r in records if not r["success"]]
    out = {"episodes": n, "failed": len(labels)} | {k: labels.count(k) for k in (FEASIBLE, INFEASIBLE, ERRORED)}
    return out | {"failure_rate": out[FEASIBLE] / n if n else None, "ci95": list(rec.wilson(out[FEASIBLE], n))}


def problems(records: Iterable[dict[str, Any]], on: bool) -> list[str]:
    """What is wrong with the records' oracle entries, without running anything: under the option (`on`)
    every episode with a variation has one, absent for a success (or whose episode never started, and then
    says so), its objective's `feasible` term following from it; without the option, none has one."""
    out = []
    for r in records:
        where = f"episodes.jsonl: {r['key']}"
        if not on or r["variation"] is None:
            if "oracle" in r:
                why = "the spec runs no oracle" if not on else "a clean episode has no oracle run"
                out.append(f"{where}: has an oracle outcome, but {why}")
            continue
        if "oracle" not in r:
            out.append(f"{where}: has no oracle entry, which the spec's feasibility check records for every "
                       "episode with a variation")  # fmt: skip
            continue
        oracle = r["oracle"]
        ran = bool(r["eef"])
        if r["success"] and oracle is not None:
            out.append(f"{where}: the policy succeeded, where the oracle is not run, yet the record has its outcome")
        elif not r["success"] and ran and (oracle is None or oracle["error"] == NOT_RUN):
            out.append(f"{where}: the policy's episode failed, so the oracle ran there, but the record has no outcome "
                       "of it")  # fmt: skip
        elif not r["success"] and not ran and oracle != entry(None):
            out.append(f"{where}: the policy's episode never started, so the oracle could not run, yet the record "
                       "has its outcome")  # fmt: skip
        objective = r["objective"] or {}
        if objective.get("feasible") != feasible(r):
            out.append(f"{where}: its objective's 'feasible' is not what its oracle outcome says")
    return out
