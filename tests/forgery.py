"""Forging a result as a dishonest filer would, with evabench's own functions: the checks that remain are the
ones a forger cannot satisfy by recomputing a hash."""

import json
from pathlib import Path

import numpy as np

from evabench.audit.verify import verify_run
from evabench.harness import records as rec
from evabench.search.objective import objective
from evabench.spec import load_spec


def reseal(run: Path, edit, spec_path: Path, submission: Path) -> set[str]:
    """Edit records with `edit(records)` (returns the keys it changed), then make everything that evabench
    checks follow again, with evabench's own functions: each record's objective, action hash and digest, the
    summary's aggregates and search logs (re-planned from the edited records) and its digest over them."""
    from evabench.audit.verify import _Replay
    from evabench.harness.run import Campaign, Selection
    from evabench.harness.summary import summarize
    from evabench.submission import load_submission

    spec = load_spec(spec_path)
    unsealed = (
        {k: v for k, v in r.items() if k not in ("schema", "digest")} for r in rec.read_records(run / "episodes.jsonl")
    )
    records = list(unsealed)
    changed = edit(records)
    clean = {(r["suite"], r["task"], r["init"]): r["actions"] for r in records if r["phase"] == "clean"}
    for r in records:
        actions = np.array(r["actions"], dtype=np.float64).reshape(-1, 7)
        r["actions_sha256"] = rec.actions_sha256(actions)
        if r["objective"] is not None:
            suite = spec.suite(r["suite"])
            reference = np.array(clean[(r["suite"], r["task"], r["init"])], dtype=np.float64).reshape(-1, 7)
            r["objective"] = objective(
                reference, actions, not r["success"], spec.protocol.failure_weight(suite.max_steps), suite.max_steps
            ).as_dict()
    sealed = [rec.seal(r) for r in records]
    rec.write_sorted(run / "episodes.jsonl", sealed)
    summary = json.loads((run / "summary.json").read_text())
    manifest = json.loads((run / "run.json").read_text())
    campaign = Campaign(spec, Selection.parse(manifest.get("only"), spec), done={r["key"]: r for r in sealed})
    replayed = campaign.run(_Replay(), lambda r: None)
    again = summarize(replayed, spec, load_submission(submission), campaign.logs, summary["provenance"])
    again["frames"] = summary.get("frames", [])
    (run / "summary.json").write_text(json.dumps(again, indent=1, sort_keys=True) + "\n")
    assert verify_run(run, 0).ok, "the forgery must pass every integrity check"
    return changed
