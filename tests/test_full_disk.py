"""A full disk anywhere (episodes, the sorted rewrite, filming, the summary, filing) stops with exit 2 and one
line naming the file and how to go on, leaves no temporary file, and the folder resumes to the same episodes.

Each case runs on a small tmpfs filled to leave exactly enough pages for what comes before the file it targets
(tmpfs counts whole 4 KiB pages of file data), from the sizes of an undisturbed run's files.
"""

import json
import os
import shutil
import subprocess

import pytest
import yaml

from evabench.harness.run import run_benchmark
from tests.helpers import GOOD, TINY, add_result, cli, comparable, tree

PAGE = 4096
ROOM = "No space left on device; the episodes recorded so far are intact, continue with --resume once there is room"


def pages(path):
    return -(-path.stat().st_size // PAGE)


@pytest.fixture
def disk(tmp_path):
    mount = tmp_path / "disk"
    mount.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mount)], capture_output=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {made.stderr.decode().strip()}")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=True)


def leave_free(disk, free_pages):
    """Fill `disk` so that `free_pages` pages are left; returns the filler, to delete when room is found."""
    stat = os.statvfs(disk)
    filler = disk / "filler"
    filler.write_bytes(b"\0" * ((stat.f_bavail - free_pages) * PAGE))
    assert os.statvfs(disk).f_bavail == free_pages
    return filler


def temporaries(folder):
    return sorted(p.name for p in folder.rglob("*") if p.name.endswith(".tmp") or p.name.startswith("."))


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
    """The tiny spec without its ablation phases: 12 episodes, so that episodes.jsonl (each record keeping its
    actions and per-step digests) stays smaller than a filmed strip, which the filming case needs."""
    folder = tmp_path_factory.mktemp("spec")
    shutil.copytree(TINY.parent / "patches", folder / "patches")
    raw = yaml.safe_load(TINY.read_text())
    del raw["protocol"]["ablations"]
    (folder / TINY.name).write_text(yaml.safe_dump(raw, sort_keys=False))
    return folder / TINY.name


@pytest.fixture(scope="module")
def finished(tmp_path_factory, spec):
    out = tmp_path_factory.mktemp("undisturbed") / "run"
    run_benchmark(spec, GOOD, out, only="variation=patch")
    return out


def run_args(spec, out, *extra):
    return ["run", str(spec), "--submission", str(GOOD), "--out", str(out), "--only", "variation=patch", "--quiet",
            *extra]  # fmt: skip


def resumes_to_the_same(out, finished):
    resumed = cli(*run_args(json.loads((finished / "run.json").read_text())["spec_path"], out, "--resume"))
    assert resumed.returncode == 0, resumed.stderr
    assert comparable(out / "episodes.jsonl") == comparable(finished / "episodes.jsonl")
    a, b = (json.loads((f / "summary.json").read_text()) for f in (out, finished))
    assert a["suites"] == b["suites"] and a["searches"] == b["searches"] and a["frames"] == b["frames"]


@pytest.mark.slow
def test_a_full_disk_while_recording_episodes(disk, finished, spec):
    out = disk / "run"
    filler = leave_free(disk, 4)  # run.lock, run.json, sessions.jsonl and a page of episodes
    stopped = cli(*run_args(spec, out))
    assert stopped.returncode == 2
    assert stopped.stderr == f"error: cannot write {out / 'episodes.jsonl'}: {ROOM}\n"
    assert temporaries(out) == []
    filler.unlink()
    resumes_to_the_same(out, finished)


@pytest.mark.slow
@pytest.mark.parametrize("stage", ["rewrite", "filming", "summary"])
def test_a_full_disk_after_the_episodes(disk, finished, spec, stage):
    """The episodes all recorded (the run was killed after them): the resume rewrites them sorted, films, and
    writes the summary; the disk is full at the one named."""
    out = disk / "run"
    shutil.copytree(finished, out, ignore=shutil.ignore_patterns("summary.json", "frames", "run.lock"))
    episodes = (out / "episodes.jsonl").read_bytes()
    strips = sorted((finished / "frames").iterdir())
    worst = next(p for p in strips if p.name.endswith("-worst.png"))  # filmed first
    free, file = {  # the lock's page, then what fits before the file named
        "rewrite": (pages(out / "episodes.jsonl"), out / "episodes.jsonl"),
        "filming": (1 + pages(out / "episodes.jsonl"), out / "frames" / worst.name),
        "summary": (sum(map(pages, strips)) + pages(finished / "summary.json"), out / "summary.json"),
    }[stage]
    assert pages(worst) > pages(out / "episodes.jsonl")  # else the filming case would fail at the rewrite
    filler = leave_free(disk, free)
    stopped = cli(*run_args(spec, out, "--resume"))
    assert stopped.returncode == 2
    assert stopped.stderr == f"error: cannot write {file}: {ROOM}\n"
    assert temporaries(out) == [] and (out / "episodes.jsonl").read_bytes() == episodes
    assert not (out / "summary.json").exists()
    filler.unlink()
    resumes_to_the_same(out, finished)


@pytest.mark.slow
def test_a_full_disk_while_filing_leaves_the_accepted_result(disk, finished):
    board = disk / "board"
    assert add_result(finished, board).returncode == 0
    [target] = list((board / "tiny").iterdir())
    accepted = tree(target)
    filler = leave_free(disk, 3)
    stopped = add_result(finished, board)
    assert stopped.returncode == 2 and stopped.stderr.count("\n") == 1, stopped.stderr
    assert stopped.stderr.startswith("error: cannot write ") and "No space left on device" in stopped.stderr
    assert stopped.stderr.endswith(f"{target} is as it was: run add-result again once there is room\n")
    assert tree(target) == accepted and temporaries(board) == []
    filler.unlink()
    assert add_result(finished, board).returncode == 0
