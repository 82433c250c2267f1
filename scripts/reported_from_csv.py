"""Write leaderboard/reported/eva-vla-table1.json from the Eva-VLA paper's Table 1, transcribed as a CSV.

    .venv/bin/python scripts/reported_from_csv.py [CSV] [--out JSON]

CSV defaults to ../shared/paper/eva-vla-table1.csv (beside the repository), JSON
to leaderboard/reported/eva-vla-table1.json. The CSV has one row per model,
suite (or `avg`) and variation, failure rates in percent; `clean` has one number
(in `random`). Every cell becomes a cell of the JSON (schema
evabench/schemas/reported.schema.json), so the same CSV always gives the same
bytes (tests/leaderboard/test_reported_table.py checks the committed file).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CSV = REPO.parent / "shared" / "paper" / "eva-vla-table1.csv"
OUT = REPO / "leaderboard" / "reported" / "eva-vla-table1.json"
SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
AVERAGE = "avg"
VARIATIONS = ("rotation", "illumination", "patch")
DISPLAY_NAMES = {"pi0.5": "π0.5"}
"""How the site writes a model whose CSV name is plain ASCII."""
SOURCE = {
    "short": "Liu et al., Eva-VLA",
    "title": "Eva-VLA: Evaluating Vision-Language-Action Models' Robustness Under Real-World Physical Variations",
    "arxiv": "2509.18953",
    "url": "https://arxiv.org/abs/2509.18953",
    "table": "Table 1",
    "metric": (
        "failure rate (%) on LIBERO per suite (Spatial, Object, Goal, Long) and averaged over the four "
        "(the paper's Avg column); Rand. = parameters uniform over the bounds, Best = sampled from the "
        "CMA-ES-optimized distribution"
    ),
}
NOTES = (
    'Published numbers, not reproduced by evabench: every cell of Table 1 ("Main Results") of Liu et al., '
    "Eva-VLA, arXiv 2509.18953, as transcribed from the paper's LaTeX source into shared/paper/eva-vla-table1.csv. "
    "Written by scripts/reported_from_csv.py from that file; edit the CSV and run the script, not this file."
)


def read_rows(path: Path) -> list[dict[str, str]]:
    """The CSV's rows (its '#' header comments skipped)."""
    with path.open(encoding="utf-8", newline="") as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def number(row: dict[str, str], column: str, where: str) -> float:
    try:
        value = float(row[column])
    except (TypeError, ValueError):
        raise SystemExit(f"error: {where}: '{column}' is not a number (got {row[column]!r})") from None
    if not 0 <= value <= 100:
        raise SystemExit(f"error: {where}: '{column}' is not a percentage (got {value})")
    return value


def document(rows: list[dict[str, str]]) -> dict:
    """The reported file's JSON document: models in the CSV's order, every cell from its row."""
    models: dict[str, dict] = {}
    for line, row in enumerate(rows, start=1):
        where = f"data row {line} ({row['model']}, {row['suite']}, {row['variation']})"
        model, suite, variation = row["model"], row["suite"], row["variation"]
        if suite not in (*SUITES, AVERAGE) or variation not in ("clean", *VARIATIONS):
            raise SystemExit(f"error: {where}: unknown suite or variation")
        entry = models.setdefault(model, {"cells": {}})
        cells = entry["cells"].setdefault(suite, {})
        if variation in cells:
            raise SystemExit(f"error: {where}: appears twice")
        if variation == "clean":
            if row["best"]:
                raise SystemExit(f"error: {where}: clean has one number, in 'random' ('best' must be empty)")
            cells["clean"] = number(row, "random", where)
        else:
            cells[variation] = {"random": number(row, "random", where), "best": number(row, "best", where)}
    out = []
    for model, entry in models.items():
        cells = entry["cells"]
        expected = [*SUITES, AVERAGE]
        for suite in expected:
            missing = [v for v in ("clean", *VARIATIONS) if v not in cells.get(suite, {})]
            if missing:
                raise SystemExit(f"error: {model}, {suite}: no row for {', '.join(missing)}")
        out.append({
            "name": model.lower(),
            "display_name": DISPLAY_NAMES.get(model, model),
            "average": ordered(cells[AVERAGE]),
            "suites": {suite: ordered(cells[suite]) for suite in SUITES},
        })  # fmt: skip
    return {
        "schema": "evabench.reported/1",
        "source": SOURCE,
        "reproduced": False,
        "notes": NOTES + average_note(out),
        "per_suite": {"available": True},
        "models": out,
    }


def average_note(models: list[dict]) -> str:
    """A sentence on the cells where the paper's Avg is further from the mean of its four suites than rounding."""
    off = []
    for model in models:
        for variation in ("clean", *VARIATIONS):
            for phase in (None,) if variation == "clean" else ("random", "best"):
                values = [_value(model["suites"][s], variation, phase) for s in SUITES]
                mean, printed = sum(values) / len(values), _value(model["average"], variation, phase)
                if abs(mean - printed) > 0.5 + 1e-9:  # the paper rounds some to whole numbers
                    off.append(f"{model['display_name']} {variation}{' ' + phase if phase else ''} "
                               f"({printed:g}, mean {mean:g})")  # fmt: skip
    if not off:
        return ""
    return (
        " The averages are the paper's Avg column as printed; in these cells it differs from the mean of the four "
        "suites by more than rounding: " + "; ".join(off) + "."
    )


def _value(cells: dict, variation: str, phase: str | None) -> float:
    return cells[variation] if phase is None else cells[variation][phase]


def ordered(cells: dict) -> dict:
    return {key: cells[key] for key in ("clean", *VARIATIONS)}


def render(rows: list[dict[str, str]]) -> str:
    """The file's text: the document as indented JSON (keys in a fixed order), ending in a newline."""
    return json.dumps(document(rows), indent=1, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("csv", nargs="?", type=Path, default=CSV, help=f"default: {CSV}")
    parser.add_argument("--out", type=Path, default=OUT, help=f"default: {OUT.relative_to(REPO)}")
    args = parser.parse_args(argv)
    if not args.csv.is_file():
        print(f"error: {args.csv}: no such file", file=sys.stderr)
        return 2
    text = render(read_rows(args.csv))
    args.out.write_text(text, encoding="utf-8")
    print(f"wrote {args.out} ({text.count('display_name')} models) from {args.csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
