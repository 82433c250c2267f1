"""Pinned numerics (evabench/numerics.py): what a pinned render profile sets, a process that chose its kernels
before starting itself again, and the numbers class a pinned result keeps across CPU models."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from evabench.numerics import PINS, numbers_class
from tests.helpers import GOOD, REPO, TINY

AMD = {"vendor": "AuthenticAMD", "model": "AMD EPYC", "features": ["avx2", "fma"]}
INTEL = {"vendor": "GenuineIntel", "model": "Intel Xeon", "features": ["avx2", "fma", "avx512f"]}
GL = {"renderer": "llvmpipe (LLVM 15.0.6, 256 bits)", "version": "4.5 (Compatibility Profile) Mesa 22.3.6"}


def session(cpu, pins=PINS, openblas="Haswell", gl=GL, **extra):
    model = f"{cpu['model']} [{' '.join(cpu['features'])}]"
    return {"machine": {"cpu": model, "class": {"cpu": cpu, "pins": pins, "openblas": openblas, **extra}}, "gl": gl}


def test_a_pinned_session_s_numbers_class_is_any_x86_64_v3_cpu_with_the_same_libraries():
    assert numbers_class(session(AMD)) == numbers_class(session(INTEL))
    assert numbers_class(session(AMD)).startswith("any x86-64-v3 CPU, pinned (OpenBLAS Haswell; llvmpipe")
    # what the pins do not cover splits the class: another Mesa, or libraries that chose before the pins
    assert numbers_class(session(AMD)) != numbers_class(session(AMD, gl={**GL, "version": "4.5 Mesa 24.2.8"}))
    assert numbers_class(session(AMD, late=["OpenBLAS (Zen)"])) == "AMD EPYC [avx2 fma]"
    # unpinned, another pin, other kernels, or a CPU without FMA: the CPU model alone
    assert numbers_class(session(AMD, pins={})) == "AMD EPYC [avx2 fma]"
    assert numbers_class(session(AMD, pins={**PINS, "OPENBLAS_CORETYPE": "Zen"})) == "AMD EPYC [avx2 fma]"
    assert numbers_class(session(INTEL, openblas="SkylakeX")) == "Intel Xeon [avx2 fma avx512f]"
    old = {**AMD, "features": ["avx2"]}
    assert numbers_class(session(old)) == "AMD EPYC [avx2]"
    assert numbers_class({"machine": {"cpu": "Some CPU"}}) == "Some CPU"  # recorded before classes


def _pin_and_report(env):
    code = (
        "import json, numpy; from evabench import numerics; numerics.pin(may_restart=False); "
        "print(json.dumps({'class': numerics.platform_class(), 'pinned': numerics.pinned()}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO, check=True)
    return json.loads(out.stdout.splitlines()[-1]), out.stderr


def test_a_library_caller_pinned_after_numpy_chose_other_kernels_says_so_and_records_it():
    started_pinned = {**{k: v for k, v in os.environ.items() if k not in PINS}, **PINS}  # as the command restarts
    report, err = _pin_and_report(started_pinned)
    assert report["pinned"] and report["class"]["pins"] == PINS and "late" not in report["class"], err
    assert report["class"]["openblas"] == "Haswell" and err == ""
    report, err = _pin_and_report({**started_pinned, "OPENBLAS_CORETYPE": "Sandybridge"})
    assert not report["pinned"] and report["class"]["late"] == ["OpenBLAS (Sandybridge)"]
    assert "RuntimeWarning: OpenBLAS (Sandybridge) chose kernels before the pins" in err


@pytest.mark.slow
def test_the_command_starts_itself_again_pinned_and_a_pinned_run_verifies_bit_for_bit_across_cpu_models(tmp_path):
    """Started with OpenBLAS told to take other kernels, `evabench run` of a pinned spec restarts itself with the
    pins, and its episodes are those of a run started plainly; its record edited to say it ran on an Intel Xeon
    with AVX-512 still verifies bit for bit here (same numbers class), where an unpinned one would be compared
    by outcome only."""
    clean = {k: v for k, v in os.environ.items() if k not in PINS}
    runs = {}
    for name, extra in (("plain", {}), ("sandybridge", {"OPENBLAS_CORETYPE": "Sandybridge"})):
        out = tmp_path / name
        cmd = [sys.executable, "-m", "evabench.cli", "run", str(TINY), "--submission", str(GOOD), "--out", str(out),
               "--only", "variation=patch"]  # fmt: skip
        done = subprocess.run(cmd, capture_output=True, text=True, env={**clean, **extra}, cwd=REPO)
        assert done.returncode == 0, done.stderr
        assert "warning" not in done.stderr, done.stderr
        runs[name] = out
    for name, out in runs.items():
        summary = json.loads((out / "summary.json").read_text())
        recorded = summary["provenance"]["machine"]["class"]
        assert recorded["pins"] == PINS and recorded["openblas"] == "Haswell" and "late" not in recorded, name
        assert numbers_class(summary["provenance"]).startswith("any x86-64-v3 CPU, pinned"), name

    def episodes(out):
        lines = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
        return [{k: v for k, v in r.items() if k not in ("digest", "wall_seconds", "act_seconds")} for r in lines]

    assert episodes(runs["plain"]) == episodes(runs["sandybridge"])

    summary_path = runs["plain"] / "summary.json"
    summary = json.loads(summary_path.read_text())
    for recorded in (summary["provenance"], *summary["provenance"].get("sessions", [])):
        if "machine" in recorded:
            recorded["machine"]["cpu"] = "Intel Xeon [avx2 fma avx512f]"
            recorded["machine"]["class"]["cpu"] = INTEL
    summary_path.write_text(json.dumps(summary))
    verify = [sys.executable, "-m", "evabench.cli", "verify", str(runs["plain"]), "--sample", "2"]
    done = subprocess.run(verify, capture_output=True, text=True, env=clean, cwd=REPO)
    assert "CPU:" not in done.stdout and "by outcome" not in done.stdout, done.stdout
    assert f"{runs['plain']}: verified" in done.stdout, done.stdout + done.stderr


def test_add_result_and_the_leaderboard_build_pin_before_they_re_plan_a_recorded_search(monkeypatch, tmp_path):
    """Checking a result re-plans its searches from its records, and Optuna's GP sampler plans other last digits
    unpinned (past the resume tolerance on an AVX-512 CPU): both commands pin first, add-result as the run was
    recorded, the build wherever the CPU can."""
    from evabench.cli import main
    from evabench.cli import results as commands

    calls = []

    class Stop(Exception):
        pass

    def planned(*args, **kwargs):
        calls.append("plan")
        raise Stop

    monkeypatch.setattr(commands, "pin_as_recorded", lambda folder: calls.append(f"pin as {folder.name}"))
    monkeypatch.setattr(commands, "pin_for_checks", lambda: calls.append("pin"))
    monkeypatch.setattr("evabench.leaderboard.results.check_filable", planned)
    monkeypatch.setattr("evabench.leaderboard.build.build_site", planned)
    with pytest.raises(Stop):
        main(["add-result", str(tmp_path / "run"), "--submission", str(GOOD)])
    with pytest.raises(Stop):
        main(["leaderboard", "--results", str(tmp_path), "--out", str(tmp_path / "site")])
    assert calls == ["pin as run", "plan", "pin", "plan"]
