"""Which results the site includes, what the build says about the others, and a deterministic build."""

from __future__ import annotations

import json
import re
import shutil
from html import escape

import pytest
import yaml

from evabench.errors import UserError
from evabench.leaderboard import build_site
from evabench.leaderboard.build import MARKER
from tests.leaderboard.helpers import (
    GOOD,
    HOSTILE_NAME,
    INCLUDED,
    MINI,
    REPORTED,
    SPECS,
    TINY,
    board,
    board_id,
    cli,
    names,
    shown,
)


def test_the_assembled_results_are_all_included(site):
    out, report = site
    assert names(report) == (INCLUDED, {})
    assert [t.file for t in report.reported] == [REPORTED.name] and report.clean
    for key in INCLUDED:
        assert (out / "policies" / f"{key}.html").is_file()
        for download in ("summary.json", "summary.csv", "episodes.jsonl", "episodes.csv"):
            assert (out / "data" / key / download).is_file()
    assert (out / "index.html").is_file() and (out / "about.html").is_file()
    result = report.included[1]
    submitted = result.folder / "episodes.jsonl"
    assert result.folder.parts[-2:] == ("tiny", "good")
    assert (out / "data" / "tiny" / "good" / "episodes.jsonl").read_bytes() == submitted.read_bytes()


def test_one_policy_on_two_specs_has_a_table_and_a_page_on_each(site):
    out, _ = site
    html = (out / "index.html").read_text()
    tiny, mini = board_id(TINY), board_id(MINI)
    assert re.findall(r'<section class="board" id="([^"]+)"', html) == [tiny, mini, "reported"]
    assert shown(board(html, tiny)) == ["A well-behaved toy policy", escape(HOSTILE_NAME)]
    assert shown(board(html, mini)) == ["A well-behaved toy policy"]
    assert 'href="policies/tiny/good.html"' in board(html, tiny)
    assert 'href="policies/mini-smoke/good.html"' in board(html, mini)
    heading = board(html, mini)
    assert f">{mini[5:]}</code></h2>" in heading and 'mini-smoke <span class="version">v1</span>' in heading
    assert "One LIBERO-Object task, two init states, clean scenes only." in heading
    assert "Object (1 task,\n2 init states, step limit 6)" in heading
    for spec, id_ in (("tiny", tiny), ("mini-smoke", mini)):
        page = (out / "policies" / spec / "good.html").read_text()
        assert f'<a href="../../about.html#{id_}">{spec} v1</a>' in page
    about = (out / "about.html").read_text()
    for spec in ("tiny", "mini-smoke"):
        assert f'<a href="policies/{spec}/good.html">A well-behaved toy policy</a>' in about


def row_labels(html: str) -> list[str]:
    """The condition rows of a table's first policy."""
    body = html[html.index("<tbody") : html.index("</tbody>")]
    return re.findall(r'<th scope="row" class="condition">([^<]+)</th>', body)


def test_a_table_has_a_row_for_each_variation_its_spec_has_and_no_other(site):
    out, _ = site
    html = (out / "index.html").read_text()
    assert row_labels(board(html, board_id(TINY))) == ["Clean", "3D Trans.", "Adv. Patch"]
    assert row_labels(board(html, board_id(MINI))) == ["Clean"]
    assert row_labels(board(html, "reported")) == ["Clean", "3D Trans.", "Illum.", "Adv. Patch"]
    page = (out / "policies" / "mini-smoke" / "good.html").read_text()
    assert row_labels(page[page.index('id="policy-table"') :]) == ["Clean"]


def test_each_table_says_what_a_row_of_its_spec_costs_and_what_each_result_took(site, results_dir):
    """The plan's episodes and steps (evabench.harness.cost), and each result's own: counted here from its records."""
    from evabench.harness.records import read_records
    from evabench.harness.run import Campaign
    from evabench.spec import load_spec

    html = (site[0] / "index.html").read_text()
    for spec_path, results in ((TINY, ["good", "hostile"]), (MINI, ["good"])):
        spec = load_spec(spec_path)
        plan = Campaign(spec).plan()
        section = board(html, board_id(spec_path))
        line = section[section.index('<p class="cost">') : section.index("</p>", section.index('<p class="cost">'))]
        assert f"at most {plan.episodes:,} episodes, {plan.steps:,} policy steps" in line
        for name in results:
            records = list(read_records(results_dir / spec.name / name / "episodes.jsonl"))
            steps = sum(r["steps"] for r in records)
            assert f" {len(records):,} episodes,\n{steps:,} steps, " in line, line
    about = (site[0] / "about.html").read_text()
    tiny = Campaign(load_spec(TINY)).plan()
    assert f'<th scope="row">cost of a row</th><td>at most {tiny.episodes:,} episodes, {tiny.steps:,} policy' in about


