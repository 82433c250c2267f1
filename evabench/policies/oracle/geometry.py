"""What the oracle knows of the robot and the objects, and how it reads an observation: the Panda hand's
dimensions, the arm's kinematics and reach, rotations, and `View`, one privileged observation parsed into the
objects' collision boxes, the goal regions and the joints."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from evabench.sim.scene import Observation

OPEN_WIDTH = 0.078
"""Finger separation (qpos[0] - qpos[1]) of the Panda gripper fully open."""
WIDTH_OPEN = 0.072
"""Above this the gripper counts as open."""
WIDTH_EMPTY = 0.001
"""Below this the fingers have surely closed on nothing. (A pinched bowl wall leaves 3-5 mm, about what
closing on nothing leaves, so a failed grasp is found by lifting: the object stays behind.)"""
MAX_PINCH = 0.066
"""Widest object span the open fingers are sent around."""
FINGER_TIP = 0.011
"""How far the finger tips reach below the end-effector site."""
HAND_HALF = (0.104, 0.032)
"""Half extents of the Panda hand's collision box: along the fingers' closing axis, across it."""
HAND_BOTTOM = 0.026
"""Its underside, above the end-effector site."""
NEAR = 0.02
"""An object this close to the end-effector (to its box) is between the fingers."""
RIM_INSET = 0.007
"""How far inside its box a wide object's rim lies (a LIBERO bowl's wall is 7 mm inside its box)."""
RIM_DEPTH = 0.014
"""How far below the rim the fingers pinch it."""


#: Where the collision box of an object sits in its own frame (the observation
#: gives the box's half extents about the body origin's axes, not its centre;
#: bowls, mugs and bottles have their origin at the bottom). Measured from the
#: LIBERO models; unknown objects are taken as centred.
BOX_CENTRES: dict[str, tuple[float, float, float]] = {
    "akita_black_bowl": (0.0, 0.0, 0.027),
    "glazed_rim_porcelain_ramekin": (0.0, 0.0, 0.022),
    "plate": (0.001, 0.0, 0.007),
    "wooden_cabinet": (0.004, 0.001, 0.114),
    "white_cabinet": (0.004, -0.072, 0.114),
    "flat_stove": (0.096, 0.0, 0.015),
    "basket": (0.001, 0.0, 0.075),
    "wine_bottle": (0.001, 0.0, 0.080),
    "wine_rack": (0.0, 0.003, 0.163),
    "chefmate_8_frypan": (0.081, -0.001, 0.030),
    "moka_pot": (0.0, 0.017, 0.010),
    "porcelain_mug": (-0.002, -0.001, 0.055),
    "red_coffee_mug": (0.001, -0.001, 0.064),
    "white_yellow_mug": (-0.001, 0.0, 0.052),
    "black_book": (0.0, -0.012, 0.069),
    "desk_caddy": (0.0, 0.0, 0.085),
    "microwave": (-0.033, -0.118, 0.094),
    "alphabet_soup": (0.0, 0.0, -0.004),
    "tomato_sauce": (0.0, 0.0, -0.003),
    "milk": (0.0, -0.004, 0.0),
    "orange_juice": (0.0, -0.004, 0.0),
}


def category(name: str) -> str:
    """'akita_black_bowl_1' -> 'akita_black_bowl'."""
    return re.sub(r"_\d+$", "", name)


def quat_wxyz_to_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=np.float64) / max(float(np.linalg.norm(q)), 1e-12)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_vector(rot: np.ndarray) -> np.ndarray:
    """Axis-angle vector (axis * angle, angle in [0, pi]) of a rotation matrix."""
    trace = float(np.trace(rot))
    # Quaternion by the largest-component method, then the vector part's angle.
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        w = 0.25 * s
        v = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]]) / s
    else:
        i = int(np.argmax(np.diag(rot)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + rot[i, i] - rot[j, j] - rot[k, k], 1e-12))
        v = np.zeros(3)
        v[i] = 0.25 * s
        v[j] = (rot[j, i] + rot[i, j]) / s
        v[k] = (rot[k, i] + rot[i, k]) / s
        w = (rot[k, j] - rot[j, k]) / s
    if w < 0:
        w, v = -w, -v
    norm = float(np.linalg.norm(v))
    if norm < 1e-12:
        return np.zeros(3)
    return v / norm * 2.0 * math.atan2(norm, w)


#: The Franka Panda's kinematics (modified Denavit-Hartenberg: a, d, alpha per joint), then the flange.
PANDA_DH: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
)
PANDA_FLANGE = 0.107
GRIPPER_LENGTH = 0.1034
"""From the flange to the end-effector site of robosuite's Panda gripper."""
SHOULDER_HEIGHT = 0.333
REACH = (0.38, 0.72)
"""Comfortable distance (m) from the shoulder to the flange of a top-down hand: nearer, the elbow folds to
its stop; farther, the arm is nearly straight."""
REACH_MAX = 0.75
"""Farthest the hand is planned to go (the LIBERO Panda stalls with its arm straight at about 0.78)."""


