"""`evabench feasibility RUN`: did each failure the search found leave the task possible?

The privileged oracle re-runs every failed Best episode of a finished run at that
episode's exact configuration, rebuilt from its record (`work.job_from`), and
labels the failure *feasible* (the oracle succeeds there: the variation beat the
policy, not the task), *infeasible* (the oracle fails too) or *errored* (the
policy's episode errored, so there is no behaviour to judge and it is not re-run;
or the oracle's re-run errored: a crash, NaN, or its call timeout on a starved
machine; `--retry-errored` runs those again). The labels go into the run folder as
`feasibility.jsonl`, one sealed line per failure (schema
`feasibility.schema.json`, a digest as episode records have), appended and
fsynced as each finishes, so a killed command continues where it stopped; then
summary.json gets a `feasibility` section: per suite and variation the Best
failure rate counting only feasible failures, with its Wilson interval, and the
counts. `check_labels` is what `evabench verify` and the leaderboard build run
on that file and section.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import os
import sys
from pathlib import Path
from typing import Any

from evabench import __version__
from evabench.audit.runfolder import load_run, sealed_lines, spec_path_of
from evabench.errors import UserError
from evabench.files import write_atomic
from evabench.harness import records as rec
from evabench.harness import signals
from evabench.harness.feasible import ERRORED, FEASIBLE, INFEASIBLE

LABELS_FILE = "feasibility.jsonl"
LABEL_SCHEMA = "evabench.feasibility/1"
DEFAULT_ORACLE = Path("submissions/oracle")


def best_failures(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The failed Best-phase episodes of a run, in key order: what gets labelled."""
    return sorted((r for r in records if r["phase"] == "best" and not r["success"]), key=lambda r: r["key"])


def oracle_identity(submission) -> dict[str, str]:
    """The oracle's name and a digest of what decides its behaviour (entry, kwargs, weights, cameras)."""
    from evabench.harness.resume import submission_fingerprint

    fingerprint = rec.canonical_json(submission_fingerprint(submission))
    return {"name": submission.name, "sha256": hashlib.sha256(fingerprint.encode()).hexdigest()}


def label(record: dict[str, Any], oracle: dict[str, str], outcome=None) -> dict[str, Any]:
    """The sealed label of one failed Best episode; `outcome` is the oracle's re-run (None: not re-run)."""
    line = {
        "key": record["key"],
        "episode_digest": record["digest"],
        "suite": record["suite"],
        "task": record["task"],
        "init": record["init"],
        "variation": record["variation"],
        "label": ERRORED,
        "rerun": outcome is not None,
        "oracle": oracle,
        "success": None,
        "error": f"the policy's episode errored: {record['error']}",
        "steps": 0,
        "actions_sha256": None,
        "wall_seconds": 0.0,
    }
    if outcome is not None:
        line.update(
            label=ERRORED if outcome.error else FEASIBLE if outcome.success else INFEASIBLE,
            success=bool(outcome.success),
            error=outcome.error,
            steps=outcome.steps,
            actions_sha256=rec.actions_sha256(outcome.actions),
            wall_seconds=round(outcome.wall_seconds, 3),
        )
    return rec.seal(line, LABEL_SCHEMA)


def oracle_errored(line: dict[str, Any]) -> bool:
    """An errored label from the oracle's own re-run (not from an errored policy episode, which is never re-run)."""
    return line["label"] == ERRORED and line["rerun"]


def check_label(line: dict[str, Any], where: str) -> None:
    rec.check_sealed(line, "feasibility.schema.json", LABEL_SCHEMA, where)


