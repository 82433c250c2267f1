"""Render profiles: named and versioned in the spec, recorded in results; the fast one changes only pixels.

What the profile's knobs do is measured against MuJoCo itself: mirror reflections off against the same
scene with every material's reflectance zeroed; mesh clustering at a pitch far below float precision
against the whole meshes (so the face, normal and texture-coordinate bookkeeping must be exact); and
physics against a scene drawn with the stock profile, state by state.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from evabench.errors import SpecError
from evabench.sim.render import PROFILES, STOCK_DRAWING, Camera, Drawing, SceneRenderer
from evabench.sim.scene import LiberoScene
from evabench.spec import load_spec

SCHEMA = Path(__file__).resolve().parents[1] / "evabench" / "schemas" / "spec.schema.json"
CAMERAS = (Camera("agentview", 128, 128), Camera("wrist", 128, 128))
MESH_ARRAYS = ("mesh_vert", "mesh_face", "mesh_facenormal", "mesh_facetexcoord", "mesh_facenum", "mesh_normal")


def with_render(spec_writer, render):
    def edit(raw):
        raw["render"] = render

    return load_spec(spec_writer(edit))


def test_a_spec_names_a_profile_and_may_change_its_knobs(spec_writer):
    fast = with_render(spec_writer, {"profile": "fast"})
    assert fast.render.drawing == PROFILES["fast"].drawing
    assert (fast.render.profile, fast.render.profile_version) == ("fast", PROFILES["fast"].version)
    assert not fast.render.stock and not fast.render.overrides
    assert fast.render.describe().startswith(f"fast profile v{PROFILES['fast'].version}: ")

    changed = with_render(spec_writer, {"profile": "fast", "antialias": True, "mesh_cell_mm": 2})
    assert changed.render.drawing == dataclasses.replace(PROFILES["fast"].drawing, antialias=True, mesh_cell_mm=2.0)
    assert changed.render.overrides == {"antialias": True, "mesh_cell_mm": 2.0}
    assert "with 4x multisampling, meshes clustered at 2 mm" in changed.render.describe()
    assert "differ from stock LIBERO's" in changed.render.describe()
    assert changed.hash != fast.hash
    assert with_render(spec_writer, {"profile": "fast", "mesh_cell_mm": 3}).hash == fast.hash  # 3 is 3.0

    stock = with_render(spec_writer, {})
    assert stock.render.drawing == STOCK_DRAWING and stock.render.stock
    assert stock.render.observed_at == "robosuite"
    assert stock.render.describe().startswith("stock profile v3: LIBERO's own observation")
    assert stock.render.pinned and stock.render.drawing.exact_mipmaps


def test_a_spec_may_name_an_earlier_profile_version_and_gets_what_it_drew(spec_writer):
    old = with_render(spec_writer, {"profile_version": 1})
    assert (old.render.profile_version, old.render.box_quads, old.render.observed_at) == (1, 32, "step_end")
    assert old.render.stock and not old.render.overrides
    assert old.render.describe().startswith("stock profile v1: LIBERO's own image")
    fast = with_render(spec_writer, {"profile": "fast", "profile_version": 1})
    assert fast.render.drawing == dataclasses.replace(PROFILES["fast"].drawing, exact_mipmaps=False)
    assert fast.render.observed_at == "step_end" and not fast.render.pinned
    second = with_render(spec_writer, {"profile_version": 2})
    assert second.render.observed_at == "robosuite" and second.render.box_quads == 4
    assert not second.render.drawing.exact_mipmaps and not second.render.pinned
    assert second.render.describe().startswith("stock profile v2: LIBERO's own observation: its image bit for bit")
    assert second.hash != with_render(spec_writer, {}).hash
    moved = with_render(spec_writer, {"profile": "fast", "observed_at": "step_end"})
    assert moved.render.overrides == {"observed_at": "step_end"}
    assert "observed at step end" in moved.render.describe()
    for render, why in (({"profile_version": 4}, "the stock profile has versions 1, 2, 3 (got 4)"),
                        ({"profile": "fast", "profile_version": 7}, "the fast profile has versions 1, 2, 3 (got 7)"),
                        ({"observed_at": "midway"}, "render.observed_at")):  # fmt: skip
        path = spec_writer(lambda raw, render=render: raw.__setitem__("render", render))
        with pytest.raises(SpecError) as failed:
            load_spec(path)
        assert str(path) in str(failed.value) and why in str(failed.value)
        if "versions" in why:
            assert f"{path}: render.profile_version: {why}" in str(failed.value)


def test_specs_of_version_1_keep_the_hash_they_had(spec_writer):
    """The resolved render section of a spec pinned to a profile's version 1 is what it was before profile
    versions (and, for stock, before profiles): committed results cite it. The current versions hash anew."""
    plain = with_render(spec_writer, {"backend": "egl", "antialias": False, "profile_version": 1})
    assert plain.to_dict()["render"] == {"backend": "egl", "antialias": False}
    named = with_render(
        spec_writer, {"backend": "egl", "antialias": False, "profile": "stock", "box_quads": 32, "profile_version": 1}
    )
    assert named.hash == plain.hash
    fast = with_render(spec_writer, {"profile": "fast", "profile_version": 1}).to_dict()["render"]
    drawing = dataclasses.asdict(PROFILES["fast"].drawing)
    del drawing["exact_mipmaps"]  # a profile version's, never a spec's: not in the hash
    assert fast == {"backend": "egl", "profile": "fast", "profile_version": 1, **drawing}
    current = with_render(spec_writer, {"backend": "egl", "antialias": False})
    assert current.hash != plain.hash and current.to_dict()["render"]["observed_at"] == "robosuite"


def test_the_schema_offers_the_profiles_there_are(spec_writer):
    schema = json.loads(SCHEMA.read_text())
    assert schema["properties"]["render"]["properties"]["profile"]["enum"] == list(PROFILES)
    for render, field in (({"profile": "fastest"}, "render.profile"), ({"box_quads": 0}, "render.box_quads"),
                          ({"mesh_cell_mm": -1}, "render.mesh_cell_mm")):  # fmt: skip
        path = spec_writer(lambda raw, render=render: raw.__setitem__("render", render))
        with pytest.raises(SpecError) as failed:
            load_spec(path)
        assert f"{path}: {field}" in str(failed.value)


@pytest.fixture(scope="module")
def spatial():
    """LIBERO-Spatial task 0 (the flat stove, a mirror, is in view) at a state with the arm moved."""
    with LiberoScene("libero_spatial", 0, cameras=CAMERAS, drawing=Drawing(antialias=False)) as scene:
        scene.reset(1)
        for action in np.random.default_rng(3).uniform(-0.6, 0.6, size=(8, 7)):
            scene.step(action)
        yield scene


def draw(scene, drawing):
    renderer = SceneRenderer(scene.model, CAMERAS, drawing=drawing)
    try:
        return renderer.render(scene.data)
    finally:
        renderer.close()


def test_reflections_off_draw_what_mujoco_draws_with_no_reflective_material(spatial):
    model = spatial.model
    on = draw(spatial, Drawing(antialias=False))
    off = draw(spatial, Drawing(antialias=False, reflections=False))
    saved = model.mat_reflectance.copy()
    try:
        model.mat_reflectance[:] = 0
        plain = draw(spatial, Drawing(antialias=False))
    finally:
        model.mat_reflectance[:] = saved
    for name in on:
        assert np.array_equal(off[name], plain[name]), name
    assert not np.array_equal(on["agentview"], off["agentview"])  # the stove's mirror was drawn, and is gone


def test_clustering_finer_than_the_vertices_draws_the_whole_meshes_bit_for_bit(spatial):
    """At 0.1 micrometre only coincident vertices merge: every kept face must keep its own normals and UVs."""
    whole = draw(spatial, Drawing(antialias=False))
    merged = draw(spatial, Drawing(antialias=False, mesh_cell_mm=1e-4))
    for name in whole:
        assert np.array_equal(whole[name], merged[name]), name


def test_simplified_meshes_reach_only_the_gl_context(spatial):
    model = spatial.model
    before = {name: getattr(model, name).copy() for name in MESH_ARRAYS}
    simplified = draw(spatial, PROFILES["fast"].drawing)
    for name in MESH_ARRAYS:
        assert np.array_equal(getattr(model, name), before[name]), name
    lite = draw(spatial, Drawing(antialias=False, reflections=False))
    change = np.abs(simplified["agentview"].astype(int) - lite["agentview"]).mean()
    assert 0 < change < 3, change  # simplified, and still the same picture


@pytest.mark.slow
def test_the_fast_profile_leaves_physics_exactly_as_the_stock_one():
    """Raw simulator state, step by step, in two scenes drawn differently (each observed every step)."""
    actions = np.random.default_rng(5).uniform(-0.8, 0.8, size=(30, 7))
    trajectories = []
    for drawing in (STOCK_DRAWING, PROFILES["fast"].drawing):
        with LiberoScene("libero_object", 1, cameras=CAMERAS, drawing=drawing) as scene:
            scene.reset(2)
            states = []
            for action in actions:
                scene.step(action)
                scene.observe()
                states.append(np.concatenate([scene.data.qpos, scene.data.qvel, scene.data.act]))
            trajectories.append(np.array(states))
    assert np.array_equal(*trajectories)


def test_coarser_boxes_shade_the_table_a_little_differently(spatial):
    coarse = draw(spatial, Drawing(antialias=False))  # MuJoCo's 4x4, as stock LIBERO draws
    fine = draw(spatial, Drawing(antialias=False, box_quads=32))  # the stock profile's version 1
    change = np.abs(coarse["agentview"].astype(int) - fine["agentview"]).mean()
    assert 0 < change < 3, change  # MuJoCo lights per vertex: the table's shading follows its grid
