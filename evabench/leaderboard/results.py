"""leaderboard/<spec name>/<submission name>/: loading an accepted result and checking that it holds up.

Results are filed by spec, then by submission, so one policy can have a result
on each spec (`leaderboard/eva-libero-lite/oracle/` beside
`leaderboard/eva-libero-smoke/oracle/`); the published numbers of
`leaderboard/reported/` are not results. A result folder holds four files:
`summary.json`, `episodes.jsonl` and `run.json` (copied from the run folder)
and `submission.yaml` (the submission's own). A result is included only if
every check passes:

- the folder sits two levels down, `<spec name>/<submission name>/` (a
  result directly under `leaderboard/`, the old layout, is refused with where
  it belongs); `submission.yaml` names its folder and the summary's spec names
  the folder above it;
- each file is there; `submission.yaml` passes its schema;
- `evabench.audit.runfolder.load_run`: the summary's schema and every record's schema
  and digest;
- the spec: the result is checked against a spec the leaderboard trusts, found
  by its hash among the spec files of `--specs` (default `benchmark_specs/`),
  never against a spec the submitter sent or a path on their machine
  (`run.json`'s `spec_path` is only a record of where it ran);
- `run.json` names the same spec hash and the same submission (entry, kwargs,
  weights, cameras, privileged) as `submission.yaml`, and the summary names
  the same submission;
- `evabench.audit.verify.check_integrity`: the summary's spec hash, its digest over
  all records, its episode count, and its aggregates and search logs rebuilt
  from the records;
- where the run was labelled by `evabench feasibility`, its `feasibility.jsonl`
  (optional) passes `evabench.audit.feasibility.check_labels` (part of
  `check_integrity`): every label sealed and unedited, one per failed Best
  episode, and the summary's `feasibility` section following from them;
- the frames the summary lists (`frames/*.png`, filmed after the run) are in
  the folder, are PNG files, and belong to recorded episodes. Frames are
  illustrations: no digest covers them.

A result must hold at least one episode. One that does not cover its spec's
whole plan (a run restricted with `--only`) is a *partial* result: `add-result`
files it only when asked (`--partial`), and the site shows it apart, labelled
with what it covers, never ranked beside results of the whole spec
(`Result.coverage`).

Episodes are not re-run here (the build has no policy): `evabench add-result`
re-runs a sample before it files a result, and CI re-runs a sample of every
committed result (tests/test_committed_results.py).
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from evabench.audit.feasibility import LABELS_FILE
from evabench.errors import SpecError, UserError
from evabench.spec import Spec, load_spec
from evabench.submission import FILE_NAME, Submission, baseline_problems, from_mapping
from evabench.validation import load_document, load_schema

RUN_FILES = ("summary.json", "episodes.jsonl", "run.json")
OPTIONAL_RUN_FILES = (LABELS_FILE,)
"""Copied with a run where it has them."""
RESULT_FILES = (*RUN_FILES, FILE_NAME)
REPORTED_FOLDER = "reported"
FRAMES_FOLDER = "frames"
FRAME_FILE = re.compile(r"^frames/[A-Za-z0-9][A-Za-z0-9._-]*\.png$")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True)
class Result:
    """One accepted result: everything the site shows about a policy."""

    name: str
    """The submission's name (its folder's)."""
    folder: Path
    submission: Submission
    metadata: dict[str, Any]
    """submission.yaml as written (schema-valid): authors, links, notes, weights."""
    spec: Spec
    summary: dict[str, Any]
    manifest: dict[str, Any]
    records: list[dict[str, Any]] = field(repr=False)
    coverage: Coverage | None = None
    """What part of the spec's plan the episodes cover (None: not worked out, as for a result made by hand)."""

    @property
    def partial(self) -> bool:
        """Whether the result covers only part of its spec's plan, so it is shown apart and never ranked."""
        return self.coverage is not None and not self.coverage.complete

    @property
    def key(self) -> str:
        """`<spec name>/<submission name>`: where the result is filed, and where its pages go on the site."""
        return f"{self.spec.name}/{self.name}"


@dataclass(frozen=True)
class Coverage:
    """What part of its spec's plan a run's episodes cover."""

    complete: bool
    """Whether the episodes are the spec's whole plan (every suite, task and variation)."""
    only: str | None
    """The run's `--only` selection, as given."""
    suites: tuple[tuple[str, tuple[int, ...]], ...]
    """The suites the episodes are from, each with its tasks."""
    variations: tuple[str, ...]
    """The variations the episodes are of (clean episodes not counted)."""
    episodes: int
    spec_variations: tuple[str, ...] = ()
    """The variations the spec has."""

    def describe(self) -> str:
        """One line: the selection, the suites and tasks, the variations and the episode count."""
        tasks = "; ".join(f"{suite} task{'s' if len(ts) > 1 else ''} {_indices(ts)}" for suite, ts in self.suites)
        what = ", ".join(self.variations) or "no variation"
        if self.variations != self.spec_variations:
            what += f" (of the spec's {', '.join(self.spec_variations)})"
        only = f"--only {self.only}: " if self.only else ""
        return f"{only}{tasks}; clean and {what}; {self.episodes} episodes"