def section(records: list[dict[str, Any]], labels: list[dict[str, Any]], oracle: dict[str, str],
            provenance: dict[str, Any]) -> dict[str, Any]:  # fmt: skip
    """summary.json's `feasibility`: per suite and variation, Best episodes, failures by label, and the
    failure rate counting feasible failures only (Wilson 95% interval, as `records.rate`).

    `suites` counts the spec's own Best episodes, as the summary's failure rates do. A spec with ablation arms
    also gets `arms`: per suite, variation and search (`METHOD` for the spec's own, then each arm), the same
    counts over that search's Best episodes.
    """
    from evabench.spec import METHOD

    by_key = {line["key"]: line for line in labels}
    arms: dict[str, dict[str, dict[str, dict[str, Any]]]] = {}
    for r in records:
        if r["phase"] != "best":
            continue
        entry = (
            arms.setdefault(r["suite"], {})
            .setdefault(r["variation"], {})
            .setdefault(r.get("arm") or METHOD, {"episodes": 0, "failed": 0, FEASIBLE: 0, INFEASIBLE: 0, ERRORED: 0})
        )
        entry["episodes"] += 1
        if not r["success"]:
            entry["failed"] += 1
            entry[by_key[r["key"]]["label"]] += 1
    for variations in arms.values():
        for entry in (e for searches in variations.values() for e in searches.values()):
            n, feasible = entry["episodes"], entry[FEASIBLE]
            entry["failure_rate"] = feasible / n if n else None
            entry["ci95"] = list(rec.wilson(feasible, n))
    suites = {
        suite: {kind: dict(searches[METHOD]) for kind, searches in variations.items() if METHOD in searches}
        for suite, variations in arms.items()
    }
    suites = {suite: kinds for suite, kinds in suites.items() if kinds}
    out = {
        "oracle": oracle,
        "labels": len(labels),
        "labels_sha256": labels_digest(labels),
        "suites": suites,
        "provenance": provenance,
    }
    if any(r.get("arm") is not None for r in records):
        out["arms"] = arms
    return out


def labels_digest(labels: list[dict[str, Any]]) -> str:
    """A digest over all label digests, in key order (as summary.records_digest is over records)."""
    joined = "\n".join(line["digest"] for line in sorted(labels, key=lambda line: line["key"]))
    return hashlib.sha256(joined.encode()).hexdigest()


def read_labels(path: Path) -> tuple[list[dict[str, Any]], list[str]]:
    """The labels in a feasibility.jsonl, and a problem for each line that is not a valid, unedited label."""
    labels = []
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        return [], [f"{LABELS_FILE}: cannot read: {exc}"]
    seen = set()
    lines, problems = sealed_lines(text, LABELS_FILE, check_label)
    for where, line in lines:
        if line["key"] in seen:
            problems.append(f"{where}: episode {line['key']} is labelled twice")
            continue
        seen.add(line["key"])
        labels.append(line)
    return labels, problems


def label_problems(line: dict[str, Any], by_key: dict[str, dict[str, Any]], where: str) -> list[str]:
    """Why a (valid, sealed) label does not belong to this run's records, or contradicts its own outcome."""
    record = by_key.get(line["key"])
    if record is None or record["phase"] != "best" or record["success"]:
        return [f"{where}: {line['key']} is not a failed Best episode of this run"]
    if line["episode_digest"] != record["digest"]:
        return [f"{where}: labels another record of {line['key']} than episodes.jsonl holds (episode digest differs)"]
    if line["rerun"] == bool(record["error"]):
        return [f"{where}: {line['key']}: an episode is re-run exactly when the policy's own did not error"]
    expected = ERRORED if not line["rerun"] or line["error"] else FEASIBLE if line["success"] else INFEASIBLE
    if line["label"] != expected:
        return [f"{where}: {line['key']}: label '{line['label']}' does not follow from the oracle's outcome"]
    return []


def check_labels(run: Path, summary: dict[str, Any], records: list[dict[str, Any]]) -> list[str]:
    """Integrity of a run's feasibility labels: every line sealed and unedited, one per failed Best episode
    and bound to its record's digest, each label following from the oracle's outcome, and summary.json's
    `feasibility` section following from them. A run with neither file nor section has nothing to check."""
    path = run / LABELS_FILE
    recorded = summary.get("feasibility")
    if not path.exists():
        return [f"summary.json: has a 'feasibility' section but {LABELS_FILE} is missing"] if recorded else []
    labels, problems, missing = _read_against(path, records)
    if recorded is None:
        return [*problems, f"{LABELS_FILE}: labelling not finished (summary.json has no 'feasibility' section): "
                           "run evabench feasibility on the run again"]  # fmt: skip
    if missing:
        problems.append(f"{LABELS_FILE}: {len(missing)} failed Best episodes unlabelled (first: {missing[0]})")
    if problems:
        return problems
    oracles = {json.dumps(line["oracle"], sort_keys=True) for line in labels}
    if len(oracles) > 1:
        problems.append(f"{LABELS_FILE}: labelled by more than one oracle")
    again = section(records, labels, recorded["oracle"], recorded["provenance"])
    if labels and recorded["oracle"] != labels[0]["oracle"]:
        problems.append("summary.json: feasibility.oracle is not the oracle that labelled the episodes")
    for key in ("labels", "labels_sha256"):
        if again[key] != recorded[key]:
            problems.append(
                f"summary.json: feasibility.{key} does not match {LABELS_FILE} (labels added, removed or edited)"
            )
    if again["suites"] != recorded["suites"]:
        problems.append(f"summary.json: feasibility.suites does not follow from {LABELS_FILE} (the summary was edited)")
    return problems


