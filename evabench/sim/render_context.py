"""The GL context a scene's images are drawn in: one for every image size, textures uploaded once per process.

llvmpipe keeps all of a context's objects in host memory. For LIBERO-Object's task 0 a `mujoco.Renderer`
held 480 MiB: the textures as RGBA with mipmaps (2.4 times the model's RGB bytes), the meshes' display lists,
MuJoCo's 4096x4096 shadow depth map and 640x480 offscreen buffers. A `RenderContext` holds one GL context
and one MjrContext for all the sizes a SceneRenderer draws (its cameras and the added light's shadow map),
with offscreen buffers of the largest, and leaves out what no image reads:

- a texture that no material uses (LIBERO's table textures in a scene on the floor) is uploaded as 1x1;
- MuJoCo's shadow map is not made while no light of the model casts MuJoCo's shadows (evabench draws its
  added light's shadows with its own depth pass);
- a texture with the same pixels and format as one a live context holds (the basket and the groceries
  recur across LIBERO-Object's tasks; a batch's copies of a scene share every one) is taken from it: with
  MUJOCO_GL=egl every context is made in one share group. Elsewhere each context uploads its own.

Under a render profile with exact mipmaps (version 3 on), an sRGB texture's mipmaps are replaced, right after
MuJoCo's upload, by those evabench.sim.mipmaps computes: the driver's differ between CPU vendors.

The images are the same bit for bit (tests/test_render_context.py).
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import weakref
from typing import Any

import mujoco
import numpy as np

from evabench.sim import memory

#: MuJoCo's default MjvScene capacity, as `mujoco.Renderer` makes it.
MAX_GEOM = 10000

#: A texture's identity across models: type, size, channels, colour space, a digest of its pixels, and whether
#: its sRGB mipmaps were computed on the CPU (evabench/sim/mipmaps.py) or by the GL driver.
TextureKey = tuple[int, int, int, int, int, str, bool]


class _Shared:
    """The textures live contexts hold, by content, each with the number of contexts using it."""

    def __init__(self) -> None:
        self.textures: dict[TextureKey, list[int]] = {}  # key -> [GL name, users]
        self.keys: weakref.WeakKeyDictionary[mujoco.MjModel, dict[int, TextureKey]] = weakref.WeakKeyDictionary()
        self.root: Any = None  # a context of the share group that lives as long as the process

    def key(self, model: mujoco.MjModel, texture: int, exact_mipmaps: bool) -> TextureKey:
        return (*self._content(model, texture), exact_mipmaps and _srgb_2d(model, texture))

    def _content(self, model: mujoco.MjModel, texture: int) -> tuple[int, int, int, int, int, str]:
        known = self.keys.setdefault(model, {})
        if texture not in known:
            start, size = int(model.tex_adr[texture]), _texture_bytes(model, texture)
            digest = hashlib.sha256(np.asarray(model.tex_data)[start : start + size]).hexdigest()
            known[texture] = (
                int(model.tex_type[texture]),
                int(model.tex_width[texture]),
                int(model.tex_height[texture]),
                int(model.tex_nchannel[texture]),
                int(model.tex_colorspace[texture]),
                digest,
            )
        return known[texture]


_shared = _Shared()


def _texture_bytes(model: mujoco.MjModel, texture: int) -> int:
    return int(model.tex_width[texture] * model.tex_height[texture] * model.tex_nchannel[texture])


def _srgb_2d(model: mujoco.MjModel, texture: int) -> bool:
    """Whether the GL driver would make the texture's mipmaps in sRGB (where CPUs disagree: mipmaps.py)."""
    return bool(
        model.tex_type[texture] == mujoco.mjtTexture.mjTEXTURE_2D
        and model.tex_colorspace[texture] == mujoco.mjtColorSpace.mjCOLORSPACE_SRGB
        and model.tex_nchannel[texture] in (3, 4)
    )


#: Mip chains computed lately, by texture (TextureKey): a worker that builds a task's scene again, or the
#: next task's with the same textures, takes them from here (0.5 s for a 2048x2048 texture, 2026-12-22).
_MIPMAP_CACHE: dict[TextureKey, list[np.ndarray]] = {}
MIPMAP_CACHE_SIZE = 8


