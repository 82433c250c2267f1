"""A spotlight above the table whose brightness on the table falls off as a Gaussian.

Parameters (x, y, sigma, intensity): centre in table-top metres, spread in
metres, and a dimensionless intensity (1 = at its centre the light adds the
surface's own albedo once over). The light hangs `height` above the table and
points straight down.

Falloff. A point whose direction from the light makes an angle theta with the
light's axis receives exp(-tan(theta)^2 h^2 / (2 sigma^2)): on the table,
tan(theta) = r / h for a point r from the centre, so the table receives exactly
intensity * exp(-r^2 / (2 sigma^2)). A surface that is not horizontal receives
that times (n . l) / (up . l), its Lambert factor relative to a horizontal
surface at the same point (l the unit vector towards the light), so the sides of
objects facing away from the light stay dark. No specular highlight.

The light is computed per pixel and added to the image (see evabench.sim.render):
MuJoCo lights per vertex, which snaps a spot to the vertices of a surface's
render grid (25 cm apart on LIBERO-Object's floor), and clamps a surface's summed
light before the texture, which LIBERO's own lights already reach. It never
darkens. With `shadows`, what stands between the light and a point hides it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from evabench.variations.space import ParamSpace


@dataclass(frozen=True)
class Spotlight:
    """The light of one episode, in world coordinates."""

    pos: np.ndarray
    sigma: float
    height: float
    intensity: float
    shadows: bool

    @property
    def shadow_fovy(self) -> float:
        """The shadow map reaches 4 sigma from the centre on the table (the light there is 0.03% of its peak)."""
        return min(160.0, 2 * math.degrees(math.atan(4 * self.sigma / self.height)))

    def gain(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        towards = self.pos - points
        distance = np.linalg.norm(towards, axis=-1)
        unit = towards / np.maximum(distance, 1e-9)[..., None]
        up = unit[..., 2]  # cos(theta): the light points straight down
        above = up > 1e-3
        safe = np.where(above, up, 1.0)
        tan2 = (1 - safe**2) / safe**2
        falloff = np.exp(-tan2 * (self.height / self.sigma) ** 2 / 2)
        facing = np.maximum(np.einsum("...i,...i->...", normals, unit), 0.0) / safe
        return np.where(above, self.intensity * falloff * facing, 0.0)


class Illumination:
    kind = "illumination"
    adds_xml = False
    adds_light = True

    def __init__(self, settings: Any):
        self.settings = settings
        self.space = ParamSpace.from_bounds(settings.params)
        self.current: Spotlight | None = None

    def extend_xml(self, root: Any, scene: Any) -> None:
        """Nothing to add: the light is drawn by evabench's renderer, not by MuJoCo."""

    def bind(self, scene: Any) -> None:
        """Nothing to look up in the compiled model."""

    def clear(self, scene: Any) -> None:
        self.current = None

    def light(self) -> Spotlight | None:
        """The light of the episode under way, or None when it has none."""
        return self.current

    def apply(self, scene: Any, values: np.ndarray) -> dict[str, Any]:
        x, y, sigma, intensity = (float(v) for v in values)
        h = self.settings.height
        pos = np.asarray(scene.table.to_world(x, y, h), dtype=np.float64)
        self.current = Spotlight(pos=pos, sigma=sigma, height=h, intensity=intensity, shadows=self.settings.shadows)
        return {"light_pos": [float(v) for v in pos], "falloff": "gaussian"}
