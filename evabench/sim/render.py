"""Camera images straight from the compiled MuJoCo model and data.

Images are rendered with `mujoco.Renderer` after the physics step, so an image
is a function of the sim state alone (robosuite's camera observables sample
mid-step and are skipped). Collision geoms (group 0) are hidden, as robosuite
does. Images come out upright: row 0 is the top of the picture.

The added light is computed per pixel and added to the image of the scene's own
lighting, clipped at 255 as a camera saturates. MuJoCo lights per vertex
(fixed-function Gouraud shading), so a spot drawn by MuJoCo snaps to the
vertices of a surface's render grid: about 25 cm apart on LIBERO-Object's floor.
Instead, one more pass per camera, lit by an ambient light of 1 alone, gives each
pixel's albedo (texture times colour) and depth; the depth gives the pixel's
world point and normal, and the light's `gain` (falloff, Lambert term, and
occlusion from a shadow map rendered from the light) scales the albedo. Adding
it to the scene's own image, rather than lighting the same pass, also keeps the
light visible where LIBERO's lights already reach MuJoCo's clamp of a surface's
summed light at 1.
"""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Protocol

import mujoco
import numpy as np

from evabench.errors import UserError
from evabench.sim.render_context import RenderContext

#: Camera names a policy may ask for, with the robosuite names they stand for.
CAMERA_ALIASES = {"agentview": "agentview", "wrist": "robot0_eye_in_hand"}

#: Quads per edge of each face of a box (the tables): MuJoCo's default, and so what stock LIBERO draws.
BOX_QUADS = 4

#: Side of the square depth map rendered from an added light for its shadows.
SHADOW_MAP_SIZE = 256


@dataclass(frozen=True)
class Drawing:
    """How the cameras draw a scene: the knobs a render profile sets. The defaults are the stock profile's."""

    antialias: bool = True
    """Multisample anti-aliasing (MuJoCo's offsamples=4), as stock LIBERO renders."""
    reflections: bool = True
    """Mirror reflections (MuJoCo draws the scene a second time for a reflective plane or box in view)."""
    mesh_cell_mm: float = 0.0
    """Meshes drawn simplified by vertex clustering on a grid of this pitch (mm); 0 draws them whole. Physics,
    contacts and every privileged quantity use the full meshes: only what the GL context draws changes."""
    box_quads: int = BOX_QUADS
    """Quads per face edge of a box (MuJoCo's `numquads`); the added light is per pixel and needs none."""
    exact_mipmaps: bool = False
    """sRGB textures' mipmaps computed on the CPU (evabench/sim/mipmaps.py), the same on every CPU, rather
    than by the GL driver, whose sRGB encoding differs between CPU vendors. Set by a profile's version, not
    by a spec."""


@dataclass(frozen=True)
class RenderProfile:
    """A named, versioned set of drawing knobs, with the instant the observation is taken
    (evabench.sim.scene.OBSERVATION_INSTANTS). A profile's knobs never change under its version."""

    name: str
    version: int
    drawing: Drawing
    about: str
    observed_at: str = "robosuite"
    pinned: bool = False
    """Whether the libraries that pick their kernels by CPU are pinned to one choice (evabench.numerics.PINS)
    for every process of a run, so that its numbers are the same on any x86-64-v3 CPU."""


#: The render profiles a spec can name, each at its current version. `fast`'s image change against `stock` is
#: measured by `python -m bench --only profiles` (bench/README.md).
PROFILES = {
    "stock": RenderProfile(
        "stock",
        3,
        Drawing(exact_mipmaps=True),
        "LIBERO's own observation, taken at the instant it takes it, with sRGB mipmaps computed exactly and "
        "the numerics pinned: the same bits on any x86-64-v3 CPU",
        pinned=True,
    ),
    "fast": RenderProfile(
        "fast",
        3,
        Drawing(antialias=False, reflections=False, mesh_cell_mm=3.0, box_quads=4, exact_mipmaps=True),
        "no anti-aliasing, no mirror reflections, meshes clustered at 3 mm, boxes of 4x4 quads (for CPU work); "
        "sRGB mipmaps computed exactly and the numerics pinned",
        pinned=True,
    ),
}

