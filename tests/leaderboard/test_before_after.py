"""The before-and-after section: two real runs of tests/specs/before-after/before-after.yaml by oracles that fail
in different named episodes (tests/plugins/stalling.py), the second naming the first as its baseline. The
numbers are read back from the built HTML and checked against counts made here from the two runs'
episodes.jsonl, without the module under test."""

from __future__ import annotations

import dataclasses
import html
import json
import math
import re
import shutil
from pathlib import Path

import pytest
import yaml

from evabench.errors import SpecError
from tests.leaderboard.helpers import GOOD, SPECS

FOLDER = SPECS / "before-after"
SPEC = FOLDER / "before-after.yaml"
SPEC_V2 = FOLDER / "before-after-v2.yaml"
CLEAN = "0-clean/libero_spatial/00/-/-/{:04d}"
RANDOM = "1-random/libero_spatial/00/{}/-/{:04d}"
BEST = "4-best/libero_spatial/00/{}/-/{:04d}"
BASE = {
    "error_in": [CLEAN.format(0)],
    "still_in": [*(RANDOM.format("rotation", i) for i in range(3)), RANDOM.format("illumination", 1),
                 BEST.format("rotation", 0)],
}  # fmt: skip
"""The baseline: errs in a clean episode, holds still in three random rotations, a random light and a Best one."""
TUNED = {"still_in": [CLEAN.format(1), RANDOM.format("illumination", 2), RANDOM.format("illumination", 3),
                      BEST.format("illumination", 1)]}  # fmt: skip
"""The fine-tuned policy: holds still in another clean episode, two other random lights and a Best one."""
ROWS = [("clean", "clean"), ("rotation", "random"), ("rotation", "best"), ("illumination", "random"),
        ("illumination", "best")]  # fmt: skip


def write_submission(folder: Path, name: str, kwargs: dict, baseline: str | None = None) -> Path:
    folder.mkdir(parents=True)
    meta = {
        "name": name,
        "display_name": f"Stalling oracle {name}",
        "authors": ["evabench tests"],
        "license": "MIT",
        "policy": {"entry": "tests.plugins.stalling:StallingOracle", "kwargs": kwargs, "call_timeout": 10},
        "observes": {"cameras": [], "proprio": True},
        "privileged": True,
    }
    if baseline is not None:
        meta["baseline"] = baseline
    (folder / "submission.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return folder


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, tuple[Path, Path]]:
    """name -> (run folder, submission folder): base and tuned on before-after v1 (about 2 min), base-v2 and
    tuned-v2 on v2 (seconds)."""
    from evabench.harness.run import run_benchmark

    root = tmp_path_factory.mktemp("before-after")
    base = write_submission(root / "submissions" / "base", "base", BASE)
    tuned = write_submission(root / "submissions" / "tuned", "tuned", TUNED, baseline="base")
    out = {}
    plan = (("base", SPEC, base), ("tuned", SPEC, tuned), ("base-v2", SPEC_V2, base), ("tuned-v2", SPEC_V2, tuned))
    for key, spec, submission in plan:
        run_benchmark(spec, submission, root / "runs" / key, frames=False)
        out[key] = (root / "runs" / key, submission)
    return out


def board(runs, folder: Path, names: list[str]) -> Path:
    from evabench.leaderboard.results import add_result

    for name in names:
        add_result(*runs[name], folder)
    return folder


def build(results: Path, out: Path):
    from evabench.leaderboard import build_site

    return build_site(results, out, [FOLDER, SPECS])


def set_baseline(result: Path, baseline: str) -> None:
    path = result / "submission.yaml"
    meta = yaml.safe_load(path.read_text())
    meta["baseline"] = baseline
    path.write_text(yaml.safe_dump(meta, sort_keys=False))


@pytest.fixture(scope="module")
def built(runs, tmp_path_factory):
    root = tmp_path_factory.mktemp("before-after-site")
    results = board(runs, root / "leaderboard", ["base", "tuned"])
    report = build(results, root / "site")
    return root / "site", report


# -- counted here, from the records -----------------------------------------------------------------------------


def records(run: Path) -> dict[str, dict]:
    lines = (run / "episodes.jsonl").read_text().splitlines()
    return {r["key"]: r for r in map(json.loads, lines) if "arm" not in r}


def failed(record: dict) -> bool:
    return not record["success"] or record["error"] is not None


def of_row(recs: dict[str, dict], condition: str, phase: str) -> list[dict]:
    variation = None if condition == "clean" else condition
    return [r for r in recs.values() if r["phase"] == phase and r["variation"] == variation]