def test_the_reported_rows_have_their_own_section(site):
    out, _ = site
    html = (out / "index.html").read_text()
    reported = board(html, "reported")
    assert shown(reported) == ["OpenVLA", "OpenVLA-OFT", "UniVLA", "π0.5"]
    assert 'The paper\'s protocol: <span class="badge reported">reported by the paper, not reproduced here' in reported
    assert "Liu et al., Eva-VLA" in reported and 'href="https://arxiv.org/abs/2509.18953"' in reported
    assert 'data-source="reported"' not in html.replace(reported, "")


def test_the_build_is_byte_identical(results_dir, site, tmp_path):
    first, _ = site
    second = tmp_path / "again"
    build_site(results_dir, second, [SPECS])
    files = sorted(p.relative_to(first) for p in first.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(second) for p in second.rglob("*") if p.is_file())
    for relative in files:
        assert (first / relative).read_bytes() == (second / relative).read_bytes(), relative


def test_a_build_that_fails_part_way_leaves_the_old_site_whole(results_dir, site, tmp_path, monkeypatch):
    """The site is written beside the old one and swapped in; a build that fails (a full disk, here at its
    21st file) leaves the old site byte for byte and nothing beside it, as does a killed build's leftover."""
    import errno
    from pathlib import Path

    out = tmp_path / "site"
    shutil.copytree(site[0], out)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    leftover = tmp_path / ".site.new"
    (leftover / "half").mkdir(parents=True)  # what a killed build leaves
    original, written = Path.write_bytes, []

    def write_bytes(self, data):
        if len(written) == 20:
            raise OSError(errno.ENOSPC, "No space left on device")
        written.append(self)
        return original(self, data)

    monkeypatch.setattr(Path, "write_bytes", write_bytes)
    with pytest.raises(UserError, match=f"cannot write the site into {out}: No space left on device; the site "
                                        "there is as it was"):  # fmt: skip
        build_site(results_dir, out, [SPECS])
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["site"]
    monkeypatch.undo()
    (leftover / "half").mkdir(parents=True)
    build_site(results_dir, out, [SPECS])
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["site"]


def test_figures_carry_no_date(site):
    out, _ = site
    svgs = sorted((out / "data" / "tiny" / "good" / "plots").glob("*.svg"))
    assert {p.name.split("-")[0] for p in svgs} == {"search", "scale", "eef"}
    for svg in svgs:
        assert "<dc:date>" not in svg.read_text()


def test_nothing_is_loaded_from_the_network(site):
    out, _ = site
    for page in out.rglob("*.html"):
        html = page.read_text()
        for attribute in ("src=", "<link"):
            for chunk in html.split(attribute)[1:]:
                assert not chunk.lstrip("\"' ").startswith(("http:", "https:", "//")), (page, chunk[:80])
        assert "@import" not in html and "fonts." not in html
    assert "url(" not in (out / "assets" / "site.css").read_text()


def test_submitted_text_is_escaped(site):
    out, _ = site
    for page in ("index.html", "policies/tiny/hostile.html"):
        html = (out / page).read_text()
        assert HOSTILE_NAME not in html and "&lt;script&gt;alert(1)&lt;/script&gt;" in html
    policy = (out / "policies" / "tiny" / "hostile.html").read_text()
    assert "<img src=x" not in policy and "&lt;b&gt;bold&lt;/b&gt; &amp; co" in policy
    assert '"><script>alert(3)' not in policy


def fewer_clean_failures(text: str) -> str:
    summary = json.loads(text)
    summary["suites"]["libero_spatial"]["clean"]["failures"] -= 1
    return json.dumps(summary, indent=1, sort_keys=True)


def tamper(results, name, edit):
    path = results / "tiny" / "good" / name
    path.write_text(edit(path.read_text()))