class _Unrecorded(Exception):
    """The plan asks for an episode the records do not hold."""


class _RecordedOnly:
    """An executor for replaying a plan from its records: asked for any episode, the plan is not covered."""

    def submit(self, job):
        raise _Unrecorded(job.key)

    def next_completed(self):
        raise _Unrecorded("")

    def close(self):
        pass


def plan_coverage(
    spec: Spec, manifest: dict[str, Any], records: list[dict[str, Any]], *, integrity_checked: bool = False
) -> Coverage:
    """Whether `records` hold the spec's whole plan, and what they do hold.

    The plan is replayed from the records: they cover it if it asks for no
    episode they lack. A run with `--only` is complete only if its selection
    left nothing out. With `integrity_checked` (the records passed
    `check_integrity`, which replays the run's own selection), a run without
    `--only` is known to be complete and is not replayed again.
    """
    from evabench.harness.run import Campaign

    only = manifest.get("only")
    complete = True
    if only or not integrity_checked:
        campaign = Campaign(spec, done={r["key"]: r for r in records})
        try:
            campaign.run(_RecordedOnly(), lambda r: None)
        except _Unrecorded:
            complete = False
    tasks: dict[str, set[int]] = {}
    for r in records:
        tasks.setdefault(r["suite"], set()).add(r["task"])
    suites = tuple((s.name, tuple(sorted(tasks[s.name]))) for s in spec.suites if s.name in tasks)
    variations = tuple(v for v in spec.variations if any(r["variation"] == v for r in records))
    return Coverage(complete, only, suites, variations, len(records), tuple(spec.variations))


def _indices(values: tuple[int, ...]) -> str:
    return ", ".join(str(v) for v in values)


@dataclass(frozen=True)
class Rejected:
    """A result folder left out of the site, with every reason found."""

    name: str
    """Where it is filed under the results folder: `<spec name>/<submission name>` (or the old flat `<name>`)."""
    problems: list[str]


def load_specs(folders: list[Path]) -> tuple[dict[str, Spec], list[str]]:
    """The trusted specs, by hash, from every `*.yaml` in `folders`; warnings for files that are not specs."""
    specs: dict[str, Spec] = {}
    warnings = []
    for folder in folders:
        if not folder.is_dir():
            raise UserError(f"--specs {folder}: not a folder")
        for path in sorted(folder.glob("*.yaml")):
            try:
                spec = load_spec(path)
            except SpecError as exc:
                warnings.append(f"{path}: not used, not a valid spec ({exc.lines()[0]})")
                continue
            specs.setdefault(spec.hash, spec)
    return specs, warnings


def result_folders(results: Path) -> list[Path]:
    """Every result folder under `results`, `<spec name>/<submission name>/`, sorted (reported/ excluded).

    A folder directly under `results` that holds a result's files is listed too,
    as it is: a result in the old flat layout, which `load_results` refuses.
    """
    if not results.is_dir():
        raise UserError(f"--results {results}: not a folder")
    folders = []

    def listed(folder: Path) -> list[Path]:  # hidden ones are add-result's, being built or left by a kill
        return sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))

    for top in (p for p in listed(results) if p.name != REPORTED_FOLDER):
        if is_flat_result(top):
            folders.append(top)
        else:
            folders += listed(top)
    return folders


def is_flat_result(folder: Path) -> bool:
    """Whether `folder` holds a result's own files (so it is a result, not a spec's folder of results)."""
    return any((folder / name).is_file() for name in RESULT_FILES)


def load_results(results: Path, specs: dict[str, Spec]) -> tuple[list[Result], list[Rejected]]:
    """The results under `results` that pass every check, and the others with their problems.

    One result that cannot be read for any reason is left out with that reason; it never stops the others.
    """
    accepted, rejected = [], []
    for folder in result_folders(results):
        name = folder.relative_to(results).as_posix()
        if folder.parent == results:
            rejected.append(Rejected(name, [flat_layout_problem(folder)]))
            continue
        try:
            result, problems = check_result(folder, specs)
        except Exception as exc:  # whatever one submitted result does must not take the site down
            result, problems = None, [unusable(exc)]
        if result is None:
            rejected.append(Rejected(name, problems))
        else:
            accepted.append(result)
    return accepted, rejected