def panda_flange(joints: np.ndarray) -> np.ndarray:
    """Pose (4x4) of the Panda's flange in its base frame, from the joint angles."""
    pose = np.eye(4)
    for (a, d, alpha), theta in zip(PANDA_DH, joints, strict=True):
        ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
        pose = pose @ np.array(
            [[ct, -st, 0.0, a], [st * ca, ct * ca, -sa, -d * sa], [st * sa, ct * sa, ca, d * ca], [0.0, 0.0, 0.0, 1.0]]
        )
    flange = np.eye(4)
    flange[2, 3] = PANDA_FLANGE
    return pose @ flange


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of `angle` (rad) about the unit vector `axis`."""
    x, y, z = np.asarray(axis, dtype=np.float64) / float(np.linalg.norm(axis))
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def top_down(yaw: float) -> np.ndarray:
    """Hand orientation pointing straight down with the fingers closing along (cos yaw, sin yaw, 0)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def wrap_half_turn(angle: float) -> float:
    """An angle difference for a two-fingered grasp (symmetric under a half turn), in [-pi/2, pi/2)."""
    return (angle + math.pi / 2) % math.pi - math.pi / 2


@dataclass
class Box:
    """An object's collision box in the world."""

    pos: np.ndarray
    """Body origin (what LIBERO's predicates test)."""
    rot: np.ndarray
    centre: np.ndarray
    half: np.ndarray

    @property
    def world_half(self) -> np.ndarray:
        return np.abs(self.rot) @ self.half

    @property
    def top(self) -> float:
        return float(self.centre[2] + self.world_half[2])

    @property
    def bottom(self) -> float:
        return float(self.centre[2] - self.world_half[2])

    def span(self, direction: np.ndarray) -> float:
        """Width of the box along a world direction (unit vector)."""
        return float(2.0 * np.sum(self.half * np.abs(self.rot.T @ direction)))

    def distance(self, point: np.ndarray) -> float:
        local = self.rot.T @ (np.asarray(point) - self.centre)
        return float(np.linalg.norm(np.maximum(np.abs(local) - self.half, 0.0)))

    def covers_xy(self, xy: np.ndarray, margin: float = 0.0) -> bool:
        half = self.world_half[:2] + margin
        return bool(np.all(np.abs(np.asarray(xy) - self.centre[:2]) <= half))


@dataclass
class Site:
    pos: np.ndarray
    rot: np.ndarray
    size: np.ndarray

    @property
    def extent(self) -> np.ndarray:
        """Half extents of the box LIBERO's `in` test uses (|R size|, axis-aligned)."""
        return np.abs(self.rot @ self.size)


class View:
    """One observation, parsed into what the oracle reasons about."""

    def __init__(self, obs: Observation):
        p = obs.proprio
        self.eef = np.asarray(p["eef_pos"], dtype=np.float64)
        x, y, z, w = np.asarray(p["grip_quat"], dtype=np.float64)
        self.rot = quat_wxyz_to_mat(np.array([w, x, y, z]))
        self.yaw = math.atan2(self.rot[1, 0], self.rot[0, 0])
        q = np.asarray(p["gripper_qpos"], dtype=np.float64)
        self.width = float(q[0] - q[1])
        joints = np.asarray(p["joint_pos"], dtype=np.float64)
        self.wrist = float(joints[-1])
        self.elbow = float(joints[3])
        # Where the robot stands, from the hand's pose and the arm's kinematics (LIBERO mounts it unrotated).
        flange = panda_flange(joints)
        base = self.eef - flange[:3, 3] - flange[:3, :3] @ np.array([0.0, 0.0, GRIPPER_LENGTH])
        self.shoulder = base + np.array([0.0, 0.0, SHOULDER_HEIGHT])
        self.boxes: dict[str, Box] = {}
        for name, entry in obs.objects.items():
            rot = quat_wxyz_to_mat(entry["quat"])
            pos = np.asarray(entry["pos"], dtype=np.float64)
            local = entry.get("centre", BOX_CENTRES.get(category(name), (0.0, 0.0, 0.0)))
            self.boxes[name] = Box(pos, rot, pos + rot @ np.asarray(local, dtype=np.float64), np.asarray(entry["size"]))
        self.sites = {
            name: Site(np.asarray(e["pos"]), quat_wxyz_to_mat(e["quat"]), np.asarray(e["size"]))
            for name, e in obs.sites.items()
        }
        self.joints = dict(obs.joints)

    def overreach(self, eef: np.ndarray) -> float:
        """How far (m) a top-down hand at `eef` would be outside the arm's comfortable reach."""
        d = float(np.linalg.norm(np.asarray(eef) + np.array([0.0, 0.0, PANDA_FLANGE + GRIPPER_LENGTH]) - self.shoulder))
        return max(0.0, d - REACH[1]) + max(0.0, REACH[0] - d)

    def highest_reach(self, xy: np.ndarray) -> float:
        """The highest a top-down hand can be at `xy` (world) within the arm's reach."""
        flat = float(np.linalg.norm(np.asarray(xy) - self.shoulder[:2]))
        if flat >= REACH_MAX:
            return float(self.shoulder[2] - PANDA_FLANGE - GRIPPER_LENGTH)
        rise = math.sqrt(REACH_MAX**2 - flat**2)
        return float(self.shoulder[2] + rise - PANDA_FLANGE - GRIPPER_LENGTH)

    def holding(self, name: str) -> bool:
        """The fingers are closed on something and the object is between them."""
        box = self.boxes.get(name)
        return box is not None and WIDTH_EMPTY < self.width < WIDTH_OPEN and box.distance(self.eef) < NEAR