def _read_against(path: Path, records: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[str], list[str]]:
    """The labels in `path`, what is wrong with them against the run's `records`, and the keys of the failed
    Best episodes they leave unlabelled (sorted)."""
    labels, problems = read_labels(path)
    by_key = {r["key"]: r for r in records}
    for number, line in enumerate(labels, start=1):
        problems += label_problems(line, by_key, f"{LABELS_FILE}:{number}")
    missing = sorted({r["key"] for r in best_failures(records)} - {line["key"] for line in labels})
    return labels, problems, missing


def _resumed(path: Path, failures: dict[str, dict[str, Any]], oracle: dict[str, str]) -> dict[str, dict[str, Any]]:
    """The labels already on disk (a torn last line dropped), each checked against this run and this oracle."""
    from evabench.harness.resume import read_for_resume

    done, torn = read_for_resume(path, check_label, "label")
    if torn:  # said whatever --quiet asks, as a run's resume says it
        print(f"note: {path}: dropped its torn last line ({torn} bytes): that label is made again", file=sys.stderr)
    for number, line in enumerate(done.values(), start=1):
        problems = label_problems(line, failures, f"{path}:{number}")
        if problems:
            raise UserError(f"{problems[0]}; remove {path} to label the run afresh")
        if line["oracle"] != oracle:
            raise UserError(
                f"{path}: labelled by oracle {line['oracle']['name']} ({line['oracle']['sha256'][:12]}), not by "
                f"{oracle['name']} ({oracle['sha256'][:12]}) as now; remove {path} to label the run afresh"
            )
    return done


def label_run(run: Path, oracle_path: Path = DEFAULT_ORACLE, **options: Any) -> dict[str, Any]:
    """Label every failed Best episode of the finished run in `run`; returns its summary, with the new
    `feasibility` section (also written into its summary.json). Labels already in its feasibility.jsonl
    are kept, not run again; with `retry_errored`, those whose oracle re-run errored are run again.
    The run folder is locked meanwhile, as a run locks it (files.lock_folder)."""
    from evabench.files import lock_folder

    if not run.is_dir():  # load_run says what is missing
        return _label_run(run, oracle_path, **options)
    with signals.terminate_as_interrupt(), lock_folder(run):
        try:
            return _label_run(run, oracle_path, **options)
        except OSError as exc:  # a full disk: each file is whole or untouched (files.atomic_file)
            if exc.filename is None:
                raise
            raise UserError(
                f"cannot write {exc.filename}: {exc.strerror or exc}; the labels so far are kept: run the command "
                "again once there is room"
            ) from None