def _mip_levels(model: mujoco.MjModel, texture: int, key: TextureKey) -> list[np.ndarray]:
    from evabench.sim import mipmaps

    if key in _MIPMAP_CACHE:
        _MIPMAP_CACHE[key] = _MIPMAP_CACHE.pop(key)  # most recently used last
        return _MIPMAP_CACHE[key]
    width, height, channels = (int(a[texture]) for a in (model.tex_width, model.tex_height, model.tex_nchannel))
    start = int(model.tex_adr[texture])
    image = np.asarray(model.tex_data)[start : start + width * height * channels].reshape(height, width, channels)
    _MIPMAP_CACHE[key] = mipmaps.levels(image)
    while len(_MIPMAP_CACHE) > MIPMAP_CACHE_SIZE:
        del _MIPMAP_CACHE[next(iter(_MIPMAP_CACHE))]
    return _MIPMAP_CACHE[key]


def _upload_exact_mipmaps(model: mujoco.MjModel, name: int, texture: int, key: TextureKey) -> None:
    """Replace the driver's mipmaps of an sRGB texture (GL name `name`) with those of evabench.sim.mipmaps."""
    from OpenGL import GL

    rgb = model.tex_nchannel[texture] == 3
    GL.glBindTexture(GL.GL_TEXTURE_2D, name)
    GL.glPixelStorei(GL.GL_UNPACK_ALIGNMENT, 1)
    for level, pixels in enumerate(_mip_levels(model, texture, key), start=1):
        GL.glTexImage2D(
            GL.GL_TEXTURE_2D, level, GL.GL_SRGB8 if rgb else GL.GL_SRGB8_ALPHA8, pixels.shape[1], pixels.shape[0],
            0, GL.GL_RGB if rgb else GL.GL_RGBA, GL.GL_UNSIGNED_BYTE, pixels,
        )  # fmt: skip
    GL.glBindTexture(GL.GL_TEXTURE_2D, 0)


def used_textures(model: mujoco.MjModel) -> set[int]:
    """Textures an image can show: those of a material that a geom, site, tendon, skin or flex uses, and skyboxes."""
    used = {t for t in range(model.ntex) if model.tex_type[t] == mujoco.mjtTexture.mjTEXTURE_SKYBOX}
    for materials in (model.geom_matid, model.site_matid, model.tendon_matid, model.skin_matid, model.flex_matid):
        for material in np.unique(materials[materials >= 0]):
            used.update(int(t) for t in model.mat_texid[material] if t >= 0)
    return used


def _sharing() -> bool:
    """Whether contexts are made in one share group: with EGL, the backend of the machines evabench runs on."""
    from mujoco.rendering.classic import gl_context  # here, not at import: it loads MUJOCO_GL's backend

    try:
        from mujoco import egl
    except ImportError:
        return False
    return gl_context.GLContext is egl.GLContext


def _new_gl_context(width: int, height: int) -> Any:
    if not _sharing():
        from mujoco.rendering.classic import gl_context

        return gl_context.GLContext(width, height)
    from mujoco import egl

    if _shared.root is None:
        _shared.root = egl.GLContext(1, 1)
        atexit.register(_free_root)
    return _sharing_egl_context(_shared.root)


def _free_root() -> None:
    """At exit, free the share group's first context: before EGL's teardown, or quietly after it.

    robosuite's own EGL contexts terminate the same display at exit, and may do so first.
    """
    root, _shared.root = _shared.root, None
    try:
        root.free()
    except Exception:  # noqa: BLE001  (EGL_NOT_INITIALIZED: the display is gone, and the context with it)
        root._context = None


def _sharing_egl_context(share: Any) -> Any:
    """A `mujoco.egl.GLContext` in the share group of `share`."""
    import ctypes

    from mujoco import egl

    context = egl.GLContext.__new__(egl.GLContext)
    context._context = None
    configs, count = (egl.EGL.EGLConfig * 1)(), ctypes.c_long()
    egl.EGL.eglChooseConfig(egl.EGL_DISPLAY, egl.EGL_ATTRIBUTES, configs, 1, count)
    if count.value < 1:
        raise RuntimeError("EGL found no framebuffer configuration for a shared context")
    egl.EGL.eglBindAPI(egl.EGL.EGL_OPENGL_API)
    context._context = egl.EGL.eglCreateContext(egl.EGL_DISPLAY, configs[0], share._context, None)
    if not context._context:
        raise RuntimeError("Cannot create an EGL context in the share group.")
    return context


