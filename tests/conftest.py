from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

import evabench  # noqa: F401  (chooses MuJoCo's GL backend before any test imports mujoco)
from evabench import numerics

# The test processes run pinned, as the evabench command runs a pinned profile's spec: set here, before numpy,
# torch or a GL context loads (pytest loads none of them before this file; xdist's workers inherit it). Else, on a
# CPU whose own kernels are not the pins' (AVX-512: OpenBLAS's SkylakeX, numpy's v4 loops), a run recorded in a
# test's process would be of another platform class than the command that checks it.
if numerics.can_pin():
    numerics.pin(may_restart=False)
from tests.helpers import GOOD, LONGEST_FIRST, SMOKE, SPECS, TINY


def pytest_collection_modifyitems(items):
    """Group the tests for pytest-xdist's `--dist loadgroup` (scripts/test.sh runs one worker per core), and
    order the groups longest first (with `--no-loadscope-reorder`, a free worker takes the next group).

    A test file runs whole on one worker, so its module fixtures (a finished run, a server) are built once;
    the leaderboard tests share their session fixtures (real runs of the tiny specs) and run as one group.
    """
    rank = {group: n for n, group in enumerate(LONGEST_FIRST)}
    groups = {}
    for item in items:
        path = Path(item.path)
        groups[item] = "leaderboard" if path.parent.name == "leaderboard" else path.stem
        item.add_marker(pytest.mark.xdist_group(groups[item]))
    order = {item: n for n, item in enumerate(items)}
    items.sort(key=lambda item: (rank.get(groups[item], len(rank)), order[item]))


@pytest.fixture(scope="session")
def smoke_spec():
    from evabench.spec import load_spec

    return load_spec(SMOKE)


@pytest.fixture
def spec_writer(tmp_path):
    """Write a variant of the smoke spec (a function editing its mapping) and return its path."""
    shutil.copytree(SPECS / "patches", tmp_path / "patches")

    def write(edit, name="smoke.yaml"):
        raw = yaml.safe_load(SMOKE.read_text())
        edit(raw)
        path = tmp_path / name
        path.write_text(yaml.safe_dump(raw, sort_keys=False))
        return path

    return write


@pytest.fixture(scope="session")
def cameras():
    from evabench.sim.render import Camera

    return (Camera("agentview", 96, 96), Camera("wrist", 64, 64))


@pytest.fixture(scope="session")
def spatial_scene(smoke_spec, cameras):
    """LIBERO-Spatial task 0 with all three variations and two small cameras."""
    from evabench.sim.render import Drawing
    from evabench.sim.scene import LiberoScene

    scene = LiberoScene(
        "libero_spatial", 0, variations=smoke_spec.variations, cameras=cameras, drawing=Drawing(antialias=False)
    )
    yield scene
    scene.close()


@pytest.fixture
def copy(finished, tmp_path):
    """A copy of the module's `finished` run folder (its own fixture), to edit or resume without touching it."""
    target = tmp_path / "run"
    shutil.copytree(finished, target)
    return target


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The tiny spec's patch episodes run undisturbed in this process (no frames): what a run stopped by a signal
    or a worker's death must resume to."""
    from evabench.harness.run import run_benchmark

    out = tmp_path_factory.mktemp("uninterrupted")
    run_benchmark(TINY, GOOD, out, only="variation=patch", frames=False)
    return out