def unusable(exc: Exception) -> str:
    """The reason given for a result the build could not use because of an unexpected error."""
    return f"cannot be used: {type(exc).__name__}: {str(exc)[:300] or 'no message'}"


def flat_layout_problem(folder: Path) -> str:
    """What to do with a result filed in the old layout, `leaderboard/<name>/`."""
    spec = summary_spec_name(folder / "summary.json") or "<spec name>"
    return (
        f"filed directly under the results folder (the old layout); results are filed by spec: "
        f"move it to {spec}/{folder.name}/"
    )


def summary_spec_name(path: Path) -> str | None:
    """The spec name a summary.json names, if it can be read; None otherwise."""
    from evabench.audit.runfolder import named

    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    return named(summary, "spec") or None


def check_result(folder: Path, specs: dict[str, Spec]) -> tuple[Result | None, list[str]]:
    """The result in `folder` if it passes every check, else None and the problems."""
    from evabench.audit.runfolder import load_run
    from evabench.audit.verify import check_integrity
    from evabench.harness.resume import submission_fingerprint

    missing = [name for name in RESULT_FILES if not (folder / name).is_file()]
    if missing:
        return None, [f"missing {', '.join(missing)}"]
    try:
        submission, metadata = read_submission(folder / FILE_NAME)
    except SpecError as exc:
        return None, [line.replace(str(folder) + "/", "") for line in exc.lines()]
    try:
        summary, manifest, records, problems = load_run(folder)
    except UserError as exc:
        return None, [str(exc).replace(str(folder) + ": ", "")]
    if problems:
        return None, problems
    if not isinstance(manifest, dict):
        return None, ["run.json: not a run manifest (expected a JSON object)"]
    if not records:
        return None, ["episodes.jsonl: holds no episodes (a run of nothing is not a result)"]
    filed_under, spec_name = folder.parent.name, summary["spec"]["name"]
    if spec_name != filed_under:
        problems.append(
            f"summary.json: the run is of spec '{spec_name}', but the result is filed under '{filed_under}/': "
            f"move it to {spec_name}/{folder.name}/"
        )
    spec_hash = summary["spec"]["hash"]
    if manifest.get("spec_hash") != spec_hash:
        problems.append(
            f"run.json: spec hash {str(manifest.get('spec_hash'))[:12]} is not the summary's {spec_hash[:12]}"
        )
    if manifest.get("submission") != submission_fingerprint(submission):
        problems.append(f"run.json: the run's submission differs from {FILE_NAME} (entry, kwargs, weights or cameras)")
    named = {"name": submission.name, "display_name": submission.display_name, "privileged": submission.privileged}
    if summary["submission"] != named:
        problems.append(f"summary.json: 'submission' does not match {FILE_NAME}")
    spec = specs.get(spec_hash)
    if spec is None:
        s = summary["spec"]
        problems.append(
            f"summary.json: spec {s['name']} v{s['version']} (hash {spec_hash[:12]}) is not one of the specs "
            "this leaderboard trusts (see --specs)"
        )
        return None, problems
    try:
        problems += check_integrity(folder, spec, submission, summary, manifest, records)
    except UserError as exc:  # run.json's --only selection is not one of this spec's
        problems.append(f"run.json: {exc}")
    problems += frame_problems(folder, summary, records)
    if problems:
        return None, problems
    coverage = plan_coverage(spec, manifest, records, integrity_checked=True)
    result = Result(folder.name, folder, submission, metadata, spec, summary, manifest, records, coverage)
    return result, []


def frame_problems(folder: Path, summary: dict[str, Any], records: list[dict[str, Any]]) -> list[str]:
    """Every frame strip the summary lists must be a PNG in the folder's frames/ and film a recorded episode."""
    keys = {r["key"] for r in records}
    problems = []
    for i, entry in enumerate(summary.get("frames", [])):
        for role in ("worst", "clean"):
            film = entry[role]
            where = f"summary.json: frames[{i}].{role}"
            if not FRAME_FILE.match(film["file"]):
                problems.append(f"{where}.file: '{film['file']}' is not a file name under frames/")
                continue
            path = folder / film["file"]
            if not path.is_file():
                problems.append(f"{where}.file: {film['file']} is missing")
            elif path.read_bytes()[:8] != PNG_SIGNATURE:
                problems.append(f"{where}.file: {film['file']} is not a PNG image")
            if film["key"] not in keys:
                problems.append(f"{where}.key: episode {film['key']} is not recorded")
    return problems