def wilson(k: int, n: int) -> tuple[float, float]:
    z = 1.959964
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def rate_text(episodes: list[dict]) -> str:
    k, n = sum(map(failed, episodes)), len(episodes)
    low, high = wilson(k, n)
    return f"{100 * k / n:.1f}% [{100 * low:.1f}–{100 * high:.1f}]"


def change_text(before: list[dict], after: list[dict]) -> str:
    points = round(100 * (sum(map(failed, after)) / len(after) - sum(map(failed, before)) / len(before)), 1)
    return "±0.0" if points == 0 else (f"+{points:.1f}" if points > 0 else f"−{-points:.1f}")


def binomial_p(b: int, c: int) -> float:
    """Two-sided exact binomial test of b successes in b + c trials at p = 1/2: the probability of every outcome
    no more likely than the one observed."""
    n = b + c
    observed = math.comb(n, b)
    return min(1.0, sum(math.comb(n, k) for k in range(n + 1) if math.comb(n, k) <= observed) / 2**n)


def table(page: str) -> dict[tuple[str, str], list[str]]:
    """The text of each body row's cells of the before-and-after table, by (condition, phase)."""
    start = page.index('id="before-after-table"')
    body = page[page.index("<tbody>", start) : page.index("</tbody>", start)]
    out = {}
    for condition, phase, row in re.findall(r'<tr data-condition="(\w+)" data-phase="(\w+)">(.*?)</tr>', body, re.S):
        cells = re.findall(r"<td[^>]*>(.*?)</td>", row, re.S)
        out[(condition, phase)] = [html.unescape(re.sub(r"<[^>]+>", "", c)).strip() for c in cells]
    return out


# -- the section --------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_the_section_shows_rates_pairs_and_mcnemar_p_as_counted_from_the_records(runs, built):
    out, report = built
    assert report.clean and report.warnings == [], report
    before, after = records(runs["base"][0]), records(runs["tuned"][0])
    page = (out / "policies" / "before-after" / "tuned.html").read_text()
    shown = table(page)
    assert list(shown) == ROWS
    discordant = {"improved": 0, "regressed": 0}
    for (condition, phase), cells in shown.items():
        b, a = of_row(before, condition, phase), of_row(after, condition, phase)
        assert b and a
        label, phase_label, rate_before, rate_after, change, *paired = cells
        assert label == {"clean": "Clean", "rotation": "3D Trans.", "illumination": "Illum."}[condition]
        assert phase_label == {"clean": "Clean", "random": "Random", "best": "Best"}[phase]
        assert (rate_before, rate_after, change) == (rate_text(b), rate_text(a), change_text(b, a))
        if phase == "best":
            assert paired == ["not paired"]
            continue
        keys = sorted({r["key"] for r in b} & {r["key"] for r in a})
        assert len(keys) == len(b) == len(a)  # the same episodes in both runs
        assert all(before[k]["params"] == after[k]["params"] and before[k]["init"] == after[k]["init"] for k in keys)
        improved = sum(failed(before[k]) and not failed(after[k]) for k in keys)
        regressed = sum(not failed(before[k]) and failed(after[k]) for k in keys)
        assert paired == [str(len(keys)), str(improved), str(regressed), f"{binomial_p(improved, regressed):.3g}"]
        discordant["improved"] += improved
        discordant["regressed"] += regressed
    assert discordant["improved"] >= 3 and discordant["regressed"] >= 2  # the runs differ as the policies say
    errored = [sum(r["error"] is not None for r in recs.values() if r["phase"] in ("clean", "random", "best"))
               for recs in (before, after)]  # fmt: skip
    assert errored[0] == 1
    assert f"({errored[0]} errored before, {errored[1]} after)" in " ".join(page.split())


@pytest.mark.slow
def test_the_chart_and_the_links_between_the_two_pages(built):
    out, _ = built
    page = (out / "policies" / "before-after" / "tuned.html").read_text()
    section = page[page.index('<section id="before-after">') : page.index("</section>", page.index('"before-after"'))]
    src = re.search(r'<img src="([^"]+)"', section).group(1)
    chart = (out / "policies" / "before-after" / src).resolve()
    assert chart == (out / "data" / "before-after" / "tuned" / "plots" / "before-after.svg").resolve()
    svg = chart.read_text()
    assert svg.startswith("<?xml") and "3D transformation" in svg and "illumination" in svg
    assert "before (baseline)" in svg and "after (fine-tuned)" in svg
    assert '<a href="../../policies/before-after/base.html">Stalling oracle base</a>' in section
    base = (out / "policies" / "before-after" / "base.html").read_text()
    assert 'href="../../policies/before-after/tuned.html#before-after"' in base
    assert 'id="before-after"' not in base


