"""Camera images straight from the compiled MuJoCo model and data.

Images are rendered with `mujoco.Renderer` after the physics step, so an image
is a function of the sim state alone (robosuite's camera observables sample
mid-step and are skipped). Collision geoms (group 0) are hidden, as robosuite
does. Images come out upright: row 0 is the top of the picture.
Boxes are drawn finely subdivided so that the spotlight's falloff shows.

The added light is rendered in a pass of its own and added to the image of the
scene's own lighting, clipped at 255 as a camera saturates. MuJoCo's
fixed-function lighting clamps the summed light of a surface at 1 before the
texture; LIBERO's scenes are lit to that clamp almost everywhere, so a light
added to the same pass would change almost nothing. Light adds linearly, so the
two passes give the light's true contribution (geometry, falloff, occlusion,
its own shadows), limited only by the camera's range.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from evabench.errors import UserError

#: Boxes (the tables) are drawn as this many quads per edge of each face. MuJoCo
#: lights per vertex, so with its default of 4 a spotlight's falloff is lost
#: between vertices 25 cm apart; 32 resolves it at about 3 cm.
BOX_SUBDIVISIONS = 32

#: Camera names a policy may ask for, with the robosuite names they stand for.
CAMERA_ALIASES = {"agentview": "agentview", "wrist": "robot0_eye_in_hand"}


@dataclass(frozen=True)
class Camera:
    """A camera a policy observes: which one, and the image size."""

    name: str
    height: int = 128
    width: int = 128

    @property
    def mujoco_name(self) -> str:
        return CAMERA_ALIASES.get(self.name, self.name)


class SceneRenderer:
    """Renders a fixed set of cameras; one GL context per distinct image size."""

    def __init__(
        self,
        model: mujoco.MjModel,
        cameras: Sequence[Camera],
        *,
        antialias: bool,
        additive_light: int | None = None,
    ):
        self.model = model
        self.additive_light = additive_light
        self.cameras = tuple(cameras)
        for cam in self.cameras:
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cam.mujoco_name) < 0:
                known = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
                raise UserError(f"unknown camera '{cam.name}' (known: {', '.join([*CAMERA_ALIASES, *known])})")
        model.vis.quality.offsamples = 4 if antialias else 0
        model.vis.quality.numquads = BOX_SUBDIVISIONS
        for cam in self.cameras:
            model.vis.global_.offheight = max(model.vis.global_.offheight, cam.height)
            model.vis.global_.offwidth = max(model.vis.global_.offwidth, cam.width)
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = 0
        self.option.geomgroup[1:3] = 1
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        for cam in self.cameras:
            size = (cam.height, cam.width)
            if size not in self._renderers:
                self._renderers[size] = mujoco.Renderer(model, height=cam.height, width=cam.width)

    def render(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        light = self.additive_light
        if light is None or not self.model.light_active[light]:
            return self._render_all(data)
        m = self.model
        active, headlight, emission = m.light_active.copy(), int(m.vis.headlight.active), m.mat_emission.copy()
        try:
            m.light_active[light] = 0
            base = self._render_all(data)
            m.light_active[:] = 0
            m.light_active[light] = 1
            m.vis.headlight.active = 0
            m.mat_emission[:] = 0
            added = self._render_all(data, skybox=False)
        finally:
            m.light_active[:] = active
            m.vis.headlight.active = headlight
            m.mat_emission[:] = emission
        return {name: np.minimum(base[name].astype(np.uint16) + added[name], 255).astype(np.uint8) for name in base}

    def _render_all(self, data: mujoco.MjData, *, skybox: bool = True) -> dict[str, np.ndarray]:
        images = {}
        for cam in self.cameras:
            renderer = self._renderers[(cam.height, cam.width)]
            renderer.update_scene(data, camera=cam.mujoco_name, scene_option=self.option)
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = skybox
            images[cam.name] = renderer.render().copy()
        return images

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


def project(model: mujoco.MjModel, data: mujoco.MjData, camera: Camera, points: np.ndarray) -> np.ndarray:
    """Pixel (row, col) of world points in an upright image of `camera`; for tests and overlays."""
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera.mujoco_name)
    pos, rot = data.cam_xpos[cam], data.cam_xmat[cam].reshape(3, 3)
    local = (np.atleast_2d(points) - pos) @ rot  # camera frame: x right, y up, -z forward
    focal = 0.5 * camera.height / np.tan(np.radians(model.cam_fovy[cam]) / 2)
    col = camera.width / 2 + focal * local[:, 0] / -local[:, 2]
    row = camera.height / 2 - focal * local[:, 1] / -local[:, 2]
    return np.stack([row, col], axis=1)