@pytest.mark.parametrize(
    ("name", "edit", "message"),
    [
        ("episodes.jsonl", lambda t: t.replace('"success":false', '"success":true', 1),
         "episodes.jsonl:1: content does not match its digest (the record was edited)"),
        ("episodes.jsonl", lambda t: "".join(t.splitlines(keepends=True)[:-1]),
         "summary.json: records_sha256 does not match episodes.jsonl (records added, removed or edited)"),
        ("summary.json", fewer_clean_failures,
         "summary.json: 'suites' does not follow from the episodes (the summary was edited)"),
        ("submission.yaml", lambda t: t.replace("gain: 4.0", "gain: 1.0"),
         "run.json: the run's submission differs from submission.yaml (entry, kwargs, weights or cameras)"),
        ("submission.yaml", lambda t: t.replace("display_name: A well-behaved", "display_name: A better"),
         "summary.json: 'submission' does not match submission.yaml"),
        ("submission.yaml", lambda t: t.replace("name: good", "name: other", 1),
         "submission.yaml: name: must match its folder name 'good' (got 'other')"),
    ],
)  # fmt: skip
def test_a_damaged_result_is_left_out_and_named(results_copy, tmp_path, name, edit, message):
    tamper(results_copy, name, edit)
    report = build_site(results_copy, tmp_path / "site", [SPECS])
    included, rejected = names(report)
    assert included == ["mini-smoke/good", "tiny/hostile"]
    assert message in rejected["tiny/good"]
    html = (tmp_path / "site" / "index.html").read_text()
    assert "A well-behaved toy policy" not in board(html, board_id(TINY))
    assert not (tmp_path / "site" / "policies" / "tiny" / "good.html").exists()


def test_missing_files_and_frames_are_named(results_copy, tmp_path):
    (results_copy / "tiny" / "good" / "run.json").unlink()
    frames = sorted((results_copy / "tiny" / "hostile" / "frames").glob("*.png"))
    frames[0].unlink()
    frames[1].write_bytes(b"not a png")
    _, rejected = names(build_site(results_copy, tmp_path / "site", [SPECS]))
    assert rejected["tiny/good"] == ["missing run.json"]
    assert any(p.endswith(f"{frames[0].name} is missing") for p in rejected["tiny/hostile"])
    assert any(p.endswith(f"{frames[1].name} is not a PNG image") for p in rejected["tiny/hostile"])


def test_a_frame_path_outside_the_folder_is_refused(results_copy, tmp_path):
    path = results_copy / "tiny" / "good" / "summary.json"
    summary = json.loads(path.read_text())
    summary["frames"][0]["worst"]["file"] = "frames/../../hostile/run.json"
    path.write_text(json.dumps(summary))
    _, rejected = names(build_site(results_copy, tmp_path / "site", [SPECS]))
    assert any("is not a file name under frames/" in p for p in rejected["tiny/good"])


def test_a_result_of_a_spec_the_leaderboard_does_not_hold_is_left_out(results_copy, tmp_path):
    other = tmp_path / "specs"
    other.mkdir()
    raw = yaml.safe_load((SPECS / "tiny.yaml").read_text())
    raw["seed"] = 8
    raw["variations"]["patch"]["image"] = str((SPECS / raw["variations"]["patch"]["image"]).resolve())
    (other / "tiny.yaml").write_text(yaml.safe_dump(raw))
    included, rejected = names(build_site(results_copy, tmp_path / "site", [other]))
    assert included == [] and set(rejected) == set(INCLUDED)
    assert "is not one of the specs this leaderboard trusts (see --specs)" in rejected["tiny/good"][0]


def test_a_result_filed_under_another_specs_folder_is_left_out(results_copy, tmp_path):
    shutil.move(results_copy / "tiny" / "hostile", results_copy / "mini-smoke" / "hostile")
    included, rejected = names(build_site(results_copy, tmp_path / "site", [SPECS]))
    assert included == ["mini-smoke/good", "tiny/good"]
    assert rejected == {
        "mini-smoke/hostile": [
            "summary.json: the run is of spec 'tiny', but the result is filed under 'mini-smoke/': "
            "move it to tiny/hostile/"
        ]
    }
    assert not (tmp_path / "site" / "policies" / "mini-smoke" / "hostile.html").exists()


