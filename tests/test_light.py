"""The added light lands where the spec puts it, with the spread it names, on every suite's task surface.

Measured independently of evabench's renderer: the surface is painted a flat
grey (so the image difference is the light alone), a raw `mujoco.Renderer`
gives depth and geom ids, and this file's own pinhole camera (from the model's
`cam_*` fields) back-projects each pixel onto the world. The brightest lit
region's centre must lie within 2 cm of the requested (x, y), and the radius at
which the light falls to half its peak must be sigma * sqrt(2 ln 2) within 15%.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from evabench.sim.render import Camera
from evabench.sim.scene import LiberoScene

SIZE = 256
SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
GRID = [(x, y) for x in (-0.15, 0.0, 0.15) for y in (-0.15, 0.0, 0.15)]
SIGMAS = (0.08, 0.15)
HALF_MAX = math.sqrt(2 * math.log(2))


def pixel_points(model, data, camera: str, depth: np.ndarray) -> np.ndarray:
    """World point seen by each pixel of an upright image, from depth along the camera axis."""
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    pos, rot = data.cam_xpos[cam], data.cam_xmat[cam].reshape(3, 3)
    height, width = depth.shape
    t = math.tan(math.radians(model.cam_fovy[cam]) / 2)
    rows, cols = np.mgrid[0:height, 0:width]
    up = (1 - 2 * (rows + 0.5) / height) * t
    right = (2 * (cols + 0.5) / width - 1) * t * width / height
    local = np.stack([right * depth, up * depth, -depth], axis=-1)  # camera frame: x right, y up, -z forward
    return pos + local @ rot.T


class SurfaceProbe:
    """A suite's task surface seen by the agentview camera, painted grey, with every pixel's table-top (x, y)."""

    def __init__(self, scene: LiberoScene):
        m, d = scene.model, scene.data
        scene.reset(0)
        with mujoco.Renderer(m, SIZE, SIZE) as raw:
            option = scene.renderer.option
            raw.enable_depth_rendering()
            raw.update_scene(d, camera="agentview", scene_option=option)
            depth = raw.render().copy()
            raw.disable_depth_rendering()
            raw.enable_segmentation_rendering()
            raw.update_scene(d, camera="agentview", scene_option=option)
            geoms = raw.render()[..., 0].copy()
        points = pixel_points(m, d, "agentview", depth)
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(b)) or "" for b in m.geom_bodyid]
        static = np.array(
            [
                m.body_weldid[m.geom_bodyid[g]] == 0 and not names[g].startswith(("robot", "mount"))
                for g in range(m.ngeom)
            ]
        )
        candidates = (
            (geoms >= 0) & static[np.maximum(geoms, 0)] & (np.abs(points[..., 2] - scene.table.origin[2]) < 0.03)
        )
        level = np.median(
            points[candidates, 2]
        )  # the visible surface (LIBERO-10's table is drawn below its collision box)
        self.surface = candidates & (np.abs(points[..., 2] - level) < 0.002)
        self.points = points
        self.xy = points[..., :2] - scene.table.origin[:2]
        for g in np.unique(geoms[self.surface]):
            m.geom_matid[g] = -1
            m.geom_rgba[g] = (0.5, 0.5, 0.5, 1.0)
        self.scene = scene
        self.clean = self.image(None)

    def image(self, params) -> np.ndarray:
        self.scene.reset(0, None if params is None else "illumination", params)
        return self.scene.observe().images["agentview"].astype(float).mean(axis=2)

    def visible(self, x: float, y: float, radius: float) -> float:
        """Share of the disk of `radius` around (x, y) that the camera sees as surface."""
        pixels = self.surface & (np.hypot(self.xy[..., 0] - x, self.xy[..., 1] - y) < radius)
        near = np.hypot(self.xy[..., 0] - x, self.xy[..., 1] - y) < radius
        return pixels.sum() / max(near.sum(), 1)

    def clear(self, x: float, y: float, sigma: float) -> bool:
        """Whether the camera sees most of the spot's centre: no object, fixture or robot stands in it."""
        return self.visible(x, y, sigma / 2) >= 0.8 and self.visible(x, y, sigma) >= 0.5

    def light(self, x: float, y: float, sigma: float, intensity: float) -> tuple[np.ndarray, float, float]:
        """The lit spot's centre (table-top m), its half-maximum radius (m), and its peak (levels).

        The centre is the mean position of the pixels lit at 90% of the peak or more; the radius is the
        median distance from that centre of the pixels lit at half the peak.
        """
        diff = np.where(self.surface, self.image([x, y, sigma, intensity]) - self.clean, 0.0)
        peak = diff.max()
        centre = self.xy[self.surface & (diff >= 0.9 * peak)].mean(axis=0)
        band = self.surface & (np.abs(diff - peak / 2) <= 0.05 * peak)
        radius = float(np.median(np.hypot(*(self.xy[band] - centre).T)))
        return centre, radius, float(peak)


