"""evabench's clean scene is LIBERO's own: its frames equal stock LIBERO's at the same state.

VLAs are trained on stock LIBERO renders, so a clean episode must show what
`OffScreenRenderEnv` shows. Stock LIBERO is built here as its users build it,
given evabench's fixture layout (LIBERO draws fixtures at random each reset),
set to the same official init state, and its camera observations (robosuite's
images are upside down) are compared with evabench's, both cameras, under the
stock render setting. The fast setting (no anti-aliasing) may differ, and is
named as such on every result made with it.
"""

from __future__ import annotations

import numpy as np
import pytest

from evabench.sim.render import Camera, Drawing
from evabench.sim.scene import LiberoScene
from evabench.spec import RenderSettings

SIZE = 128
SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
CAMERAS = {"agentview": "agentview_image", "wrist": "robot0_eye_in_hand_image"}


def stock_frames(scene: LiberoScene, init: int) -> dict[str, np.ndarray]:
    """Stock LIBERO's camera images at `scene`'s fixture layout and official init state `init`, upright."""
    from libero.libero.envs import OffScreenRenderEnv

    env = OffScreenRenderEnv(bddl_file_name=scene.task.bddl_file, camera_heights=SIZE, camera_widths=SIZE)
    try:
        env.seed(0)
        env.reset()
        inner = env.env
        for name, (pos, quat) in scene.fixture_poses.items():
            body = inner.obj_body_id[name]
            inner.sim.model.body_pos[body] = pos
            inner.sim.model.body_quat[body] = quat
        obs = env.set_init_state(scene.init_states[init])
        return {ours: np.flipud(obs[theirs]) for ours, theirs in CAMERAS.items()}
    finally:
        env.close()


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
    assert mean <= 1.0, f"{suite} {camera}: mean difference {mean:.2f} levels from stock LIBERO"
    assert share < 0.005, f"{suite} {camera}: {share:.2%} of pixels off by more than 10 levels"
