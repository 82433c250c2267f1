"""`evabench verify RUN`: does a recorded result hold up?

Two kinds of check. Integrity, over everything: each record's schema and
digest, the summary's schema, its digest over all records, its spec hash
against the spec file, and its aggregates and search logs recomputed from the
records (the drivers replay the records, so the CMA-ES logs are rebuilt too),
and the feasibility labels where the run has them (feasibility.check_labels), and
under a spec's feasibility check every record's oracle entry (feasible.problems).
Reproduction, on a sample: N recorded episodes, drawn deterministically from
every phase, are run again from their records alone and compared: success,
steps, the action-sequence hash and the end-effector path. For a policy that
declares itself stochastic only outcomes are compared, against a tolerance;
for a run recorded on another CPU model only outcomes are compared too, every
one of them (llvmpipe and torch compute differently there, so the actions
differ in their last digits and the paths drift), and verify says so.
Up to N feasibility labels are re-run by their oracle too (feasibility.rerun_sample), and
up to N of the oracle outcomes a feasibility-checked search recorded (feasibility.rerun_in_search).

Replay (`--replay`, evabench.audit.replay): every episode's recorded actions are
stepped again with no policy and no rendering, so a result is checked where
its model cannot run. The sampled episodes are replayed in any case: a re-run
that differs from its record is then explained, from the first step at which
the simulator state, the policy's inputs or its actions differ (`why`).
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from evabench.audit.replay import Replayed, first_mismatch, replay_records
from evabench.audit.runfolder import check_manifest, load_run, spec_path_of, submission_path_of
from evabench.errors import UserError
from evabench.harness import records as rec
from evabench.harness.resume import other_cpus
from evabench.harness.run import PLAN_TOLERANCE
from evabench.harness.work import all_died_with_their_workers
from evabench.numerics import class_differences, numbers_class, platform_class
from evabench.seeding import derive_rng

STOCHASTIC_AGREEMENT = 0.8
"""Share of sampled episodes whose outcome must agree for a stochastic policy."""


@dataclass
class VerifyReport:
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    rows: list[dict[str, Any]] = field(default_factory=list)
    label_rows: list[dict[str, Any]] = field(default_factory=list)
    """Feasibility labels re-run by the oracle (feasibility.rerun_sample, and rerun_in_search)."""
    seconds_per_episode: float | None = None
    stochastic: bool = False
    recorded_cpu: str | None = None
    """The CPU model the run was recorded on, where it is not this machine's: then only outcomes are compared."""
    replayed: list[Replayed] = field(default_factory=list)
    """Every episode replayed from its actions (`--replay`; evabench.audit.replay)."""
    replay_seconds: float | None = None
    differences: list[str] = field(default_factory=list)
    """Replayed episodes whose outcome differs on this machine's other platform class (not tampering)."""
    flips: dict[str, list[tuple[bool, bool]]] = field(default_factory=dict)
    """(recorded success, success now) of each episode whose success differs, by how it was run again
    ('replayed', 're-run')."""

    @property
    def ok(self) -> bool:
        if self.problems or self.differences or not all(r["agree"] for r in self.label_rows):
            return False
        if self.stochastic:
            return self.agreement >= STOCHASTIC_AGREEMENT
        return all(r["agree"] for r in self.rows)

    @property
    def verdict(self) -> str:
        """One line: whether the result holds up, and what was compared to say so."""
        checked = []
        if self.replayed:
            replayable = [r for r in self.replayed if r.replayable]
            identical = sum(r.identical for r in replayable)
            text = f"{len(replayable)} episodes replayed from their actions"
            text += ", every one identical" if identical == len(replayable) else f", {identical} identical"
            if len(replayable) < len(self.replayed):
                text += f" ({len(self.replayed) - len(replayable)} keep no actions)"
            checked.append(text)
        if self.rows:
            same = sum(all(r["same"].values()) for r in self.rows)
            text = f"{len(self.rows)} re-run with the policy"
            text += ", every one identical" if same == len(self.rows) else f", {same} identical"
            explained = [r["why"] for r in self.rows if r.get("why")]
            if explained and same < len(self.rows):
                text += f" (the others: {'; '.join(dict.fromkeys(explained))})"
            checked.append(text)
        detail = f": {'; '.join(checked)}" if checked else " (integrity only)"
        if not self.ok:
            return "NOT verified" + detail
        if self.recorded_cpu and self.rows and not all(all(r["same"].values()) for r in self.rows):
            return "verified by outcome (recorded on another CPU model)" + detail
        return "verified" + detail

    @property
    def agreement(self) -> float:
        return sum(r["agree"] for r in self.rows) / len(self.rows) if self.rows else 1.0


