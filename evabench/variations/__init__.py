"""The three physical variations: object rotation, a Gaussian-falloff light, a table patch.

Each variation has named parameters with units, a map between the normalized
box [-1, 1]^d and physical values (`ParamSpace`), optional additions to the
scene XML made once when a scene is built, and `apply`, which changes the
compiled model and data of a scene for one episode.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

from evabench.variations.space import ParamSpace

if TYPE_CHECKING:
    import xml.etree.ElementTree as ET

    import mujoco
    import numpy as np

#: Parameter names and units of each variation, in the order of their vectors.
PARAMETERS: dict[str, tuple[tuple[str, str], ...]] = {
    "rotation": (("yaw", "deg"), ("pitch", "deg"), ("roll", "deg")),
    "illumination": (("x", "m"), ("y", "m"), ("sigma", "m"), ("intensity", "1")),
    "patch": (("x", "m"), ("y", "m")),
}

KINDS: tuple[str, ...] = tuple(PARAMETERS)


class SceneAccess(Protocol):
    """What of a scene a variation may touch (evabench.sim.scene.LiberoScene is one): its compiled model and data,
    the table top it places things on, the task (its target object), robosuite's environment (object joints),
    and the two ways to advance it."""

    model: mujoco.MjModel
    data: mujoco.MjData
    table: Any
    """The table top (scene.TableTop): `to_world(x, y, z)`, `half_extent`."""
    task: Any
    """The task (suites.TaskInfo): suite, index, instruction, target_object."""
    env: Any

    def forward(self) -> None: ...
    def settle(self, steps: int) -> None: ...


class Variation(Protocol):
    kind: str
    space: ParamSpace
    adds_xml: bool
    """Whether `extend_xml` adds to the scene XML (then the scene compiles it again, once, when built)."""
    adds_light: bool
    """Whether the variation has a `light()` for the renderer to draw (the illumination's spotlight)."""

    def extend_xml(self, root: ET.Element, scene: SceneAccess) -> None:
        """Add what the variation needs to the scene XML (called once per scene)."""

    def bind(self, scene: SceneAccess) -> None:
        """Look up ids in the compiled model (called once after the XML is compiled)."""

    def clear(self, scene: SceneAccess) -> None:
        """Make the variation have no effect (clean episodes)."""

    def apply(self, scene: SceneAccess, values: np.ndarray) -> dict[str, Any]:
        """Apply physical parameter values to the scene; returns what to record."""


def make_variation(settings: Any) -> Variation:
    """The runtime variation for a spec's variation settings."""
    from evabench.variations.illumination import Illumination
    from evabench.variations.patch import Patch
    from evabench.variations.rotation import Rotation

    classes = {"rotation": Rotation, "illumination": Illumination, "patch": Patch}
    return classes[settings.kind](settings)


__all__ = ["KINDS", "PARAMETERS", "ParamSpace", "SceneAccess", "Variation", "make_variation"]