@pytest.mark.slow
def test_a_baseline_of_another_spec_hash_gives_no_section_and_a_note(runs, tmp_path):
    from evabench.spec import load_spec

    results = board(runs, tmp_path / "leaderboard", ["base-v2", "tuned"])
    report = build(results, tmp_path / "site")
    assert len(report.included) == 2 and report.clean
    v1, v2 = load_spec(SPEC).hash[:12], load_spec(SPEC_V2).hash[:12]
    assert report.warnings == [
        f"before-after/tuned: no before-and-after comparison: baseline 'base' ran before-after v2 (hash {v2}), "
        f"not this result's v1 (hash {v1}): not the same episodes"
    ]
    page = (tmp_path / "site" / "policies" / "before-after" / "tuned.html").read_text()
    assert 'id="before-after"' not in page and "no result of it to compare with" in page
    base = (tmp_path / "site" / "policies" / "before-after" / "base.html").read_text()
    assert "#before-after" not in base


@pytest.mark.slow
def test_a_spec_of_clean_scenes_only_gives_the_clean_row_alone(runs, tmp_path):
    results = board(runs, tmp_path / "leaderboard", ["base-v2", "tuned-v2"])
    report = build(results, tmp_path / "site")
    assert report.clean and report.warnings == []
    page = (tmp_path / "site" / "policies" / "before-after" / "tuned.html").read_text()
    before, after = records(runs["base-v2"][0]), records(runs["tuned-v2"][0])
    b, a = of_row(before, "clean", "clean"), of_row(after, "clean", "clean")
    assert {r["key"] for r in b} == {r["key"] for r in a}
    improved = sum(failed(before[r["key"]]) and not failed(r) for r in a)
    regressed = sum(not failed(before[r["key"]]) and failed(r) for r in a)
    assert table(page) == {("clean", "clean"): ["Clean", "Clean", rate_text(b), rate_text(a), change_text(b, a),
                                                str(len(b)), str(improved), str(regressed), "1"]}  # fmt: skip
    assert (tmp_path / "site" / "data" / "before-after" / "tuned" / "plots" / "before-after.svg").is_file()


@pytest.mark.slow
@pytest.mark.parametrize(
    ("baseline", "note"),
    [
        ("nobody", "baseline 'nobody' is not the name of any submission with a result here (check the name)"),
        ("good", "baseline 'good' has no result on before-after (only on mini-smoke)"),
    ],
)
def test_a_baseline_without_a_result_on_the_spec_gives_a_note(runs, mini_run, tmp_path, baseline, note):
    from evabench.leaderboard.results import add_result

    results = board(runs, tmp_path / "leaderboard", ["base", "tuned"])
    add_result(mini_run, GOOD, results)
    set_baseline(results / "before-after" / "tuned", baseline)
    report = build(results, tmp_path / "site")
    assert len(report.included) == 3 and report.clean
    assert report.warnings == [f"before-after/tuned: no before-and-after comparison: {note}"]
    page = (tmp_path / "site" / "policies" / "before-after" / "tuned.html").read_text()
    assert 'id="before-after"' not in page


@pytest.mark.slow
def test_a_partial_result_is_not_compared(runs, tmp_path):
    from evabench.leaderboard.before_after import comparisons
    from evabench.leaderboard.results import load_results, load_specs

    results = board(runs, tmp_path / "leaderboard", ["base", "tuned"])
    accepted, rejected = load_results(results, load_specs([FOLDER])[0])
    assert rejected == [] and [r.name for r in accepted] == ["base", "tuned"]
    found, notes = comparisons(accepted, [])
    assert list(found) == ["before-after/tuned"] and notes == []
    partial = dataclasses.replace(accepted[0], coverage=dataclasses.replace(accepted[0].coverage, complete=False))
    found, notes = comparisons([partial, accepted[1]], [])
    assert found == {}
    assert notes == [
        "before-after/tuned: no before-and-after comparison: baseline 'base' is on this spec, but the baseline's "
        "result is partial: only whole runs are compared"
    ]


