"""The site's figures: matplotlib SVGs, byte-identical for the same inputs.

Figures are drawn on `matplotlib.figure.Figure` objects (no pyplot state),
saved with a fixed `svg.hashsalt` (the ids in the file) and without the Date
metadata, text kept as text (`svg.fonttype: none`, no fonts embedded or
fetched). No submitted text (names, notes) goes into a figure.
"""

from __future__ import annotations

import io
from typing import Any

import matplotlib
import pandas as pd
from matplotlib.figure import Figure

from evabench.leaderboard.aggregate import SUITE_LABELS
from evabench.spec import METHOD

RC = {
    "svg.hashsalt": "evabench-leaderboard",
    "svg.fonttype": "none",
    "font.family": "sans-serif",
    "font.size": 9,
    "axes.spines.top": False,
    "axes.spines.right": False,
}
CLEAN_COLOUR = "#1a9641"
PERTURBED_COLOUR = "#d7191c"
SERIES = {
    "population": ("CMA-ES population (failures / candidates)", "#7b3294", "o"),
    "distribution": ("search distribution at generation g (evaluation episodes)", "#2c7bb6", "s"),
}
VARIATION_LABELS = {"rotation": "3D transformation", "illumination": "illumination", "patch": "patch"}


def to_svg(fig: Figure) -> str:
    with matplotlib.rc_context(RC):
        buffer = io.StringIO()
        fig.savefig(buffer, format="svg", metadata={"Date": None}, bbox_inches="tight")
    return buffer.getvalue()


def _figure(width: float, height: float) -> Figure:
    with matplotlib.rc_context(RC):
        return Figure(figsize=(width, height), dpi=100)


def _percent_axis(ax) -> None:
    ax.set_ylim(-3, 103)
    ax.set_ylabel("failure rate (%)")
    ax.grid(True, axis="y", color="#dddddd", linewidth=0.6)


def search_curve(curves: pd.DataFrame, suite: str, variation: str) -> str:
    """Failure rate against generation for one (suite, variation), both series with 95% intervals."""
    with matplotlib.rc_context(RC):
        fig = _figure(5.2, 3.0)
        ax = fig.add_subplot()
        for series, (label, colour, marker) in SERIES.items():
            part = curves[(curves.suite == suite) & (curves.variation == variation) & (curves.series == series)]
            if part.empty:
                continue
            x = part["generation"].to_numpy()
            y = 100 * part["failure_rate"].to_numpy()
            low, high = 100 * part["ci_low"].to_numpy(), 100 * part["ci_high"].to_numpy()
            ax.fill_between(x, low, high, color=colour, alpha=0.12, linewidth=0)
            ax.plot(x, y, marker=marker, color=colour, label=label, linewidth=1.4, markersize=4)
        ax.set_xlabel("generation")
        ax.xaxis.get_major_locator().set_params(integer=True)
        _percent_axis(ax)
        ax.set_title(f"{SUITE_LABELS.get(suite, suite)}: {VARIATION_LABELS.get(variation, variation)}", loc="left")
        ax.legend(loc="lower right", fontsize=7, frameon=False)
        return to_svg(fig)


#: One colour per search on the per-search curves: the spec's own first (black, thicker), then the arms by name.
SEARCH_COLOURS = ("#000000", "#e66101", "#5e3c99", "#1b9e77", "#2c7bb6", "#d7191c", "#e7298a", "#66a61e")


def search_arms_curve(failed: pd.DataFrame, feasible: pd.DataFrame | None, suite: str, variation: str) -> str:
    """Per search, the share of each generation's candidates that failed (and, beside, failed feasibly)."""
    panels = [("failed", failed)] + ([("failed where the oracle succeeded", feasible)] if feasible is not None else [])
    with matplotlib.rc_context(RC):
        fig = _figure(4.2 * len(panels) + 0.6, 3.0)
        axes = fig.subplots(1, len(panels), sharey=True, squeeze=False)[0]
        for ax, (title, curves) in zip(axes, panels, strict=True):
            part = curves[(curves.suite == suite) & (curves.variation == variation)]
            for i, search in enumerate(sorted(set(part["series"]), key=lambda name: (name != METHOD, name))):
                line = part[part.series == search]
                ax.plot(line["generation"].to_numpy(), 100 * line["failure_rate"].to_numpy(), marker="o",
                        markersize=3, linewidth=1.3 if i else 2.0, color=SEARCH_COLOURS[i % len(SEARCH_COLOURS)],
                        label=search)  # fmt: skip
            ax.set_xlabel("generation")
            ax.xaxis.get_major_locator().set_params(integer=True)
            _percent_axis(ax)
            ax.set_ylabel("")
            ax.set_title(f"candidates {title}", loc="left", fontsize=8)
        axes[0].set_ylabel("share of the generation's candidates (%)")
        axes[-1].legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)
        fig.suptitle(f"{SUITE_LABELS.get(suite, suite)}: {VARIATION_LABELS.get(variation, variation)}", x=0.02,
                     ha="left", fontsize=9)  # fmt: skip
        return to_svg(fig)


