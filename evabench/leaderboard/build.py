"""`evabench leaderboard --results leaderboard/ --out site/`: build the static site.

The whole site is computed in memory first (path -> bytes), then written, so
what is on disk is exactly one build: the same inputs give byte-identical
files (no timestamps, sorted iteration, SVGs with a fixed hash salt and no
date). Every link is relative, so the site opens from file:// and from any
static host, and nothing is loaded from the network.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import evabench
from evabench.audit.feasibility import LABELS_FILE
from evabench.errors import UserError
from evabench.files import replace_folder
from evabench.harness import cost
from evabench.harness.run import Campaign
from evabench.leaderboard import aggregate as agg
from evabench.leaderboard import before_after, pages, plots
from evabench.leaderboard.ablations import ablation_tables, load_paper_ablations
from evabench.leaderboard.reported import ReportedTable, load_reported
from evabench.leaderboard.results import REPORTED_FOLDER, Rejected, Result, load_results, load_specs, unusable
from evabench.spec import Spec

MARKER = ".evabench-site"
"""A file in every built site: the build replaces a folder only if it holds one (or is empty)."""
PREVIEWS = {"variations": "preview-variations.png", "illumination": "preview-illumination.png"}
DOCS = Path(evabench.__file__).resolve().parents[1] / "docs"
SMOKE_SUFFIX = "-smoke"
"""Specs whose name ends so check the pipeline; the site lists them after the others."""
PAPER_SPEC = "eva-libero-v1"
"""The spec that follows the paper's protocol, which the reported numbers come from."""


