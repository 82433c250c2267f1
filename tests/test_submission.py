import hashlib
import shutil

import pytest
import yaml

from evabench.errors import SpecError
from evabench.policy import PolicyLoadError
from evabench.submission import load_submission
from tests.helpers import REPO

SUBMISSIONS = REPO / "tests" / "plugins" / "submissions"


@pytest.fixture
def submission_copy(tmp_path):
    """A copy of the 'good' toy submission, edited by a function of its mapping."""
    shutil.copy(REPO / "tests" / "plugins" / "faulty.py", tmp_path / "faulty.py")

    def make(edit=lambda raw: None, name="good"):
        folder = tmp_path / "subs" / name
        folder.mkdir(parents=True, exist_ok=True)
        raw = yaml.safe_load((SUBMISSIONS / "good" / "submission.yaml").read_text())
        raw["name"] = name
        edit(raw)
        (folder / "submission.yaml").write_text(yaml.safe_dump(raw))
        return folder

    return make


def errors(folder):
    with pytest.raises(SpecError) as info:
        load_submission(folder)
    return [line.replace(f"{folder}/", "") for line in info.value.lines()]


def test_good_submission_loads_and_instantiates():
    sub = load_submission(SUBMISSIONS / "good")
    assert (sub.name, sub.privileged, sub.cameras, sub.call_timeout) == ("good", False, (), 10.0)
    loaded = sub.load_policy()
    assert loaded.policy.gain == 4.0


def test_missing_and_unknown_fields(submission_copy):
    def edit(raw):
        del raw["license"]
        raw["licence"] = "MIT"

    lines = errors(submission_copy(edit))
    assert "submission.yaml: license: is required" in lines
    assert "submission.yaml: licence: unknown key; did you mean 'license'?" in lines


def test_bad_link_and_camera(submission_copy):
    def edit(raw):
        raw["links"] = {"paper": "arxiv 2501.1"}
        raw["observes"]["cameras"] = [{"name": "top", "height": 64, "width": 64}]

    lines = errors(submission_copy(edit))
    assert "submission.yaml: links.paper: must be an http(s) URL (got 'arxiv 2501.1')" in lines
    assert any(
        line.startswith("submission.yaml: observes.cameras[0].name: must be one of agentview, wrist") for line in lines
    )


def test_weights_are_checked_against_their_sha256(submission_copy, tmp_path):
    folder = submission_copy()
    (folder / "w.bin").write_bytes(b"weights")
    good = hashlib.sha256(b"weights").hexdigest()
    raw = yaml.safe_load((folder / "submission.yaml").read_text())
    raw["weights"] = [{"path": "w.bin", "sha256": good}]
    (folder / "submission.yaml").write_text(yaml.safe_dump(raw))
    assert load_submission(folder).weights == (("w.bin", good),)
    (folder / "w.bin").write_bytes(b"other weights")
    (line,) = errors(folder)
    assert line.startswith("submission.yaml: weights[0].sha256: does not match w.bin (the file's sha256 is ")


def test_name_must_match_the_folder(submission_copy):
    folder = submission_copy(lambda raw: raw.update(name="other"))
    assert errors(folder) == ["submission.yaml: name: must match its folder name 'good' (got 'other')"]


def test_declared_observations_must_match_the_policy():
    with pytest.raises(PolicyLoadError, match="privileged: submission.yaml says true, the policy says false"):
        load_submission(SUBMISSIONS / "liar").load_policy()


def test_a_policy_file_must_be_python_and_inside_the_folder(submission_copy, tmp_path):
    folder = submission_copy()
    (folder / "weights.bin").write_bytes(b"\x00\x01")
    (tmp_path / "outside.py").write_text("class Cls: pass\n")
    (folder / "link.py").symlink_to(tmp_path / "outside.py")
    refused = {
        "./weights.bin:Cls": "policy file ./weights.bin is not a Python file (.py)",
        "../../outside.py:Cls": "policy file ../../outside.py is outside the submission folder",
        f"{tmp_path / 'outside.py'}:Cls": f"policy file {tmp_path / 'outside.py'} is outside the submission folder",
        "link.py:Cls": "policy file link.py is outside the submission folder",
    }
    for entry, message in refused.items():
        raw = yaml.safe_load((folder / "submission.yaml").read_text())
        raw["policy"]["entry"] = entry
        (folder / "submission.yaml").write_text(yaml.safe_dump(raw))
        (line,) = errors(folder)
        assert line.startswith(f"submission.yaml: policy.entry: {message}"), line