class _Replay:
    """An executor that must never be asked for an episode: every one is already recorded."""

    def submit(self, job):
        raise RuntimeError(f"episode {job.key} is planned but not recorded")

    def next_completed(self):
        raise RuntimeError("nothing to run")

    def close(self):
        pass


def check_integrity(run: Path, spec, submission, summary, manifest, records) -> list[str]:
    from evabench.audit.feasibility import check_labels
    from evabench.harness.feasible import problems as oracle_problems
    from evabench.harness.run import Campaign, Selection
    from evabench.harness.summary import records_digest, summarize

    problems = []
    if summary["spec"]["hash"] != spec.hash:
        problems.append(
            f"summary.json: spec hash {summary['spec']['hash'][:12]} does not match {spec.source.name} "
            f"({spec.hash[:12]}): the spec changed or the summary was edited"
        )
    named = summary["spec"]
    if (named["name"], named["version"], named["seed"]) != (spec.name, spec.version, spec.seed):
        problems.append(
            f"summary.json: names spec {named['name']} v{named['version']} (seed {named['seed']}), but hash "
            f"{spec.hash[:12]} is {spec.name} v{spec.version} (seed {spec.seed})"
        )
    if summary["records_sha256"] != records_digest(records):
        problems.append("summary.json: records_sha256 does not match episodes.jsonl (records added, removed or edited)")
    if summary["episodes"] != len(records):
        problems.append(f"summary.json: says {summary['episodes']} episodes, episodes.jsonl holds {len(records)}")
    problems += check_sequential(spec, manifest, summary, records)
    problems += oracle_problems(records, spec.protocol.feasibility is not None)
    campaign = Campaign(spec, Selection.parse(manifest.get("only"), spec), done={r["key"]: r for r in records})
    try:
        replayed = campaign.run(_Replay(), lambda r: None)
    except (RuntimeError, UserError) as exc:
        problems.append(f"episodes.jsonl does not hold the spec's protocol: {exc}")
        return problems
    again = summarize(replayed, spec, submission, campaign.logs, summary["provenance"])
    for section in ("suites", "searches", "arms", "arm_searches"):
        if not same_numbers(again.get(section), summary.get(section)):
            problems.append(f"summary.json: '{section}' does not follow from the episodes (the summary was edited)")
    return problems + check_labels(run, summary, records)


def check_sequential(spec, manifest, summary, records) -> list[str]:
    """Under a spec's sequential rule, a run holds exactly the episodes the rule asks for: its decisions are
    recomputed from the recorded outcomes, task by task and phase by phase in plan order, and a phase that
    lacks an episode the rule needed, or holds episodes past where it stopped, is named; the summary's
    `sequential` section must follow from the records."""
    from evabench.harness import sequential as seq
    from evabench.harness.run import Campaign, Selection
    from evabench.harness.summary import sequential_section

    settings = spec.protocol.sequential
    if settings is None:
        extra = "sequential" in summary
        return ["summary.json: has a 'sequential' section, but the spec sets no sequential rule"] if extra else []
    campaign = Campaign(spec, Selection.parse(manifest.get("only"), spec))
    planned = []
    for suite, task in campaign.tasks():
        planned += [(suite.name, task, None, "clean")]
        planned += [
            (suite.name, task, v, p) for v in campaign.variations_for(suite.name, task) for p in ("random", "best")
        ]
    recorded = seq.by_phase(records, settings.phases)
    problems = []
    for suite, task, variation, phase in planned:
        if phase not in settings.phases:
            continue
        why = seq.misrecorded(recorded.pop((suite, task, variation, phase), {}), settings.rule,
                              seq.planned(spec, suite, phase))  # fmt: skip
        if why:
            problems.append(f"episodes.jsonl: {suite} task {task} {variation or 'clean'} {phase} phase: {why}")
    for suite, task, variation, phase in sorted(recorded, key=str):
        problems.append(f"episodes.jsonl: {suite} task {task} {variation or 'clean'} {phase} phase: not in the plan")
    if not same_numbers(sequential_section(records, spec), summary.get("sequential")):
        problems.append("summary.json: 'sequential' does not follow from the episodes (the summary was edited)")
    return problems


