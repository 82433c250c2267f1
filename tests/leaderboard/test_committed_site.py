"""The committed site/ is exactly what `bash scripts/build_site.sh` builds from leaderboard/ now, byte for byte,
so the published site never drifts from the results it shows."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers import REPO

SITE = REPO / "site"
REBUILD = (
    "rebuild it from the repository root with `bash scripts/build_site.sh` (that is, `.venv/bin/evabench leaderboard "
    "--results leaderboard --specs benchmark_specs --out site --strict`) and commit site/ (`git add site`)"
)


def files(folder: Path) -> dict[str, Path]:
    return {p.relative_to(folder).as_posix(): p for p in sorted(folder.rglob("*")) if p.is_file()}


def differences(committed: Path, built: Path) -> list[str]:
    """Every file that differs between the two sites, each with how."""
    old, new = files(committed), files(built)
    out = [f"{name}: in site/ but not built" for name in sorted(old.keys() - new.keys())]
    out += [f"{name}: built but not in site/" for name in sorted(new.keys() - old.keys())]
    out += [
        f"{name}: different bytes" for name in sorted(old.keys() & new.keys())
        if old[name].read_bytes() != new[name].read_bytes()
    ]  # fmt: skip
    return out


@pytest.mark.slow
def test_the_committed_site_is_what_a_rebuild_gives(committed_build):
    assert SITE.is_dir(), f"site/ is missing: {REBUILD}"
    built, report = committed_build
    found = differences(SITE, built)
    shown = found[:30] + ([f"... and {len(found) - 30} more"] if len(found) > 30 else [])
    left_out = [f"leaderboard/{r.name}: {p}" for r in report.rejected for p in r.problems]
    left_out += [f"leaderboard/reported/{file}: {p}" for file, problems in report.reported_rejected for p in problems]
    listed = "\n  ".join(shown)
    also = ("\nthe build leaves out (see test_build's check of the committed results):\n  " + "\n  ".join(left_out)
            if left_out else "")  # fmt: skip
    assert not found, (
        f"site/ is not what leaderboard/ builds now ({len(found)} files differ):\n  {listed}\n{REBUILD}{also}"
    )


def test_a_difference_is_named_file_by_file(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for folder in (a, b):
        (folder / "data").mkdir(parents=True)
        (folder / "index.html").write_text("same")
    (a / "data" / "old.json").write_text("{}")
    (b / "data" / "new.json").write_text("{}")
    (b / "index.html").write_text("other")
    assert differences(a, b) == [
        "data/old.json: in site/ but not built",
        "data/new.json: built but not in site/",
        "index.html: different bytes",
    ]