#: Every version of every profile: the retired ones still draw what the results that cite them recorded.
#: Version 2 left sRGB mipmaps to the GL driver and the numerics to each library's choice for the CPU it
#: found: bit for bit stock LIBERO's image on the CPU that drew it, other last bits on another CPU vendor.
#: Version 1 also took the observation at the end of the step, one physics substep after stock LIBERO, and
#: its stock profile drew boxes of 32x32 quads.
_VERSION_2 = {
    "stock": RenderProfile(
        "stock", 2, Drawing(), "LIBERO's own observation: its image bit for bit, taken at the instant it takes it"
    ),
    "fast": RenderProfile(
        "fast",
        2,
        Drawing(antialias=False, reflections=False, mesh_cell_mm=3.0, box_quads=4),
        "no anti-aliasing, no mirror reflections, meshes clustered at 3 mm, boxes of 4x4 quads (for CPU work)",
    ),
}
PROFILE_VERSIONS = {
    (p.name, p.version): p
    for p in (
        *PROFILES.values(),
        *_VERSION_2.values(),
        RenderProfile(
            "stock",
            1,
            Drawing(box_quads=32),
            "LIBERO's own image (4x multisampling), within a level of it on average",
            "step_end",
        ),
        replace(_VERSION_2["fast"], version=1, observed_at="step_end"),
    )
}

#: The stock profile's drawing: LIBERO's own image.
STOCK_DRAWING = PROFILES["stock"].drawing


@dataclass(frozen=True)
class Camera:
    """A camera a policy observes: which one, and the image size."""

    name: str
    height: int = 128
    width: int = 128

    @property
    def mujoco_name(self) -> str:
        return CAMERA_ALIASES.get(self.name, self.name)