def test_weights_must_be_inside_the_folder(submission_copy, tmp_path):
    (tmp_path / "w.bin").write_bytes(b"weights")
    digest = hashlib.sha256(b"weights").hexdigest()
    folder = submission_copy(lambda raw: raw.update(weights=[{"path": "../../w.bin", "sha256": digest}]))
    assert errors(folder) == [
        "submission.yaml: weights[0].path: must be a file inside the submission folder, symlinks resolved "
        "(got '../../w.bin')"
    ]


def test_long_text_and_non_finite_kwargs_are_refused_without_echoing_them(submission_copy):
    def edit(raw):
        raw["display_name"] = "A" * 100_000
        raw["notes"] = "n" * 3000

    assert errors(submission_copy(edit)) == [
        "submission.yaml: display_name: must be at most 80 characters (got 100000)",
        "submission.yaml: notes: must be at most 2000 characters (got 3000)",
    ]
    folder = submission_copy(lambda raw: raw["policy"]["kwargs"].update(gain=float("inf")))
    assert errors(folder) == ["submission.yaml: policy.kwargs.gain: must be a finite number (got inf)"]


def test_a_policy_that_fails_to_load_names_the_submission_and_its_entry(submission_copy):
    broken = {"entry": "tests.plugins.faulty:BrokenConstructor", "kwargs": {}}
    folder = submission_copy(lambda raw: raw["policy"].update(broken))
    with pytest.raises(PolicyLoadError) as info:
        load_submission(folder).load_policy()
    assert str(info.value) == (
        f"{folder / 'submission.yaml'}: policy.entry: policy 'tests.plugins.faulty:BrokenConstructor' (module) "
        "failed to start: OSError: weights.pt not found"
    )


REFERENCE_POLICY = """
import numpy as np
from evabench.policy import PolicyInterface
from evabench.sim.render import Camera


class MyPolicy:
    interface = PolicyInterface(cameras=(Camera("agentview", 224, 224), Camera("wrist", 224, 224)), proprio=True)

    def __init__(self, checkpoint):
        self.checkpoint = checkpoint

    def reset(self, task):
        pass

    def act(self, observation):
        return np.zeros(7)
"""


def test_the_plugin_references_submission_example_loads_and_its_name_error_is_the_one_quoted(tmp_path):
    """What docs/plugins.md's 'The submission file' shows: its submission.yaml (digest filled in) loads, `license`
    and all, and a name that differs from its folder's gets the error line the page quotes."""
    import re

    reference = (REPO / "docs" / "plugins.md").read_text()
    example = re.search(r"```yaml\n(name: my-vla\b.*?)```", reference, re.S).group(1)
    quoted = re.search(r"`(submissions/my-vla/submission\.yaml: name: [^`]*)`", reference).group(1)
    folder = tmp_path / "submissions" / "my-vla"
    folder.mkdir(parents=True)
    (folder / "policy.py").write_text(REFERENCE_POLICY)
    (folder / "weights.pt").write_bytes(b"not really weights")
    digest = hashlib.sha256(b"not really weights").hexdigest()
    text, filled = re.subn(r"sha256: <[^>]*>", f"sha256: {digest}", example)
    assert filled == 1 and "\nlicense: " in text and "licence:" not in text.replace("(licence is refused)", "")
    (folder / "submission.yaml").write_text(text)
    sub = load_submission(folder)
    assert (sub.name, sub.license) == ("my-vla", "MIT")
    assert sub.load_policy().policy.checkpoint == str(folder.resolve() / "weights.pt")

    (folder / "submission.yaml").write_text(text.replace("name: my-vla", "name: my_vla", 1))
    with pytest.raises(SpecError) as info:
        load_submission(folder)
    assert info.value.lines() == [quoted.replace("submissions/", f"{tmp_path}/submissions/", 1)]
