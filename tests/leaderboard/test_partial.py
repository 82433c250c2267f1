"""The board compares only like with like: partial results apart, empty ones refused, and no result takes it down.

A partial result is a run restricted with `--only` to less than its spec's plan
(here tests/specs/tiny.yaml's patch variation, without its rotation).
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
import yaml
from markupsafe import escape  # as the site's templates escape text

from evabench.cli import main
from evabench.errors import UserError
from evabench.harness.summary import records_digest
from evabench.leaderboard import build, build_site
from evabench.leaderboard import results as results_module
from evabench.leaderboard.results import add_result
from tests.leaderboard.helpers import GOOD, INCLUDED, SPECS, TINY, board, board_id, cli, names, shown

PART_NAME = "A part of the toy policy"
COVERS = "--only variation=patch: libero_spatial task 0; clean and patch (of the spec's rotation, patch); 20 episodes"


@pytest.fixture(scope="module")
def part_submission(tmp_path_factory) -> Path:
    """The good toy policy under another name, so its partial result sits beside the full ones."""
    folder = tmp_path_factory.mktemp("part") / "part"
    shutil.copytree(GOOD, folder)
    meta = yaml.safe_load((folder / "submission.yaml").read_text())
    meta.update(name="part", display_name=PART_NAME)
    meta["policy"]["entry"] = "tests.plugins.faulty:GoodPolicy"  # the same class, wherever the folder is
    (folder / "submission.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return folder


@pytest.fixture(scope="module")
def partial_run(part_submission, tmp_path_factory) -> Path:
    """A real run of tiny.yaml restricted to its patch variation (20 episodes, about half a minute)."""
    from evabench.harness.run import run_benchmark

    out = tmp_path_factory.mktemp("partial-run") / "run"
    run_benchmark(TINY, part_submission, out, only="variation=patch")
    return out


@pytest.fixture
def empty_run(partial_run, tmp_path) -> Path:
    """What `run --only task=99` wrote before such a selection was refused: a finished run of 0 episodes."""
    run = tmp_path / "empty-run"
    shutil.copytree(partial_run, run)
    (run / "episodes.jsonl").write_text("")
    summary = json.loads((run / "summary.json").read_text())
    summary.update(episodes=0, records_sha256=records_digest([]), suites={}, searches=[], frames=[])
    (run / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n")
    manifest = json.loads((run / "run.json").read_text())
    manifest["only"] = "task=99"
    (run / "run.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    shutil.rmtree(run / "frames", ignore_errors=True)
    return run


def test_add_result_refuses_a_partial_run_unless_asked(partial_run, part_submission, tmp_path):
    results = tmp_path / "leaderboard"
    with pytest.raises(UserError) as info:
        add_result(partial_run, part_submission, results)
    assert str(info.value) == (
        f"{partial_run}: a partial run ({COVERS}), not the whole spec, so it is not added: the leaderboard ranks "
        "only whole runs; add it with --partial to show it apart, labelled and not ranked"
    )
    assert not results.exists()
    assert add_result(partial_run, part_submission, results, partial=True) == results / "tiny" / "part"


def test_the_add_result_command_refuses_a_partial_run_in_one_line(partial_run, part_submission, tmp_path, capsys):
    common = ["add-result", str(partial_run), "--submission", str(part_submission), "--sample", "0"]
    results = tmp_path / "leaderboard"
    assert main([*common, "--results", str(results)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.splitlines()) == 1
    assert captured.err.startswith(f"error: {partial_run}: a partial run (--only variation=patch") and "--partial" in (
        captured.err
    )
    assert not results.exists()
    assert main([*common, "--results", str(results), "--partial"]) == 0
    assert f"as a partial result, shown apart and not ranked ({COVERS})" in capsys.readouterr().out


def test_a_run_of_no_episodes_is_refused_even_as_partial(empty_run, part_submission, tmp_path):
    for partial in (False, True):
        with pytest.raises(UserError, match="holds no episodes, so there is no result to add"):
            add_result(empty_run, part_submission, tmp_path / "leaderboard", partial=partial)
    assert not (tmp_path / "leaderboard").exists()


def test_a_result_of_no_episodes_is_left_out_and_the_rest_built(empty_run, part_submission, results_copy, tmp_path):
    target = results_copy / "tiny" / "part"
    shutil.copytree(empty_run, target)
    shutil.copyfile(part_submission / "submission.yaml", target / "submission.yaml")
    report = build_site(results_copy, tmp_path / "site", [SPECS])
    problem = "episodes.jsonl: holds no episodes (a run of nothing is not a result)"
    assert names(report) == (INCLUDED, {"tiny/part": [problem]})
    assert (tmp_path / "site" / "policies" / "tiny" / "good.html").is_file()


@pytest.fixture
def with_partial(partial_run, part_submission, results_copy) -> Path:
    add_result(partial_run, part_submission, results_copy, partial=True)
    return results_copy


def test_a_partial_result_is_shown_apart_labelled_and_never_ranked(with_partial, site, tmp_path):
    report = build_site(with_partial, tmp_path / "site", [SPECS])
    assert names(report) == (sorted([*INCLUDED, "tiny/part"]), {})
    assert [r.key for r in report.included if r.partial] == ["tiny/part"]
    html = (tmp_path / "site" / "index.html").read_text()
    section = board(html, board_id(TINY))
    ranked = section[section.index("<table") : section.index("</table>")]
    # the ranked table is exactly the one built without the partial result: same blocks, same bold cells
    before = board((site[0] / "index.html").read_text(), board_id(TINY))
    assert ranked == before[before.index("<table") : before.index("</table>")]
    assert PART_NAME not in ranked
    apart = section[section.index(f'<div class="partial" id="partial-{board_id(TINY)}">') :]
    assert "<h3>Partial results, not ranked" in apart
    assert shown(apart) == [PART_NAME]
    assert f"partial: {escape(COVERS)}" in apart and "partial, not ranked</span>" in apart
    table = apart[apart.index("<table") : apart.index("</table>")]
    assert 'class="results"' in table and "leaderboard" not in table  # not sortable, not bolded by site.js
    assert " worst" not in table
    assert "(and 1 partial, not ranked)" in html
    page = (tmp_path / "site" / "policies" / "tiny" / "part.html").read_text()
    assert '<span class="badge partial">partial, not ranked</span>' in page and f"It covers {escape(COVERS)}." in page
    about = (tmp_path / "site" / "about.html").read_text()
    assert f'<a href="policies/tiny/part.html">{PART_NAME}</a> (partial)' in about


def test_partial_results_alone_leave_the_ranked_table_empty(partial_run, part_submission, tmp_path):
    results = tmp_path / "leaderboard"
    add_result(partial_run, part_submission, results, partial=True)
    build_site(results, tmp_path / "site", [SPECS])
    section = board((tmp_path / "site" / "index.html").read_text(), board_id(TINY))
    assert "No result of the whole spec yet: only partial results, below." in section
    assert f'id="table-{board_id(TINY)}"' not in section and shown(section) == [PART_NAME]


def test_a_result_whose_numbers_cannot_be_made_is_left_out_with_its_reason(results_copy, tmp_path, monkeypatch):
    real = build.verified_block

    def failing(result):
        if result.name == "hostile":
            raise KeyError("phase")
        return real(result)

    monkeypatch.setattr(build, "verified_block", failing)
    report = build_site(results_copy, tmp_path / "site", [SPECS])
    assert names(report) == (["mini-smoke/good", "tiny/good"], {"tiny/hostile": ["cannot be used: KeyError: 'phase'"]})
    assert not (tmp_path / "site" / "policies" / "tiny" / "hostile.html").exists()
    assert re.search(r"from 2 verified results\s+and 4 reported rows", (tmp_path / "site" / "index.html").read_text())


def test_a_result_that_breaks_its_checks_is_left_out_and_the_command_names_its_path(
    results_copy, tmp_path, monkeypatch, capsys
):
    real = results_module.check_result

    def failing(folder, specs):
        if folder.name == "good" and folder.parent.name == "tiny":
            raise ZeroDivisionError("division by zero")
        return real(folder, specs)

    monkeypatch.setattr(results_module, "check_result", failing)
    common = ["leaderboard", "--results", str(results_copy), "--specs", str(SPECS)]
    assert cli([*common, "--out", str(tmp_path / "site")]) == 0
    err = capsys.readouterr().err
    assert f"left out {results_copy / 'tiny' / 'good'}: cannot be used: ZeroDivisionError: division by zero" in err
    assert (tmp_path / "site" / "policies" / "tiny" / "hostile.html").is_file()
    assert cli([*common, "--out", str(tmp_path / "strict"), "--strict"]) == 1
