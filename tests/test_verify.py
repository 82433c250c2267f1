"""evabench verify: re-runs agree with their records, and tampering is detected, each with its own message."""

import json
import os
import shutil
import subprocess
import sys

import pytest

from evabench.audit.verify import VerifyReport, sample, verify_run
from evabench.errors import UserError
from evabench.harness import records as rec
from evabench.harness.run import run_benchmark
from tests.helpers import GOOD, REPO, TINY


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("verified")
    run_benchmark(TINY, GOOD, out, only="variation=patch")
    return out


@pytest.mark.slow
def test_sampled_episodes_reproduce(finished):
    report = verify_run(finished, 6)
    assert report.ok, report.problems
    assert len(report.rows) == 6 and all(r["agree"] for r in report.rows)
    assert {r["recorded"]["phase"] for r in report.rows} == {
        "clean", "random", "optimized", "ablation-generation", "best", "ablation-scale"
    }  # fmt: skip


def test_the_sample_is_deterministic_and_covers_every_phase(finished):
    records = list(rec.read_records(finished / "episodes.jsonl"))
    a, b = sample(records, 6, seed=3), sample(records, 6, seed=3)
    assert [r["key"] for r in a] == [r["key"] for r in b]
    assert len({r["phase"] for r in a}) == 6
    assert [r["key"] for r in sample(records, 6, seed=4)] != [r["key"] for r in a]


def test_a_changed_policy_does_not_verify(copy, tmp_path):
    sub = tmp_path / "weaker"
    sub.mkdir()
    text = (GOOD / "submission.yaml").read_text().replace("name: good", "name: weaker")
    text = text.replace("gain: 4.0", "gain: 1.0")
    (sub / "submission.yaml").write_text(text)
    report = verify_run(copy, 3, submission_path=sub)
    assert not report.ok
    assert not any(r["same"]["actions"] for r in report.rows)


def test_an_edited_episode_line_is_detected(copy):
    lines = (copy / "episodes.jsonl").read_text().splitlines(keepends=True)
    lines[3] = lines[3].replace('"success":false', '"success":true')
    (copy / "episodes.jsonl").write_text("".join(lines))
    report = verify_run(copy, 0)
    assert "episodes.jsonl:4: content does not match its digest (the record was edited)" in report.problems


def test_a_removed_episode_is_detected(copy):
    lines = (copy / "episodes.jsonl").read_text().splitlines(keepends=True)
    (copy / "episodes.jsonl").write_text("".join(lines[:-1]))
    problems = verify_run(copy, 0).problems
    assert any("records_sha256 does not match episodes.jsonl" in p for p in problems)


def test_aggregates_that_do_not_follow_from_the_episodes(copy):
    summary = json.loads((copy / "summary.json").read_text())
    summary["suites"]["libero_spatial"]["variations"]["patch"]["best"]["failures"] = 0
    (copy / "summary.json").write_text(json.dumps(summary))
    assert (
        "summary.json: 'suites' does not follow from the episodes (the summary was edited)"
        in verify_run(copy, 0).problems
    )


def test_a_renamed_spec_in_the_summary_is_detected(copy):
    summary = json.loads((copy / "summary.json").read_text())
    summary["spec"]["name"] = "eva-libero-v1"
    (copy / "summary.json").write_text(json.dumps(summary))
    problems = verify_run(copy, 0).problems
    assert any("names spec eva-libero-v1 v1" in p and "is tiny v1" in p for p in problems), problems


def test_a_spec_that_no_longer_matches(copy, tmp_path):
    edited = tmp_path / "tiny.yaml"
    edited.write_text(TINY.read_text().replace("seed: 7", "seed: 8"))
    shutil.copytree(TINY.parent.parent.parent / "benchmark_specs" / "patches", tmp_path / "patches", dirs_exist_ok=True)
    edited.write_text(edited.read_text().replace("../../benchmark_specs/patches/qr.png", "patches/qr.png"))
    problems = verify_run(copy, 0, spec_path=edited).problems
    assert any("spec hash" in p and "does not match tiny.yaml" in p for p in problems)


