"""`evabench run --only`: a selection naming anything the spec lacks, or matching nothing, is refused before a run."""

from __future__ import annotations

import pytest
import yaml

from evabench.cli import main
from evabench.errors import UserError
from evabench.harness.run import Campaign, Selection
from evabench.spec import load_spec
from tests.helpers import REPO

TINY = REPO / "tests" / "specs" / "tiny.yaml"
LITE = REPO / "benchmark_specs" / "eva-libero-lite.yaml"
GOOD = REPO / "tests" / "plugins" / "submissions" / "good"


@pytest.fixture(scope="module")
def lite():
    return load_spec(LITE)


@pytest.mark.parametrize(
    ("only", "message"),
    [
        ("task=99", "--only: task 99 is not in eva-libero-lite.yaml (tasks: libero_object: 0, 1, 2, 3, 4, 5, 6, 7, 8"),
        ("task=-1", "--only: task -1 is not in eva-libero-lite.yaml"),
        ("task=3,task=10", "--only: task 10 is not in eva-libero-lite.yaml"),
        ("suite=libero_goal", "--only: suite 'libero_goal' is not in eva-libero-lite.yaml (libero_object)"),
        ("variation=wind", "--only: variation 'wind' is not in eva-libero-lite.yaml (illumination, patch, rotation)"),
        ("colour=red", "--only: expected suite=, task= or variation= (got 'colour=red')"),
        ("task", "--only: expected suite=, task= or variation= (got 'task')"),
        ("task=one", "--only: task must be an index"),
        (",", "--only ',': names nothing"),
    ],
)  # fmt: skip
def test_a_selection_naming_what_the_spec_lacks_is_an_error(lite, only, message):
    with pytest.raises(UserError) as info:
        Selection.parse(only, lite)
    assert str(info.value).startswith(message)


def test_a_selection_of_what_the_spec_has_is_kept(lite):
    selection = Selection.parse("suite=libero_object,task=3,variation=patch", lite)
    campaign = Campaign(lite, selection)
    assert [(s.name, t) for s, t in campaign.tasks()] == [("libero_object", 3)]
    assert campaign.variations_for("libero_object", 3) == ["patch"]
    campaign.check_selection()
    assert Selection.parse(None, lite) == Selection() == Selection.parse("", lite)


def test_a_suite_with_none_of_the_selected_tasks_is_an_error(tmp_path):
    raw = yaml.safe_load(TINY.read_text())
    del raw["variations"]["patch"]
    raw["suites"]["libero_object"] = {"tasks": [0], "init_states": {"first": 1}, "max_steps": 6}
    raw["suites"]["libero_spatial"]["tasks"] = [0, 4]
    path = tmp_path / "two-suites.yaml"
    path.write_text(yaml.safe_dump(raw))
    spec = load_spec(path)
    assert Selection.parse("task=4", spec).tasks == {4}  # only libero_spatial has it: that is a match
    with pytest.raises(UserError, match="suite libero_object has none of the tasks selected \\(4\\); its tasks are 0"):
        Selection.parse("suite=libero_spatial,suite=libero_object,task=4", spec)


def test_a_variation_none_of_the_selected_tasks_has_is_an_error(tmp_path):
    """LIBERO-Goal tasks 0 (open a drawer) and 7 (turn on the stove) have no movable object to rotate."""
    raw = yaml.safe_load(TINY.read_text())
    del raw["variations"]["patch"]
    raw["suites"] = {"libero_goal": {"tasks": [0, 1, 7], "init_states": {"first": 1}, "max_steps": 6}}
    path = tmp_path / "goal.yaml"
    path.write_text(yaml.safe_dump(raw))
    spec = load_spec(path)
    Campaign(spec, Selection.parse("variation=rotation", spec)).check_selection()  # task 1 has one
    with pytest.raises(UserError) as info:
        Campaign(spec, Selection.parse("task=0,task=7,variation=rotation", spec)).check_selection()
    assert str(info.value) == (
        "--only: variation rotation applies to none of the tasks selected (libero_goal task 0; libero_goal task 7)"
    )


@pytest.mark.parametrize("only", ["task=99", "suite=libero_goal", "variation=wind"])
def test_the_run_command_refuses_before_anything_runs(tmp_path, capsys, only):
    out = tmp_path / "run"
    code = main(["run", str(TINY), "--submission", str(GOOD), "--out", str(out), "--only", only, "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("error: --only: ") and "Traceback" not in err
    assert not out.exists()
