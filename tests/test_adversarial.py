"""Adversarial demonstrations: a plan from a run's search, held out from its evaluation, collected by the oracle."""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest

from evabench.cli import main as cli
from evabench.data import demos
from evabench.data.adversarial import adversarial_plan
from evabench.errors import UserError
from evabench.spec import load_spec
from tests.helpers import REPO

TINY = REPO / "tests" / "specs" / "tiny.yaml"
GOOD = REPO / "tests" / "plugins" / "submissions" / "good"


@pytest.fixture(scope="module")
def patch_run(tmp_path_factory):
    from evabench.harness.run import run_benchmark

    out = tmp_path_factory.mktemp("adversarial-run")
    summary = run_benchmark(TINY, GOOD, out, only="variation=patch", frames=False)
    return out, summary


@pytest.mark.slow
def test_the_plan_lists_the_worst_configurations_then_final_samples_on_held_out_init_states(patch_run):
    run, summary = patch_run
    plan = adversarial_plan(run, TINY, per_task=3, inits=None, seed=1)
    spec = load_spec(TINY)
    search = next(s for s in summary["searches"] if s["variation"] == "patch")
    jobs = plan.jobs()
    assert len(jobs) == 3 * 2 and plan.keep_per_group == 3 and not plan.keep_failures
    assert {j.init for j in jobs}.isdisjoint(spec.suite("libero_spatial").init_states)  # the hold-out
    worst = [(w["params"]["x"], w["params"]["y"]) for w in search["worst"]]
    assert [j.params for j in jobs[: len(worst)]] == worst
    assert all(j.source.startswith("worst ") for j in jobs[: len(worst)])
    bounds = spec.variations["patch"].params
    for job in jobs[len(worst) :]:
        assert job.source == "final distribution"
        assert all(b.low <= v <= b.high for b, v in zip(bounds, job.params, strict=True))
    assert plan.spec_hash == spec.hash and plan.cameras == ()  # the toy policy observes no camera
    again = adversarial_plan(run, TINY, per_task=3, inits=None, seed=1)
    assert again == plan
    assert (
        adversarial_plan(run, TINY, per_task=3, inits=None, seed=2).jobs()[len(worst)].params != jobs[len(worst)].params
    )


@pytest.mark.slow
def test_evaluation_init_states_are_refused_by_name(patch_run, tmp_path, capsys):
    run, _ = patch_run
    with pytest.raises(UserError, match="1 are init states the run evaluates"):
        adversarial_plan(run, TINY, per_task=1, inits=(1, 7), seed=0)
    assert cli(["adversarial-data", str(run), "--out", str(tmp_path / "plan"), "--spec", str(TINY),
                "--per-task", "2", "--inits", "5-9"]) == 0  # fmt: skip
    written = json.loads((tmp_path / "plan" / demos.PLAN_FILE).read_text())
    assert {job["init"] for job in written["episodes"]} <= set(range(5, 10))
    assert "demos --plan" in capsys.readouterr().out


@pytest.mark.slow
def test_a_changed_spec_is_refused(patch_run, tmp_path):
    run, _ = patch_run
    changed = tmp_path / "tiny.yaml"
    changed.write_text(TINY.read_text().replace("seed: 7", "seed: 8"))
    shutil.copytree(TINY.parent / "patches", tmp_path / "patches")
    with pytest.raises(UserError, match="not the spec"):
        adversarial_plan(run, changed, per_task=1, inits=None, seed=0)


def oracle_plan(episodes, **changes) -> demos.DemoPlan:
    """Oracle episodes on LIBERO-Spatial task 0 with no camera (physics only), long enough to finish."""
    values = dict(suite="libero_spatial", tasks=(0,), inits=(5,), cameras=(), max_steps=200, wait_steps=10,
                  seed=3, keep_failures=False, spec=str(TINY), spec_hash=load_spec(TINY).hash,
                  episodes=tuple(episodes))  # fmt: skip
    values.update(changes)
    return demos.DemoPlan(**values)


