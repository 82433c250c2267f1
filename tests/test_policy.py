import re
import subprocess
import sys

import numpy as np
import pytest

from evabench.policy import PolicyInterface, PolicyLoadError, as_action_chunk, load_policy
from tests.helpers import REPO

PLUGINS = REPO / "tests" / "plugins"


def test_load_from_module_string():
    loaded = load_policy("tests.plugins.faulty:GoodPolicy", {"gain": 2.0})
    assert loaded.how == "module"
    assert loaded.policy.gain == 2.0
    assert isinstance(loaded.policy.interface, PolicyInterface)


def test_load_from_file_path_relative_to_the_submission():
    loaded = load_policy("faulty.py:ChunkPolicy", base=PLUGINS)
    assert loaded.how == "file"
    assert loaded.policy.interface.execute_steps == 2


def test_a_policy_file_must_be_python_and_inside_the_submission(tmp_path):
    (tmp_path / "weights.bin").write_bytes(b"\x00\x01")
    (tmp_path / "link.py").symlink_to(PLUGINS / "faulty.py")
    refused = {
        "../faulty.py:ChunkPolicy": "policy file ../faulty.py is outside the submission folder",
        f"{PLUGINS / 'faulty.py'}:ChunkPolicy": "faulty.py is outside the submission folder",
        "./link.py:ChunkPolicy": "policy file ./link.py is outside the submission folder",
        "./weights.bin:Cls": "policy file ./weights.bin is not a Python file (.py)",
    }
    for entry, message in refused.items():
        base = PLUGINS / "submissions" if entry.startswith("../") else tmp_path
        with pytest.raises(PolicyLoadError, match=re.escape(message)):
            load_policy(entry, base=base)


def test_load_from_an_installed_entry_point(tmp_path):
    """A real pip install of a tiny plugin package, then loading it by its entry-point name."""
    target = tmp_path / "site"
    install = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target", str(target),
         str(PLUGINS / "installable")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert install.returncode == 0, install.stderr
    code = (
        "from evabench.policy import load_policy\n"
        "p = load_policy('toy-still', {'gripper': 1.0})\n"
        "print(p.how, type(p.policy).__name__, p.policy.gripper)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, env={"PYTHONPATH": str(target)}
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["entry", "point", "StillPolicy", "1.0"]


@pytest.mark.parametrize(
    "entry, message",
    [
        ("no-such-policy", "no policy 'no-such-policy': not an entry point in group 'evabench.policies'"),
        ("tests.plugins.nope:X", "cannot import module 'tests.plugins.nope': ModuleNotFoundError"),
        ("tests.plugins.faulty:GodPolicy", "'tests.plugins.faulty' has no 'GodPolicy' (classes there: BatchPolicy"),
        ("missing/file.py:P", "policy file not found: missing/file.py"),
        ("tests.plugins.faulty:BrokenConstructor", "failed to start: OSError: weights.pt not found"),
        ("tests.plugins.faulty:NotAPolicy", "lacks interface, act"),
    ],
)
def test_load_failures_say_what_was_tried(entry, message):
    with pytest.raises(PolicyLoadError) as info:
        load_policy(entry)
    assert message in str(info.value)


def test_actions_are_checked():
    assert as_action_chunk([0, 0, 0, 0, 0, 0, 1]).shape == (1, 7)
    assert as_action_chunk(np.zeros((3, 7))).shape == (3, 7)
    for bad, message in [
        (np.zeros(6), "shape"),
        (np.zeros((2, 8)), "shape"),
        (np.zeros((0, 7)), "shape"),
        ([0, 0, np.nan, 0, 0, 0, 1], "NaN"),
        ([0, 0, np.inf, 0, 0, 0, 1], "infinity"),
        ("left", "not numeric"),
    ]:
        with pytest.raises(ValueError, match=message):
            as_action_chunk(bad)