def same_numbers(a: Any, b: Any, tolerance: float = PLAN_TOLERANCE) -> bool:
    """Equal JSON values, floats to a relative `tolerance` (a search's distributions are planned to about
    1e-14 on another CPU: run.PLAN_TOLERANCE); everything else exactly."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same_numbers(a[k], b[k], tolerance) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same_numbers(x, y, tolerance) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) or isinstance(b, float):
        numbers = all(isinstance(v, int | float) and not isinstance(v, bool) for v in (a, b))
        return numbers and math.isclose(a, b, rel_tol=tolerance, abs_tol=1e-12)
    return a == b


def version_warnings(summary) -> list[str]:
    out = []
    for name, recorded in summary["provenance"]["packages"].items():
        try:
            now = metadata.version(name)
        except metadata.PackageNotFoundError:
            now = None
        if now != recorded:
            out.append(f"{name}: recorded with {recorded}, verifying with {now}")
    import os

    if os.environ.get("MUJOCO_GL") != summary["provenance"]["mujoco_gl"]:
        out.append(f"MUJOCO_GL: recorded {summary['provenance']['mujoco_gl']}, now {os.environ.get('MUJOCO_GL')}")
    from evabench.sim.render import gl_strings

    now_gl = gl_strings()
    for key in ("vendor", "renderer", "version"):
        now = now_gl.get(key) if now_gl else None
        recorded = [s["gl"].get(key) for s in _recorded(summary) if s.get("gl") and s["gl"].get(key) != now]
        if recorded:
            listed = "' and '".join(dict.fromkeys(str(v) for v in recorded))
            out.append(f"GL {key}: recorded '{listed}', now '{now}' (images may differ bit for bit)")
    recorded_cpu = other_cpu(summary)
    if recorded_cpu:
        here, mine = platform_class(), here_class()
        why = "; ".join(dict.fromkeys(d for s in _recorded(summary) if numbers_class(s) != mine
                                      for d in class_differences(s.get("machine", {}).get("class"), here)))  # fmt: skip
        out.append(
            f"CPU: recorded on '{recorded_cpu}', verifying on '{mine}' (another platform class: {why}; "
            "OpenBLAS, llvmpipe and torch pick other kernels there, so the last digits differ, physics included, "
            "and only outcomes are compared; a spec whose render profile pins the numerics (version 3 on) gives "
            "the same bits on any x86-64-v3 CPU)"
        )
    if any(s.get("unrecorded") for s in summary["provenance"].get("sessions", [])):
        out.append("the run was resumed from episodes whose machine nobody recorded (made before sessions.jsonl)")
    return out


def _recorded(summary) -> list[dict]:
    """The provenance and every session that recorded into the run (resume.begin_session; absent before
    2026-12-20): a resumed run's episodes may come from several machines."""
    provenance = summary["provenance"]
    return [provenance, *provenance.get("sessions", [])]


def other_cpu(summary) -> str | None:
    """The numbers classes the summary's episodes were recorded in that are not this machine's ("A' and 'B"
    where a resumed run was recorded in two), or None where every one is this machine's: a CPU model, or for a
    run whose render profile pins the numerics, any x86-64-v3 CPU with the same pinned libraries
    (numerics.numbers_class)."""
    return "' and '".join(other_cpus(_recorded(summary), here_class())) or None


def here_class() -> str | None:
    """This process's numbers class, as a session recorded here would have it."""
    from evabench.harness.summary import machine
    from evabench.sim.render import gl_strings

    return numbers_class({"machine": machine(), "gl": gl_strings()})


def sample(records: list[dict[str, Any]], n: int, seed: int) -> list[dict[str, Any]]:
    """n records drawn from every phase in turn, reproducibly for a seed."""
    rng = derive_rng(seed, "verify")
    by_phase: dict[str, list] = defaultdict(list)
    for r in sorted(records, key=lambda r: r["key"]):
        by_phase[r["phase"]].append(r)
    pools = {p: list(rng.permutation(len(rs))) for p, rs in sorted(by_phase.items())}
    chosen = []
    while len(chosen) < n and any(pools.values()):
        for phase, order in pools.items():
            if order and len(chosen) < n:
                chosen.append(by_phase[phase][order.pop(0)])
    return chosen


