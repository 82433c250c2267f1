"""The site's HTML: jinja2 templates shipped in the package, every value escaped.

Autoescaping is on for every template, so submitted text (a display name, a
note, an author) always shows as text. Numbers are formatted by the filters
below, in percent with one decimal.
"""

from __future__ import annotations

import functools
from importlib import resources
from typing import Any

import jinja2

from evabench.leaderboard.aggregate import Cell

ASSETS = ("site.css", "site.js")


@functools.cache
def environment() -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("evabench.leaderboard", "templates"),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )
    env.filters.update(
        pct=pct, signed=signed, interval=interval, cell_title=cell_title, data_value=data_value, p_value=p_value
    )
    return env


def render(template: str, **context: Any) -> str:
    return environment().get_template(template).render(**context)


def asset(name: str) -> str:
    return resources.files("evabench.leaderboard").joinpath("templates", name).read_text(encoding="utf-8")


def pct(rate: float | None) -> str:
    return "—" if rate is None else f"{100 * rate:.1f}"


def signed(delta: float | None) -> str:
    if delta is None:
        return ""
    points = round(100 * delta, 1)
    if points == 0:
        return "±0.0"
    return f"+{points:.1f}" if points > 0 else f"−{-points:.1f}"


def interval(cell: Cell) -> str:
    if cell.ci is None:
        return ""
    low, high = cell.ci
    return f"{100 * low:.1f}–{100 * high:.1f}"


def cell_title(cell: Cell) -> str:
    if cell.ci is None:
        return "reported by the paper; no interval"
    counts = f"{cell.failures} of {cell.episodes} episodes failed"
    return f"95% Wilson interval: {interval(cell)}% ({counts})"


def data_value(cell: Cell | None) -> str:
    return "" if cell is None or cell.rate is None else repr(round(cell.rate, 6))


def p_value(p: float) -> str:
    """A p-value to three significant digits."""
    return f"{p:.3g}"
