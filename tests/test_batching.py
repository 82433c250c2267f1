"""Batching must not change what a policy does: per-episode state under the batched executor and check-policy."""

import pytest

from evabench.check import FAIL, PASS, WARN, check_policy
from evabench.errors import UserError
from evabench.harness import records as rec
from evabench.harness.executors import make_executor
from evabench.harness.run import run_benchmark
from evabench.harness.work import EpisodeJob, Worker, WorkerConfig
from evabench.submission import load_submission
from tests.helpers import REPO

SPEC = REPO / "tests" / "specs" / "batching.yaml"
GOOD = REPO / "tests" / "plugins" / "submissions" / "good" / "submission.yaml"


@pytest.fixture
def submission_for(tmp_path):
    """A submission folder for a plugin entry, written as an author writes one."""

    def make(entry):
        folder = tmp_path / "sub"
        folder.mkdir(exist_ok=True)
        text = GOOD.read_text().replace("tests.plugins.faulty:GoodPolicy", entry)
        (folder / "submission.yaml").write_text(
            text.replace("kwargs: {gain: 4.0}", "kwargs: {}").replace("name: good", "name: sub")
        )
        assert entry in (folder / "submission.yaml").read_text()
        return folder

    return make


@pytest.mark.slow
def test_a_stateful_policy_gives_the_same_episodes_batched_and_one_at_a_time(tmp_path, submission_for):
    sub = submission_for("tests.plugins.stateful:StatefulPolicy")
    run_benchmark(SPEC, sub, tmp_path / "local", frames=False)
    run_benchmark(SPEC, sub, tmp_path / "batched", executor="batched", frames=False)
    local = {r["key"]: r for r in rec.read_records(tmp_path / "local" / "episodes.jsonl")}
    batched = {r["key"]: r for r in rec.read_records(tmp_path / "batched" / "episodes.jsonl")}
    assert set(local) == set(batched) and len(local) == 2 + 2 + 4 * 2 + 2
    assert all(r["error"] is None and r["steps"] == 7 for r in [*local.values(), *batched.values()])
    differing = [k for k in local if local[k]["actions_sha256"] != batched[k]["actions_sha256"]]
    assert differing == []
    # the episodes' own states matter: their seeds' offsets give each its own actions
    assert len({r["actions_sha256"] for r in local.values()}) == len(local)


@pytest.mark.slow
def test_the_visuomotor_policy_gives_the_same_episodes_batched_and_one_at_a_time(tmp_path):
    """Its act_batch runs each row on its own, so batching changes no digit (one pass over the batch did)."""
    visuomotor = REPO / "submissions" / "visuomotor"
    run_benchmark(SPEC, visuomotor, tmp_path / "local", frames=False)
    run_benchmark(SPEC, visuomotor, tmp_path / "batched", executor="batched", frames=False)
    local = {r["key"]: r for r in rec.read_records(tmp_path / "local" / "episodes.jsonl")}
    batched = {r["key"]: r for r in rec.read_records(tmp_path / "batched" / "episodes.jsonl")}
    assert set(local) == set(batched)
    assert [k for k in local if local[k]["actions_sha256"] != batched[k]["actions_sha256"]] == []
    assert [k for k in local if local[k]["observations"] != batched[k]["observations"]] == []
    assert len({r["actions_sha256"] for r in local.values()}) > len(local) // 2  # episodes that differ


def test_the_batched_executor_refuses_an_act_batch_without_tasks(submission_for, tmp_path):
    old = submission_for("tests.plugins.stateful:OldStatefulPolicy")
    config = WorkerConfig(spec_path=SPEC, submission_path=old)
    refused = r"refuses 'sub': act_batch\(observations\) cannot tell its episodes apart"
    with pytest.raises(UserError, match=refused):
        make_executor("batched", config)
    out = tmp_path / "run"
    with pytest.raises(UserError, match=refused):
        run_benchmark(SPEC, old, out, executor="batched")
    assert not out.exists()  # a refused run leaves no folder to --resume or clear away


def test_each_batched_episode_is_reset_with_its_key_and_its_own_slot(submission_for):
    config = WorkerConfig(spec_path=SPEC, submission_path=submission_for("tests.plugins.stateful:StatefulPolicy"))
    jobs = [
        EpisodeJob(
            key=f"0-clean/libero_spatial/00/-/-/{i:04d}",
            suite="libero_spatial",
            task=0,
            init=i,
            variation=None,
            phase="clean",
            index=i,
            seed=5 + i,
            max_steps=3,
        )  # fmt: skip
        for i in range(2)
    ]
    worker = Worker(config)
    try:
        batched = worker.run_batch(jobs)
        alone = [worker.run(job) for job in jobs]
    finally:
        worker.close()
    assert worker.policy.resets == [(jobs[0].key, 0), (jobs[1].key, 1), (jobs[0].key, 0), (jobs[1].key, 0)]
    assert [rec.actions_sha256(o.actions) for o in batched] == [rec.actions_sha256(o.actions) for o in alone]


@pytest.mark.parametrize(
    ("entry", "status", "says"),
    [
        (
            "tests.plugins.stateful:StatefulPolicy",
            PASS,
            "3 different episodes batched together acted as each did alone",
        ),
        ("tests.plugins.stateful:OldStatefulPolicy", FAIL, "act_batch(observations) cannot tell its episodes apart"),
        ("tests.plugins.stateful:PositionalStatePolicy", FAIL, "not by its place in the batch"),
        ("tests.plugins.faulty:OldBatchPolicy", WARN, "agrees here, but the batched executor refuses it"),
    ],
)
def test_check_policy_compares_different_episodes_batched_with_each_alone(submission_for, entry, status, says):
    report = check_policy(load_submission(submission_for(entry)), steps=2)
    (batch,) = [f for f in report.findings if f.check == "batch"]
    assert batch.status == status and says in batch.detail, batch.detail