def replay_findings(rows: list[Replayed], same_platform: bool) -> tuple[list[str], list[str]]:
    """What replayed episodes show: problems (what cannot hold on any machine, or on the recording platform
    class) and, recorded elsewhere, the outcome differences that the other platform may explain."""
    problems, differences = [], []
    for row in rows:
        where = f"episodes.jsonl: {row.key}"
        problems += [f"{where}: {p}" for p in row.problems]
        if not row.replayable or row.problems:
            continue
        told = []
        if not row.outcome_same:
            told.append(f"its actions give {'success' if row.success else 'failure'} at step {row.steps}")
        if row.first_difference is not None:
            told.append(f"its recorded states do not follow from its actions from step {row.first_difference}")
        elif row.path_mm is None or row.path_mm > 0:
            off = "it ends elsewhere" if row.path_mm is None else f"up to {row.path_mm:g} mm off"
            told.append(f"its recorded path does not follow from its actions ({off})")
        if not row.applied_same:
            told.append("its variation's recorded effect is not what its parameters give")
        if not told:
            continue
        if same_platform:
            problems.append(f"{where}: replayed, {'; '.join(told)}")
        elif not row.outcome_same:
            differences.append(f"{where}: replayed on another CPU model, {'; '.join(told)}")
    return problems, differences


def timed_out(record_or_error: dict[str, Any] | str | None) -> bool:
    """Whether an episode ended because a policy call ran past its timeout (episode.describe's wording)."""
    error = record_or_error.get("error") if isinstance(record_or_error, dict) else record_or_error
    return bool(error) and error.startswith("policy timed out")


def why_differs(record: dict[str, Any], again, replay: Replayed | None) -> str | None:
    """Where a policy re-run first left its record: the physics, the policy's inputs (the renderer), or its
    actions on identical inputs (its numerics); None where the record keeps no digests to tell."""
    if "observations" not in record or "states" not in record:
        return None
    if replay is not None and (replay.problems or replay.first_difference is not None):
        step = replay.first_difference
        return "the physics differs (replay)" + (f" from step {step}" if step is not None else "")
    first = first_mismatch(record["states"], again.states)
    calls = first_mismatch(record["observations"], again.observations)
    recorded = np.array(record["actions"], dtype=np.float64).reshape(-1, 7)
    action = first_mismatch([a.tobytes() for a in recorded], [a.tobytes() for a in again.actions])
    call_step = again.observation_steps[min(calls, len(again.observation_steps) - 1)] if calls is not None else None
    events = [(s, w) for s, w in ((first, "state"), (call_step, "inputs"), (action, "actions")) if s is not None]
    if not events:
        return "identical inputs, actions and states at every step"
    step, what = min(events, key=lambda e: (e[0], ("state", "inputs", "actions").index(e[1])))
    if what == "state":
        return f"the physics differs from step {step}"
    if what == "inputs":
        return f"the policy's inputs differ from step {step} on an identical simulator state (the renderer)"
    return f"the policy's actions differ from step {step} on identical inputs (its numerics)"


def stood_in(manifest: dict[str, Any], key: str, used: Path) -> list[str]:
    """A line where `used` is not the path run.json records under `key`."""
    recorded = Path(manifest[key])
    return [] if used == recorded else [f"run.json's {key[:-5]} {recorded} is not here: read {used} instead"]


