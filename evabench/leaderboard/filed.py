"""`evabench check-result leaderboard/<spec>/<name>`: the check a maintainer runs on a result filed from elsewhere.

A model author runs their policy on their own machine (a GPU host, say) and
files the result folder by pull request. The maintainer's CI has no model and
perhaps no GPU, so it cannot re-run the policy; what it can check, it checks
for every episode:

- everything the site build checks (`results.check_result`): the schemas, the
  spec's hash against the trusted specs (never one the filer sent), the
  manifest and the submission agreeing, every record's digest, the summary's
  aggregates and search logs rebuilt from the records, the feasibility labels;
- coverage: a result of part of the spec is refused unless it is filed as
  partial (`--partial`, which the site shows apart and never ranks);
- replay (`evabench.audit.replay`): every episode's recorded actions stepped again
  with no policy and no rendering must give its recorded outcome, end step,
  states and path. Digests and seals can be recomputed by anyone with
  evabench; the physics cannot be talked into another outcome.

What replay cannot show is that the policy chose the recorded actions: that
takes a re-run of the policy (`evabench verify --sample N` where it can run).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from evabench.audit.replay import Replayed, replay_records
from evabench.audit.verify import flip_statement, other_cpu, replay_findings, replay_flips
from evabench.leaderboard.results import Result, check_result


@dataclass
class FiledCheck:
    folder: Path
    result: Result | None = None
    problems: list[str] = field(default_factory=list)
    """What makes the result unacceptable, each a line naming the file, field or episode."""
    differences: list[str] = field(default_factory=list)
    """Episodes whose replayed outcome differs where the result was recorded on another CPU (not tampering,
    but not checked either)."""
    replayed: list[Replayed] = field(default_factory=list)
    recorded_elsewhere: str | None = None
    """The CPU the result was recorded on, where it is not this machine's (then paths are not compared)."""
    flips: list[tuple[bool, bool]] = field(default_factory=list)
    """(recorded success, replayed success) of each episode whose success differs (verify.replay_flips)."""

    @property
    def ok(self) -> bool:
        return self.result is not None and not self.problems and not self.differences


def check_filed(folder: Path, specs: dict, *, partial: bool = False, workers: int | None = None) -> FiledCheck:
    """Every check a filed result must pass, replay of each episode included (see the module docstring)."""
    check = FiledCheck(folder)
    result, problems = check_result(folder, specs)
    if result is None:
        check.problems = problems
        return check
    check.result = result
    if result.partial and not partial:
        check.problems.append(
            f"a partial result ({result.coverage.describe()}): file it as partial (--partial), so the site shows it "
            "apart and never ranks it, or run the whole spec"
        )
        return check
    check.recorded_elsewhere = other_cpu(result.summary)
    check.replayed = replay_records(result.spec.source, result.records, workers=workers)
    found, check.differences = replay_findings(check.replayed, check.recorded_elsewhere is None)
    check.flips = replay_flips(result.records, check.replayed)
    check.problems += found
    unreplayable = [r.key for r in check.replayed if not r.replayable]
    if unreplayable:
        check.problems.append(
            f"episodes.jsonl: {len(unreplayable)} episodes keep no actions, so they cannot be replayed (recorded "
            f"before 2026-12-21; run the result again), the first {unreplayable[0]}"
        )
    return check


def print_check(check: FiledCheck) -> None:
    for problem in check.problems:
        print(f"REFUSED: {problem}")
    for difference in check.differences:
        print(f"DIFFERS: {difference}")
    if check.replayed:
        rows = check.replayed
        replayable = [r for r in rows if r.replayable]
        line = (
            f"{len(replayable)} of {len(rows)} episodes replayed from their actions: "
            f"{sum(r.identical for r in replayable)} identical, {sum(r.outcome_same for r in replayable)} with "
            "the recorded outcome"
        )
        if check.recorded_elsewhere:
            worst = max((r.path_mm for r in replayable if r.path_mm is not None), default=0.0)
            line += f" (recorded on '{check.recorded_elsewhere}': paths up to {worst:g} mm apart here)"
        print(line)
        if statement := flip_statement(check.flips, "replayed"):
            print(statement)
    verdict = "accepted" if check.ok else "NOT accepted"
    print(f"{check.folder}: {verdict}")
