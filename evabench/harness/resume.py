"""Continuing a killed run: the run's manifest, and reading back what was recorded.

A run folder holds `run.json` (the resolved spec and submission it was started
with) beside `episodes.jsonl`, and `sessions.jsonl`, one line per `evabench run`
that recorded into it (when, on which machine and GL renderer, from which
commit, after how many episodes), so that a run resumed elsewhere says so. On
`--resume` the spec and submission must be unchanged (the difference is named
otherwise), a torn last line (the run died while writing it) is dropped, and
every other line must pass its schema and digest. The recorded episodes are
then handed to the drivers, which replay them instead of running them: CMA-ES
is deterministic given its seed and the fitness it was told, so replaying the
recorded generations restores each search exactly where it stopped.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from evabench.errors import UserError
from evabench.files import write_atomic
from evabench.harness import records as rec

MANIFEST = "run.json"
SESSIONS = "sessions.jsonl"


def manifest(spec, submission, only: str | None) -> dict[str, Any]:
    return {
        "spec_path": str(spec.source),
        "submission_path": str(submission.folder),
        "spec": spec.to_dict(),
        "spec_hash": spec.hash,
        "submission": submission_fingerprint(submission),
        "only": only,
    }


def submission_fingerprint(submission) -> dict[str, Any]:
    return {
        "name": submission.name,
        "entry": submission.entry,
        "kwargs": submission.kwargs,
        "weights": [list(w) for w in submission.weights],
        "privileged": submission.privileged,
        "cameras": [[c.name, c.height, c.width] for c in submission.cameras],
    }


def write_manifest(out: Path, data: dict[str, Any]) -> None:
    write_atomic(out / MANIFEST, json.dumps(data, indent=1, sort_keys=True) + "\n")


def begin_session(
    out: Path, episodes_before: int, started, git: dict[str, Any], repairs: list[str] = ()
) -> list[dict[str, Any]]:
    """Record that this invocation records into the run `out`; returns every session, the earliest first.

    `repairs`: what this invocation mended in the folder before it began (a torn line dropped), recorded with it.

    A run folder made before sessions were recorded, resumed now, gets a first line saying its earlier
    episodes came from a session nobody recorded.
    """
    from evabench.harness.summary import machine
    from evabench.sim.render import gl_strings

    path = out / SESSIONS
    sessions = []
    if path.exists():
        for line in path.read_text().splitlines(keepends=True):
            if line.endswith("\n"):  # a torn last line (killed while writing it) is not a session
                sessions.append(json.loads(line))
    if episodes_before and not sessions:
        sessions.append({"episodes_before": 0, "unrecorded": True})
    sessions.append({
        "started": started.isoformat(timespec="seconds"),
        "episodes_before": episodes_before,
        "git": git,
        "machine": machine(),
        "gl": gl_strings(),
    } | ({"repairs": list(repairs)} if repairs else {}))  # fmt: skip
    write_atomic(path, "".join(json.dumps(s, sort_keys=True) + "\n" for s in sessions))
    return sessions


def other_cpus(sessions: list[dict[str, Any]], here: str | None) -> list[str]:
    """The numbers classes (numerics.numbers_class: a CPU model, or the pinned x86-64-v3 class) of the recorded
    sessions that are not `here`, in the order they first ran."""
    from evabench.numerics import numbers_class

    seen = [numbers_class(s) for s in sessions if s.get("machine", {}).get("cpu")]
    return [cpu for i, cpu in enumerate(seen) if cpu != here and cpu not in seen[:i]]


def check_unchanged(out: Path, now: dict[str, Any]) -> None:
    path = out / MANIFEST
    if not path.is_file():
        raise UserError(f"{out} has no {MANIFEST}: it is not a run evabench can resume")
    before = json.loads(path.read_text())
    differences = []
    if before["spec_hash"] != now["spec_hash"]:
        differences += [f"spec.{p}" for p in _diff(before["spec"], now["spec"])]
    differences += [f"submission.{p}" for p in _diff(before["submission"], now["submission"])]
    if before.get("only") != now.get("only"):
        differences.append(f"--only (was {before.get('only')!r}, now {now.get('only')!r})")
    if differences:
        raise UserError(
            f"refusing to resume {out}: changed since the run started: {', '.join(differences)}; "
            "start a new run in another folder"
        )


def _diff(a: Any, b: Any, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b)):
            out += _diff(a.get(key), b.get(key), f"{path}.{key}" if path else str(key))
        return out
    return [] if a == b else [path or "(whole)"]


def read_for_resume(
    path: Path, check: Callable[[dict[str, Any], str], None] = rec.check_record, what: str = "episode"
) -> tuple[dict[str, dict[str, Any]], int]:
    """Records on disk by key, after dropping a torn last line; returns (records, bytes of the line dropped).

    Each line must pass `check` (schema and digest; episode records by default, or another sealed
    file's lines, such as feasibility labels), and no `what` may be recorded twice. The torn line is cut
    off only once every other line passed: a refusal leaves the file exactly as it was.
    """
    if not path.exists():
        return {}, 0
    data = path.read_bytes()
    lines = data.split(b"\n")
    torn = len(lines[-1])  # the last line has no newline: the run died while writing it
    if torn:
        lines[-1] = b""
    records: dict[str, dict[str, Any]] = {}
    for number, line in enumerate(lines[:-1], start=1):
        where = f"{path}:{number}"
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            raise UserError(f"{where}: not a JSON record (the file was damaged or edited)") from None
        try:
            check(record, where)
        except rec.RecordError as exc:
            raise UserError(str(exc)) from None
        if record["key"] in records:
            raise UserError(f"{where}: {what} {record['key']} is recorded twice")
        records[record["key"]] = record
    if torn:
        with path.open("r+b") as f:
            f.truncate(len(data) - torn)
            f.flush()
            os.fsync(f.fileno())
    return records, torn
