"""Rotate the object the task manipulates, then let it settle.

Parameters (yaw, pitch, roll) in degrees: Tait-Bryan angles in Z-Y-X order,
R = Rz(yaw) Ry(pitch) Rx(roll), applied in the world frame about the object's
centre of mass. The object is then moved vertically so that its lowest point
sits `clearance` above where its lowest point was (it drops back onto what it
rested on), its velocity is zeroed, and the scene runs `settle_steps` steps
with the arm holding still so it comes to rest. Both the rotated pose and the
settled pose are returned for the record.
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from evabench.errors import UserError
from evabench.variations.space import ParamSpace


class RotationNotApplicable(UserError):
    """The task has no movable object to rotate (e.g. 'open the drawer')."""


def euler_zyx_quat(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of Rz(yaw) Ry(pitch) Rx(roll)."""
    q = np.zeros(4)
    angles = np.radians([yaw_deg, pitch_deg, roll_deg])
    mujoco.mju_euler2Quat(q, angles, "zyx")
    return q


def lowest_point(model: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray) -> float:
    """Lowest world z over the given geoms (exact for meshes and boxes, conservative otherwise)."""
    lowest = math.inf
    for g in geoms:
        pos, rot = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3)
        kind = model.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_MESH:
            mesh = model.geom_dataid[g]
            start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            verts = model.mesh_vert[start : start + count]
            z = pos[2] + verts @ rot[2]
            lowest = min(lowest, float(z.min()))
        elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            lowest = min(lowest, float(pos[2] - model.geom_size[g][0]))
        else:
            centre, half = model.geom_aabb[g][:3], model.geom_aabb[g][3:]
            extent = float(np.abs(rot[2]) @ half)
            lowest = min(lowest, float(pos[2] + rot[2] @ centre - extent))
    return lowest


class Rotation:
    kind = "rotation"
    adds_xml = False
    adds_light = False

    def __init__(self, settings: Any):
        self.settings = settings
        self.space = ParamSpace.from_bounds(settings.params)
        self.object: str | None = None
        self.body = -1
        self.qpos_adr = -1
        self.dof_adr = -1
        self.geoms = np.zeros(0, dtype=int)

    def extend_xml(self, root: Any, scene: Any) -> None:
        pass

    def bind(self, scene: Any) -> None:
        name = scene.task.target_object if self.settings.object == "auto" else self.settings.object
        self.object = name
        if name is None:
            return
        m = scene.model
        joint_name = scene.env.objects_dict[name].joints[-1]
        joint = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint_name)
        if m.jnt_type[joint] != mujoco.mjtJoint.mjJNT_FREE:
            raise RotationNotApplicable(f"{name} has no free joint and cannot be rotated")
        self.body = int(m.jnt_bodyid[joint])
        self.qpos_adr = int(m.jnt_qposadr[joint])
        self.dof_adr = int(m.jnt_dofadr[joint])
        in_subtree = np.array([self._descends(m, int(b)) for b in m.geom_bodyid])
        collides = (m.geom_contype != 0) | (m.geom_conaffinity != 0)
        self.geoms = np.flatnonzero(in_subtree & collides)

    def _descends(self, m: mujoco.MjModel, body: int) -> bool:
        while body > 0:
            if body == self.body:
                return True
            body = int(m.body_parentid[body])
        return False

    def clear(self, scene: Any) -> None:
        pass

    def pose(self, scene: Any) -> dict[str, list[float]]:
        q = scene.data.qpos[self.qpos_adr : self.qpos_adr + 7]
        return {"pos": [float(v) for v in q[:3]], "quat_wxyz": [float(v) for v in q[3:]]}

    def apply(self, scene: Any, values: np.ndarray) -> dict[str, Any]:
        if self.object is None:
            raise RotationNotApplicable(
                f"{scene.task.suite} task {scene.task.index} ('{scene.task.instruction}') manipulates "
                "no movable object, so the rotation variation does not apply to it"
            )
        m, d = scene.model, scene.data
        before = self.pose(scene)
        floor = lowest_point(m, d, self.geoms)
        centre = d.subtree_com[self.body].copy()
        turn = euler_zyx_quat(*values)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, turn)
        rot = rot.reshape(3, 3)

        adr = self.qpos_adr
        pos, quat = d.qpos[adr : adr + 3].copy(), d.qpos[adr + 3 : adr + 7].copy()
        new_quat = np.zeros(4)
        mujoco.mju_mulQuat(new_quat, turn, quat)
        mujoco.mju_normalize4(new_quat)
        d.qpos[adr : adr + 3] = centre + rot @ (pos - centre)
        d.qpos[adr + 3 : adr + 7] = new_quat
        d.qvel[self.dof_adr : self.dof_adr + 6] = 0.0
        mujoco.mj_kinematics(m, d)
        d.qpos[adr + 2] += floor + self.settings.clearance - lowest_point(m, d, self.geoms)
        scene.forward()
        rotated = self.pose(scene)
        scene.settle(self.settings.settle_steps)
        return {
            "object": self.object,
            "pose_before": before,
            "pose_rotated": rotated,
            "pose_settled": self.pose(scene),
            "settle_steps": self.settings.settle_steps,
        }