def test_a_summary_cannot_rename_its_spec_to_be_filed_elsewhere(results_copy, tmp_path):
    moved = results_copy / "mini-smoke" / "hostile"
    shutil.move(results_copy / "tiny" / "hostile", moved)
    summary = json.loads((moved / "summary.json").read_text())
    summary["spec"]["name"] = "mini-smoke"
    (moved / "summary.json").write_text(json.dumps(summary))
    _, rejected = names(build_site(results_copy, tmp_path / "site", [SPECS]))
    hash_ = summary["spec"]["hash"][:12]
    assert rejected == {
        "mini-smoke/hostile": [f"summary.json: names spec mini-smoke v1 (seed 7), but hash {hash_} is tiny v1 (seed 7)"]
    }


def test_a_result_in_the_old_flat_layout_is_left_out_with_where_it_goes(results_copy, tmp_path):
    shutil.move(results_copy / "tiny" / "hostile", results_copy / "hostile")
    included, rejected = names(build_site(results_copy, tmp_path / "site", [SPECS]))
    assert included == ["mini-smoke/good", "tiny/good"]
    assert rejected == {
        "hostile": ["filed directly under the results folder (the old layout); results are filed by spec: "
                    "move it to tiny/hostile/"]
    }  # fmt: skip
    assert not (tmp_path / "site" / "policies" / "hostile.html").exists()