def _label_run(
    run: Path,
    oracle_path: Path = DEFAULT_ORACLE,
    *,
    workers: int = 1,
    spec_path: Path | None = None,
    progress: bool = False,
    argv: list[str] | None = None,
    retry_errored: bool = False,
) -> dict[str, Any]:
    from evabench.harness.summary import code_version, records_digest
    from evabench.harness.work import WorkerConfig, job_from
    from evabench.spec import load_spec
    from evabench.submission import load_submission

    started = dt.datetime.now(dt.UTC)
    summary, manifest, records, problems = load_run(run)
    if problems:
        raise UserError(f"{run}: {problems[0]}: label only a run that verifies")
    spec = load_spec(spec_path or spec_path_of(run, manifest, summary))
    if summary["records_sha256"] != records_digest(records):
        raise UserError(f"{run}: summary.json does not match episodes.jsonl; check the run with evabench verify")
    if summary["spec"]["hash"] != spec.hash:
        raise UserError(f"{run}: ran spec {summary['spec']['hash'][:12]}, not {spec.source.name} ({spec.hash[:12]})")
    oracle_submission = load_submission(oracle_path)
    oracle = oracle_identity(oracle_submission)
    failures = {r["key"]: r for r in best_failures(records)}
    path = run / LABELS_FILE
    done = _resumed(path, failures, oracle)
    retried = [key for key, line in done.items() if retry_errored and oracle_errored(line)]
    if retried:  # out of the file first, so that a command killed while retrying leaves each key once
        for key in retried:
            del done[key]
        rec.write_sorted(path, done.values())
    todo = [r for key, r in failures.items() if key not in done]
    if progress:
        again = f" ({len(retried)} whose oracle re-run errored, run again)" if retried else ""
        print(f"{run}: {len(failures)} failed Best episodes, {len(done)} labelled already{again}; "
              f"oracle {oracle['name']}")  # fmt: skip
    writer = rec.RecordWriter(path)
    labels = list(done.values())
    shown = _Progress(len(todo)) if progress else None

    def write(line: dict[str, Any]) -> None:
        try:
            writer.write(line)
        except OSError as exc:
            raise UserError(f"cannot write {path}: {exc.strerror or exc}; the labels so far are kept") from None
        labels.append(line)
        if shown:
            shown.update(line)

    try:
        try:
            for r in todo:  # the policy's episode errored: nothing to judge, nothing to re-run
                if r["error"]:
                    write(label(r, oracle))
            jobs = [job_from(r, spec) for r in todo if not r["error"]]
            config = WorkerConfig(spec_path=spec.source, submission_path=oracle_submission.folder)
            _rerun(jobs, failures, config, workers, oracle, write)
        finally:
            writer.close()
            if shown:
                shown.status.end()
    except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM
        message = f"interrupted; {path} keeps every finished label: run the command again to continue"
        raise signals.interrupted(exc, message) from None
    rec.write_sorted(path, labels)
    provenance = {
        "evabench": __version__,
        "git": code_version(),
        "mujoco_gl": os.environ.get("MUJOCO_GL"),
        "oracle_path": str(oracle_submission.folder),
        "executor": {"kind": "local", "workers": workers},
        "command": argv or [],
        "started": started.isoformat(timespec="seconds"),
        "finished": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
    }
    summary["feasibility"] = section(records, labels, oracle, provenance)
    write_atomic(run / "summary.json", json.dumps(summary, indent=1, sort_keys=True) + "\n")
    return summary


def carry_over(run: Path, records: list[dict[str, Any]], summary: dict[str, Any]) -> str | None:
    """For `run --resume` of a labelled run: put the `feasibility` section back into the new `summary`, recomputed
    from the labels in feasibility.jsonl, where they still label every failed Best episode (the previous
    labelling's oracle and provenance kept). Returns why it could not, where it could not; the labels are
    kept either way, and `evabench feasibility` labels what is missing."""
    path, previous = run / LABELS_FILE, run / "summary.json"
    if not path.exists():
        return None
    try:
        recorded = json.loads(previous.read_text()).get("feasibility")
    except (OSError, ValueError):
        recorded = None
    labels, problems, missing = _read_against(path, records)
    if recorded is None or problems or missing:
        why = problems[0] if problems else f"{len(missing)} failed Best episodes unlabelled" if missing else (
            "labelling was not finished")  # fmt: skip
        return f"{run}: no feasibility section ({why}); {LABELS_FILE} is kept: label the rest with evabench feasibility"
    summary["feasibility"] = section(records, labels, recorded["oracle"], recorded["provenance"])
    return None


def rerun_sample(run: Path, spec, summary: dict[str, Any], records: list[dict[str, Any]], n: int, seed: int,
                 *, outcome_only: bool = False):  # fmt: skip
    """Up to `n` labels the oracle ran, drawn reproducibly for `seed`, run again by the oracle that made them
    (the one at the summary's `oracle_path`, else submissions/oracle, if its identity matches); returns rows
    comparing outcome, steps and action hash, and a warning when they cannot be re-run. For `evabench verify`.
    With `outcome_only` (labelled on another CPU, where the physics differs in its last digits and so do the
    oracle's actions) a row agrees when its outcome, which is what the label is, does."""
    from evabench.harness.work import Worker, WorkerConfig, job_from
    from evabench.seeding import derive_rng
    from evabench.submission import load_submission

    recorded = summary.get("feasibility")
    if n <= 0 or not recorded or not (run / LABELS_FILE).exists():
        return [], []
    labels = [line for line in read_labels(run / LABELS_FILE)[0] if line["rerun"]]
    if not labels:
        return [], []
    where = [Path(p) for p in (recorded["provenance"].get("oracle_path"), DEFAULT_ORACLE) if p]
    found = next((p for p in where if (p / "submission.yaml").is_file()), None)
    oracle = load_submission(found) if found else None
    if oracle is None or oracle_identity(oracle) != recorded["oracle"]:
        return [], [f"{LABELS_FILE}: labels not re-run: the oracle that made them ({recorded['oracle']['name']}, "
                    f"{recorded['oracle']['sha256'][:12]}) is not at {' or '.join(map(str, where))}"]  # fmt: skip
    order = derive_rng(seed, "verify-feasibility").permutation(len(labels))[:n]
    by_key = {r["key"]: r for r in records}
    worker = Worker(WorkerConfig(spec_path=spec.source, submission_path=oracle.folder))
    rows = []
    try:
        for line in (labels[i] for i in sorted(order)):
            outcome = worker.run(job_from(by_key[line["key"]], spec))
            again = {
                "success": outcome.success,
                "steps": outcome.steps,
                "actions_sha256": rec.actions_sha256(outcome.actions),
            }
            same = {k: again[k] == line[k] for k in again}
            agree = same["success"] if outcome_only else all(same.values())
            rows.append({"key": line["key"], "label": line["label"], "same": same, "agree": agree})
    finally:
        worker.close()
    return rows, []