def test_an_unknown_schema_version_is_refused(copy):
    summary = json.loads((copy / "summary.json").read_text())
    summary["schema"] = "evabench.summary/9"
    (copy / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(UserError, match="schema 'evabench.summary/9' is not 'evabench.summary/1'"):
        verify_run(copy, 0)


@pytest.mark.slow
def test_cli_exit_codes(finished, copy):
    ok = subprocess.run([sys.executable, "-m", "evabench.cli", "verify", str(finished), "--sample", "2"],
                        capture_output=True, text=True, cwd=REPO)  # fmt: skip
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "verified" in ok.stdout
    lines = (copy / "episodes.jsonl").read_text().splitlines(keepends=True)
    lines[0] = lines[0].replace('"steps":6', '"steps":5')
    (copy / "episodes.jsonl").write_text("".join(lines))
    bad = subprocess.run([sys.executable, "-m", "evabench.cli", "verify", str(copy), "--sample", "0"],
                         capture_output=True, text=True, cwd=REPO)  # fmt: skip
    assert bad.returncode == 1 and "TAMPERED" in bad.stdout and "NOT verified" in bad.stdout


@pytest.mark.slow
def test_add_result_accepts_only_a_verified_run(finished, copy, tmp_path):
    def add(run):
        return subprocess.run(
            [sys.executable, "-m", "evabench.cli", "add-result", str(run), "--submission", str(GOOD),
             "--results", str(tmp_path / "results"), "--sample", "1", "--partial"],
            capture_output=True, text=True, cwd=REPO,
        )  # fmt: skip

    # the fixture ran the tiny spec with --only variation=patch: a partial result, added only when asked
    ok = add(finished)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert (tmp_path / "results" / "tiny" / "good" / "summary.json").is_file()
    summary = json.loads((copy / "summary.json").read_text())
    summary["suites"]["libero_spatial"]["clean"]["failures"] = 0
    (copy / "summary.json").write_text(json.dumps(summary))
    shutil.rmtree(tmp_path / "results")
    bad = add(copy)
    assert bad.returncode == 2 and "did not verify; not added" in bad.stderr
    assert not (tmp_path / "results" / "tiny" / "good").exists()


@pytest.mark.slow
def test_add_result_takes_the_spec_from_spec_when_the_recorded_path_is_gone(copy, tmp_path):
    """A run made elsewhere names a spec path this machine lacks; --spec gives the file, and the spec's hash decides."""
    spec = tmp_path / "moved" / "tiny.yaml"
    shutil.copytree(TINY.parent / "patches", spec.parent / "patches")  # the patch image it names, beside it
    shutil.copy(TINY, spec)
    manifest = json.loads((copy / "run.json").read_text())
    manifest["spec_path"] = str(tmp_path / "gone" / "tiny.yaml")
    (copy / "run.json").write_text(json.dumps(manifest))

    def add(*extra):
        return subprocess.run(
            [sys.executable, "-m", "evabench.cli", "add-result", str(copy), "--submission", str(GOOD),
             "--results", str(tmp_path / "results"), "--sample", "1", "--partial", *extra],
            capture_output=True, text=True, cwd=REPO,
        )  # fmt: skip

    missing = add()
    assert missing.returncode == 2 and "gone" in missing.stderr and "Traceback" not in missing.stderr
    assert not (tmp_path / "results").exists()
    ok = add("--spec", str(spec))
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert (tmp_path / "results" / "tiny" / "good" / "summary.json").is_file()
    spec.write_text(spec.read_text().replace("seed:", "seed: 1 #", 1))  # another spec at that path
    shutil.rmtree(tmp_path / "results")
    other = add("--spec", str(spec))
    assert other.returncode != 0 and not (tmp_path / "results" / "tiny" / "good").exists()


def test_a_run_made_in_another_checkout_is_verified_with_this_ones_spec_and_submission_of_its_names(copy, tmp_path):
    """run.json names paths of the checkout that made the run (a leaderboard result's): verify (and add-result)
    read the spec and the submission of the summary's names here (benchmark_specs/, submissions/), say so, and
    hold the spec to the summary's hash; with neither here the error names both paths."""
    manifest = json.loads((copy / "run.json").read_text())
    manifest["spec_path"] = str(tmp_path / "gone" / "tiny.yaml")
    manifest["submission_path"] = str(tmp_path / "gone" / "good")
    (copy / "run.json").write_text(json.dumps(manifest))
    here = tmp_path / "checkout"

    def evabench(*args):
        env = {**os.environ, "PYTHONPATH": str(REPO)}  # the toy submission's entry is a module of tests/
        return subprocess.run([sys.executable, "-m", "evabench.cli", *args], capture_output=True, text=True,
                              cwd=here, env=env)  # fmt: skip

    def verify():
        return evabench("verify", str(copy), "--sample", "1")

    here.mkdir()
    missing = verify()
    assert missing.returncode == 2 and "Traceback" not in missing.stderr
    assert f"{tmp_path / 'gone' / 'tiny.yaml'} is not here, nor is benchmark_specs/tiny.yaml" in missing.stderr
    shutil.copytree(TINY.parent / "patches", here / "benchmark_specs" / "patches")
    shutil.copy(TINY, here / "benchmark_specs" / "tiny.yaml")
    shutil.copytree(GOOD, here / "submissions" / "good")
    ok = verify()
    assert ok.returncode == 0, ok.stdout + ok.stderr
    said = ok.stdout + ok.stderr
    assert f"run.json's spec {tmp_path / 'gone' / 'tiny.yaml'} is not here: read benchmark_specs/tiny.yaml" in said
    assert f"run.json's submission {tmp_path / 'gone' / 'good'} is not here: read submissions/good" in said
    filed = evabench("add-result", str(copy), "--submission", "submissions/good", "--results", "results",
                     "--sample", "1", "--partial")  # fmt: skip
    assert filed.returncode == 0, filed.stdout + filed.stderr
    assert (here / "results" / "tiny" / "good" / "summary.json").is_file()
    spec = here / "benchmark_specs" / "tiny.yaml"
    spec.write_text(spec.read_text().replace("seed:", "seed: 1 #", 1))  # another spec of that name
    other = verify()
    assert other.returncode == 1 and "does not match" in other.stdout + other.stderr


@pytest.mark.slow
def test_the_run_records_the_gl_renderer_and_verify_names_a_different_one(finished, copy):
    query = (
        "import mujoco\n"
        "r = mujoco.Renderer(mujoco.MjModel.from_xml_string('<mujoco/>'), 8, 8)\n"
        "r.render()\n"
        "from OpenGL import GL\n"
        "print(GL.glGetString(GL.GL_RENDERER).decode())\n"
        "print(GL.glGetString(GL.GL_VERSION).decode())\n"
    )
    out = subprocess.run([sys.executable, "-c", query], capture_output=True, text=True, timeout=120, check=True)
    renderer, version = out.stdout.strip().splitlines()[-2:]
    recorded = json.loads((finished / "summary.json").read_text())["provenance"]["gl"]
    assert (recorded["renderer"], recorded["version"]) == (renderer, version)
    assert not [w for w in verify_run(finished, 1).warnings if w.startswith("GL")]

    summary = json.loads((copy / "summary.json").read_text())
    summary["provenance"]["gl"]["version"] = "4.5 (Compatibility Profile) Mesa 21.0.0"
    (copy / "summary.json").write_text(json.dumps(summary))
    report = verify_run(copy, 1)
    assert report.ok, report.problems  # a warning, not a failure: the episodes may still agree
    expected = "GL version: recorded '4.5 (Compatibility Profile) Mesa 21.0.0', now"
    assert [w for w in report.warnings if w.startswith(expected)], report.warnings


def recorded_on(run, cpu):
    """The run's record made to say it ran on another machine, unpinned: its numbers class is that CPU model."""
    summary = json.loads((run / "summary.json").read_text())
    machine = summary["provenance"]["machine"]  # provenance is outside the digest, as the GL strings are
    machine["cpu"], machine["class"] = cpu, {**machine["class"], "pins": {}}
    (run / "summary.json").write_text(json.dumps(summary))


@pytest.mark.slow
def test_a_run_recorded_on_another_cpu_model_is_named_and_compared_by_outcome(finished, copy, tmp_path, capsys):
    from evabench.audit.verify import here_class, print_report

    here = verify_run(finished, 2)
    assert here.recorded_cpu is None and not [w for w in here.warnings if w.startswith("CPU")]

    recorded_on(copy, "Some Other CPU Model")
    report = verify_run(copy, 3)
    assert report.recorded_cpu == "Some Other CPU Model"
    [warning] = [w for w in report.warnings if w.startswith("CPU")]
    assert "'Some Other CPU Model'" in warning and f"'{here_class()}'" in warning
    assert report.ok  # the same episodes still agree bit for bit here
    assert report.verdict == "verified: 3 re-run with the policy, every one identical"

    # Actions that differ (another gain stands in for another CPU's arithmetic): compared by outcome only there,
    # and the same difference fails on the recording CPU model.
    sub = tmp_path / "weaker"
    sub.mkdir()
    text = (GOOD / "submission.yaml").read_text().replace("name: good", "name: weaker")
    (sub / "submission.yaml").write_text(text.replace("gain: 4.0", "gain: 3.5"))
    elsewhere = verify_run(copy, 6, submission_path=sub)
    assert not any(r["same"]["actions"] for r in elsewhere.rows)
    assert all(r["same"]["success"] and r["agree"] for r in elsewhere.rows)  # the toy's 6-step episodes all fail
    # Told apart from the record's digests: the same inputs at the first call, other actions.
    assert {r["why"] for r in elsewhere.rows} == {
        "the policy's actions differ from step 0 on identical inputs (its numerics)"
    }
    assert elsewhere.ok
    print_report(elsewhere, copy)
    assert "verified by outcome (recorded on another CPU model" in capsys.readouterr().out
    same_cpu = verify_run(finished, 6, submission_path=sub)
    assert not same_cpu.ok and not any(r["agree"] for r in same_cpu.rows)

    # On another CPU model an outcome that changed still fails, as it does for a stochastic policy.
    changed = dict(elsewhere.rows[0], same=dict(elsewhere.rows[0]["same"], success=False), agree=False)
    assert not VerifyReport(rows=[changed] + elsewhere.rows[1:], recorded_cpu="Some Other CPU Model").ok


def test_a_run_records_its_platform_class_and_verify_names_how_another_differs(finished, copy):
    from evabench.numerics import platform_class

    summary = json.loads((finished / "summary.json").read_text())
    here = platform_class()
    recorded = summary["provenance"]["machine"]["class"]
    assert recorded["cpu"] == here["cpu"] and recorded["cpu"]["vendor"] and recorded["openblas"] == here["openblas"]
    assert set(recorded) - {"late"} == {"cpu", "pins", "openblas", "numpy", "torch", "gpu"}
    assert recorded["numpy"] == here["numpy"] and "X86_V3" in recorded["numpy"]

    summary["provenance"]["machine"]["cpu"] = "Some Intel CPU [avx2 fma avx512f]"
    summary["provenance"]["machine"]["class"] = dict(
        recorded, cpu={"vendor": "GenuineIntel", "model": "Some Intel CPU", "features": ["avx2", "fma", "avx512f"]},
        openblas="SkylakeX",
    )  # fmt: skip
    (copy / "summary.json").write_text(json.dumps(summary))
    [warning] = [w for w in verify_run(copy, 0).warnings if w.startswith("CPU")]
    assert "another platform class: CPU {'vendor': 'GenuineIntel'" in warning
    assert f"OpenBLAS kernels SkylakeX recorded, {here['openblas']} here" in warning


def submission_of(tmp_path, entry, kwargs, call_timeout=None):
    folder = tmp_path / "sub"
    folder.mkdir()
    text = (GOOD / "submission.yaml").read_text().replace("tests.plugins.faulty:GoodPolicy", entry)
    text = text.replace("kwargs: {gain: 4.0}", f"kwargs: {kwargs}").replace("name: good", "name: sub")
    if call_timeout is not None:
        text = text.replace("call_timeout: 10", f"call_timeout: {call_timeout}")
    (folder / "submission.yaml").write_text(text)
    return folder


@pytest.mark.slow
def test_an_episode_that_timed_out_once_is_reported_not_held_against_the_result(tmp_path):
    marker = tmp_path / "slow-once"
    sub = submission_of(tmp_path, "tests.plugins.faulty:OnceSlowPolicy", f"{{marker: '{marker}'}}", call_timeout=1)
    run = tmp_path / "run"
    run_benchmark(TINY, sub, run, only="variation=patch", frames=False)
    records = list(rec.read_records(run / "episodes.jsonl"))
    [slow] = [r for r in records if r["error"]]
    assert slow["error"].startswith("policy timed out") and slow["steps"] == 0
    report = verify_run(run, len(records), replay=True, workers=1)
    assert report.ok, (report.problems, [r["why"] for r in report.rows if not r["agree"]])
    [row] = [r for r in report.rows if r["key"] == slow["key"]]
    assert row["agree"] and row["why"].startswith("timed out when recorded (policy timed out")
    assert row["again"]["steps"] == 6  # it ran whole this time


@pytest.mark.slow
def test_a_result_whose_episodes_all_died_with_their_workers_is_not_verified(tmp_path, spec_writer):
    def clean_only(raw):
        raw["variations"] = {}

    spec = spec_writer(clean_only, name="clean-only.yaml")
    run = tmp_path / "run"
    run_benchmark(spec, submission_of(tmp_path, "tests.plugins.faulty:KillingPolicy", "{}"), run, workers=2,
                  frames=False)  # fmt: skip
    records = list(rec.read_records(run / "episodes.jsonl"))
    assert records and all("worker process died" in r["error"] for r in records)
    report = verify_run(run, 0)
    assert not report.ok
    assert f"episodes.jsonl: all {len(records)} episodes died with their worker processes" in report.problems[-1]


def test_a_summary_that_names_no_submission_gets_no_stand_in(tmp_path, monkeypatch):
    """With no name to look up, no folder stands in (not submissions/ itself): the error names the recorded path."""
    from evabench.audit.runfolder import submission_path_of

    manifest = {"submission_path": str(tmp_path / "gone")}
    (tmp_path / "submissions").mkdir()
    monkeypatch.chdir(tmp_path)
    for summary in ({}, {"submission": {"name": 5}}, None):
        with pytest.raises(UserError, match="gone is not here; name it with --submission"):
            submission_path_of(tmp_path, manifest, summary)