def verify_run(
    run: Path,
    n: int,
    seed: int = 0,
    spec_path: Path | None = None,
    submission_path: Path | None = None,
    *,
    replay: bool = False,
    workers: int | None = None,
) -> VerifyReport:
    """Check a run folder: integrity always; every episode replayed with `replay`; n re-run with the policy."""
    from evabench.audit.feasibility import rerun_in_search, rerun_sample
    from evabench.harness.work import Worker, WorkerConfig, job_from
    from evabench.spec import load_spec
    from evabench.submission import load_submission

    summary, manifest, records, problems = load_run(run)
    check_manifest(run, manifest)
    report = VerifyReport(problems=problems)
    # A run made in another checkout (a leaderboard result) names paths that are not here: the spec and the
    # submission of the same names in this one stand in (the integrity check holds the spec to the summary's hash).
    if spec_path is None:
        spec_path = spec_path_of(run, manifest, summary)
        report.warnings += stood_in(manifest, "spec_path", spec_path)
    if submission_path is None:
        submission_path = submission_path_of(run, manifest, summary)
        report.warnings += stood_in(manifest, "submission_path", submission_path)
    spec = load_spec(spec_path)
    submission = load_submission(submission_path)
    report.problems += check_integrity(run, spec, submission, summary, manifest, records)
    if all_died_with_their_workers(records):
        report.problems.append(
            f"episodes.jsonl: all {len(records)} episodes died with their worker processes: nothing ran, so there "
            "is nothing to verify (the policy probably cannot start: run check-policy)"
        )
    report.warnings += version_warnings(summary)
    report.recorded_cpu = other_cpu(summary)
    if report.problems:
        return report
    chosen = sample(records, n, seed) if n > 0 else []
    to_replay = records if replay else chosen
    if to_replay:
        began = time.perf_counter()
        rows = replay_records(spec.source, to_replay, workers=workers)
        report.replay_seconds = time.perf_counter() - began
        problems, report.differences = replay_findings(rows, report.recorded_cpu is None)
        report.problems += problems
        if replay:
            report.replayed = rows
        report.flips["replayed"] = replay_flips(to_replay, rows)
    by_key = {row.key: row for row in rows} if to_replay else {}
    if n <= 0 or report.problems:
        return report
    worker = Worker(WorkerConfig(spec_path=spec.source, submission_path=submission.folder))
    report.stochastic = not worker.policy.interface.deterministic
    outcome_only = report.stochastic or report.recorded_cpu is not None
    began = time.perf_counter()
    try:
        for record in chosen:
            outcome = worker.run(job_from(record, spec))
            again = {
                "success": outcome.success,
                "steps": outcome.steps,
                "actions_sha256": rec.actions_sha256(outcome.actions),
                "eef": rec.downsample(outcome.eef),
            }
            same = {
                "success": again["success"] == record["success"],
                "steps": again["steps"] == record["steps"],
                "actions": again["actions_sha256"] == record["actions_sha256"],
                "trajectory": len(again["eef"]) == len(record["eef"])
                and np.allclose(again["eef"], record["eef"], atol=1e-4),
            }
            agree = same["success"] if outcome_only else all(same.values())
            why = why_differs(record, outcome, by_key.get(record["key"])) if not all(same.values()) else None
            if timed_out(record) and not timed_out(outcome.error):
                # A call that ran past its timeout on a loaded machine need not do so again: the episode is
                # reported as it ran now, and is not held against the result (replay checks what it recorded).
                agree, why = True, f"timed out when recorded ({record['error']}), not when re-run"
            report.rows.append({"key": record["key"], "recorded": record, "again": again, "same": same, "agree": agree,
                                "why": why})  # fmt: skip
        searched = rerun_in_search(worker, spec, records, n, seed, outcome_only=report.recorded_cpu is not None)
    finally:
        worker.close()
    for row in searched:
        if not row["agree"]:
            report.problems.append(f"episodes.jsonl: {row['key']}: its oracle outcome ({row['label']}) is not what the "
                                   f"oracle does at its configuration now ({row['now']})")  # fmt: skip
    report.flips["re-run"] = [(row["recorded"]["success"], row["again"]["success"]) for row in report.rows
                              if not row["same"]["success"]]  # fmt: skip
    report.seconds_per_episode = (time.perf_counter() - began) / max(1, len(report.rows))
    # Labels are made after the run, by a command whose machine the summary does not keep: where any of the
    # run's sessions is another CPU's, so may the labelling's have been.
    report.label_rows, warnings = rerun_sample(run, spec, summary, records, n, seed,
                                               outcome_only=report.recorded_cpu is not None)  # fmt: skip
    report.label_rows += searched
    report.warnings += warnings
    return report


def replay_flips(records: list[dict[str, Any]], rows: list[Replayed]) -> list[tuple[bool, bool]]:
    """(recorded success, replayed success) of each replayed episode whose success differs from its record."""
    recorded = {r["key"]: r["success"] for r in records}
    return [
        (recorded[row.key], row.success) for row in rows if row.success is not None and row.success != recorded[row.key]
    ]


FLIP_LEVEL = 0.05
"""The sign test's level in flip_statement."""