@dataclass
class BuildReport:
    included: list[Result] = field(default_factory=list)
    rejected: list[Rejected] = field(default_factory=list)
    reported: list[ReportedTable] = field(default_factory=list)
    reported_rejected: list[tuple[str, list[str]]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    """What did not stop the build but is not shown: spec files that are not specs, before-and-after
    comparisons a result's baseline cannot give (see `before_after`)."""
    files: int = 0
    compared: dict[str, before_after.Comparison] = field(default_factory=dict)
    """The before-and-after comparisons the site shows, by the fine-tuned result's key."""

    @property
    def clean(self) -> bool:
        return not self.rejected and not self.reported_rejected


def build_site(results: Path, out: Path, spec_folders: list[Path]) -> BuildReport:
    """Check every result under `results`, then write the site into `out` from those that pass.

    A result that passes its checks but still cannot be shown (any error while
    its numbers or pages are made) is left out and reported like a rejected one.
    """
    specs, warnings = load_specs(spec_folders)
    accepted, rejected = load_results(results, specs)
    tables, bad_tables = load_reported(results / REPORTED_FOLDER)
    report = BuildReport([], rejected, tables, bad_tables, warnings)
    paper_ablations, bad_ablations = load_paper_ablations(results / REPORTED_FOLDER / "ablations")
    report.reported_rejected += bad_ablations
    files = site_files(accepted, tables, list(specs.values()), report, paper_ablations)
    write_site(out, files)
    report.files = len(files)
    return report


@dataclass
class Shown:
    """A result the site shows: its block in its spec's table and the files of its page."""

    result: Result
    block: agg.Block
    files: dict[str, bytes]


def site_files(
    results: list[Result],
    tables: list[ReportedTable],
    specs: list[Spec],
    report: BuildReport | None = None,
    paper_ablations: list[dict[str, Any]] | None = None,
) -> dict[str, bytes]:
    """Every file of the site, path -> bytes. Results that cannot be shown go to `report.rejected`."""
    report = report if report is not None else BuildReport()
    files: dict[str, bytes] = {}
    common = {
        "paper_ablations": paper_ablations or [],
        "version": evabench.__version__,
        "counts": None,  # known once every result has been tried; a policy page's footer goes without
        "conditions": agg.CONDITIONS,
        "phases": agg.PHASES,
        "suite_labels": agg.SUITE_LABELS,
        "variation_labels": plots.VARIATION_LABELS,
        "condition_labels": dict(agg.CONDITIONS),
        "phase_labels": plots.PHASE_LABELS,
    }
    compared, notes = before_after.comparisons(results, report.rejected)
    report.warnings += notes
    sections, shown = [], []
    for spec, group in spec_groups(results):
        columns = agg.suite_columns(s.name for s in spec.suites)
        conditions = spec_conditions(spec)
        phases = spec_phases(spec)
        page_common = {**common, "conditions": conditions, "phases": phases}
        usable = [shown_result(r, columns, page_common, report, compared) for r in group]
        usable = [v for v in usable if v is not None]
        if not usable:
            continue
        full = [v.block for v in usable if not v.result.partial]
        partial = [v.block for v in usable if v.result.partial]
        agg.mark_worst(full, columns)  # partial results are never ranked: no bold among or against them
        sections.append({**spec_heading(spec), "blocks": full, "partial": partial, "columns": columns,
                         "conditions": conditions, "phases": phases,
                         "cost": spec_cost(spec, [v.result for v in usable])})  # fmt: skip
        shown += usable
    kept = {id(v.result) for v in shown}
    report.included = [r for r in results if id(r) in kept]  # in the order they were loaded
    report.compared = {key: c for key, c in compared.items() if id(c.tuned) in kept and id(c.base) in kept}
    counts = {
        "verified": sum(not v.result.partial for v in shown),
        "partial": sum(v.result.partial for v in shown),
        "reported": sum(len(t.models) for t in tables),
    }
    common["counts"] = counts
    for view in shown:
        files.update(view.files)
    paper = next((spec_heading(s) for s in sorted(specs, key=spec_order) if s.name == PAPER_SPEC), None)
    blocks = [b for t in tables for b in reported_blocks(t)]
    columns = agg.table_columns(blocks)
    agg.mark_worst(blocks, columns)
    reported = {"tables": tables, "blocks": blocks, "columns": columns, "paper_spec": paper}
    files["index.html"] = _text(
        pages.render("index.html", page="index", root="", sections=sections, reported=reported, **common)
    )
    previews = {}
    for key, name in PREVIEWS.items():
        if (DOCS / name).is_file():
            files[f"assets/{name}"] = (DOCS / name).read_bytes()
            previews[key] = f"assets/{name}"
        else:
            previews[key] = None
    used = [v.result for v in shown]
    files["about.html"] = _text(
        pages.render("about.html", page="about", root="", specs=spec_views(specs, used), previews=previews, **common)
    )
    for table in tables:
        files[f"data/{REPORTED_FOLDER}/{table.file}"] = _text(table.text)
    for name in pages.ASSETS:
        files[f"assets/{name}"] = _text(pages.asset(name))
    files[MARKER] = b"built by evabench leaderboard; the next build replaces this folder\n"
    return files


def shown_result(
    result: Result,
    columns: list[str],
    common: dict[str, Any],
    report: BuildReport,
    compared: dict[str, before_after.Comparison] | None = None,
) -> Shown | None:
    """The block and page files of `result`, or None (and the reason in `report.rejected`) if it cannot be shown.

    `compared`: the before-and-after comparisons of the site, by the fine-tuned result's key.
    """
    compared = compared or {}
    try:
        block = verified_block(result)
        files = policy_files(result, block, columns, common, compared)
    except Exception as exc:  # whatever one submitted result does must not take the site down
        report.rejected.append(Rejected(f"{result.key}", [unusable(exc)]))
        return None
    return Shown(result, block, files)


def spec_order(spec: Spec) -> tuple[bool, str, int, str]:
    """The order of specs on the site: by name, smoke specs (names ending in '-smoke') last."""
    return (spec.name.endswith(SMOKE_SUFFIX), spec.name, spec.version, spec.hash)


def spec_groups(results: list[Result]) -> list[tuple[Spec, list[Result]]]:
    """The results by the spec (hash) they ran, specs in site order, results by name within each."""
    groups: dict[str, list[Result]] = {}
    for result in results:
        groups.setdefault(result.spec.hash, []).append(result)
    ordered = sorted(groups.values(), key=lambda group: spec_order(group[0].spec))
    return [(group[0].spec, sorted(group, key=lambda r: r.name)) for group in ordered]


def spec_conditions(spec: Spec) -> list[tuple[str, str]]:
    """The table rows a spec's results fill: Clean, then each variation the spec has, in table order."""
    return [(c, label) for c, label in agg.CONDITIONS if c == agg.CLEAN or c in spec.variations]


def spec_phases(spec: Spec) -> tuple[tuple[str, str], ...]:
    """The columns per suite of a spec's table: Random and Best, and Best (feasible) where its search checks
    feasibility itself (protocol.feasibility)."""
    return (*agg.PHASES, agg.BEST_FEASIBLE) if spec.protocol.feasibility is not None else agg.PHASES


def spec_heading(spec: Spec) -> dict[str, Any]:
    """What the site says about a spec where it heads a table or a list entry."""
    return {
        "id": f"spec-{spec.hash[:12]}",
        "name": spec.name,
        "version": spec.version,
        "hash": spec.hash,
        "seed": spec.seed,
        "description": spec.description,
        "render": spec.render.describe(),
        "stock_render": spec.render.stock,
        "suites": [
            {"name": s.name, "label": agg.SUITE_LABELS.get(s.name, s.name), "tasks": list(s.tasks),
             "init_states": list(s.init_states), "max_steps": s.max_steps}
            for s in sorted(spec.suites, key=lambda s: agg._suite_order(s.name))
        ],
    }  # fmt: skip


def spec_cost(spec: Spec, results: list[Result]) -> dict[str, Any]:
    """What a row of the spec's table costs (evabench.harness.cost): the episodes and policy steps it plans, and what
    each whole result of it took, at its own measured rate."""
    plan = Campaign(spec).plan()
    recorded = []
    for result in results:
        if result.partial:
            continue
        rows = cost.recorded(result.records)
        whole, rate = cost.total(rows), cost.seconds_per_step(rows)
        if rate is None:
            continue
        recorded.append({"display_name": result.submission.display_name, "episodes": whole.episodes,
                         "steps": whole.steps, "hours": whole.seconds / 3600, "rate": rate})  # fmt: skip
    return {"episodes": plan.episodes, "steps": plan.steps, "fewest": plan.fewest_episodes, "recorded": recorded}


def verified_block(result: Result) -> agg.Block:
    partial = result.coverage.describe() if result.partial else None
    return agg.Block(
        name=result.name,
        display_name=result.submission.display_name,
        source="verified",
        cells=agg.table_cells(agg.episodes_frame(result.records), agg.weighed(result.spec)),
        href=f"policies/{result.key}.html",
        privileged=result.submission.privileged,
        label=f"partial: {partial}" if partial else f"{len(result.records)} episodes",
        partial=partial,
    )


def reported_blocks(table: ReportedTable) -> list[agg.Block]:
    label = f"{table.source['short']}, {table.source['table']}"
    return [
        agg.Block(model["name"], model["display_name"], "reported", agg.reported_cells(model), label=label)
        for model in table.models
    ]


def policy_files(
    result: Result,
    block: agg.Block,
    columns: list[str],
    common: dict[str, Any],
    compared: dict[str, before_after.Comparison] | None = None,
) -> dict[str, bytes]:
    """policies/<spec name>/<name>.html and its files under data/<spec name>/<name>/.

    `compared` (by the fine-tuned result's key): a result in it gets its before-and-after section, and its
    baseline's page a link to that section.
    """
    compared = compared or {}
    summary, spec = result.summary, result.spec
    data, root = f"data/{result.key}", "../../"
    files: dict[str, bytes] = {}
    frame = agg.episodes_frame(result.records)
    search_plots, scale_plots, arm_plots, eef_plots = _plot_sections(result, files, data, root)
    feasibility = agg.feasibility_rows(summary, block.cells)
    tasks, task_columns = _task_table(frame, agg.weighed(spec))
    context = {
        **common,
        "page": "policy",
        "root": root,
        "r": _policy_view(result, block),
        "spec": spec_heading(spec),
        "p": summary["provenance"],
        "numbers": _numbers(summary["provenance"]),
        "block": block,
        "columns": columns,
        "tasks": tasks,
        "task_columns": task_columns,
        "search_plots": search_plots,
        "scale_plots": scale_plots,
        "arm_plots": arm_plots,
        "eef_plots": eef_plots,
        "frames": _frame_section(result, files, data, root),
        "feasibility": feasibility,
        "in_search": agg.in_search_feasibility_rows(frame, block.cells),
        "worst": agg.worst_configurations(summary, spec),
        "downloads": _downloads(result, block, frame, files, data, root, labelled=bool(feasibility)),
        "ablations": ablation_tables(summary, spec, common["paper_ablations"]),
        "before_after": before_after_view(compared[result.key], files, data, root) if result.key in compared else None,
        "fine_tuned": [
            {"display_name": c.tuned.submission.display_name, "href": f"{root}policies/{c.tuned.key}.html"}
            for _, c in sorted(compared.items())
            if c.base.key == result.key
        ],
    }
    files[f"policies/{result.key}.html"] = _text(pages.render("policy.html", **context))
    return files


def _plot_sections(result: Result, files: dict[str, bytes], data: str, root: str) -> tuple[list, list, list, list]:
    """The search curves, the scale curves, the per-search curves of a run with ablation arms and the
    end-effector paths of the worst episodes: SVGs into `files`, and what the page shows of each."""
    summary = result.summary
    search_plots, scale_plots, arm_plots, eef_plots = [], [], [], []
    curves = agg.search_curves(summary)
    for suite, variation in _pairs(curves):
        file = f"{data}/plots/search-{suite}-{variation}.svg"
        files[file] = _text(plots.search_curve(curves, suite, variation))
        search_plots.append({"src": f"{root}{file}", "title": _title(suite, variation)})
    scales = agg.scale_curves(summary, result.spec.protocol.ablation_scale_ratios)
    for suite, variation in _pairs(scales):
        file = f"{data}/plots/scale-{suite}-{variation}.svg"
        files[file] = _text(plots.scale_curve(scales, suite, variation))
        scale_plots.append({"src": f"{root}{file}", "title": _title(suite, variation)})
    failed, feasible = agg.search_arm_curves(result.records, result.spec.protocol.feasibility is not None)
    for suite, variation in _pairs(failed):
        file = f"{data}/plots/arms-{suite}-{variation}.svg"
        files[file] = _text(plots.search_arms_curve(failed, feasible, suite, variation))
        arm_plots.append({"src": f"{root}{file}", "title": _title(suite, variation), "feasible": feasible is not None})
    for variation, (worst, clean) in agg.worst_pairs(summary, result.records).items():
        file = f"{data}/plots/eef-{variation}.svg"
        files[file] = _text(plots.eef_path(worst, clean))
        outcome = "success" if worst["success"] else "failure"
        title = f"{_title(worst['suite'], variation)}, task {worst['task']}, init state {worst['init']}, {outcome}"
        if clean is None:
            title += " (no clean episode from this init state)"
        eef_plots.append({"src": f"{root}{file}", "title": title})
    return search_plots, scale_plots, arm_plots, eef_plots


def _frame_section(result: Result, files: dict[str, bytes], data: str, root: str) -> list[dict]:
    """Each filmed strip (the search's worst episode and its clean pair), copied into `files`."""
    frames = []
    for entry in result.summary.get("frames", []):
        view = {"title": _title(entry["suite"], entry["variation"]) + f", task {entry['task']}"}
        for role in ("worst", "clean"):
            film = entry[role]
            files[f"{data}/{film['file']}"] = (result.folder / film["file"]).read_bytes()
            view[role] = {"src": f"{root}{data}/{film['file']}", "key": film["key"], "reproduced": film["reproduced"]}
        frames.append(view)
    return frames


def _downloads(result: Result, block: agg.Block, frame, files: dict[str, bytes], data: str, root: str, *,
               labelled: bool) -> list[tuple[str, str]]:  # fmt: skip
    """The result's data as files to download (copied into `files`), each with what it holds."""
    files[f"{data}/summary.json"] = (result.folder / "summary.json").read_bytes()
    files[f"{data}/summary.csv"] = _text(agg.summary_csv(block.cells))
    files[f"{data}/episodes.jsonl"] = (result.folder / "episodes.jsonl").read_bytes()
    files[f"{data}/episodes.csv"] = _text(agg.episodes_csv(frame))
    downloads = [
        (f"{root}{data}/summary.json", "summary (JSON, as submitted and verified)"),
        (f"{root}{data}/summary.csv", "failure rates of the table (CSV)"),
        (f"{root}{data}/episodes.jsonl", "episode records (JSON lines, as submitted and verified)"),
        (f"{root}{data}/episodes.csv", "episodes (CSV, one row per episode)"),
    ]
    if labelled:
        files[f"{data}/{LABELS_FILE}"] = (result.folder / LABELS_FILE).read_bytes()
        downloads.append((f"{root}{data}/{LABELS_FILE}", "feasibility labels (JSON lines, as submitted and verified)"))
    return downloads


def _task_table(frame, equal: frozenset[str]) -> tuple[list[dict], list[tuple[str, str, str]]]:
    """The per-task rows (with each task's instruction) and the columns the rows have cells in."""
    tasks = agg.task_rows(frame, equal)
    for row in tasks:
        row["instruction"] = _instruction(row["suite"], row["task"])
    present = {k for row in tasks for k in row["cells"]}
    columns = [(agg.CLEAN, agg.CLEAN, "Clean")] + [
        (condition, phase, f"{label} {phase_label}")
        for condition, label in agg.CONDITIONS[1:]
        for phase, phase_label in agg.PHASES
        if (condition, phase) in present
    ]
    return tasks, columns


def _numbers(provenance: dict[str, Any]) -> str:
    """Where the result's bits hold (numerics.numbers_class), for a reader: every session's class."""
    from evabench.numerics import numbers_class

    sessions = [s for s in (provenance, *provenance.get("sessions", [])) if s.get("machine")]
    classes = list(dict.fromkeys(numbers_class(s) for s in sessions))
    if all(c and c.startswith("any x86-64-v3 CPU") for c in classes):
        return f"the same bits on {' and on '.join(classes)}"
    recorded = " and ".join(str(c) for c in classes)
    return f"the same bits on the CPU model that recorded it ({recorded}); elsewhere, the same outcomes"


def _policy_view(result: Result, block: agg.Block) -> dict[str, Any]:
    """Who the policy is and what the result covers, for the page's heading."""
    sub, summary = result.submission, result.summary
    return {
        "name": result.name,
        "display_name": sub.display_name,
        "privileged": sub.privileged,
        "meta": result.metadata,
        "links": sorted(sub.links.items()),
        "cameras": sub.cameras,
        "proprio": sub.proprio,
        "weights": sub.weights,
        "spec": summary["spec"],
        "episodes": summary["episodes"],
        "records_sha256": summary["records_sha256"],
        "only": result.manifest.get("only"),
        "partial": block.partial,
    }


def before_after_view(comparison: before_after.Comparison, files: dict[str, bytes], data: str, root: str) -> dict:
    """What the fine-tuned result's page shows of its comparison; the chart goes into `files`."""
    file = f"{data}/plots/before-after.svg"
    groups = [(v, [(row.phase, row.before, row.after) for row in rows]) for v, rows in comparison.variations()]
    files[file] = _text(plots.before_after(groups))
    base = comparison.base
    return {
        "base": {"name": base.name, "display_name": base.submission.display_name,
                 "href": f"{root}policies/{base.key}.html"},
        "spec_hash": base.spec.hash,
        "rows": comparison.rows,
        "errors": comparison.errors,
        "unpaired": comparison.unpaired,
        "chart": f"{root}{file}",
        "chart_width": 190 + 220 * len(groups),
    }  # fmt: skip


def spec_views(specs: list[Spec], results: list[Result]) -> list[dict[str, Any]]:
    """Every trusted spec for the about page: those with results first, each in site order."""
    used: dict[str, list[dict[str, str]]] = {}
    for r in sorted(results, key=lambda r: (r.submission.display_name, r.name)):
        used.setdefault(r.spec.hash, []).append({"display_name": r.submission.display_name,
                                                 "href": f"policies/{r.key}.html", "partial": r.partial})  # fmt: skip
    views = []
    for spec in sorted(specs, key=lambda s: (s.hash not in used, spec_order(s))):
        d = spec.to_dict()
        variations = []
        for kind, settings in sorted(d["variations"].items(), key=lambda kv: _variation_order(kv[0])):
            rest = {k: v for k, v in settings.items() if k not in ("params", "kind")}
            variations.append({
                "label": plots.VARIATION_LABELS.get(kind, kind),
                "params": settings["params"],
                "settings": sorted((k, _plain(v)) for k, v in rest.items()),
            })  # fmt: skip
        views.append({
            **spec_heading(spec), "render_settings": d["render"], "used_by": used.get(spec.hash, []),
            "variations": variations, "protocol": _flatten(d["protocol"]), "cost": spec_cost(spec, []),
        })  # fmt: skip
    return views


def _variation_order(kind: str) -> tuple[int, str]:
    order = [c for c, _ in agg.CONDITIONS]
    return (order.index(kind) if kind in order else len(order), kind)


def _flatten(value: dict[str, Any], prefix: str = "") -> list[tuple[str, str]]:
    out = []
    for key in sorted(value):
        item = value[key]
        if isinstance(item, dict):
            out += _flatten(item, f"{prefix}{key}.")
        else:
            out.append((f"{prefix}{key}", _plain(item)))
    return out


def _plain(value: Any) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, list | tuple):
        return ", ".join(_plain(v) for v in value) or "none"
    return str(value)