class AddedLight(Protocol):
    """A light evabench draws per pixel on top of the scene's own lighting."""

    pos: np.ndarray
    """World position of the light (m)."""
    shadows: bool
    shadow_fovy: float
    """Opening angle (deg) of the shadow map looking straight down from `pos`: wide enough for all it lights."""

    def gain(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Light reaching world points (..., 3) with unit normals (..., 3), as a fraction of the albedo."""


class SceneRenderer:
    """Renders a fixed set of cameras, all in one GL context (evabench/sim/render_context.py)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        cameras: Sequence[Camera],
        *,
        drawing: Drawing = STOCK_DRAWING,
        added_light: Callable[[], AddedLight | None] | None = None,
    ):
        self.model = model
        self.drawing = drawing
        self.added_light = added_light
        self.cameras = tuple(cameras)
        for cam in self.cameras:
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cam.mujoco_name) < 0:
                known = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
                raise UserError(f"unknown camera '{cam.name}' (known: {', '.join([*CAMERA_ALIASES, *known])})")
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = 0
        self.option.geomgroup[1:3] = 1
        # One GL context for every size drawn, the shadow map's included (evabench/sim/render_context.py).
        height = max([cam.height for cam in self.cameras] + [SHADOW_MAP_SIZE])
        width = max([cam.width for cam in self.cameras] + [SHADOW_MAP_SIZE])
        # The context takes the meshes, the box subdivision and the multisampling from the model when it is
        # made; the model has its own meshes back right after, so physics never sees the simplified ones.
        quality = model.vis.quality
        quality.offsamples = 4 if drawing.antialias else 0
        quality.numquads = drawing.box_quads
        with simplified_meshes(model, drawing.mesh_cell_mm / 1000):
            self._context = RenderContext(model, height, width, exact_mipmaps=drawing.exact_mipmaps)
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        sizes = dict.fromkeys((cam.height, cam.width) for cam in self.cameras)
        self._make_renderers(*sizes)

    def _make_renderers(self, *sizes: tuple[int, int]) -> None:
        """A renderer for each image size, in the one context, drawing the model as `self.drawing` says."""
        for height, width in sizes:
            renderer = self._context.renderer(height, width)
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = self.drawing.reflections
            self._renderers[(height, width)] = renderer

    def render(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        light = self.added_light() if self.added_light is not None else None
        images = {}
        for cam in self.cameras:
            renderer = self._renderers[(cam.height, cam.width)]
            _update_scene(renderer, data, cam.mujoco_name, self.option)
            images[cam.name] = renderer.render().copy()
        if light is None:
            return images
        shadow = self._shadow_map(data, light) if light.shadows else None
        for cam in self.cameras:
            renderer = self._renderers[(cam.height, cam.width)]
            albedo, points = self._albedo_and_points(renderer, data, cam)
            gain = light.gain(points, surface_normals(points))
            if shadow is not None:
                gain = gain * shadow.lit(points)
            lit = images[cam.name] + albedo * gain[..., None]
            images[cam.name] = np.minimum(np.rint(lit), 255).astype(np.uint8)
        return images

    def _albedo_and_points(
        self, renderer: mujoco.Renderer, data: mujoco.MjData, cam: Camera
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each pixel's albedo (H, W, 3, float in 0-255) and world point (H, W, 3) in an upright image."""
        skybox = renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX]
        try:
            with _ambient_only(self.model):
                _update_scene(renderer, data, cam.mujoco_name, self.option)
                renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
                rgb, depth = _render_rgb_and_depth(renderer)
        finally:
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = skybox  # flags outlive update_scene
        return rgb.astype(np.float64), world_points(renderer.scene, depth)

    def _shadow_map(self, data: mujoco.MjData, light: AddedLight) -> ShadowMap:
        m = self.model
        key = (SHADOW_MAP_SIZE, SHADOW_MAP_SIZE)
        if key not in self._renderers:
            self._make_renderers(key)
        renderer = self._renderers[key]
        view = mujoco.MjvCamera()
        view.type = mujoco.mjtCamera.mjCAMERA_FREE
        view.lookat[:] = np.asarray(light.pos) - (0.0, 0.0, 1.0)
        view.distance, view.azimuth, view.elevation = 1.0, 0.0, -90.0
        fovy = float(m.vis.global_.fovy)
        try:
            m.vis.global_.fovy = light.shadow_fovy
            _update_scene(renderer, data, view, self.option)
            _, depth = _render_rgb_and_depth(renderer)
        finally:
            m.vis.global_.fovy = fovy
        return ShadowMap(_GLView.of(renderer.scene, depth.shape), depth)

    def close(self) -> None:
        for renderer in self._renderers.values():
            # mujoco's Renderer.close frees its MjrContext on whatever GL context is current, deleting that
            # context's textures and framebuffers by id: closing one renderer while another's context is
            # current (a worker evicting a scene, a film camera closed mid-run) left the other drawing garbage.
            # Its own context made current first, the deletes land on the context about to be destroyed.
            context = getattr(renderer, "_gl_context", None)
            if context is not None:
                context.make_current()
            renderer.close()
        self._renderers.clear()


#: Mirror-like surfaces: MuJoCo draws a reflection on a plane or a box whose material has reflectance.
_MIRROR_TYPES = (int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_BOX))

#: Added to each bounding radius when testing it against the view (metres): float slack, nothing more.
CULL_MARGIN = 1e-3


def _update_scene(renderer: mujoco.Renderer, data: mujoco.MjData, camera, option: mujoco.MjvOption) -> int:
    """`renderer.update_scene`, then the geoms wholly outside the view left out; returns how many were.

    llvmpipe's cost follows the vertices drawn, and a geom outside the view costs its vertices while
    adding no pixel. Leaving it out changes no pixel unless something draws the scene from elsewhere: a
    visible mirror (its reflection shows what lies behind the camera) or a light casting shadows (its
    shadow map sees what the camera does not). Then nothing is left out.
    """
    renderer.update_scene(data, camera=camera, scene_option=option)
    return cull_outside_view(renderer.scene, (renderer.height, renderer.width))


