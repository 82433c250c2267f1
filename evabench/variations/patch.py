"""A natural image lying flat on the table top, visual only.

Parameter (x, y): the patch centre in table-top metres. The patch is a thin box
with the image as its texture, added to the scene once; it has no collision
(contype = conaffinity = 0), so it changes what cameras see and nothing else.
In clean episodes its geom group is one that no camera draws.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import Any

import numpy as np

from evabench.variations.space import ParamSpace

GEOM_NAME = "evabench_patch"
TEXTURE_NAME = "evabench_patch_texture"
MATERIAL_NAME = "evabench_patch_material"
VISIBLE_GROUP = 1
HIDDEN_GROUP = 5
HALF_THICKNESS = 0.0005
#: Gap between the table top and the patch's underside, against z-fighting.
LIFT = 0.0005


class Patch:
    kind = "patch"
    adds_xml = True
    adds_light = False

    def __init__(self, settings: Any):
        self.settings = settings
        self.space = ParamSpace.from_bounds(settings.params)
        self.geom_id = -1

    def extend_xml(self, root: ET.Element, scene: Any) -> None:
        asset = root.find("asset")
        ET.SubElement(asset, "texture", name=TEXTURE_NAME, type="2d", file=str(self.settings.image))
        ET.SubElement(
            asset,
            "material",
            name=MATERIAL_NAME,
            texture=TEXTURE_NAME,
            texrepeat="1 1",
            texuniform="false",
            specular="0.1",
            shininess="0.1",
            reflectance="0",
        )
        half = self.settings.size / 2.0
        ET.SubElement(
            root.find("worldbody"),
            "geom",
            name=GEOM_NAME,
            type="box",
            size=f"{half} {half} {HALF_THICKNESS}",
            pos="0 0 -5",
            material=MATERIAL_NAME,
            contype="0",
            conaffinity="0",
            group=str(HIDDEN_GROUP),
        )

    def bind(self, scene: Any) -> None:
        import mujoco

        self.geom_id = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_GEOM, GEOM_NAME)

    def clear(self, scene: Any) -> None:
        scene.model.geom_group[self.geom_id] = HIDDEN_GROUP

    def apply(self, scene: Any, values: np.ndarray) -> dict[str, Any]:
        x, y = (float(v) for v in values)
        m, g = scene.model, self.geom_id
        m.geom_pos[g] = scene.table.to_world(x, y, HALF_THICKNESS + LIFT)
        m.geom_group[g] = VISIBLE_GROUP
        scene.forward()
        return {"patch_pos": [float(v) for v in m.geom_pos[g]], "image_sha256": self.settings.sha256}
