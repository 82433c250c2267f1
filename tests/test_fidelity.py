"""evabench's clean episode is LIBERO's own: what the policy is handed equals what stock LIBERO hands it.

VLAs are trained on stock LIBERO renders and evaluated on its timing, so a clean
episode must show what `OffScreenRenderEnv` shows, when it shows it. Stock LIBERO
is built here as its users build it, given evabench's fixture layout (LIBERO
draws fixtures at random each reset), set to the same official init state, and
its camera observations (robosuite's images are upside down) are compared with
evabench's, both cameras, under the stock render profile: at the init state,
and over whole episodes in which both are given the same actions. The fast
profile (no anti-aliasing) differs, and is named as such on every result made
with it.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from evabench.sim.render import Camera, Drawing
from evabench.sim.scene import LiberoScene
from evabench.spec import RenderSettings
from tests.helpers import REPO
from tests.stock_episode import CAMERAS, SIZE, stock_env, stock_images

SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")


def stock_frames(scene: LiberoScene, init: int) -> dict[str, np.ndarray]:
    """Stock LIBERO's camera images at `scene`'s fixture layout and official init state `init`, upright."""
    with stock_env(scene.task.bddl_file, scene.fixture_poses) as env:
        return stock_images(env.set_init_state(scene.init_states[init]))


def difference(ours: np.ndarray, theirs: np.ndarray) -> tuple[float, float]:
    """Mean absolute difference (levels) and share of pixels off by more than 10 levels in any channel."""
    diff = np.abs(ours.astype(int) - theirs.astype(int))
    return float(diff.mean()), float((diff.max(axis=2) > 10).mean())


@pytest.fixture(scope="module", params=SUITES)
def pair(request, smoke_spec):
    """A clean frame from a scene built as a run builds it (light and hidden patch installed), and stock's."""
    suite, init = request.param, 1
    cameras = [Camera(name, SIZE, SIZE) for name in CAMERAS]
    antialias = RenderSettings().antialias
    with LiberoScene(
        suite, 0, variations=smoke_spec.variations, cameras=cameras, drawing=Drawing(antialias=antialias)
    ) as scene:
        scene.reset(init)
        ours = scene.observe().images
        theirs = stock_frames(scene, init)
    return suite, ours, theirs


@pytest.mark.slow
@pytest.mark.parametrize("camera", list(CAMERAS))
def test_clean_frames_are_stock_liberos(pair, camera):
    suite, ours, theirs = pair
    assert RenderSettings().stock  # the default is the stock setting
    mean, share = difference(ours[camera], theirs[camera])
    assert np.array_equal(ours[camera], theirs[camera]), f"{suite} {camera}: {mean:.3f} levels, {share:.2%} > 10"


#: A task per suite whose oracle episode is short, and an init state no demonstration used.
EPISODES = {"libero_spatial": (0, 1), "libero_object": (0, 1), "libero_goal": (1, 1), "libero_10": (3, 1)}


def _episode(*args: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "tests.stock_episode", *args], cwd=REPO, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-3000:]


@pytest.mark.slow
@pytest.mark.parametrize("suite", SUITES)
def test_a_clean_episode_hands_the_policy_what_stock_libero_hands_it_at_every_step(suite, tmp_path):
    """The oracle drives evabench for a whole episode; stock LIBERO is given the same actions from the same
    init state. At every step the frames of both cameras are bit for bit stock's, and so are the joints, the
    hand, the gripper and every object's position (all taken at robosuite's sampling instant, after the 24th of
    the step's 25 substeps), and success comes at the same step (judged at the step's end)."""
    task, init = EPISODES[suite]
    ours, theirs = tmp_path / "evabench.npz", tmp_path / "stock.npz"
    _episode("evabench", suite, str(task), str(init), str(ours))
    _episode("stock", suite, str(task), str(init), str(ours), str(theirs))
    ours, theirs = np.load(ours), np.load(theirs)
    assert ours["success"].any(), f"{suite}: the oracle did not finish task {task}; pick another"
    assert np.array_equal(ours["success"], theirs["success"])
    assert set(theirs.files) <= set(ours.files) and any(k.startswith("object_") for k in theirs.files)
    for key in theirs.files:
        for step, (mine, stock) in enumerate(zip(ours[key], theirs[key], strict=True)):
            assert np.array_equal(mine, stock), f"{suite}: {key} differs from stock's at step {step}"


@pytest.mark.slow
@pytest.mark.parametrize("suite", SUITES)
def test_under_version_3_a_clean_episode_is_stock_s_in_everything_but_minified_srgb_textures(suite, tmp_path):
    """Version 3 computes sRGB mipmaps on the CPU (where llvmpipe's differ between CPU vendors): over a whole
    oracle episode the observed state and success stay stock's bit for bit, and every frame is within the
    bounds a frame that cannot be stock's must keep, a level on average and under 0.5% of its pixels off by
    more than 10 (measured on this machine, 2026-12-22: at worst 0.41 levels, in LIBERO-Object's agent view, and no
    pixel off by more than 10). LIBERO-10's episode shows no minified sRGB texture whose levels differ, so its
    frames are stock's bit for bit."""
    task, init = EPISODES[suite]
    ours, theirs = tmp_path / "evabench.npz", tmp_path / "stock.npz"
    _episode("evabench", suite, str(task), str(init), str(ours), "--version", "3")
    _episode("stock", suite, str(task), str(init), str(ours), str(theirs))
    ours, theirs = np.load(ours), np.load(theirs)
    assert ours["success"].any() and np.array_equal(ours["success"], theirs["success"])
    differs = 0
    for key in theirs.files:
        for step, (mine, stock) in enumerate(zip(ours[key], theirs[key], strict=True)):
            if not key.startswith("image_"):
                assert np.array_equal(mine, stock), f"{suite}: {key} differs from stock's at step {step}"
                continue
            mean, share = difference(mine, stock)
            assert mean <= 1.0 and share < 0.005, f"{suite}: {key} at step {step}: {mean:.3f} levels, {share:.2%}"
            differs += not np.array_equal(mine, stock)
    if suite == "libero_10":
        assert not differs, f"{suite}: {differs} frames differ from stock's where none did (2026-12-22)"
    else:
        assert differs, "no frame shows a minified sRGB texture: the test measures nothing"