def cull_outside_view(scene: mujoco.MjvScene, shape: tuple[int, int]) -> int:
    """Turn the model geoms of `scene` whose bounding sphere lies wholly outside its view into mjGEOM_NONE.

    Exact (the image is bit for bit the one drawn with every geom) wherever it acts; it does nothing when
    a visible geom is a mirror or a light casts shadows. Returns the number of geoms left out.
    """
    flags = scene.flags
    if flags[mujoco.mjtRndFlag.mjRND_SHADOW] and any(scene.lights[i].castshadow for i in range(scene.nlight)):
        return 0
    geoms = [scene.geoms[i] for i in range(scene.ngeom)]
    view = _GLView.of(scene, shape)
    radius = np.array([g.modelrbound for g in geoms], dtype=np.float64)
    rel = np.array([g.pos for g in geoms], dtype=np.float64).reshape(-1, 3) - view.pos
    depth, across, up = rel @ view.forward, rel @ view.right, rel @ view.up
    slack = radius + CULL_MARGIN
    outside = depth < float(scene.camera[0].frustum_near) - slack
    # The four side planes of the view pyramid, each as (slope of its edge, the coordinate it bounds, side).
    for slope, coordinate, side in (
        (view.centre + view.half_width, across, 1.0),
        (view.centre - view.half_width, across, -1.0),
        (view.half_height, up, 1.0),
        (-view.half_height, up, -1.0),
    ):
        outside |= side * (coordinate - slope * depth) / np.hypot(1.0, slope) > slack
    outside &= radius > 0  # decor geoms and planes have no bounding sphere: always drawn
    mirrors = flags[mujoco.mjtRndFlag.mjRND_REFLECTION] and any(
        g.reflectance > 0 and g.type in _MIRROR_TYPES for g, out in zip(geoms, outside, strict=True) if not out
    )
    if mirrors or not outside.any():
        return 0
    for index in np.flatnonzero(outside):
        geoms[index].type = mujoco.mjtGeom.mjGEOM_NONE
    return int(outside.sum())


@contextmanager
def simplified_meshes(model: mujoco.MjModel, cell: float) -> Iterator[None]:
    """Within the block, the model's meshes simplified by vertex clustering on a grid of pitch `cell` (m).

    The vertices of a mesh that fall in one grid cell become one, at their mean; a face left with fewer
    than three distinct corners is dropped. Each kept face keeps its corners' normals and texture
    coordinates, so shading and textures stay as they were. Only the face count of each mesh changes
    size, so the model's arrays hold the result in place and are restored after the block. `cell` 0
    changes nothing.
    """
    if cell <= 0 or model.nmesh == 0:
        yield
        return
    names = ("mesh_vert", "mesh_face", "mesh_facenormal", "mesh_facetexcoord", "mesh_facenum")
    saved = {name: getattr(model, name).copy() for name in names}
    try:
        for mesh in range(model.nmesh):
            _cluster_mesh(model, mesh, cell)
        yield
    finally:
        for name, values in saved.items():
            getattr(model, name)[:] = values


def _cluster_mesh(model: mujoco.MjModel, mesh: int, cell: float) -> None:
    first_vert, nvert = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    first_face, nface = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
    verts = model.mesh_vert[first_vert : first_vert + nvert].astype(np.float64)
    cells = np.floor(verts / cell).astype(np.int64)
    _, keeper, which = np.unique(cells, axis=0, return_index=True, return_inverse=True)
    which = which.ravel()
    sums = np.zeros((len(keeper), 3))
    np.add.at(sums, which, verts)
    verts[keeper] = sums / np.bincount(which)[:, None]
    faces = keeper[which][model.mesh_face[first_face : first_face + nface]]
    kept = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    count = int(kept.sum())
    model.mesh_vert[first_vert : first_vert + nvert] = verts
    model.mesh_face[first_face : first_face + count] = faces[kept]
    for corners in (model.mesh_facenormal, model.mesh_facetexcoord):
        if len(corners):
            corners[first_face : first_face + count] = corners[first_face : first_face + nface][kept]
    model.mesh_facenum[mesh] = count