def _pairs(frame) -> list[tuple[str, str]]:
    if frame.empty:
        return []
    pairs = {(s, v) for s, v in zip(frame["suite"], frame["variation"], strict=True)}
    return sorted(pairs, key=lambda p: (agg._suite_order(p[0]), p[1]))


def _title(suite: str, variation: str) -> str:
    return f"{agg.SUITE_LABELS.get(suite, suite)}, {plots.VARIATION_LABELS.get(variation, variation)}"


def _instruction(suite: str, task: int) -> str:
    from evabench.sim import suites

    try:
        return suites.task_info(suite, task).instruction
    except Exception:  # the LIBERO catalog is optional for the site; a missing task is shown as unknown
        return ""


def _text(text: str) -> bytes:
    return text.encode("utf-8")


def write_site(out: Path, files: dict[str, bytes]) -> None:
    """The site's files as the folder `out`, in one step: written beside it, then swapped in
    (files.replace_folder), so a build that is killed or fails part-way leaves the old site whole."""
    if out.exists():
        if not out.is_dir():
            raise UserError(f"--out {out}: not a folder")
        if any(out.iterdir()) and not (out / MARKER).is_file():
            raise UserError(f"--out {out}: not empty and not a site evabench built; choose an empty or new folder")
    new = out.with_name(f".{out.name}.new")
    try:
        shutil.rmtree(new, ignore_errors=True)  # what a killed build left
        for relative in sorted(files):
            path = new / relative
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(files[relative])
        replace_folder(new, out)
    except OSError as exc:
        shutil.rmtree(new, ignore_errors=True)
        raise UserError(
            f"cannot write the site into {out}: {exc.strerror or exc}; the site there is as it was"
        ) from None
