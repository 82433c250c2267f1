"""Bad inputs, generated: every mutation of a real spec or submission gets exit 2 and one clear line.

Each case takes a real document (benchmark_specs/*.yaml, submissions/*/submission.yaml), turns one
field, chosen by a seeded generator, into something bad (a non-finite number, a huge string, deep
nesting, a wrong type, an alias bomb, a duplicate or non-string key, a huge integer) and runs the
CLI on it in a subprocess whose address space is capped: exit 2, one 'error: FILE: FIELD: ...' line
per bad file, no traceback, bounded output. A run's files, truncated, are named with the fault's place.
"""

from __future__ import annotations

import json
import math
import re
import resource
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from evabench.errors import SpecError
from evabench.validation import MAX_ITEMS
from tests.helpers import REPO, SPECS

SEED = 20261216
HANG_GUARD = 20
"""Seconds a CLI call may take per bad document before it counts as hung (a guard, not a timing)."""
MEMORY_CAP = 1 << 30
"""Address space of each CLI process: an alias bomb expanded into an error message needs far more."""
LINE_LIMIT = 1000

SPEC_FILES = sorted(SPECS.glob("*.yaml"))
SUBMISSION_FILES = sorted((REPO / "submissions").glob("*/submission.yaml"))
KINDS = (
    "non_finite", "huge_string", "deep", "wrong_type", "alias_bomb", "duplicate_key", "non_string_key", "huge_int",
    "long_list", "too_long_list",
)  # fmt: skip
PER_DOCUMENT = 2
"""Fields mutated per (document, kind)."""

DEEP = "[" * 1000 + "]" * 1000
ALIAS_BOMB = "[&a [lol, lol, lol, lol, lol, lol, lol, lol, lol], " + ", ".join(
    f"&{name} [" + ", ".join([f"*{prev}"] * 9) + "]" for prev, name in zip("abcdefgh", "bcdefghi", strict=True)
) + "]"  # fmt: skip
PLACEHOLDER = "__evabench_bad_input__"


def cap_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))


def cli(args: list[str], *, cases: int = 1, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "evabench.cli", *args],
        capture_output=True, text=True, cwd=cwd, preexec_fn=cap_memory, timeout=HANG_GUARD * cases,
    )  # fmt: skip