def test_add_result_files_a_run_under_its_specs_name(finished_run, mini_run, tmp_path):
    from evabench.leaderboard.results import add_result

    results = tmp_path / "leaderboard"
    assert add_result(finished_run, GOOD, results) == results / "tiny" / "good"
    assert add_result(mini_run, GOOD, results) == results / "mini-smoke" / "good"
    assert sorted(p.name for p in (results / "tiny" / "good").iterdir()) == [
        "episodes.jsonl", "frames", "run.json", "submission.yaml", "summary.json"
    ]  # fmt: skip
    run = tmp_path / "run"
    shutil.copytree(mini_run, run)
    summary = json.loads((run / "summary.json").read_text())
    summary["spec"]["name"] = "../elsewhere"
    (run / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(UserError, match="names no valid spec name"):
        add_result(run, GOOD, results)
    assert sorted(p.name for p in results.iterdir()) == ["mini-smoke", "tiny"]


def test_add_result_replaces_a_result_and_its_frames(finished_run, tmp_path):
    from evabench.leaderboard.results import add_result

    results = tmp_path / "leaderboard"
    target = add_result(finished_run, GOOD, results)
    (target / "frames" / "from-an-older-run.png").write_bytes(b"stale")
    (target / "summary.json").write_text("{}")
    assert add_result(finished_run, GOOD, results) == target
    assert sorted(p.name for p in (target / "frames").iterdir()) == sorted(
        p.name for p in (finished_run / "frames").iterdir()
    )
    assert (target / "summary.json").read_bytes() == (finished_run / "summary.json").read_bytes()


def test_add_result_names_the_field_of_a_bad_submission(mini_run, tmp_path):
    from evabench.errors import SpecError
    from evabench.leaderboard.results import add_result

    submission = tmp_path / "good"
    shutil.copytree(GOOD, submission)
    meta = yaml.safe_load((submission / "submission.yaml").read_text())
    del meta["license"]
    meta["privileged"] = "no"
    (submission / "submission.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(SpecError) as info:
        add_result(mini_run, submission, tmp_path / "leaderboard")
    text = "\n".join(info.value.lines())
    assert "submission.yaml" in text and "license" in text and "privileged" in text
    assert not (tmp_path / "leaderboard").exists()


def test_an_invalid_reported_file_is_left_out(results_copy, tmp_path):
    path = results_copy / "reported" / REPORTED.name
    document = json.loads(path.read_text())
    document["models"][0]["average"]["clean"] = "23.5"
    path.write_text(json.dumps(document))
    report = build_site(results_copy, tmp_path / "site", [SPECS])
    assert report.reported == []
    [(file, problems)] = report.reported_rejected
    assert file == REPORTED.name
    assert problems == ["models[0].average.clean: must be a number (got '23.5')"]


def test_reported_cells_must_match_what_the_file_says_is_available():
    from evabench.leaderboard.reported import check_reported

    document = json.loads(REPORTED.read_text())
    document["per_suite"] = {"available": False}
    for model in document["models"]:
        model["suites"] = {}
    document["models"][1]["suites"] = {"libero_spatial": {"clean": 3.0}}
    document["models"][2]["name"] = document["models"][0]["name"]
    assert check_reported(document) == [
        "models[0].name: 'openvla' appears twice",
        "models[1].suites: per_suite.available is false, so must be empty",
        "models[2].name: 'openvla' appears twice",
        "per_suite.missing: is required when per-suite cells are not available (say why)",
    ]


def test_the_reported_file_names_its_source_and_has_every_suite():
    from evabench.leaderboard.reported import check_reported

    document = json.loads(REPORTED.read_text())
    assert check_reported(document) == []
    source = document["source"]
    assert source["arxiv"] == "2509.18953" and source["table"] == "Table 1" and "Eva-VLA" in source["title"]
    assert document["reproduced"] is False
    assert [m["display_name"] for m in document["models"]] == ["OpenVLA", "OpenVLA-OFT", "UniVLA", "π0.5"]
    assert document["per_suite"] == {"available": True}
    suites = ["libero_spatial", "libero_object", "libero_goal", "libero_10"]
    assert all(list(m["suites"]) == suites for m in document["models"])


def test_the_command_reports_and_exits_nonzero_only_when_strict(results_copy, tmp_path, capsys):
    tamper(results_copy, "summary.json", fewer_clean_failures)
    common = ["leaderboard", "--results", str(results_copy), "--specs", str(SPECS)]
    assert cli([*common, "--out", str(tmp_path / "a")]) == 0
    captured = capsys.readouterr()
    assert "included tiny/hostile: tiny v1" in captured.out
    problem = "summary.json: 'suites' does not follow from the episodes"
    assert f"left out {results_copy / 'tiny' / 'good'}: {problem}" in captured.err
    assert cli([*common, "--out", str(tmp_path / "b"), "--strict"]) == 1


def test_the_build_replaces_only_a_site_it_built(results_dir, tmp_path):
    out = tmp_path / "site"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match="not empty and not a site evabench built"):
        build_site(results_dir, out, [SPECS])
    assert (out / "notes.txt").read_text() == "mine"
    shutil.rmtree(out)
    build_site(results_dir, out, [SPECS])
    (out / "policies" / "stale.html").write_text("old")
    build_site(results_dir, out, [SPECS])
    assert (out / MARKER).is_file() and not (out / "policies" / "stale.html").exists()


def test_bad_command_line_input_is_a_clear_error(tmp_path):
    with pytest.raises(UserError, match="--results .*: not a folder"):
        build_site(tmp_path / "nowhere", tmp_path / "site", [SPECS])
    with pytest.raises(UserError, match="--specs .*: not a folder"):
        build_site(tmp_path, tmp_path / "site", [tmp_path / "nowhere"])


@pytest.mark.slow
def test_the_committed_leaderboard_builds_with_every_result_accepted(committed_build):
    """leaderboard/ as committed: each result passes every check against benchmark_specs/ (none left out)."""
    built, report = committed_build
    assert report.rejected == []
    accepted = {f"{r.spec.name}/{r.name}" for r in report.included}
    assert {"eva-libero-lite-clean/visuomotor", "eva-libero-lite/oracle", "eva-libero-lite/visuomotor",
            "eva-libero-lite-fast/visuomotor"} <= accepted  # fmt: skip
    assert (built / "policies" / "eva-libero-lite-clean" / "visuomotor.html").is_file()


def test_a_policy_page_says_where_its_bits_hold(site):
    """A pinned result's bits hold on any x86-64-v3 CPU with the same libraries; an unpinned one's only on the CPU
    model that recorded it (evabench.numerics:numbers_class)."""
    from evabench.leaderboard.build import _numbers
    from evabench.numerics import PINS

    out, _ = site
    page = (out / "policies" / "tiny" / "good.html").read_text()
    assert re.search(r'<th scope="row">Numbers</th><td>the same bits on ', page)
    cpu = {"vendor": "GenuineIntel", "model": "Xeon", "features": ["avx2", "fma"]}
    pinned = {"machine": {"cpu": "Xeon [avx2 fma]", "class": {"cpu": cpu, "pins": PINS, "openblas": "Haswell"}},
              "gl": {"renderer": "llvmpipe", "version": "Mesa 22"}}  # fmt: skip
    assert _numbers(pinned).startswith("the same bits on any x86-64-v3 CPU, pinned (OpenBLAS Haswell; llvmpipe")
    unpinned = {"machine": {"cpu": "Xeon [avx2 fma]", "class": {"cpu": cpu, "pins": {}, "openblas": "Haswell"}}}
    assert _numbers(unpinned) == (
        "the same bits on the CPU model that recorded it (Xeon [avx2 fma]); elsewhere, the same outcomes"
    )