@pytest.mark.slow
def test_under_a_patch_the_oracle_demonstrates_its_clean_trajectory(tmp_path):
    """The oracle sees no camera: the varied episode must take the clean episode's actions, step for step."""
    patched = oracle_plan([demos.DemoJob(0, 5, "patch", (0.1, -0.05), "test", 0)], keep_per_group=1)
    demos.collect(patched, tmp_path / "patched")
    clean = oracle_plan([demos.DemoJob(0, 5)])  # the same scene (the spec's variations built in), unvaried
    demos.collect(clean, tmp_path / "clean")
    job = patched.jobs()[0]
    with (
        h5py.File(tmp_path / "patched" / demos.EPISODES_DIR / job.file, "r") as a,
        h5py.File(tmp_path / "clean" / demos.EPISODES_DIR / demos.episode_name(0, 5), "r") as b,
    ):
        assert a["demo"].attrs["success"] and a["demo"].attrs["variation"] == "patch"
        assert json.loads(a["demo"].attrs["params"]) == [0.1, -0.05]
        assert json.loads(a["demo"].attrs["pair"]) == {"task": 0, "init": 5, "variation": None}
        assert json.loads(a["demo"].attrs["applied"])["image_sha256"] == load_spec(TINY).variations["patch"].sha256
        np.testing.assert_array_equal(a["demo/actions"][()], b["demo/actions"][()])
        np.testing.assert_array_equal(a["demo/states"][()], b["demo/states"][()])  # the patch is visual only
        steps = {"patch": len(a["demo/actions"]), "clean": len(b["demo/actions"])}
    names = sorted(p.name for p in (tmp_path / "patched").glob("*_demo.hdf5"))
    assert len(names) == 1 and names[0].endswith("_patch_demo.hdf5")

    # What a training on both folders reports it saw (train.json): the init states per suite, and the mix.
    from evabench.policies.visuomotor.train import load_demos

    seen = load_demos([tmp_path / "patched", tmp_path / "clean"], cameras=()).data_summary()
    assert seen == {
        "init_states": {"libero_spatial": [5]},
        "mix": {v: {"demos": 1, "steps": n, "failed": 0} for v, n in sorted(steps.items())},
    }


@pytest.mark.slow
def test_a_group_keeps_its_first_successes_in_plan_order_and_runs_no_more_than_it_needs(tmp_path):
    listed = [(0.0, 90.0, 180.0), (30.0, 0.0, 0.0), (-40.0, 0.0, 0.0), (60.0, 0.0, 0.0)]
    jobs = [
        demos.DemoJob(0, init, "rotation", params, "test", i)
        for i, (init, params) in enumerate(zip((5, 6, 7, 8), listed, strict=True))
    ]
    plan = oracle_plan(jobs, inits=(5, 6, 7, 8), keep_per_group=2)
    folder = tmp_path / "rot"
    demos.collect(plan, folder)
    ran = {}
    for job in jobs:
        path = folder / demos.EPISODES_DIR / job.file
        if path.exists():
            with h5py.File(path, "r") as f:
                ran[job.index] = bool(f["demo"].attrs["success"])
    successes = [i for i in sorted(ran) if ran[i]]
    assert len(successes) >= 2, ran  # gentle yaws: the oracle finishes them
    assert successes[:2] == [i for i in range(len(jobs)) if ran.get(i)][:2]
    assert max(ran) == successes[1], "nothing listed after the second success ran"
    with h5py.File(next(folder.glob("*_rotation_demo.hdf5")), "r") as f:
        kept = [int(f[f"data/demo_{k}"].attrs["init"]) for k in range(int(f["data"].attrs["num_demos"]))]
    assert kept == [jobs[i].init for i in successes[:2]]
    report = demos.group_report(plan, folder)
    assert report == [f"task 0 rotation: 4 listed, {len(ran)} run, {len(successes)} succeeded, 2 kept"]


def test_plans_written_before_episodes_existed_still_compare_equal():
    """A plain plan's file has no new keys, so collections started before them resume."""
    plain = demos.DemoPlan(suite="libero_object", tasks=(1,), inits=(3,), cameras=(), max_steps=5)
    data = plain.to_json()
    assert not {"spec", "spec_hash", "episodes", "keep_per_group"} & set(data)
    assert demos.plan_from_json(data) == plain
