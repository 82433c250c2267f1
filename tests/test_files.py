"""Nothing lost by files: one writer per run folder, and each file (or filed result) whole or not at all."""

import os
import re
import shutil
import signal
import time

import pytest

from evabench.errors import UserError
from evabench.files import lock_folder
from evabench.harness import records as rec
from evabench.harness.run import run_benchmark
from tests.helpers import GOOD, REPO, TINY, add_result, cli, lines, start_run, tree

IN_USE = r"is in use by another evabench process \(PID (\d+)\)"


def test_a_folder_in_use_is_refused_naming_the_holder_and_left_as_it_was(tmp_path):
    out = tmp_path / "busy"
    out.mkdir()
    with lock_folder(out):
        with pytest.raises(UserError, match=IN_USE.replace(r"(\d+)", str(os.getpid()))):
            run_benchmark(TINY, GOOD, out, only="variation=patch", frames=False)
        with pytest.raises(UserError, match=IN_USE):
            run_benchmark(TINY, GOOD, out, only="variation=patch", frames=False, resume=True)
    assert sorted(p.name for p in out.iterdir()) == ["run.lock"]  # nothing recorded by the refused ones


@pytest.mark.slow
def test_a_second_process_is_refused_while_a_run_records_and_resumes_once_it_is_killed(tmp_path):
    out = tmp_path / "shared"
    first = start_run(out, "--only", "variation=patch", "--no-frames")
    deadline = time.time() + 120
    while lines(out / "episodes.jsonl") < 2 and time.time() < deadline and first.poll() is None:
        time.sleep(0.05)
    assert first.poll() is None, first.communicate()
    common = [str(TINY), "--submission", str(GOOD), "--out", str(out), "--only", "variation=patch", "--quiet"]
    for extra in (["--resume"], []):
        refused = cli("run", *common, *extra)
        assert refused.returncode == 2, refused.stderr
        assert refused.stderr.count("\n") == 1 and "Traceback" not in refused.stderr, refused.stderr
        assert re.search(IN_USE, refused.stderr).group(1) == str(first.pid)
    os.kill(first.pid, signal.SIGKILL)  # the lock dies with its process
    first.wait()
    resumed = cli("run", *common, "--resume", "--no-frames")
    assert resumed.returncode == 0, resumed.stderr
    keys = [r["key"] for r in rec.read_records(out / "episodes.jsonl")]
    assert len(keys) == len(set(keys)) == 20


@pytest.mark.slow
def test_of_two_fresh_runs_started_together_into_one_folder_one_records(tmp_path):
    out = tmp_path / "together"
    both = [start_run(out, "--only", "variation=patch", "--no-frames") for _ in range(2)]
    results = []
    for proc in both:
        _, err = proc.communicate()
        results.append((proc.returncode, err))
    assert sorted(code for code, _ in results) == [0, 2], results
    [refusal] = [err for code, err in results if code == 2]
    assert re.search(IN_USE, refusal) or "already holds a run" in refusal, refusal
    keys = [r["key"] for r in rec.read_records(out / "episodes.jsonl")]
    assert len(keys) == len(set(keys)) == 20


# --- whole files or none -------------------------------------------------------------------------------


def test_a_write_that_fails_leaves_the_old_file_and_no_temporary_one(tmp_path):
    from evabench.files import atomic_file, write_atomic

    path = tmp_path / "summary.json"
    write_atomic(path, "old\n")
    with pytest.raises(RuntimeError), atomic_file(path) as f:
        f.write("half of the new")
        raise RuntimeError("killed here")
    assert path.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
    with pytest.raises(OSError) as failed:
        write_atomic(tmp_path / "missing" / "x.json", "new")
    assert failed.value.filename == str(tmp_path / "missing" / "x.json")  # the file it was for, not its temporary


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """Two finished runs of the tiny spec: the patch searches with their frames, the rotation ones without."""
    base = tmp_path_factory.mktemp("filed")
    run_benchmark(TINY, GOOD, base / "patch", only="variation=patch")
    run_benchmark(TINY, GOOD, base / "rotation", only="variation=rotation", frames=False)
    return base / "patch", base / "rotation"


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("strace") is None, reason="needs strace (Debian's strace package; scripts/setup.sh)")
@pytest.mark.parametrize("call", ["fsync", "rename", "renameat2"])
def test_add_result_killed_at_any_file_it_writes_leaves_the_old_result_or_the_new(two_runs, tmp_path, call):
    """strace kills add-result at its n-th `call` (an fsync: each file it writes, once whole and before it is
    renamed into place; a rename: each file put in place, and the swap of the folders), for n = 1, 2, ... until
    it runs to the end: after each kill the leaderboard holds the old accepted result, whole, or the new one."""
    from evabench.leaderboard.results import load_results, load_specs

    old_run, new_run = two_runs
    board = tmp_path / "board"
    assert add_result(old_run, board).returncode == 0
    [target] = [p for p in (board / "tiny").iterdir()]
    old = tree(target)
    specs = load_specs([TINY.parent])[0]
    killed = 0
    for n in range(1, 100):
        trial = tmp_path / f"board-{n}"
        shutil.copytree(board, trial)
        inject = ["strace", "-f", "-qq", "-o", "/dev/null", "-e", f"trace={call}",
                  "-e", f"inject={call}:signal=KILL:when={n}"]  # fmt: skip
        done = add_result(new_run, trial, *inject)
        now = tree(trial / "tiny" / target.name)
        accepted, rejected = load_results(trial, specs)
        assert not rejected and [r.name for r in accepted] == [target.name], (n, rejected)
        if done.returncode != 0:
            assert done.returncode in (-signal.SIGKILL, 128 + signal.SIGKILL), (n, done.stderr)  # strace dies as it
            assert now == old or now == tree(new_run_filed(new_run, tmp_path)), n
            killed += 1
            continue
        assert now != old and now == tree(new_run_filed(new_run, tmp_path))
        break
    else:
        pytest.fail("add-result never ran to its end")
    assert killed >= (6 if call == "fsync" else 1)  # summary, episodes, run.json, two frames... and the swap