def rerun_in_search(worker, spec, records: list[dict[str, Any]], n: int, seed: int, *,
                    outcome_only: bool = False) -> list[dict[str, Any]]:  # fmt: skip
    """Up to `n` of the oracle outcomes a run recorded inside its search (protocol.feasibility;
    evabench.harness.feasible), drawn reproducibly for `seed`, run again by the spec's oracle on `worker`'s
    scenes (a work.Worker of the run's spec) at each record's configuration, as the run ran them; rows as
    rerun_sample's, comparing outcome, steps and action hash (`outcome_only`: the outcome alone)."""
    from evabench.harness.feasible import NOT_RUN, entry, label
    from evabench.harness.work import job_from
    from evabench.seeding import derive_rng

    ran = sorted((r for r in records if r.get("oracle") and r["oracle"]["error"] != NOT_RUN), key=lambda r: r["key"])
    if n <= 0 or not ran:
        return []
    order = derive_rng(seed, "verify-oracle").permutation(len(ran))[:n]
    rows = []
    for record in (ran[i] for i in sorted(order)):
        outcome = worker.run_oracle(job_from(record, spec))
        again = {k: v for k, v in entry(outcome).items() if k != "error"}
        same = {k: again[k] == record["oracle"][k] for k in again}
        now = label(dict(record, oracle=again | {"error": outcome.error}))
        agree = now == label(record) and (outcome_only or all(same.values()))
        rows.append({"key": record["key"], "label": label(record), "now": now, "same": same, "agree": agree})
    return rows


def _rerun(jobs, failures, config, workers: int, oracle: dict[str, str], write) -> None:
    """The oracle's episodes, on the local executor's workers; `write` gets each label as it finishes."""
    from evabench.harness.executors import make_executor

    if not jobs:
        return
    pool = make_executor("local", config, min(workers, len(jobs)))
    interrupted = False
    try:
        for job in jobs:
            pool.submit(job)
        for _ in jobs:
            job, outcome = pool.next_completed()
            write(label(failures[job.key], oracle, outcome))
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        with signals.deferred():
            pool.close(interrupted)


class _Progress:
    """The labelling's status line: labels done of those to do, and the count of each label."""

    def __init__(self, total: int):
        from evabench.harness.console import StatusLine

        self.status = StatusLine()
        self.total = total
        self.counts = {FEASIBLE: 0, INFEASIBLE: 0, ERRORED: 0}

    def update(self, line: dict[str, Any]) -> None:
        self.counts[line["label"]] += 1
        done = sum(self.counts.values())
        self.status.show(f"[{done}/{self.total}] " + ", ".join(f"{k} {n}" for k, n in self.counts.items()))


def table(summary: dict[str, Any]) -> str:
    """Per suite and variation: Best failure rate, the same counting feasible failures only, and the labels."""

    def cell(rate: float | None, ci: list[float]) -> str:
        return "-" if rate is None else f"{100 * rate:5.1f}% [{100 * ci[0]:3.0f}-{100 * ci[1]:3.0f}]"

    lines = [f"{'suite':16s} {'variation':13s} {'Best':>18s} {'Best, feasible only':>20s}  failed (feasible, "
             "infeasible, errored)"]  # fmt: skip
    for suite, kinds in summary["feasibility"]["suites"].items():
        for kind, e in kinds.items():
            best = summary["suites"][suite]["variations"][kind]["best"]
            counts = f"{e['failed']} ({e[FEASIBLE]}, {e[INFEASIBLE]}, {e[ERRORED]})"
            lines.append(f"{suite:16s} {kind:13s} {cell(best['failure_rate'], best['ci95']):>18s} "
                         f"{cell(e['failure_rate'], e['ci95']):>20s}  {counts}")  # fmt: skip
    return "\n".join(lines)
