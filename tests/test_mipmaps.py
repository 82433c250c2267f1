"""sRGB mipmaps computed on the CPU (evabench/sim/mipmaps.py): checked against the transfer function computed
here, against what a GL context then holds and samples, and for bits that do not depend on the CPU."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from evabench.sim import mipmaps
from evabench.sim import render_context as rc
from evabench.sim.render import PROFILE_VERSIONS, Camera
from evabench.sim.scene import LiberoScene


def srgb(linear: float) -> float:
    """The sRGB transfer function (EXT_texture_sRGB), in float64, written out again here."""
    return 12.92 * linear if linear <= 0.0031308 else 1.055 * math.pow(linear, 1 / 2.4) - 0.055


def linear(code: float) -> float:
    return code / 12.92 if code <= 0.04045 else math.pow((code + 0.055) / 1.055, 2.4)


def test_decoding_and_encoding_follow_the_srgb_transfer_function():
    codes = np.arange(256)
    assert np.allclose(mipmaps.decode(codes), [linear(k / 255) for k in codes], rtol=1e-14, atol=0)
    assert np.array_equal(mipmaps.encode(mipmaps.decode(codes)), codes)  # every code comes back
    values = np.random.default_rng(0).uniform(0, 1, 20000)
    exact = np.array([srgb(v) * 255 for v in values])
    clear = np.abs(exact - np.floor(exact) - 0.5) > 1e-9  # not within float error of a half
    assert clear.mean() > 0.99
    assert np.array_equal(mipmaps.encode(values)[clear], np.floor(exact[clear] + 0.5).astype(np.uint8))
    assert mipmaps.encode(np.array([0.0, 1.0])).tolist() == [0, 255]


def test_a_level_is_the_linear_light_average_of_the_level_above_and_the_chain_reaches_one_texel():
    image = np.random.default_rng(1).integers(0, 256, (8, 4, 4), dtype=np.uint8)
    levels = mipmaps.levels(image)
    assert [lv.shape for lv in levels] == [(4, 2, 4), (2, 1, 4), (1, 1, 4)]
    above = image
    for level in levels:
        for y, x in np.ndindex(*level.shape[:2]):
            block = above[2 * y : 2 * y + 2, 2 * x : 2 * x + 2].reshape(-1, 4) if above.shape[1] > 1 else None
            if block is None:  # a one-texel-wide level halves its height only
                block = above[2 * y : 2 * y + 2, 0]
            colour = [srgb(sum(linear(c / 255) for c in block[:, ch]) / len(block)) * 255 for ch in range(3)]
            assert np.abs(level[y, x, :3].astype(float) - colour).max() <= 0.5 + 1e-9
            assert abs(float(level[y, x, 3]) - block[:, 3].mean()) <= 0.5 + 1e-9  # alpha stays linear
        above = level


def test_odd_sizes_halve_rounding_down_and_sample_at_texel_centres():
    image = np.random.default_rng(2).integers(0, 256, (255, 5, 3), dtype=np.uint8)
    levels = mipmaps.levels(image)
    assert [lv.shape[:2] for lv in levels] == [(127, 2), (63, 1), (31, 1), (15, 1), (7, 1), (3, 1), (1, 1)]
    # 5 texels to 2: centres at 0.75 and 3.25 of the level above (texel centres at k + 0.5)
    row = image[:2].astype(int)
    for x, (left, weight) in enumerate(((0, 0.75), (3, 0.25))):
        rows = [
            linear(row[r, left, 0] / 255) * (1 - weight) + linear(row[r, left + 1, 0] / 255) * weight for r in (0, 1)
        ]
        want = srgb(sum(rows) / 2) * 255
        assert abs(float(levels[0][0, x, 0]) - want) <= 0.5 + 1e-9


def test_the_bits_do_not_depend_on_memory_layout_or_on_numpy_s_cpu_dispatch(tmp_path):
    image = np.random.default_rng(3).integers(0, 256, (64, 96, 3), dtype=np.uint8)
    here = mipmaps.levels(image)
    strided = mipmaps.levels(np.asfortranarray(image))
    assert all(np.array_equal(a, b) for a, b in zip(here, strided, strict=True))
    np.save(tmp_path / "image.npy", image)
    code = (
        "import sys, numpy as np; from evabench.sim import mipmaps; "
        "from numpy._core._multiarray_umath import __cpu_features__ as f; assert not f['X86_V3']; "
        f"np.savez(sys.argv[1], *mipmaps.levels(np.load({str(tmp_path / 'image.npy')!r})))"
    )
    env = dict(os.environ, NPY_DISABLE_CPU_FEATURES="X86_V3 X86_V4 AVX512_ICL AVX512_SPR")  # baseline loops only
    subprocess.run([sys.executable, "-c", code, str(tmp_path / "baseline.npz")], check=True, env=env)
    baseline = np.load(tmp_path / "baseline.npz")
    assert all(np.array_equal(level, baseline[f"arr_{i}"]) for i, level in enumerate(here))


def test_a_bad_texture_is_refused():
    with pytest.raises(ValueError, match="uint8"):
        mipmaps.levels(np.zeros((4, 4, 2), dtype=np.uint8))


def _srgb_textures(model):
    return [t for t in sorted(rc.used_textures(model)) if rc._srgb_2d(model, t)]


def _levels_held(context, model, texture):
    from OpenGL import GL

    context.gl.make_current()
    GL.glBindTexture(GL.GL_TEXTURE_2D, int(context.mjr.texture[texture]))
    GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
    fmt, channels = (GL.GL_RGB, 3) if model.tex_nchannel[texture] == 3 else (GL.GL_RGBA, 4)
    out, level = [], 1
    while True:
        width = GL.glGetTexLevelParameteriv(GL.GL_TEXTURE_2D, level, GL.GL_TEXTURE_WIDTH)
        if not width:
            return out
        height = GL.glGetTexLevelParameteriv(GL.GL_TEXTURE_2D, level, GL.GL_TEXTURE_HEIGHT)
        pixels = GL.glGetTexImage(GL.GL_TEXTURE_2D, level, fmt, GL.GL_UNSIGNED_BYTE)
        out.append(np.frombuffer(pixels, np.uint8).reshape(height, width, channels))
        level += 1


def _noise_levels(name, model, texture, seed):
    """Overwrite the mip levels of GL texture `name` (model texture `texture`) with noise, in the current
    context: what a CPU whose RSQRTPS gave anything at all would hold."""
    from OpenGL import GL

    GL.glBindTexture(GL.GL_TEXTURE_2D, name)
    GL.glPixelStorei(GL.GL_UNPACK_ALIGNMENT, 1)
    rgb = model.tex_nchannel[texture] == 3
    rng = np.random.default_rng(seed)
    height, width = int(model.tex_height[texture]), int(model.tex_width[texture])
    level = 1
    while height > 1 or width > 1:
        height, width = max(height // 2, 1), max(width // 2, 1)
        noise = rng.integers(0, 256, (height, width, 3 if rgb else 4), dtype=np.uint8)
        GL.glTexImage2D(GL.GL_TEXTURE_2D, level, GL.GL_SRGB8 if rgb else GL.GL_SRGB8_ALPHA8, width, height, 0,
                        GL.GL_RGB if rgb else GL.GL_RGBA, GL.GL_UNSIGNED_BYTE, noise)  # fmt: skip
        level += 1


def _images(version, monkeypatch=None, noise_first=False):
    """LIBERO-Object task 0 at init state 0, drawn by the stock profile's `version`; with `noise_first`, every
    sRGB texture's driver-made levels are replaced by noise before evabench's own are uploaded (version 3),
    or, for a version that keeps the driver's, after the build."""
    drawing = PROFILE_VERSIONS[("stock", version)].drawing
    if noise_first and drawing.exact_mipmaps:
        upload = rc._upload_exact_mipmaps

        def noisy(model, name, texture, key):  # the context being built is current
            _noise_levels(name, model, texture, 5)
            upload(model, name, texture, key)

        monkeypatch.setattr(rc, "_upload_exact_mipmaps", noisy)
    rc._MIPMAP_CACHE.clear()
    with LiberoScene("libero_object", 0, cameras=[Camera("agentview"), Camera("wrist")], drawing=drawing) as scene:
        context = scene.renderer._context
        textures = _srgb_textures(scene.model)
        held = {t: _levels_held(context, scene.model, t) for t in textures}
        if noise_first and not drawing.exact_mipmaps:
            context.gl.make_current()
            for t in textures:
                _noise_levels(int(context.mjr.texture[t]), scene.model, t, 5)
        scene.reset(0)
        return scene.observe().images, held, {t: _texture(scene.model, t) for t in textures}