def fields(value: Any, parts: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every field path in a document, except inside policy.kwargs (free-form, passed to the policy)."""
    if parts[:2] == ("policy", "kwargs") and len(parts) > 2:
        return []
    out = [parts] if parts else []
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        out += fields(item, (*parts, key))
    return out


def value_at(raw: Any, parts: tuple[Any, ...]) -> Any:
    for part in parts:
        raw = raw[part]
    return raw


def is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def dotted(parts: tuple[Any, ...]) -> str:
    out = ""
    for part in parts:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def wrong_type(original: Any, rng: np.random.Generator) -> Any:
    """A value of another kind than `original` (never one of the types its field accepts)."""

    def kind(v: Any) -> str:
        return "number" if is_number(v) else type(v).__name__

    candidates = ["text", 7, True, None, ["a", "a"], {"k": 1}]
    others = [c for c in candidates if kind(c) != kind(original)]
    return others[rng.integers(len(others))]


def mutate(raw: dict[str, Any], target: tuple[Any, ...], kind: str, rng: np.random.Generator) -> str:
    """The document's YAML with the field at `target` made bad in the given way."""
    raw = json.loads(json.dumps(raw))  # a deep copy
    *parent_parts, last = target
    parent = raw
    for part in parent_parts:
        parent = parent[part]
    replace: dict[str, str] = {}
    if kind == "non_finite":
        parent[last] = [math.inf, -math.inf, math.nan][rng.integers(3)]
    elif kind == "huge_string":
        parent[last] = "x" * 100_000
    elif kind == "wrong_type":
        parent[last] = wrong_type(parent[last], rng)
    elif kind == "huge_int":
        parent[last] = 10**60
    elif kind == "long_list":  # a problem for each item, where the field is a list
        parent[last] = [{"bad": i} for i in range(MAX_ITEMS)]
    elif kind == "too_long_list":  # refused as it is read: one line
        parent[last] = [{"bad": i} for i in range(MAX_ITEMS + 1)]
    elif kind in ("deep", "alias_bomb"):
        parent[last] = PLACEHOLDER
        replace[PLACEHOLDER] = DEEP if kind == "deep" else ALIAS_BOMB
    elif kind == "duplicate_key":  # the key again, after itself, with the same value
        items = list(parent.items())
        at = [k for k, _ in items].index(last)
        items.insert(at + 1, (f"{last}{PLACEHOLDER}", parent[last]))
        parent.clear()
        parent.update(items)
        replace[f"{last}{PLACEHOLDER}:"] = f"{last}:"
    elif kind == "non_string_key":
        parent[7] = "seven"
    text = yaml.safe_dump(raw, sort_keys=False, width=10**6)
    for old, new in replace.items():
        assert text.count(old) == 1, (old, target)
        text = text.replace(old, new)
    return text


def cases(kind: str, documents: list[Path], tmp_path: Path, folders: bool) -> list[tuple[Path, str]]:
    """(bad file, the mutated field's path) for each document and PER_DOCUMENT fields of it."""
    rng = np.random.default_rng([SEED, KINDS.index(kind)])
    out = []
    if not folders:
        shutil.copytree(SPECS / "patches", tmp_path / "patches")
    for d, document in enumerate(documents):
        raw = yaml.safe_load(document.read_text())
        paths = fields(raw)
        if kind in ("duplicate_key", "non_string_key"):  # a key of a mapping
            paths = [p for p in paths if isinstance(p[-1], str)]
        if kind == "non_finite":  # a number (elsewhere it would be a plain type error)
            paths = [p for p in paths if is_number(value_at(raw, p))]
        for n, i in enumerate(rng.choice(len(paths), size=min(PER_DOCUMENT, len(paths)), replace=False)):
            target = paths[i]
            text = mutate(raw, target, kind, rng)
            if folders:  # a submission lives in a folder named after it
                path = tmp_path / f"{d}-{n}" / raw["name"] / "submission.yaml"
            else:  # specs side by side, with the patch images they name
                path = tmp_path / f"{document.stem}-{n}.yaml"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            reported = dotted((*target[:-1], "7")) if kind == "non_string_key" else dotted(target)
            out.append((path, reported))
    return out


def check_lines(stderr: str, bad: list[tuple[Path, str]], most: int = 1) -> None:
    """One line per bad file (up to `most`, then a count), naming it and a field on the way to or below the
    mutated one."""
    assert "Traceback" not in stderr, stderr[-3000:]
    lines = stderr.splitlines()
    assert len(stderr) <= len(bad) * most * (LINE_LIMIT + 1), "output not bounded"
    for path, field in bad:
        prefix = f"error: {path}: "
        mine = [line for line in lines if line.startswith(prefix)]
        assert 1 <= len(mine) <= most, (path, mine)
        if len(mine) == most > 1:
            assert re.fullmatch(r"and \d+ more problems", mine.pop()[len(prefix) :]), mine
        for line in mine:
            reported = line[len(prefix) :].split(": ", 1)[0]
            assert reported, line
            assert reported.startswith(field) or field.startswith(reported), (line, field)
            assert len(line) <= LINE_LIMIT
        lines = [line for line in lines if not line.startswith(prefix)]
    assert lines == [], "lines naming no bad file"


def most_lines(kind: str) -> int:
    return SpecError.MAX_LINES + 1 if kind == "long_list" else 1


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_mutated_specs_each_get_one_line_from_validate(kind, tmp_path):
    bad = cases(kind, SPEC_FILES, tmp_path, folders=False)
    out = cli(["validate", *(str(p) for p, _ in bad)], cases=len(bad))
    assert out.returncode == 2, out.stderr[-3000:]
    assert out.stdout == ""
    check_lines(out.stderr, bad, most_lines(kind))


CHECK_MANY = """
import contextlib, io, json, sys
from evabench.cli import main
results = []
for folder in sys.argv[1:]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(["check-policy", folder])
    results.append({"rc": rc, "stderr": err.getvalue()})
print(json.dumps(results))
"""


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_mutated_submissions_each_get_one_line_from_check_policy(kind, tmp_path):
    """The real `evabench check-policy` (its main, in one capped process for all the cases)."""
    bad = cases(kind, SUBMISSION_FILES, tmp_path, folders=True)
    out = subprocess.run(
        [sys.executable, "-c", CHECK_MANY, *(str(p.parent) for p, _ in bad)],
        capture_output=True, text=True, cwd=REPO, preexec_fn=cap_memory, timeout=HANG_GUARD * len(bad),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    for (path, field), result in zip(bad, json.loads(out.stdout), strict=True):
        assert result["rc"] == 2, result["stderr"]
        check_lines(result["stderr"], [(path, field)], most_lines(kind))


def test_the_mutations_are_reproducible_and_differ_between_kinds(tmp_path):
    first = cases("wrong_type", SPEC_FILES, tmp_path / "a", folders=False)
    again = cases("wrong_type", SPEC_FILES, tmp_path / "b", folders=False)
    assert [f for _, f in first] == [f for _, f in again]
    assert [p.read_text() for p, _ in first] == [p.read_text() for p, _ in again]
    assert [f for _, f in cases("non_finite", SPEC_FILES, tmp_path / "c", folders=False)] != [f for _, f in first]


def test_an_alias_bomb_is_refused_in_bounded_memory_wherever_a_spec_or_submission_is_read(tmp_path):
    spec = tmp_path / "bomb.yaml"
    smoke = SPECS.joinpath("smoke.yaml").read_text()
    spec.write_text(smoke.replace("description: >", f"description: {ALIAS_BOMB}\nx: >"))
    sub = tmp_path / "bomb" / "submission.yaml"
    sub.parent.mkdir()
    sub.write_text((REPO / "submissions/oracle/submission.yaml").read_text().replace("name: oracle", "name: bomb")
                   .replace("license: MIT", f"license: {ALIAS_BOMB}"))  # fmt: skip
    message = "YAML anchors and aliases (&, *) are not allowed (line "
    smoke_path = str(SPECS / "smoke.yaml")
    for args, where in [
        (["validate", str(spec)], f"error: {spec}: description[0]: {message}"),
        (["run", str(spec), "--submission", str(sub.parent), "--out", str(tmp_path / "run")], f"error: {spec}: "),
        (
            ["run", smoke_path, "--submission", str(sub.parent), "--out", str(tmp_path / "run")],
            f"error: {sub}: license",
        ),
        (["check-policy", str(sub.parent)], f"error: {sub}: license[0]: {message}"),
    ]:
        out = cli(args)
        assert out.returncode == 2, out.stderr[-3000:]
        (line,) = out.stderr.splitlines()
        assert line.startswith(where) and message in line, line
    assert not (tmp_path / "run").exists()


@pytest.fixture
def finished_run(tmp_path):
    """The files of a real committed run: a summary, its manifest, and (for speed) no episodes."""
    run = tmp_path / "run"
    run.mkdir()
    source = REPO / "leaderboard" / "eva-libero-lite" / "oracle"
    for name in ("summary.json", "run.json"):
        (run / name).write_bytes((source / name).read_bytes())
    (run / "episodes.jsonl").write_text("")
    return run


@pytest.mark.parametrize("name", ["summary.json", "run.json"])
def test_a_truncated_run_file_is_named_with_the_place_of_the_fault(finished_run, name, tmp_path):
    rng = np.random.default_rng([SEED, len(name)])
    text = (finished_run / name).read_text()
    for cut in rng.integers(1, len(text) - 1, size=2):
        (finished_run / name).write_text(text[:cut])
        with pytest.raises(json.JSONDecodeError) as info:
            json.loads(text[:cut])
        fault = f"line {info.value.lineno}, column {info.value.colno}"
        expected = f"error: {finished_run / name}: not valid JSON ({fault})"
        for args in (["verify", str(finished_run), "--sample", "0"],
                     ["add-result", str(finished_run), "--submission", "submissions/oracle", "--results",
                      str(tmp_path / "results"), "--sample", "0"]):  # fmt: skip
            out = cli(args)
            assert out.returncode == 2, out.stderr[-3000:]
            assert out.stderr.splitlines() == [expected]
    assert not (tmp_path / "results").exists()


def test_a_deeply_nested_summary_is_refused_in_one_line(finished_run):
    (finished_run / "summary.json").write_text("[" * 100_000 + "]" * 100_000)
    out = cli(["verify", str(finished_run), "--sample", "0"])
    assert out.returncode == 2, out.stderr[-3000:]
    assert out.stderr.splitlines() == [f"error: {finished_run / 'summary.json'}: not valid JSON (nested too deeply)"]


def test_a_broken_episode_line_is_named_and_a_missing_episodes_file_stops_verify(finished_run):
    from evabench.audit.runfolder import load_run
    from evabench.errors import UserError

    (finished_run / "episodes.jsonl").write_text('{"schema": "evabench.episode/1", \n[' + "[" * 100_000 + "\n")
    _, _, records, problems = load_run(finished_run)
    assert records == []
    assert problems == ["episodes.jsonl:1: not a JSON record (column 34)", "episodes.jsonl:2: nested too deeply"]
    (finished_run / "episodes.jsonl").unlink()
    with pytest.raises(UserError, match=r"not a finished run \(episodes.jsonl missing\)$"):
        load_run(finished_run)