def read_submission(path: Path) -> tuple[Submission, dict[str, Any]]:
    """submission.yaml, schema-checked, without its weights files (a result folder does not hold them).

    The weights' sha256 are still checked: run.json records those the run loaded.
    """
    raw = load_document(path, "submission.schema.json")
    if raw["name"] != path.parent.name:
        raise SpecError(str(path), [("name", f"must match its folder name '{path.parent.name}' (got '{raw['name']}')")])
    if problems := baseline_problems(raw):
        raise SpecError(str(path), problems)
    submission = from_mapping(raw, path.parent)
    return submission, raw


def check_filable(run: Path, partial: bool = False, spec_path: Path | None = None) -> Coverage:
    """What the finished run in `run` covers; an error if it holds no episode, or is partial and `partial` is off.

    The spec is `spec_path`, else the one the run names (run.json's `spec_path`, else this checkout's of the
    summary's name), as `evabench verify` reads it.
    """
    from evabench.audit.runfolder import load_run, spec_path_of
    from evabench.harness.work import all_died_with_their_workers

    summary, manifest, records, problems = load_run(run)
    if problems:
        raise UserError(f"{run}: {problems[0]}" + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""))
    if not isinstance(manifest, dict) or not isinstance(manifest.get("spec_path"), str):
        raise UserError(f"{run}/run.json: not a run manifest (no spec_path)")
    if not records:
        raise UserError(f"{run}: holds no episodes, so there is no result to add")
    if all_died_with_their_workers(records):
        raise UserError(
            f"{run}: each of its {len(records)} episodes killed its worker process "
            f"(its error: '{records[0]['error']}'), so it measures no policy and is not added; "
            "find what kills the worker, then run it again"
        )
    coverage = plan_coverage(load_spec(spec_path or spec_path_of(run, manifest, summary)), manifest, records)
    if not coverage.complete and not partial:
        raise UserError(
            f"{run}: a partial run ({coverage.describe()}), not the whole spec, so it is not added: the leaderboard "
            "ranks only whole runs; add it with --partial to show it apart, labelled and not ranked"
        )
    return coverage


def add_result(run: Path, submission: Path, results: Path, *, partial: bool = False,
               spec_path: Path | None = None) -> Path:  # fmt: skip
    """Copy a finished run (with its frames and feasibility labels) and its submission.yaml into
    `results/<spec name>/<name>/`.

    A result already there is replaced, in one step (see `_file`). A run of no episodes is refused, and so is
    a partial run (one restricted with `--only` to less than the spec's plan)
    unless `partial` is set (`evabench add-result --partial`).

    The spec name is the one the run's summary.json names; the build then ties
    it to a trusted spec by hash and checks that it matches the folder.
    """
    submission_file = submission if submission.name == FILE_NAME else submission / FILE_NAME
    raw = load_document(submission_file, "submission.schema.json")
    for name in RUN_FILES:
        if not (run / name).is_file():
            raise UserError(f"{run}: not a finished run ({name} missing)")
    check_filable(run, partial, spec_path)
    spec_name = summary_spec_name(run / "summary.json")
    pattern = load_schema("spec.schema.json")["properties"]["name"]["pattern"]
    if spec_name is None or not re.fullmatch(pattern, spec_name):
        raise UserError(f"{run}/summary.json: names no valid spec name, so the result has no folder to go in")
    target = results / spec_name / raw["name"]
    try:
        _file(run, submission_file, target)
    except OSError as exc:
        raise UserError(
            f"cannot write {exc.filename or target}: {exc.strerror or exc}; {target} is as it was: "
            "run add-result again once there is room"
        ) from None
    return target


def _file(run: Path, submission_file: Path, target: Path) -> None:
    """The result folder built whole beside `target` (a hidden name, which listings skip), then swapped in
    (files.replace_folder): a kill at any moment leaves the old result or the new one, never a mix."""
    from evabench.files import copy_atomic, recover_folder, replace_folder, sync_folder

    target.parent.mkdir(parents=True, exist_ok=True)
    recover_folder(target)  # an earlier add-result killed between the renames of a file system that cannot swap
    staging = target.with_name(f".{target.name}.new")
    shutil.rmtree(staging, ignore_errors=True)  # what an earlier add-result killed part-way left
    try:
        staging.mkdir()
        names = [*RUN_FILES, *(name for name in OPTIONAL_RUN_FILES if (run / name).is_file())]
        for name in names:
            copy_atomic(run / name, staging / name)
        if (run / FRAMES_FOLDER).is_dir():
            (staging / FRAMES_FOLDER).mkdir()
            for frame in sorted(p for p in (run / FRAMES_FOLDER).iterdir() if p.is_file() and p.suffix == ".png"):
                copy_atomic(frame, staging / FRAMES_FOLDER / frame.name)
        copy_atomic(submission_file, staging / FILE_NAME)
        sync_folder(staging)
        replace_folder(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
