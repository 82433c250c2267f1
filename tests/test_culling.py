"""Geoms outside a camera's view are left out of its drawing, and no pixel changes for it.

The reference is MuJoCo drawing every geom (culling switched off) at the same simulator state: every
suite, both cameras, two image sizes, with and without anti-aliasing; clean, after the arm has moved,
lit by the added light with shadows (so the light's own depth pass is culled too) and with the patch.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import yaml

from evabench.sim import render
from evabench.sim.render import Camera, Drawing
from evabench.sim.scene import LiberoScene
from evabench.spec import load_spec
from tests.helpers import SMOKE

SUITES = ("libero_object", "libero_spatial", "libero_goal", "libero_10")
MIRRORED = ("libero_spatial", "libero_goal")  # task 0 has the flat stove, a reflective box, in view


@pytest.fixture(scope="module")
def variations(tmp_path_factory):
    """The smoke spec's variations, the light casting shadows."""
    raw = yaml.safe_load(SMOKE.read_text())
    raw["variations"]["illumination"]["shadows"] = True
    path = tmp_path_factory.mktemp("shadows") / "smoke.yaml"
    path.write_text(yaml.safe_dump(raw))
    (path.parent / "patches").mkdir()
    image = raw["variations"]["patch"]["image"]
    (path.parent / image).write_bytes((SMOKE.parent / image).read_bytes())
    return load_spec(path).variations


@pytest.fixture
def counting(monkeypatch):
    """How many geoms each pass left out, and a switch to draw every geom."""
    real = render.cull_outside_view
    state = {"on": True, "culled": []}

    def cull(scene, shape):
        if not state["on"]:
            return 0
        state["culled"].append(real(scene, shape))
        return state["culled"][-1]

    monkeypatch.setattr(render, "cull_outside_view", cull)
    return state


@pytest.mark.slow
@pytest.mark.parametrize("suite", SUITES)
@pytest.mark.parametrize(("size", "antialias"), [(128, False), (224, True)])
def test_culling_changes_no_pixel(suite, size, antialias, variations, counting):
    cameras = [Camera("agentview", size, size), Camera("wrist", size, size)]
    states = [("clean", None), ("illumination", (0.05, -0.1, 0.15, 1.5)), ("patch", (0.05, 0.1))]
    with LiberoScene(suite, 0, variations=variations, cameras=cameras, drawing=Drawing(antialias=antialias)) as scene:
        for variation, params in states:
            scene.reset(1, None if variation == "clean" else variation, params)
            for moved in (False, True):
                for _ in range(8 if moved else 0):
                    scene.step([0.6, -0.4, -0.5, 0.1, 0.0, 0.2, 1.0])
                counting["on"] = True
                culled = scene.observe().images
                counting["on"] = False
                everything = scene.observe().images
                for name in everything:
                    assert np.array_equal(culled[name], everything[name]), (suite, variation, moved, name)
    if suite in MIRRORED:
        assert sum(counting["culled"]) == 0  # the flat stove's reflection is in view
    else:
        assert sum(counting["culled"]) > 0, "nothing was left out: the comparison shows nothing"


@pytest.mark.slow
def test_nothing_is_left_out_while_a_mirror_is_in_view():
    """LIBERO-Spatial's flat stove is a reflective box: its reflection shows geoms outside the view."""
    reflection = mujoco.mjtRndFlag.mjRND_REFLECTION
    with LiberoScene("libero_spatial", 0, cameras=[Camera("agentview", 128, 128)]) as scene:
        scene.reset(0)
        renderer = scene.renderer._renderers[(128, 128)]
        renderer.update_scene(scene.data, camera="agentview", scene_option=scene.renderer.option)
        geoms = [renderer.scene.geoms[i] for i in range(renderer.scene.ngeom)]
        assert [g for g in geoms if g.reflectance > 0 and g.type == mujoco.mjtGeom.mjGEOM_BOX]
        types = [g.type for g in geoms]
        assert render.cull_outside_view(renderer.scene, (128, 128)) == 0
        assert [g.type for g in geoms] == types
        renderer.scene.flags[reflection] = False  # with reflections off, the same view does leave geoms out
        try:
            assert render.cull_outside_view(renderer.scene, (128, 128)) > 0
        finally:
            renderer.scene.flags[reflection] = True