def scale_curve(curves: pd.DataFrame, suite: str, variation: str) -> str:
    """Failure rate against the ratio by which the final covariance is widened."""
    with matplotlib.rc_context(RC):
        fig = _figure(4.2, 3.0)
        ax = fig.add_subplot()
        part = curves[(curves.suite == suite) & (curves.variation == variation)]
        x = part["ratio"].to_numpy()
        y = 100 * part["failure_rate"].to_numpy()
        err = [y - 100 * part["ci_low"].to_numpy(), 100 * part["ci_high"].to_numpy() - y]
        ax.errorbar(x, y, yerr=err, marker="o", color="#2c7bb6", capsize=3, linewidth=1.4, markersize=4)
        if len(x) and (x > 0).all() and x.max() / x.min() >= 10:
            ax.set_xscale("log")
        ax.set_xticks(x, [f"×{v:g}" for v in x])
        ax.set_xlabel("covariance scale ratio")
        _percent_axis(ax)
        ax.set_title(f"{SUITE_LABELS.get(suite, suite)}: {VARIATION_LABELS.get(variation, variation)}", loc="left")
        return to_svg(fig)


def eef_path(perturbed: dict[str, Any], clean: dict[str, Any] | None) -> str:
    """The end-effector path of the worst episode (red) and its clean pair (green), in 3D."""
    with matplotlib.rc_context(RC):
        fig = _figure(4.6, 4.0)
        ax = fig.add_subplot(projection="3d")
        for record, colour, label in ((clean, CLEAN_COLOUR, "clean"), (perturbed, PERTURBED_COLOUR, "perturbed")):
            if not record or not record["eef"]:
                continue
            xs, ys, zs = zip(*record["eef"], strict=True)
            ax.plot(xs, ys, zs, color=colour, label=label, linewidth=1.6)
            ax.scatter([xs[0]], [ys[0]], [zs[0]], color=colour, marker="o", s=14)
            ax.scatter([xs[-1]], [ys[-1]], [zs[-1]], color=colour, marker="x", s=18)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.tick_params(labelsize=7)
        ax.legend(loc="upper left", fontsize=7, frameon=False)
        ax.set_title("o start, x end", fontsize=7, loc="right")
        return to_svg(fig)


BEFORE_COLOUR = "#92c5de"
AFTER_COLOUR = "#0571b0"
PHASE_LABELS = {"clean": "Clean", "random": "Random", "best": "Best"}


def before_after(groups: list[tuple[str, list[tuple[str, Any, Any]]]]) -> str:
    """Grouped bars, a panel per variation: the failure rate of each phase (Clean, Random, Best) before
    (the baseline) and after (the fine-tuned policy), with 95% intervals. `groups`: per variation, its
    (phase, before cell, after cell), a cell being an `aggregate.Cell` or None."""
    with matplotlib.rc_context(RC):
        fig = _figure(1.9 + 2.2 * len(groups), 3.0)
        axes = fig.subplots(1, len(groups), sharey=True, squeeze=False)[0]
        for ax, (variation, rows) in zip(axes, groups, strict=True):
            x = list(range(len(rows)))
            for offset, side, colour, label in ((-0.2, 1, BEFORE_COLOUR, "before (baseline)"),
                                                (0.2, 2, AFTER_COLOUR, "after (fine-tuned)")):  # fmt: skip
                cells = [row[side] for row in rows]
                y = [100 * c.rate if c is not None else 0.0 for c in cells]
                err = [[100 * (c.rate - c.ci[0]) if c is not None else 0.0 for c in cells],
                       [100 * (c.ci[1] - c.rate) if c is not None else 0.0 for c in cells]]  # fmt: skip
                ax.bar([i + offset for i in x], y, width=0.4, color=colour, label=label, yerr=err, capsize=2,
                       error_kw={"linewidth": 0.8, "ecolor": "#333333"})  # fmt: skip
            ax.set_xticks(x, [PHASE_LABELS.get(phase, phase) for phase, _, _ in rows])
            ax.set_title(VARIATION_LABELS.get(variation, variation), loc="left")
            _percent_axis(ax)
            if ax is not axes[0]:
                ax.set_ylabel("")
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=2, fontsize=7, frameon=False)
        return to_svg(fig)