class RenderContext:
    """One GL context and MjrContext for a model, drawing images of up to (height, width) pixels."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int, *, exact_mipmaps: bool = False):
        self.model = model
        self.exact_mipmaps = exact_mipmaps
        self.height, self.width = height, width
        self.shadows = bool(model.light_castshadow.any())
        self.users = 0
        # Textures are shared by content: across contexts in the share group, else within this context.
        self._textures: dict[TextureKey, list[int]] = _shared.textures if _sharing() else {}
        self.gl = _new_gl_context(width, height)
        self.gl.make_current()
        self._shared_textures: list[tuple[int, TextureKey]] = []
        self.mjr = self._make(model)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.mjr)
        self.mjr.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR

    def _make(self, model: mujoco.MjModel) -> mujoco.MjrContext:
        """MuJoCo's context for the model, with only the textures no other context holds uploaded in full."""
        used = sorted(used_textures(model))
        keys = {t: _shared.key(model, t, self.exact_mipmaps) for t in used}
        taken, first = set(), set()
        for t in used:  # a texture held already, or the same pixels as an earlier one of this model, is taken
            if keys[t] in self._textures or keys[t] in first:
                taken.add(t)
            first.add(keys[t])
        small = [t for t in range(model.ntex) if t not in used or t in taken]
        vis, quality = model.vis.global_, model.vis.quality
        saved = (model.tex_width.copy(), model.tex_height.copy(), vis.offwidth, vis.offheight, quality.shadowsize)
        try:
            model.tex_width[small] = 1
            model.tex_height[small] = 1
            vis.offwidth, vis.offheight = self.width, self.height
            if not self.shadows:
                quality.shadowsize = 0
            mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        finally:
            model.tex_width[:], model.tex_height[:] = saved[0], saved[1]
            vis.offwidth, vis.offheight, quality.shadowsize = saved[2:]
        for t in used:
            if keys[t][-1] and t not in taken:  # this context uploaded it: its mipmaps are made here
                _upload_exact_mipmaps(model, int(mjr.texture[t]), t, keys[t])
        memory.evict_render_data(model)  # what the upload read back from disk leaves the resident set again
        if taken:
            from OpenGL import GL

            GL.glDeleteTextures([int(mjr.texture[t]) for t in taken])  # their 1x1 stand-ins
        for t in used:
            entry = self._textures.setdefault(keys[t], [int(mjr.texture[t]), 0])
            mjr.texture[t] = entry[0]
            entry[1] += 1
            self._shared_textures.append((t, keys[t]))
        return mjr

    def renderer(self, height: int, width: int) -> mujoco.Renderer:
        """A `mujoco.Renderer` for images of (height, width) drawn in this context; closing it lets the context go."""
        if height > self.height or width > self.width:
            raise ValueError(f"{height}x{width} images do not fit this context's {self.height}x{self.width} buffers")
        self.users += 1
        return _renderer_class()(self, height, width)

    def release(self) -> None:
        """One renderer fewer; the last frees the context, handing back the textures other contexts share."""
        self.users -= 1
        if self.users > 0 or self.mjr is None:
            return
        self.gl.make_current()
        for t, key in self._shared_textures:
            entry = self._textures[key]
            entry[1] -= 1
            if entry[1] > 0:
                self.mjr.texture[t] = 0  # another user still draws with it: MuJoCo's free must not delete it
            else:
                del self._textures[key]
        self._shared_textures.clear()
        self.mjr.free()
        self.mjr = None
        self.gl.free()


@functools.cache
def _renderer_class() -> type:
    """`mujoco.Renderer` drawing in a `RenderContext`: made on first use, since mujoco defines Renderer only
    once MUJOCO_GL's backend loads (a wrong backend must reach the backend check, not fail at import)."""

    class _Renderer(mujoco.Renderer):
        """`mujoco.Renderer` drawing in a `RenderContext` rather than in a GL context of its own."""

        def __init__(self, context: RenderContext, height: int, width: int):  # mujoco.Renderer's fields, no context
            self._context = context
            self._gl_context = context.gl
            self._mjr_context = context.mjr
            self._width, self._height = width, height
            self._model = context.model
            self._scene = mujoco.MjvScene(model=context.model, maxgeom=MAX_GEOM)
            self._scene_option = mujoco.MjvOption()
            self._rect = mujoco.MjrRect(0, 0, width, height)
            self._depth_rendering = False
            self._segmentation_rendering = False

        def update_scene(self, data: mujoco.MjData, camera: Any = -1, scene_option: mujoco.MjvOption | None = None):
            super().update_scene(data, camera=camera, scene_option=scene_option)
            scene = self._scene
            shadowed = scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] and any(
                scene.lights[i].castshadow for i in range(scene.nlight)
            )
            if shadowed and not self._context.shadows:
                raise RuntimeError(
                    "a light casts MuJoCo shadows, but none did when this render context was made without a "
                    "shadow map: make the SceneRenderer after setting light_castshadow"
                )

        def close(self) -> None:
            if getattr(self, "_mjr_context", None) is not None:
                self._mjr_context = None
                self._gl_context = None
                self._context.release()

    return _Renderer