def new_run_filed(run, tmp_path):
    """The new result as add-result files it when nothing stops it."""
    board = tmp_path / "undisturbed"
    if not board.exists():
        assert add_result(run, board).returncode == 0
    [target] = list((board / "tiny").iterdir())
    return target


#: Every place in evabench/ that opens a file for writing, with why it cannot leave a half-written file where a
#: reader looks (anything else goes through evabench.files: a temporary beside it, fsynced, renamed over it).
WRITERS = {
    ("evabench/harness/records.py", "RecordWriter.__init__"): "sealed lines, one write each; resume drops a torn one",
    ("evabench/harness/resume.py", "read_for_resume"): "cuts a torn last line off in place, all else passed",
    ("evabench/leaderboard/build.py", "write_site"): "writes into a folder beside the site, swapped in whole",
    ("evabench/data/demos.py", "write_episode"): "an HDF5 file under a .partial name, renamed into place",
    ("evabench/data/demos.py", "merge"): "an HDF5 file under a .partial name, renamed into place",
    ("evabench/policies/visuomotor/train.py", "_save_atomic"): "torch.save under a .partial name, renamed into place",
    ("evabench/policies/visuomotor/train.py", "write_log"): "savefig into an atomic_file",
    ("evabench/cli/specs.py", "cmd_preview"): "the PNG saved into an atomic_file",
    ("evabench/harness/frames.py", "FilmJob.run_on"): "a PNG into memory",
    ("evabench/leaderboard/plots.py", "to_svg"): "an SVG into memory",
    ("evabench/policies/deploy.py", "jpeg_round_trip"): "a JPEG into memory",
    ("evabench/policies/vlaeval.py", "encode"): "a PNG into memory",
}


def writes_in(path):
    """(function, line) of each call in a module that writes a file: write_text/write_bytes, open() or h5py.File()
    with a writing mode, and PIL's save, matplotlib's savefig and torch.save."""
    import ast

    found = []

    def visit(node, where):
        for child in ast.iter_child_nodes(node):
            name = where
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                name = f"{where}.{child.name}" if where and isinstance(node, ast.ClassDef) else child.name
            if isinstance(child, ast.Call):
                func = child.func
                called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
                modes = [a.value for a in [*child.args, *(k.value for k in child.keywords)]
                         if isinstance(a, ast.Constant) and isinstance(a.value, str)]  # fmt: skip
                writing = any(set(m) & set("wax+") and len(m) <= 3 for m in modes)
                if called in ("write_text", "write_bytes", "save", "savefig") or (
                    called in ("open", "File") and writing
                ):
                    found.append((where, child.lineno))
            visit(child, name)

    visit(ast.parse(path.read_text()), "")
    return found


def test_every_file_evabench_writes_is_written_whole_or_not_at_all():
    seen, unknown = set(), []
    for path in sorted((REPO / "evabench").rglob("*.py")):
        module = path.relative_to(REPO).as_posix()
        if module == "evabench/files.py":  # the atomic writers themselves
            continue
        for function, line in writes_in(path):
            if (module, function) in WRITERS:
                seen.add((module, function))
            else:
                unknown.append(f"{module}:{line} in {function or 'the module'}")
    assert not unknown, f"written in place (use evabench.files.write_atomic or atomic_file): {unknown}"
    assert seen == set(WRITERS), f"listed but writing nothing now: {sorted(set(WRITERS) - seen)}"