@pytest.mark.slow
def test_the_section_renders_in_a_browser(built):
    from tests.leaderboard.helpers import ARGS, CHROMIUM

    if not CHROMIUM.is_file():
        pytest.fail("the browser tests need /usr/bin/chromium: run scripts/setup_browser.sh (as root)")
    from playwright.sync_api import sync_playwright

    out, _ = built
    errors = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            page = browser.new_page()
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto((out / "policies" / "before-after" / "tuned.html").as_uri())
            page.wait_for_load_state("load")
            width = page.eval_on_selector("#before-after img", "i => i.naturalWidth")
            rows = page.eval_on_selector_all("#before-after-table tbody tr", "rs => rs.length")
            first = page.inner_text("#before-after-table tbody tr:first-child td:nth-child(3)")
        finally:
            browser.close()
    assert errors == [] and width > 0 and rows == len(ROWS)
    assert re.fullmatch(r"\d+\.\d% \[\d+\.\d–\d+\.\d\]", first.strip()), first  # the interval is visible


# -- no episodes needed -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("value", ["3", "[base]", "{name: base}", "'Base policy'"])
def test_the_schema_refuses_a_baseline_that_is_not_a_submission_name(tmp_path, value):
    from evabench.submission import load_submission

    folder = tmp_path / "good"
    shutil.copytree(GOOD, folder)
    with (folder / "submission.yaml").open("a") as f:
        f.write(f"baseline: {value}\n")
    with pytest.raises(SpecError, match=r"baseline: must be the name of the submission this policy was trained"):
        load_submission(folder)


def test_a_submission_cannot_be_its_own_baseline(tmp_path):
    from evabench.submission import load_submission

    folder = tmp_path / "good"
    shutil.copytree(GOOD, folder)
    original = (folder / "submission.yaml").read_text()
    (folder / "submission.yaml").write_text(original + "baseline: good\n")
    with pytest.raises(SpecError, match=r"baseline: names this submission itself"):
        load_submission(folder)
    (folder / "submission.yaml").write_text(original + "baseline: other\n")
    assert load_submission(folder).baseline == "other"
    assert load_submission(GOOD).baseline is None


def test_the_mcnemar_p_value_is_the_exact_binomial_test():
    from evabench.leaderboard.before_after import Pairs, mcnemar_exact

    for b, c in [(b, c) for b in range(12) for c in range(12)] + [(40, 61), (0, 200)]:
        assert mcnemar_exact(b, c) == pytest.approx(binomial_p(b, c), rel=1e-12), (b, c)
        assert Pairs(b + c + 3, b, c).p_value == mcnemar_exact(b, c)
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(5, 0) == pytest.approx(2 / 32)


@pytest.mark.slow
def test_the_build_prints_the_comparison_as_counted_from_the_records(runs, built, tmp_path, capsys):
    import argparse

    from evabench.cli.results import cmd_leaderboard

    results = board(runs, tmp_path / "leaderboard", ["base", "tuned"])
    assert cmd_leaderboard(argparse.Namespace(results=results, out=tmp_path / "site", specs=[FOLDER, SPECS],
                                              strict=True)) == 0  # fmt: skip
    printed = capsys.readouterr().out
    start = printed.index("before and after: tuned against its baseline base on ")
    title, header, *rows = printed[start:].splitlines()[: 2 + len(ROWS)]
    assert header.split() == ["condition", "phase", "before", "after", "change", "pairs", "improved", "regressed",
                              "McNemar", "p"]  # fmt: skip
    before, after = records(runs["base"][0]), records(runs["tuned"][0])
    for line, (condition, phase) in zip(rows, ROWS, strict=True):
        b, a = of_row(before, condition, phase), of_row(after, condition, phase)
        counts = [f"({sum(map(failed, x))}/{len(x)}" for x in (b, a)]
        assert line.split()[:2] == [condition, phase]
        for text, episodes, count in ((line, b, counts[0]), (line[line.index(counts[0]) + 1 :], a, counts[1])):
            assert f"{rate_text(episodes)} {count}" in text, (line, rate_text(episodes), count)
        assert change_text(b, a) in line
        if phase == "best":
            assert line.rstrip().endswith("not paired")
            continue
        keys = sorted({r["key"] for r in b} & {r["key"] for r in a})
        improved = sum(failed(before[k]) and not failed(after[k]) for k in keys)
        regressed = sum(not failed(before[k]) and failed(after[k]) for k in keys)
        assert line.split()[-4:] == [
            str(len(keys)),
            str(improved),
            str(regressed),
            f"{binomial_p(improved, regressed):.3g}",
        ]