def flip_statement(flips: list[tuple[bool, bool]], how: str) -> str | None:
    """One line on the episodes whose success changed when run again `how`: how many went each way, and the
    exact two-sided sign test of that split. Numeric noise tips an episode on the edge either way with about
    equal odds; a result whose failures were made successes flips one way only. With few flips the test cannot
    tell, and the line says so by its probability."""
    if not flips:
        return None
    n = len(flips)
    up = sum(1 for before, now in flips if not before and now)
    p = min(1.0, 2 * sum(math.comb(n, i) for i in range(min(up, n - up) + 1)) / 2**n)
    verdict = "consistent with" if p >= FLIP_LEVEL else "not consistent with"
    return (
        f"{n} outcome{'s' if n > 1 else ''} {how} differ{'' if n > 1 else 's'} from the record: {up} recorded "
        f"failure{'s' if up != 1 else ''} succeed{'' if up != 1 else 's'} now, {n - up} recorded "
        f"success{'es' if n - up != 1 else ''} fail{'' if n - up != 1 else 's'} now; a split at least this "
        f"uneven has probability {p:.3g} where each flip goes either way with equal odds (two-sided sign test): "
        f"{verdict} numeric noise at the {FLIP_LEVEL:.0%} level"
    )


def print_report(report: VerifyReport, run: Path) -> None:
    for warning in report.warnings:
        print(f"warning: {warning}")
    for problem in report.problems:
        print(f"TAMPERED: {problem}")
    for difference in report.differences:
        print(f"DIFFERS: {difference}")
    if report.replayed:
        print_replay(report)
    width = max([58] + [len(row["key"]) for row in report.rows] + [len(_label_key(row)) for row in report.label_rows])
    if report.rows:
        print(f"{'episode':{width}s} {'success':>9s} {'steps':>9s} {'actions':>8s} {'path':>5s}")
        for row in report.rows:
            r, a, s = row["recorded"], row["again"], row["same"]
            mark = {True: "=", False: "!"}
            print(
                f"{row['key']:{width}s} {str(r['success'])[0]}{mark[s['success']]}{str(a['success'])[0]:>7s} "
                f"{r['steps']:>4d}{mark[s['steps']]}{a['steps']:<4d} {mark[s['actions']]:>8s} "
                f"{mark[s['trajectory']]:>5s}"
            )
        print(f"{len(report.rows)} episodes re-run, {report.seconds_per_episode:.2f} s each")
        if line := flip_statement(report.flips.get("re-run", []), "re-run"):
            print(line)
        if report.stochastic:
            print(
                f"stochastic policy: outcomes agree on {report.agreement:.0%} "
                f"(tolerance: at least {STOCHASTIC_AGREEMENT:.0%})"
            )
    if report.label_rows:
        print(f"{'feasibility label re-run by the oracle':{width}s} {'success':>9s} {'steps':>9s} {'actions':>8s}")
        for row in report.label_rows:
            mark = {k: "=" if v else "!" for k, v in row["same"].items()}
            print(f"{_label_key(row):{width}s} {mark['success']:>9s} {mark['steps']:>9s} "
                  f"{mark['actions_sha256']:>8s}")  # fmt: skip
    print(f"{run}: {report.verdict}")


def print_replay(report: VerifyReport) -> None:
    """A line for each replayed episode that is not identical to its record, then the counts."""
    rows = report.replayed
    odd = [r for r in rows if r.replayable and not r.identical]
    if odd:
        width = max(len(r.key) for r in odd)
        print(f"{'replayed episode':{width}s} {'outcome':>8s} {'first state off':>15s} {'path (mm)':>9s}")
        for r in odd:
            first = "-" if r.first_difference is None else str(r.first_difference)
            path = "ends elsewhere" if r.path_mm is None else f"{r.path_mm:g}"
            print(f"{r.key:{width}s} {'=' if r.outcome_same else '!':>8s} {first:>15s} {path:>9s}")
    replayable = [r for r in rows if r.replayable]
    notes = sorted({r.note for r in rows if r.note})
    text = (
        f"{len(replayable)} of {len(rows)} episodes replayed from their actions in {report.replay_seconds:.0f} s: "
        f"{sum(r.identical for r in replayable)} identical, {sum(r.outcome_same for r in replayable)} with the "
        "recorded outcome"
    )
    print(text + (f" ({'; '.join(notes)})" if notes else ""))
    if line := flip_statement(report.flips.get("replayed", []), "replayed"):
        print(line)


def _label_key(row) -> str:
    return f"{row['key']} ({row['label']})"
