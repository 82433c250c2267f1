"""A run folder read back: summary.json, run.json and episodes.jsonl, each fault a UserError or a problem line
that names the file (and the line and column where it is not JSON). Used by verify, feasibility, resume's
readers, the leaderboard and adversarial-data alike."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from evabench.errors import UserError, clip
from evabench.harness import records as rec


def read_run_file(run: Path, name: str) -> str:
    """The text of one of a run's files; a missing or unreadable one is a UserError naming it."""
    path = run / name
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserError(f"{run}: not a finished run ({name} missing)") from None
    except UnicodeDecodeError as exc:
        raise UserError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read: {clip(exc.strerror or exc)}") from None


def parse_json(text: str, where: str) -> Any:
    """JSON text, or a UserError naming `where` and the line and column of the fault."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise UserError(f"{where}: not valid JSON (line {exc.lineno}, column {exc.colno})") from None
    except RecursionError:
        raise UserError(f"{where}: not valid JSON (nested too deeply)") from None


def load_run(run: Path) -> tuple[dict[str, Any], dict[str, Any], list[dict[str, Any]], list[str]]:
    """summary, manifest, records, and the integrity problems found while reading them."""
    problems: list[str] = []
    texts = {name: read_run_file(run, name) for name in ("summary.json", "run.json", "episodes.jsonl")}
    summary = parse_json(texts["summary.json"], str(run / "summary.json"))
    manifest = parse_json(texts["run.json"], str(run / "run.json"))
    try:
        rec.check_summary(summary, "summary.json")
    except rec.RecordError as exc:
        raise UserError(str(exc)) from None
    except RecursionError:
        raise UserError(f"{run / 'summary.json'}: nested too deeply") from None
    lines, bad = sealed_lines(texts["episodes.jsonl"], "episodes.jsonl", rec.check_record, "record")
    return summary, manifest, [line for _, line in lines], problems + bad


def sealed_lines(text: str, name: str, check, what: str = "line") -> tuple[list[tuple[str, Any]], list[str]]:
    """Each line of a sealed JSON-lines file (episodes, labels) that `check(line, where)` accepts, with where it
    is ('name:N'), and a problem naming each other line: not JSON, too deeply nested, or refused by `check`
    (a records.RecordError: another schema, or edited since it was sealed)."""
    lines, problems = [], []
    for number, raw in enumerate(text.splitlines(), start=1):
        where = f"{name}:{number}"
        try:
            line = json.loads(raw)
            check(line, where)
        except json.JSONDecodeError as exc:
            problems.append(f"{where}: not a JSON {what} (column {exc.colno})")
            continue
        except rec.RecordError as exc:
            problems.append(str(exc))
            continue
        except RecursionError:
            problems.append(f"{where}: nested too deeply")
            continue
        lines.append((where, line))
    return lines, problems


def check_manifest(run: Path, manifest: Any) -> None:
    if not isinstance(manifest, dict):
        raise UserError(f"{run / 'run.json'}: not a run manifest (expected a JSON object)")
    if not isinstance(manifest.get("only"), str | None):
        raise UserError(f"{run / 'run.json'}: only: must be a selection text or null (got {clip(manifest['only'])})")


def manifest_path(run: Path, manifest: dict[str, Any], key: str, instead: Path | None = None) -> Path:
    """The path run.json records under `key`, else (where that is not here: the run was made in another checkout
    or on another machine) `instead` where it exists; a UserError naming both if neither is."""
    value = manifest.get(key)
    flag = f"--{key[:-5]}"
    if not isinstance(value, str) or not value:
        raise UserError(f"{run / 'run.json'}: {key}: must be a path (got {clip(value)}); name it with {flag}")
    recorded = Path(value)
    if recorded.exists():
        return recorded
    if instead is not None and instead.exists():
        return instead
    tried = f", nor is {instead}" if instead is not None else ""
    raise UserError(f"{run / 'run.json'}: {key}: {recorded} is not here{tried}; name it with {flag}")


def named(summary: Any, part: str) -> str:
    """The name the summary gives its spec or submission ('' where it gives none, or no text)."""
    entry = summary.get(part) if isinstance(summary, dict) else None
    name = entry.get("name") if isinstance(entry, dict) else None
    return name if isinstance(name, str) else ""


def spec_path_of(run: Path, manifest: dict[str, Any], summary: Any) -> Path:
    """The run's spec: the path run.json records, else (a run made in another checkout: every leaderboard
    result) this checkout's spec of the summary's name, which the caller holds to the summary's hash."""
    name = named(summary, "spec")
    return manifest_path(run, manifest, "spec_path", Path("benchmark_specs") / f"{name}.yaml" if name else None)


def submission_path_of(run: Path, manifest: dict[str, Any], summary: Any) -> Path:
    """The run's submission: the path run.json records, else this checkout's of the summary's name."""
    name = named(summary, "submission")
    return manifest_path(run, manifest, "submission_path", Path("submissions") / name if name else None)