@contextmanager
def _ambient_only(model: mujoco.MjModel) -> Iterator[None]:
    """The model lit by a white ambient light of 1 alone, so that a pixel's colour is its albedo."""
    head = model.vis.headlight
    saved = (model.light_active.copy(), model.mat_emission.copy(), int(head.active))
    colours = (head.ambient.copy(), head.diffuse.copy(), head.specular.copy())
    model.light_active[:] = 0
    model.mat_emission[:] = 0
    head.active, head.ambient[:], head.diffuse[:], head.specular[:] = 1, 1.0, 0.0, 0.0
    try:
        yield
    finally:
        model.light_active[:], model.mat_emission[:], head.active = saved
        head.ambient[:], head.diffuse[:], head.specular[:] = colours


def _render_rgb_and_depth(renderer: mujoco.Renderer) -> tuple[np.ndarray, np.ndarray]:
    """One pass of the renderer's current scene: the upright colour image and metric depth along the view axis.

    `mujoco.Renderer.render` reads either buffer, so both from it would cost a second pass of the scene.
    """
    context = getattr(renderer, "_gl_context", None)
    if context is not None:
        context.make_current()
    rect, mjr = renderer._rect, renderer._mjr_context
    rgb = np.empty((rect.height, rect.width, 3), dtype=np.uint8)
    buffer = np.empty((rect.height, rect.width), dtype=np.float32)
    mujoco.mjr_render(rect, renderer.scene, mjr)
    mujoco.mjr_readPixels(rgb, buffer, rect, mjr)
    glcam = renderer.scene.camera[0]
    near, far = float(glcam.frustum_near), float(glcam.frustum_far)
    # MuJoCo draws with a reversed depth range (near -> 1, far -> 0): invert its perspective mapping.
    depth = near * far / (near + buffer.astype(np.float64) * (far - near))
    return np.flipud(rgb), np.flipud(depth)


@dataclass(frozen=True)
class _GLView:
    """A rendered view's pinhole: position, axes and the near plane's extent per unit of depth."""

    pos: np.ndarray
    right: np.ndarray
    up: np.ndarray
    forward: np.ndarray
    half_width: float
    half_height: float
    centre: float
    shape: tuple[int, int]

    @classmethod
    def of(cls, scene: mujoco.MjvScene, shape: tuple[int, int]) -> _GLView:
        # A scene holds the two eyes of a stereo pair; a mono image is drawn from their midpoint.
        glcam, other = scene.camera[0], scene.camera[1]
        pos = (np.array(glcam.pos, dtype=np.float64) + np.array(other.pos, dtype=np.float64)) / 2
        forward, up = np.array(glcam.forward, dtype=np.float64), np.array(glcam.up, dtype=np.float64)
        near = float(glcam.frustum_near)
        half_height = (glcam.frustum_top - glcam.frustum_bottom) / 2 / near
        height, width = shape
        half_width = glcam.frustum_width / near if glcam.frustum_width else half_height * width / height
        return cls(
            pos=pos,
            right=np.cross(forward, up),
            up=up,
            forward=forward,
            half_width=float(half_width),
            half_height=float(half_height),
            centre=float(glcam.frustum_center) / near,
            shape=shape,
        )


def world_points(scene: mujoco.MjvScene, depth: np.ndarray) -> np.ndarray:
    """World points (H, W, 3) seen by each pixel of an upright image of `scene`, from metric depth along its axis."""
    view = _GLView.of(scene, depth.shape)
    height, width = depth.shape
    u = (2 * (np.arange(width) + 0.5) / width - 1) * view.half_width + view.centre
    v = (1 - 2 * (np.arange(height) + 0.5) / height) * view.half_height
    rays = view.forward + u[None, :, None] * view.right + v[:, None, None] * view.up
    return view.pos + depth[..., None] * rays


