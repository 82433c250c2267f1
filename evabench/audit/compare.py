"""`evabench compare RUN_A RUN_B`: did the episodes two runs share come out the same?

Two runs of one spec by one submission plan the same episodes under the same
keys (the search is a function of the episodes before it). For a deterministic
policy, an episode whose action sequence differs says that something between
the runs (code, packages, machine, weights) changed what the policy saw or
did. The comparison is per phase and variation; each differing episode is
listed with both outcomes. A run still in progress can be compared: a last
line still being written is left out.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from evabench.errors import UserError
from evabench.harness.resume import MANIFEST

EPISODES = "episodes.jsonl"
LISTED = 20
"""Differing episodes printed one by one (all of them are counted)."""


@dataclass
class Comparison:
    spec_hashes: tuple[str | None, str | None]
    groups: dict[str, list[int]] = field(default_factory=dict)
    """'phase' or 'phase/variation' -> [same, differing] episodes."""
    differing: list[tuple[str, bool, bool]] = field(default_factory=list)
    """(key, success in A, success in B) of each shared episode whose actions differ."""
    only_a: int = 0
    only_b: int = 0

    @property
    def shared(self) -> int:
        return sum(same + differ for same, differ in self.groups.values())

    @property
    def same(self) -> bool:
        return self.spec_hashes[0] == self.spec_hashes[1] and not self.differing


def read_episodes(run: Path) -> dict[str, dict[str, Any]]:
    """A run's records by key; a last line without its newline (being written) is left out."""
    path = run / EPISODES
    try:
        lines = path.read_bytes().split(b"\n")
    except OSError as exc:
        raise UserError(f"{path}: cannot read the run's episodes ({exc.strerror or exc})") from None
    records = {}
    for number, line in enumerate(lines[:-1], start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
            records[record["key"]] = record
        except (json.JSONDecodeError, KeyError, TypeError):
            raise UserError(f"{path}:{number}: not an episode record") from None
    return records


def _spec_hash(run: Path) -> str | None:
    try:
        return json.loads((run / MANIFEST).read_text())["spec_hash"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError):
        return None


def compare_runs(a: Path, b: Path) -> Comparison:
    first, second = read_episodes(a), read_episodes(b)
    result = Comparison(spec_hashes=(_spec_hash(a), _spec_hash(b)))
    for key in sorted(first.keys() & second.keys()):
        x, y = first[key], second[key]
        group = x["phase"] + (f"/{x['variation']}" if x["variation"] else "") + (f"@{x['arm']}" if "arm" in x else "")
        counts = result.groups.setdefault(group, [0, 0])
        if x["actions_sha256"] == y["actions_sha256"]:
            counts[0] += 1
        else:
            counts[1] += 1
            result.differing.append((key, bool(x["success"]), bool(y["success"])))
    result.only_a = len(first.keys() - second.keys())
    result.only_b = len(second.keys() - first.keys())
    return result


def print_comparison(result: Comparison, a: Path, b: Path, stream: TextIO = sys.stdout) -> None:
    def outcome(success: bool) -> str:
        return "success" if success else "failure"

    if result.spec_hashes[0] != result.spec_hashes[1]:
        hashes = ", ".join(str(h)[:12] for h in result.spec_hashes)
        print(f"the runs are of different specs ({hashes}): their episodes do not correspond", file=stream)
    print(f"{'episodes':32s} {'same':>6s} {'differ':>7s}", file=stream)
    for group in sorted(result.groups):
        same, differ = result.groups[group]
        print(f"{group:32s} {same:6d} {differ:7d}", file=stream)
    for key, x, y in result.differing[:LISTED]:
        print(f"differs: {key}  {outcome(x)} in A, {outcome(y)} in B", file=stream)
    if len(result.differing) > LISTED:
        print(f"... and {len(result.differing) - LISTED} more", file=stream)
    print(
        f"{result.shared} shared episodes, {len(result.differing)} with other actions; "
        f"only in A ({a}): {result.only_a}, only in B ({b}): {result.only_b}",
        file=stream,
    )