@pytest.fixture(scope="module", params=SUITES)
def probe(request, smoke_spec):
    with LiberoScene(
        request.param, 0, variations=[smoke_spec.variations["illumination"]], cameras=[Camera("agentview", SIZE, SIZE)]
    ) as scene:
        yield SurfaceProbe(scene)


@pytest.mark.slow
def test_the_light_lands_on_its_xy_with_its_sigma(probe):
    measured = []
    for sigma in SIGMAS:
        for x, y in GRID:
            if not probe.clear(x, y, sigma):
                continue
            centre, radius, _ = probe.light(x, y, sigma, 0.6)
            measured.append((x, y, sigma, float(np.hypot(*(centre - (x, y)))), radius / (sigma * HALF_MAX)))
    assert len(measured) >= 4, measured
    for x, y, sigma, error, ratio in measured:
        assert error <= 0.02, f"light asked at ({x}, {y}) sigma {sigma}: brightest region {error * 100:.1f} cm away"
        assert abs(ratio - 1) <= 0.15, f"light at ({x}, {y}) sigma {sigma}: half-max radius {ratio:.2f} x expected"


@pytest.mark.slow
def test_the_light_follows_its_position_continuously(probe):
    """A 6 cm move of the light moves the spot by as much (no snapping to a render grid)."""
    moves = [(x, y, dx, dy) for x, y in GRID for dx, dy in ((0.06, 0), (-0.06, 0), (0, 0.06), (0, -0.06))]
    x, y, dx, dy = next(m for m in moves if probe.clear(m[0], m[1], 0.1) and probe.clear(m[0] + m[2], m[1] + m[3], 0.1))
    first, _, _ = probe.light(x, y, 0.1, 0.6)
    moved, _, _ = probe.light(x + dx, y + dy, 0.1, 0.6)
    assert np.hypot(*(moved - first - (dx, dy))) <= 0.015, (moved - first, (dx, dy))


@pytest.mark.slow
def test_brightness_rises_with_intensity(probe):
    x, y = next((x, y) for x, y in GRID if probe.clear(x, y, 0.1))
    peaks = [probe.light(x, y, 0.1, intensity)[2] for intensity in (0.2, 0.5, 0.8)]
    assert peaks[0] < peaks[1] < peaks[2], peaks
    # the grey surface's albedo is 127.5 levels: the peak adds intensity x albedo
    assert peaks[2] == pytest.approx(0.8 * 127.5, abs=3)


@pytest.mark.slow
def test_shadows_fall_where_rays_to_the_light_are_blocked(smoke_spec):
    """With shadows, a surface point is dark exactly when a ray from it to the light meets a geom.

    The rays are cast by MuJoCo's own `mj_ray` against the drawn geoms, not through evabench's shadow map.
    """
    settings = dataclasses.replace(smoke_spec.variations["illumination"], shadows=True)
    cameras = [Camera("agentview", SIZE, SIZE)]
    with LiberoScene("libero_object", 0, variations=[settings], cameras=cameras) as scene:
        probe = SurfaceProbe(scene)
        illumination = scene.variations["illumination"]
        m, d = scene.model, scene.data
        target = scene.env.obj_body_id[scene.task.target_object] if scene.task.target_object else None
        x, y = (d.xpos[target][:2] - scene.table.origin[:2]) if target is not None else (0.0, 0.0)
        params = [float(x) + 0.1, float(y), 0.15, 0.8]  # beside the object: its shadow falls on the floor
        shadowed = probe.image(params) - probe.clean
        illumination.settings = dataclasses.replace(settings, shadows=False)
        unshadowed = probe.image(params) - probe.clean
        illumination.settings = settings
        scene.reset(0, "illumination", params)
        light = illumination.light().pos

    lit = probe.surface & (unshadowed > 20)
    groups = np.zeros(6, dtype=np.uint8)
    groups[1:3] = 1  # the drawn geoms, as the cameras show them
    blocked = np.zeros_like(lit)
    for r, c in zip(*np.nonzero(lit), strict=True):
        start = probe.points[r, c] + (0.0, 0.0, 0.002)
        towards = light - start
        reach = np.linalg.norm(towards)
        hit = mujoco.mj_ray(m, d, start, towards / reach, groups, 1, -1, np.zeros(1, np.int32))
        blocked[r, c] = 0 <= hit < reach
    assert blocked.sum() >= 50, "the object should shadow some of the lit floor"
    dark = shadowed < 0.3 * unshadowed
    assert (dark & blocked).sum() >= 0.9 * blocked.sum(), "points whose ray to the light is blocked should be dark"
    open_ = lit & ~blocked
    same = np.abs(shadowed - unshadowed) <= 2
    assert (same & open_).sum() >= 0.97 * open_.sum(), "points that see the light should be lit as without shadows"
    assert (shadowed <= unshadowed + 1).all(), "a shadow only ever removes light"