def _texture(model, t):
    w, h, n = int(model.tex_width[t]), int(model.tex_height[t]), int(model.tex_nchannel[t])
    start = int(model.tex_adr[t])
    return np.asarray(model.tex_data)[start : start + w * h * n].reshape(h, w, n).copy()


@pytest.mark.slow
def test_version_3_holds_evabench_s_mipmaps_and_its_images_ignore_what_the_driver_made(monkeypatch):
    """The only CPU-vendor-dependent bits llvmpipe computes for a LIBERO scene are the sRGB textures' mip levels
    (RSQRTPS in its sRGB encoding). Under version 3 every such level the context holds is evabench's, and
    images drawn after the driver's levels were replaced by noise are the same bit for bit; under version 2
    the same noise changes them, so the levels are sampled."""
    three, held, textures = _images(3)
    assert textures, "LIBERO-Object task 0 has sRGB textures (the floor and the salad dressing)"
    for t, image in textures.items():
        want = mipmaps.levels(image)
        assert len(held[t]) == len(want)
        assert all(np.array_equal(a, b) for a, b in zip(held[t], want, strict=True)), t
    noisy_three, _, _ = _images(3, monkeypatch, noise_first=True)
    for name in three:
        assert np.array_equal(three[name], noisy_three[name]), name
    two, held_two, _ = _images(2)
    assert any(not np.array_equal(a, b) for t in held_two for a, b in zip(held_two[t], held[t], strict=True))
    noisy_two, _, _ = _images(2, noise_first=True)
    assert not np.array_equal(two["agentview"], noisy_two["agentview"])
    # version 3 against the driver's (stock LIBERO's on this CPU): a level here and there
    for name in three:
        diff = np.abs(three[name].astype(int) - two[name].astype(int))
        assert 0 < diff.mean() < 1.0 and diff.max() <= 4, (name, diff.mean(), diff.max())