def surface_normals(points: np.ndarray) -> np.ndarray:
    """Unit normals (H, W, 3) of the surface seen in each pixel, facing the camera.

    From the differences to neighbouring pixels' points, taking on each axis the
    neighbour nearer in space, so a pixel at an object's edge takes its normal
    from its own surface, not across the gap to what lies behind.
    """

    def nearer_difference(axis: int) -> np.ndarray:
        step = np.diff(points, axis=axis)
        missing = np.full_like(np.take(step, [0], axis=axis), np.inf)  # no neighbour beyond the border
        forward = np.concatenate([step, missing], axis=axis)
        backward = np.concatenate([missing, step], axis=axis)
        use_forward = np.linalg.norm(forward, axis=-1) <= np.linalg.norm(backward, axis=-1)
        return np.where(use_forward[..., None], forward, backward)

    down, across = nearer_difference(0), nearer_difference(1)
    normals = np.cross(down, across)  # rows run down the image, columns to the right: this faces the camera
    length = np.linalg.norm(normals, axis=-1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


@dataclass(frozen=True)
class ShadowMap:
    """Depth seen from an added light; a point farther than that depth is in shadow."""

    view: _GLView
    depth: np.ndarray
    bias: float = 0.01

    def lit(self, points: np.ndarray) -> np.ndarray:
        """1 where the light reaches a world point, 0 where something nearer the light hides it."""
        v = self.view
        rel = points - v.pos
        z = rel @ v.forward
        safe = np.where(z > 1e-6, z, 1.0)
        u = ((rel @ v.right) / safe - v.centre) / v.half_width
        w = (rel @ v.up) / safe / v.half_height
        height, width = v.shape
        col = np.floor((u + 1) / 2 * width).astype(np.int64)
        row = np.floor((1 - w) / 2 * height).astype(np.int64)
        inside = (z > 1e-6) & (col >= 0) & (col < width) & (row >= 0) & (row < height)
        seen = self.depth[np.clip(row, 0, height - 1), np.clip(col, 0, width - 1)]
        return np.where(inside & (z > seen + self.bias * (1 + z)), 0.0, 1.0)


def project(model: mujoco.MjModel, data: mujoco.MjData, camera: Camera, points: np.ndarray) -> np.ndarray:
    """Pixel (row, col) of world points in an upright image of `camera`; for tests and overlays."""
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera.mujoco_name)
    pos, rot = data.cam_xpos[cam], data.cam_xmat[cam].reshape(3, 3)
    local = (np.atleast_2d(points) - pos) @ rot  # camera frame: x right, y up, -z forward
    focal = 0.5 * camera.height / np.tan(np.radians(model.cam_fovy[cam]) / 2)
    col = camera.width / 2 + focal * local[:, 0] / -local[:, 2]
    row = camera.height / 2 - focal * local[:, 1] / -local[:, 2]
    return np.stack([row, col], axis=1)


_GL_QUERY = """
import json, mujoco
context = mujoco.GLContext(8, 8)
context.make_current()
from OpenGL import GL
print(json.dumps({k: GL.glGetString(v).decode() for k, v in
                  (("vendor", GL.GL_VENDOR), ("renderer", GL.GL_RENDERER), ("version", GL.GL_VERSION))}))
context.free()
"""


@functools.cache
def gl_strings() -> dict[str, str] | None:
    """The OpenGL vendor, renderer and version MuJoCo renders with here, or None where no context opens.

    Images depend on them bit for bit (another Mesa version, or a GPU driver, antialiases and rounds
    differently), so a run records them and `evabench verify` names any that changed. Asked in a child
    process, so a driver that fails to start cannot take the caller down or disturb its context.
    """
    try:
        out = subprocess.run([sys.executable, "-c", _GL_QUERY], capture_output=True, text=True, timeout=60)
        return json.loads(out.stdout.strip().splitlines()[-1]) if out.returncode == 0 else None
    except (OSError, subprocess.TimeoutExpired, ValueError, IndexError):
        return None
