"""A scene draws every image size in one GL context holding each texture once, and no pixel changes for it.

The reference is how SceneRenderer drew before: a `mujoco.Renderer` of its own per image size (the shadow
map's included), every texture of the model uploaded, MuJoCo's shadow map and the model's offscreen buffers,
drawing the same scene at the same state: clean, lit by the added light with shadows (its depth pass) and
with the patch; on the floor of LIBERO-Object (its table textures unused) and in LIBERO-Spatial (a mirror, a
table whose top and legs have the same texture). Where the scene's profile computes sRGB mipmaps on the CPU
(version 3), each reference context's sRGB textures get those same levels, as a context of its own would.
"""

from __future__ import annotations

import contextlib

import mujoco
import numpy as np
import pytest
import yaml
from OpenGL import GL

from evabench.sim import render_context
from evabench.sim.render import SHADOW_MAP_SIZE, Camera
from evabench.sim.render_context import used_textures
from evabench.sim.scene import LiberoScene
from evabench.spec import load_spec
from tests.helpers import SMOKE

CAMERAS = (Camera("agentview", 128, 128), Camera("wrist", 96, 96))
STATES = (("clean", None), ("illumination", (0.05, -0.1, 0.15, 1.5)), ("patch", (0.05, 0.1)))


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


def observe(scene: LiberoScene, state: tuple[str, tuple | None]) -> dict[str, np.ndarray]:
    variation, params = state
    scene.reset(0, None if variation == "clean" else variation, params)
    scene.step([0.3, -0.2, 0.1, 0, 0, 0, -1])
    return scene.observe().images


@contextlib.contextmanager
def drawn_as_before(scene: LiberoScene):
    """The scene's renderers swapped for a `mujoco.Renderer` per size, each in a GL context of its own."""
    renderer, model = scene.renderer, scene.model
    vis = model.vis.global_
    saved, ours = (vis.offwidth, vis.offheight), dict(renderer._renderers)
    vis.offwidth = max(vis.offwidth, SHADOW_MAP_SIZE, *(c.width for c in CAMERAS))
    vis.offheight = max(vis.offheight, SHADOW_MAP_SIZE, *(c.height for c in CAMERAS))
    sizes = {(c.height, c.width) for c in CAMERAS} | {(SHADOW_MAP_SIZE, SHADOW_MAP_SIZE)}
    renderer._renderers = {size: mujoco.Renderer(model, *size) for size in sizes}
    if renderer._context.exact_mipmaps:
        for plain in renderer._renderers.values():
            plain._gl_context.make_current()
            for texture in used_textures(model):
                key = render_context._shared.key(model, texture, True)
                if key[-1]:  # an sRGB 2D texture: its levels are the CPU's, not this driver's
                    name = int(plain._mjr_context.texture[texture])
                    render_context._upload_exact_mipmaps(model, name, texture, key)
    try:
        yield
    finally:
        for plain in renderer._renderers.values():
            plain._gl_context.make_current()
            plain.close()
        renderer._renderers = ours
        vis.offwidth, vis.offheight = saved


def texture_width(scene: LiberoScene, name: str) -> int:
    """The width GL holds for one of the scene's textures (a cube map's first face)."""
    model, context = scene.model, scene.renderer._context
    texture = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, name)
    target = GL.GL_TEXTURE_2D if model.tex_type[texture] == mujoco.mjtTexture.mjTEXTURE_2D else GL.GL_TEXTURE_CUBE_MAP
    context.gl.make_current()
    GL.glBindTexture(target, int(context.mjr.texture[texture]))
    face = GL.GL_TEXTURE_2D if target == GL.GL_TEXTURE_2D else GL.GL_TEXTURE_CUBE_MAP_POSITIVE_X
    return int(GL.glGetTexLevelParameteriv(face, 0, GL.GL_TEXTURE_WIDTH))


def texture_name(scene: LiberoScene, name: str) -> int:
    return int(scene.renderer._context.mjr.texture[mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_TEXTURE, name)])


@pytest.mark.slow
@pytest.mark.parametrize("suite", ["libero_object", "libero_spatial"])
def test_one_context_draws_what_a_context_per_size_drew(suite, variations):
    with LiberoScene(suite, 0, variations=variations, cameras=CAMERAS) as scene:
        for state in STATES:
            images = observe(scene, state)
            with drawn_as_before(scene):
                reference = observe(scene, state)
            for name, image in images.items():
                assert np.array_equal(image, reference[name]), f"{suite} {state[0]} {name}"
        renderers = scene.renderer._renderers
        assert set(renderers) == {(128, 128), (96, 96), (SHADOW_MAP_SIZE, SHADOW_MAP_SIZE)}
        assert len({id(r._gl_context) for r in renderers.values()}) == 1
        context = scene.renderer._context
        assert (context.mjr.offWidth, context.mjr.offHeight) == (SHADOW_MAP_SIZE, SHADOW_MAP_SIZE)


@pytest.mark.slow
def test_what_no_image_reads_is_left_out_and_shared_textures_outlive_their_first_scene():
    with LiberoScene("libero_object", 1, cameras=CAMERAS) as second:
        with LiberoScene("libero_object", 0, cameras=CAMERAS) as first:
            table = mujoco.mj_name2id(first.model, mujoco.mjtObj.mjOBJ_TEXTURE, "tex-table")
            assert table not in used_textures(first.model)
            assert texture_width(first, "tex-table") == 1, "a texture no material uses is uploaded as 1x1"
            assert texture_width(first, "basket_1_tex-basket") == 4096
            assert first.renderer._context.mjr.shadowFBO == 0, "no light casts MuJoCo's shadows: no shadow map"
            assert texture_name(first, "basket_1_tex-basket") == texture_name(second, "basket_1_tex-basket")
            before = observe(second, STATES[0])
        assert texture_width(second, "basket_1_tex-basket") == 4096, "closing the first scene kept it"
        after = observe(second, STATES[0])
        with drawn_as_before(second):
            reference = observe(second, STATES[0])
        for name, image in after.items():
            assert np.array_equal(image, before[name]) and np.array_equal(image, reference[name]), name
        second.model.light_castshadow[0] = 1
        with pytest.raises(RuntimeError, match="shadow map"):
            second.observe()
