"""The reference policy `oracle`: a privileged, reactive scripted expert.

It reads the simulator's object, region and joint state (a privileged
observation, no cameras) and the task's BDDL goal, and drives LIBERO's OSC_POSE
controller with proportional commands. Nothing is timed or replayed: every step
it re-derives where the episode stands from the observation alone (which goal
predicate is unmet, is its object in the hand, is the hand above the grasp,
is the object above its destination ...) and acts on that, so it can take over
from any state another policy left.

Pick and place ("on" and "in" goals) is handled for every movable object: the
grasp is chosen from the object's current pose and collision box (a top-down
pinch across the narrowest horizontal width that fits the fingers, shifted
along the object when the hand would come down on a neighbour; across the rim
of a wide object such as a bowl or mug; or a known handle, the moka pot's), so
a tipped-over or turned object is grasped as it now lies. The hand keeps within
the arm's reach, which it derives from the joint angles (Panda kinematics), and
backs off when the elbow reaches a stop. "close" pushes a LIBERO cabinet drawer
shut; "turnon"/"turnoff" pinch the flat stove's knob and turn the wrist. Not
handled: "open" (the fingers do not fit behind a drawer handle from above) and
the microwave's door; see `HANDLED_PREDICATES`.

The only state kept between steps is derived bookkeeping: how many steps in a
row the gripper has been commanded closed, the previous gripper width and hand
height (to tell a settled grasp or a blocked descent), a short wait after a
release, and a count of failed grasps (each retry takes another grasp). A fresh
policy, or one handed an episode half way, acts the same after a few steps.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from evabench.policy import PolicyInterface, TaskContext
from evabench.sim.scene import Observation

#: Goal predicates the oracle works towards; others are left alone. "on"/"in": any movable object onto or
#: into an object or a BDDL region; "close": a LIBERO cabinet drawer; "turnon"/"turnoff": the flat stove.
HANDLED_PREDICATES: tuple[str, ...] = ("on", "in", "close", "turnon", "turnoff")

POS_SCALE = 0.05
"""Metres per unit of the position action (robosuite's OSC_POSE output limit)."""
ROT_SCALE = 0.5
"""Radians per unit of the rotation action."""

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

WRIST_SOFT_LIMIT = 2.4
"""Past this (rad; the stop is 2.9) the last joint is turned back while the hand's yaw is free."""

ELBOW_FOLDED = -2.95
"""The Panda's elbow (joint 4) stops at -3.07 rad; past this the hand first backs away from the robot."""
ELBOW_STRAIGHT = -0.2
"""The elbow's other stop is -0.07 rad (arm straight)."""
TURN_CAP = 0.7
"""Largest rotation action: faster turns drag the hand off its path when the arm is folded."""

GAIN = 1.6
"""Proportional gain from position error to action (the controller reaches ~25% of a goal per step)."""

#: LIBERO's cabinets (the wooden and the white one share a model). Each drawer slides along the cabinet's
#: own y axis, outwards towards -y (joint position -0.16 fully out, 0 closed); its handle bar (8.8 cm along
#: x, 1.6 cm thick) is at y = DRAWER_HANDLE_Y plus the joint position and at the height of its level.
CABINETS = ("wooden_cabinet", "white_cabinet")
DRAWER_HANDLE_Y = -0.102
DRAWER_HANDLE_Z = {"top": 0.184, "middle": 0.110, "bottom": 0.041}
DRAWER_OPEN = -0.14
"""LIBERO counts a drawer open below this joint position ..."""
DRAWER_CLOSED = 0.0
"""... and closed above this one."""
#: LIBERO's flat stove: its knob turns about the stove's z axis at the stove's origin; a ridge along the
#: knob's x axis stands up to 5 cm high. LIBERO counts the stove on at a knob angle of 0.5 rad or more.
PUSH_TILT = math.radians(35)
"""How far the hand tips its fingers towards a drawer it pushes shut."""
STOVES = ("flat_stove",)
KNOB_PINCH_Z = 0.035
KNOB_ON = 0.5
KNOB_OFF = 0.0

#: Objects too wide to pinch whole that have a handle to take instead: the point to pinch and the axis the
#: fingers close along, in the object's own frame.
HANDLES: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "moka_pot": ((0.0, 0.062, 0.058), (1.0, 0.0, 0.0)),
}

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


@dataclass
class Destination:
    """Where an object goes: its body origin over `xy`, released from `release_bottom` or below."""

    kind: str
    xy: np.ndarray
    top: float
    """Height the carried object must clear."""
    tolerance: float
    """How close (m, horizontally) the object's origin must come to `xy` before it is lowered."""
    low: np.ndarray | None = None
    high: np.ndarray | None = None
    parent: str | None = None


@dataclass
class Grasp:
    point: np.ndarray
    """Where the end-effector site (between the finger pads) closes."""
    yaw: float
    """Direction the fingers close along (rad, about z; a half turn gives the same grasp)."""
    rim: bool
    """Across the edge of a wide object rather than around the whole of it."""


class OraclePolicy:
    """Privileged scripted expert; see the module docstring."""

    interface = PolicyInterface(cameras=(), proprio=True, privileged=True, deterministic=True)

    def __init__(self) -> None:
        self.task: TaskContext | None = None
        self.goal: tuple[tuple[str, ...], ...] = ()
        self._reset_bookkeeping()

    def _reset_bookkeeping(self) -> None:
        self._close_steps = 0
        self._prev_width: float | None = None
        self._prev_z: float | None = None
        self._stalled = 0
        self._waited = 0
        self._misses = 0
        self._carrying = False
        self._blocked = 0
        self.phase = "start"
        self.target: np.ndarray | None = None

    # -- protocol ---------------------------------------------------------------------------------------------

    def reset(self, task: TaskContext) -> None:
        self.task = task
        order = {"open": 0, "turnon": 1, "turnoff": 1, "on": 2, "in": 2, "close": 3}
        self.goal = tuple(sorted(task.goal, key=lambda p: order.get(p[0], 4)))
        self._reset_bookkeeping()

    def act(self, observation: Observation) -> np.ndarray:
        view = View(observation)
        action = self._decide(view)
        action = np.clip(action, -1.0, 1.0)
        self._close_steps = self._close_steps + 1 if action[6] > 0 else 0
        self._prev_width = view.width
        self._prev_z = float(view.eef[2])
        return action

    # -- what to work on --------------------------------------------------------------------------------------

    def _decide(self, v: View) -> np.ndarray:
        """Work on the first goal predicate (in working order) that does not hold yet and that it can act on."""
        for predicate in self.goal:
            if predicate[0] in HANDLED_PREDICATES and not self.satisfied(v, predicate):
                action = self._work_on(v, predicate)
                if action is not None:
                    return action
        return self._retreat(v)

    def _work_on(self, v: View, predicate: tuple[str, ...]) -> np.ndarray | None:
        kind = predicate[0]
        if kind in ("on", "in") and len(predicate) == 3 and predicate[1] in v.boxes:
            dest = self._destination(v, predicate)
            return self._pick_place(v, predicate[1], dest) if dest is not None else None
        if kind == "close" and len(predicate) == 2:
            drawer = self._drawer(v, predicate[1])
            return None if drawer is None else self._close_drawer(v, *drawer)
        if kind in ("turnon", "turnoff") and len(predicate) == 2:
            knob = self._knob(v, predicate[1])
            return None if knob is None else self._turn_knob(v, predicate[1], knob, on=kind == "turnon")
        return None

    def satisfied(self, v: View, predicate: tuple[str, ...]) -> bool:
        """Whether a goal predicate holds, judged from the observation as LIBERO would."""
        kind = predicate[0]
        if kind in ("on", "in") and len(predicate) == 3:
            obj, target = predicate[1], predicate[2]
            box = v.boxes.get(obj)
            if box is None or v.holding(obj):
                return False
            if target in v.sites:
                site = v.sites[target]
                if kind == "in":
                    low, high = site.pos - site.extent, site.pos + site.extent
                    low[2] -= 0.01
                    return bool(np.all(box.pos > low) and np.all(box.pos < high))
                delta = site.rot @ (box.pos - site.pos)
                top = site.pos[2] + site.size[2]
                return bool(
                    site.size[2] - 0.005 < delta[2] < site.size[2] + 0.10
                    and np.all(np.abs(delta[:2]) < site.size[:2])
                    and box.bottom < top + 0.015
                )
            other = v.boxes.get(target)
            if other is None:
                return False
            return bool(
                np.linalg.norm(box.pos[:2] - other.pos[:2]) < 0.03
                and box.pos[2] >= other.pos[2]
                and box.bottom < other.top + 0.012
            )
        if kind in ("open", "close") and len(predicate) == 2:
            drawer = self._drawer(v, predicate[1])
            if drawer is None:
                return False
            q = v.joints[drawer[2]]
            return q < DRAWER_OPEN if kind == "open" else q > DRAWER_CLOSED
        if kind in ("turnon", "turnoff") and len(predicate) == 2:
            knob = self._knob(v, predicate[1])
            if knob is None:
                return False
            q = v.joints[knob]
            return q >= KNOB_ON if kind == "turnon" else q < KNOB_OFF
        return False

    def _destination(self, v: View, predicate: tuple[str, ...]) -> Destination | None:
        kind, obj, target = predicate
        box = v.boxes[obj]
        if target in v.sites:
            site = v.sites[target]
            parent = next((n for n in v.boxes if target.startswith(n + "_")), None)
            # (Into a container things may go on top of each other; onto a surface, side by side.)
            spot = site.pos[:2].copy() if kind == "in" else self._free_spot(v, obj, site, parent)
            if kind == "in":
                ext = site.extent
                low, high = site.pos - ext, site.pos + ext
                low[2] -= 0.01
                tol = float(np.clip(min(ext[0], ext[1]) - 0.01, 0.005, 0.02))
                return Destination("in", spot, float(high[2]), tol, low, high, parent)
            tol = float(np.clip(min(site.size[0], site.size[1]) - 0.01, 0.005, 0.02))
            return Destination("on", spot, float(site.pos[2] + site.size[2]), tol, parent=parent)
        other = v.boxes.get(target)
        if other is None or other is box:
            return None
        return Destination("on", other.pos[:2].copy(), other.top, 0.012, parent=target)

    @staticmethod
    def _free_spot(v: View, obj: str, site: Site, parent: str | None) -> np.ndarray:
        """Where in a region to put `obj`: its centre, unless something already stands there (two moka pots
        on one burner), then the nearest place in it clear of what is there."""
        ext = site.extent
        mine = float(np.max(v.boxes[obj].world_half[:2]))
        there = [
            b
            for n, b in v.boxes.items()
            if n not in (obj, parent) and b.covers_xy(site.pos[:2], float(np.max(ext[:2]))) and b.top > site.pos[2]
        ]
        best, best_cost = site.pos[:2].copy(), math.inf
        for fx in np.linspace(-1.0, 1.0, 7):
            for fy in np.linspace(-1.0, 1.0, 7):
                spot = site.pos[:2] + np.array([fx * max(ext[0] - 0.01, 0.0), fy * max(ext[1] - 0.01, 0.0)])
                cost = float(np.linalg.norm(spot - site.pos[:2]))
                for b in there:
                    gap = float(np.linalg.norm(spot - b.centre[:2])) - mine - float(np.max(b.world_half[:2]))
                    cost += 10.0 * max(0.0, 0.01 - gap)
                if cost < best_cost - 1e-9:
                    best, best_cost = spot, cost
        return best

    # -- pick and place ---------------------------------------------------------------------------------------

    def _pick_place(self, v: View, obj: str, dest: Destination) -> np.ndarray:
        box = v.boxes[obj]
        if v.holding(obj):
            self._waited = 0
            if self._release_now(v, box, dest):
                self._carrying = False
                return self._command(v, "release", v.eef, v.yaw, -1.0)
            if not self._grip_settled(v):
                return self._command(v, "close", v.eef, v.yaw, 1.0, cap=0.3)
            self._carrying = True
            return self._carry(v, obj, box, dest)
        if self._carrying:
            # It was lifted but is no longer in the hand, and was not let go: the grasp failed.
            self._carrying = False
            self._misses += 1
        self._stalled = 0
        if self._at_destination(box, dest) and self._waited < 15:
            # Just let go: let it settle (the goal check may need a moment) with the hand out of the way.
            self._waited += 1
            return self._command(v, "let settle", v.eef + np.array([0.0, 0.0, 0.05]), v.yaw, -1.0, cap=0.5)
        if not self._at_destination(box, dest):
            self._waited = 0
        return self._approach(v, obj, box, dest)

    def _grip_settled(self, v: View) -> bool:
        if self._close_steps >= 12:
            return True
        steady = self._prev_width is not None and abs(v.width - self._prev_width) < 2e-4
        return self._close_steps >= 4 and steady

    def _at_destination(self, box: Box, dest: Destination) -> bool:
        if np.linalg.norm(box.pos[:2] - dest.xy) > max(dest.tolerance, 0.015) + 0.01:
            return False
        if dest.kind == "in":
            return bool(box.pos[2] < dest.high[2])
        return box.bottom < dest.top + 0.02

    def _release_now(self, v: View, box: Box, dest: Destination) -> bool:
        if np.linalg.norm(box.pos[:2] - dest.xy) > dest.tolerance + 0.004:
            return False
        if dest.kind == "in":
            inside = np.all(box.pos[:2] > dest.low[:2] + 0.005) and np.all(box.pos[:2] < dest.high[:2] - 0.005)
            if inside and dest.low[2] < box.pos[2] < dest.high[2] - 0.01:
                return True
        elif box.bottom < dest.top + 0.012:
            return True
        return self._stalled >= 3

    def _carry(self, v: View, obj: str, box: Box, dest: Destination) -> np.ndarray:
        offset = box.pos - v.eef
        hang = float(v.eef[2] - box.bottom)
        goal_xy = dest.xy - offset[:2]
        radius = float(np.max(box.world_half[:2])) + 0.01
        skip = {obj} | ({dest.parent} if dest.parent else set())
        passing = self._clearance(v, box.pos[:2], dest.xy, radius, skip, 0.035 + hang)
        clear = max(dest.top + 0.035 + hang, passing)
        err = float(np.linalg.norm(goal_xy - v.eef[:2]))
        lowering = v.eef[2] < clear - 0.02
        if err > (0.02 if lowering else dest.tolerance * 0.6 + 0.002):
            self._stalled = 0
            return self._command(v, "carry", self._travel(v, goal_xy, clear), self._free_yaw(v), 1.0)
        if dest.kind == "in":
            # Lower until the object's origin is well inside the region (or it rests on something).
            want = min(dest.high[2] - 0.03, max(dest.low[2] + 0.04, box.pos[2] - 0.05))
            target_z = v.eef[2] + (want - box.pos[2])
        else:
            target_z = v.eef[2] + (dest.top + 0.004 - box.bottom) - 0.01
        if self._prev_z is not None and v.eef[2] > self._prev_z - 0.0006 and target_z < v.eef[2] - 0.005:
            self._stalled += 1
        else:
            self._stalled = 0
        target = np.array([goal_xy[0], goal_xy[1], target_z])
        return self._command(v, "lower", target, self._free_yaw(v), 1.0, cap=0.6)

    def _approach(self, v: View, obj: str, box: Box, dest: Destination | None = None) -> np.ndarray:
        grasp = self._plan_grasp(v, obj, box, dest)
        hover = max(grasp.point[2] + 0.07, box.top + FINGER_TIP + 0.03)
        hover = max(hover, self._clearance(v, v.eef[:2], grasp.point[:2], 0.04, {obj}, FINGER_TIP + 0.03))
        # (Never above the arm's reach: an object stuck to the open hand would otherwise lead it up and up.)
        hover = min(hover, v.highest_reach(grasp.point[:2]))
        return self._reach_and_close(v, grasp.point, self._yaw_target(v, grasp.yaw), hover, box.distance(v.eef) < NEAR)

    def _reach_and_close(self, v: View, point: np.ndarray, yaw: float, hover: float, near: bool) -> np.ndarray:
        """Hand over `point` at `hover` (turned to `yaw`), open, straight down to it, then close.

        `near` says the thing to grasp is between the fingers, so a closing already begun goes on."""
        yaw_err = abs(yaw - v.yaw)
        err = float(np.linalg.norm(point[:2] - v.eef[:2]))
        descending = v.eef[2] < hover - 0.02
        opened = v.width > WIDTH_OPEN
        if err > (0.018 if descending else 0.008) or yaw_err > 0.15:
            return self._command(v, "to grasp", self._travel(v, point[:2], hover), yaw, -1.0)
        if not opened:
            return self._command(v, "open", np.array([*point[:2], v.eef[2]]), yaw, -1.0)
        dz = float(v.eef[2] - point[2])
        if (dz < 0.008 and err < 0.01) or (self._close_steps > 0 and near):
            return self._command(v, "close", point, yaw, 1.0, cap=0.3)
        if self._prev_z is not None and v.eef[2] > self._prev_z - 0.0005 and dz > 0.008:
            self._blocked += 1
        else:
            self._blocked = 0
        if self._blocked >= 4:
            # Something stops the fingers short of the grasp: take it from there if that is close, else
            # count a miss (the next plan differs) and start over.
            self._blocked = 0
            if dz < 0.02 and near:
                return self._command(v, "close", v.eef, yaw, 1.0, cap=0.3)
            self._misses += 1
            return self._command(v, "blocked", v.eef + np.array([0.0, 0.0, 0.05]), yaw, -1.0)
        return self._command(v, "descend", point, yaw, -1.0, cap=0.8)

    def _plan_grasp(self, v: View, obj: str, box: Box, dest: Destination | None = None) -> Grasp:
        """A top-down pinch across the narrowest fitting width, or across the rim of a wide object."""
        others = [b for n, b in v.boxes.items() if n != obj]
        height = box.top - box.bottom
        # Pads a little below the top (the palm is HAND_BOTTOM above them); after a failed lift, try a
        # little higher, then a little deeper.
        attempt = self._misses % 3
        depth = min(0.024, 0.5 * height) + (0.0, -0.008, 0.006)[attempt]
        pinch_z = max(box.top - depth, box.bottom + 0.010)
        best: tuple[float, Grasp] | None = None
        for k in range(36):
            yaw = k * math.pi / 36
            d = np.array([math.cos(yaw), math.sin(yaw), 0.0])
            span = box.span(d)
            if span > MAX_PINCH:
                continue
            # Off the middle along the object's length when the hand would come down on a neighbour there.
            across = np.array([-d[1], d[0], 0.0])
            room = max(0.5 * box.span(across) - 0.012, 0.0)
            for shift in (0.0, 0.015, -0.015, 0.03, -0.03):
                if abs(shift) > room:
                    continue
                point = np.array([box.centre[0], box.centre[1], pinch_z]) + shift * across
                cost = 8.0 * span + 0.3 * abs(wrap_half_turn(yaw - v.yaw)) + 3.0 * abs(shift)
                cost += self._finger_clash(others, point, d, OPEN_WIDTH / 2 + 0.008)
                if best is None or cost < best[0]:
                    best = (cost, Grasp(point, yaw, rim=False))
        if best is not None:
            return best[1]
        handle = HANDLES.get(category(obj))
        if handle is not None:
            axis = box.rot @ np.asarray(handle[1])
            if abs(axis[2]) < 0.5:
                point = box.pos + box.rot @ np.asarray(handle[0])
                return Grasp(point, math.atan2(axis[1], axis[0]) % math.pi, rim=False)
        return self._plan_rim_grasp(v, box, others, attempt, dest)

    def _plan_rim_grasp(self, v: View, box: Box, others: list[Box], attempt: int, dest: Destination | None) -> Grasp:
        """Too wide to pinch whole: pinch the edge of its upper face (a bowl's rim), fingers across the edge.

        The face is the box face that points most upwards, as the object now lies; candidates go round its
        edge. High points of the edge are preferred (a tipped bowl is taken by its raised side), and so is the
        side facing the robot (at -x), which keeps the arm within reach.
        """
        k = int(np.argmax(np.abs(box.rot[2])))
        normal_sign = 1.0 if box.rot[2, k] >= 0 else -1.0
        a, b = [i for i in range(3) if i != k]
        ranked: list[tuple[float, float, Grasp]] = []
        for n in range(24):
            phi = n * 2 * math.pi / 24
            radial_local = np.zeros(3)
            radial_local[a], radial_local[b] = math.cos(phi), math.sin(phi)
            edge_local = np.zeros(3)
            edge_local[k] = normal_sign * box.half[k]
            edge_local[a] = math.cos(phi) * max(box.half[a] - RIM_INSET, 0.0)
            edge_local[b] = math.sin(phi) * max(box.half[b] - RIM_INSET, 0.0)
            edge = box.centre + box.rot @ edge_local
            radial = box.rot @ radial_local
            horizontal = float(np.hypot(radial[0], radial[1]))
            if horizontal < 0.3:
                continue
            u = np.array([radial[0], radial[1], 0.0]) / horizontal
            # Pinch a little way down the wall (along the face's inward normal: straight down when upright).
            point = edge - normal_sign * box.rot[:, k] * (RIM_DEPTH + 0.006 * attempt)
            point[2] = max(point[2], box.bottom + 0.012)
            yaw = math.atan2(u[1], u[0])
            reach = float(np.max(box.world_half[:2]))
            # Where the wall stands upright (its normal horizontal) a horizontal pinch holds best.
            # (The choice depends on the object's pose only, not the hand's, so it holds still while the
            # hand turns towards it.) The hand must reach the grasp, and the place it will hold the object
            # over at the destination.
            cost = 2.0 * (1.0 - horizontal) + 0.1 * (edge[0] - box.centre[0]) / reach + 2.0 * (box.top - edge[2])
            cost += 10.0 * v.overreach(point)
            if dest is not None:
                place = np.array([*(dest.xy + point[:2] - box.pos[:2]), dest.top + point[2] - box.bottom + 0.01])
                cost += 10.0 * v.overreach(place)
            cost += self._finger_clash(others, point, u, OPEN_WIDTH / 2 + 0.008, sides=(1.0,))
            ranked.append((cost, phi, Grasp(point, yaw % math.pi, rim=True)))
        if not ranked:
            return Grasp(np.array([box.centre[0], box.centre[1], box.top - RIM_DEPTH]), v.yaw % math.pi, rim=True)
        # After a failed try, the next best place on the rim at least 60 degrees from those tried.
        ranked.sort(key=lambda r: r[0])
        picks = [ranked[0]]
        for r in ranked[1:]:
            if len(picks) == 3:
                break
            if all(abs(wrap_half_turn((r[1] - p[1]) / 2) * 2) > math.radians(60) for p in picks):
                picks.append(r)
        return picks[attempt % len(picks)][2]

    @staticmethod
    def _finger_clash(others: list[Box], point: np.ndarray, d: np.ndarray, reach: float, sides=(1.0, -1.0)) -> float:
        """Penalty for a grasp at `point`, fingers along d, that would come down on another object.

        The open fingers (at +-reach along d) reach FINGER_TIP below the end-effector; the hand above them
        is a box HAND_HALF wide (along d, across) from HAND_BOTTOM above it.
        """
        penalty = 0.0
        across = np.array([-d[1], d[0], 0.0])
        for side in sides:
            finger = point + side * reach * d
            for other in others:
                if other.covers_xy(finger[:2], 0.012) and other.top > point[2] - FINGER_TIP:
                    penalty += 5.0
        palm = [
            point + a * (HAND_HALF[0] + 0.01) * d + b * (HAND_HALF[1] + 0.01) * across
            for a in np.linspace(-1.0, 1.0, 9)
            for b in (-1.0, 0.0, 1.0)
        ]
        for other in others:
            if other.top > point[2] + HAND_BOTTOM and any(other.covers_xy(q[:2]) for q in palm):
                penalty += 5.0
        return penalty

    @staticmethod
    def _yaw_target(v: View, yaw: float, then: float = 0.0) -> float:
        """The yaw to turn the hand to for a half-turn-symmetric grasp yaw, within the wrist's range.

        Of the two ways to line the fingers up (a turn by d or by d -+ pi), take the shorter unless it would
        drive the last joint (which turns against the hand's yaw, roughly one for one) past +-2.3 rad, with
        room for a further turn `then` after the grasp; the joint stops at +-2.9.
        """
        short = wrap_half_turn(yaw - v.yaw)
        other = short - math.copysign(math.pi, short)
        for turn in (short, other):
            if abs(v.wrist - turn - then) < 2.3 and abs(v.wrist - turn) < 2.3:
                return v.yaw + turn
        return v.yaw + min((short, other), key=lambda t: abs(v.wrist - t - then))

    @staticmethod
    def _free_yaw(v: View) -> float:
        """A yaw for when the grasp's yaw no longer matters (carrying): keep it, unless the wrist nears its stop."""
        if v.wrist > WRIST_SOFT_LIMIT:
            return v.yaw + 0.4
        if v.wrist < -WRIST_SOFT_LIMIT:
            return v.yaw - 0.4
        return v.yaw

    @staticmethod
    def _clearance(v: View, start: np.ndarray, end: np.ndarray, radius: float, skip: set[str], extra: float) -> float:
        """Hand height that clears, by `extra`, the objects within `radius` of the path from start to end (xy).

        At each point of the path the need is capped by how high the arm reaches there, so a tall thing near
        one end does not send the hand out of reach at the other.
        """
        height = -math.inf
        for t in np.linspace(0.0, 1.0, 21):
            point = start + (end - start) * t
            tops = [box.top for name, box in v.boxes.items() if name not in skip and box.covers_xy(point, radius)]
            if tops:
                height = max(height, min(max(tops) + extra, v.highest_reach(point)))
        return height

    @staticmethod
    def _travel(v: View, goal_xy: np.ndarray, height: float) -> np.ndarray:
        """A waypoint towards goal_xy at `height`: rise first, moving sideways only once nearly high enough."""
        below = height - float(v.eef[2])
        share = float(np.clip(1.0 - below / 0.04, 0.0, 1.0))
        xy = v.eef[:2] + share * (goal_xy - v.eef[:2])
        return np.array([xy[0], xy[1], height])

    # -- drawers and knobs --------------------------------------------------------------------------------------

    @staticmethod
    def _drawer(v: View, region: str) -> tuple[str, str, str] | None:
        """(cabinet, level, joint) for a drawer region such as 'wooden_cabinet_1_top_region'."""
        match = re.fullmatch(r"(.+)_(top|middle|bottom)_region", region)
        if match is None:
            return None
        cabinet, level = match.groups()
        joint = f"{cabinet}_{level}_level"
        if category(cabinet) not in CABINETS or cabinet not in v.boxes or joint not in v.joints:
            return None
        return cabinet, level, joint

    @staticmethod
    def _knob(v: View, stove: str) -> str | None:
        joint = f"{stove}_button"
        return joint if category(stove) in STOVES and stove in v.boxes and joint in v.joints else None

    @staticmethod
    def _handle(v: View, cabinet: str, level: str, joint: str) -> tuple[np.ndarray, np.ndarray]:
        """The drawer handle bar's centre (world) and the horizontal direction the drawer comes out."""
        box = v.boxes[cabinet]
        handle = box.pos + box.rot @ np.array([-0.003, DRAWER_HANDLE_Y + v.joints[joint], DRAWER_HANDLE_Z[level]])
        out = -box.rot[:, 1].copy()
        out[2] = 0.0
        return handle, out / max(float(np.linalg.norm(out)), 1e-9)

    def _holding_at(self, v: View, point: np.ndarray, reach: float = 0.03) -> bool:
        """The fingers are closed on something at `point` (a handle, a knob)."""
        return (
            WIDTH_EMPTY < v.width < WIDTH_OPEN
            and float(np.linalg.norm(v.eef[:2] - point[:2])) < reach
            and abs(float(v.eef[2] - point[2])) < 0.025
        )

    def _close_drawer(self, v: View, cabinet: str, level: str, joint: str) -> np.ndarray:
        """Come down in front of the handle with the fingers closed and push the drawer home."""
        handle, out = self._handle(v, cabinet, level, joint)
        side = np.array([-out[1], out[0], 0.0])
        yaw = self._yaw_target(v, math.atan2(side[1], side[0]))
        rel = v.eef - handle
        ahead, lateral, height = float(rel @ out), float(rel @ side), float(rel[2])
        if 0.0 < ahead < 0.07 and abs(lateral) < 0.03 and abs(height) < 0.02:
            # Fingers tipped towards the cabinet, so that the forearm stays clear of the cabinet's top.
            rot = axis_angle_matrix(side, PUSH_TILT) @ top_down(yaw)
            if rot[:, 2] @ out > 0:
                rot = axis_angle_matrix(side, -PUSH_TILT) @ top_down(yaw)
            return self._command(v, "push drawer", handle - 0.04 * out, yaw, 1.0, cap=0.6, rot=rot)
        point = handle + 0.035 * out
        hover = handle[2] + 0.07
        err = float(np.linalg.norm(point[:2] - v.eef[:2]))
        if err > (0.018 if v.eef[2] < hover - 0.02 else 0.01) or abs(yaw - v.yaw) > 0.2:
            return self._command(v, "to drawer", self._travel(v, point[:2], hover), yaw, 1.0)
        return self._command(v, "down to drawer", point, yaw, 1.0, cap=0.8)

    def _turn_knob(self, v: View, stove: str, joint: str, *, on: bool) -> np.ndarray:
        """Pinch the knob's ridge on its axis and turn the wrist about it."""
        box = v.boxes[stove]
        q = v.joints[joint]
        centre = box.pos + box.rot @ np.array([0.0, 0.0, KNOB_PINCH_Z])
        ridge = box.rot @ np.array([math.cos(q), math.sin(q), 0.0])
        across = math.atan2(ridge[1], ridge[0]) + math.pi / 2
        goal = KNOB_ON + 0.15 if on else KNOB_OFF - 0.05
        if self._holding_at(v, centre, reach=0.02):
            done = q >= KNOB_ON + 0.05 if on else q < KNOB_OFF - 0.002
            if done:
                return self._command(v, "let go of knob", v.eef, v.yaw, -1.0)
            if not self._grip_settled(v):
                return self._command(v, "close", centre, v.yaw, 1.0, cap=0.3)
            turn = float(np.clip(goal - q, -0.4, 0.4))
            return self._command(v, "turn knob", centre, v.yaw + turn, 1.0, cap=0.4)
        if WIDTH_EMPTY < v.width < WIDTH_OPEN and np.linalg.norm(v.eef[:2] - centre[:2]) < 0.05:
            return self._command(v, "off knob", v.eef + np.array([0.0, 0.0, 0.04]), v.yaw, -1.0, cap=0.5)
        # Leave the wrist room for the turn that follows (the last joint turns against the hand's yaw).
        yaw = self._yaw_target(v, across, then=goal - q)
        hover = max(centre[2] + 0.07, self._clearance(v, v.eef[:2], centre[:2], 0.04, {stove}, FINGER_TIP + 0.03))
        return self._reach_and_close(v, centre, yaw, hover, near=np.linalg.norm(v.eef - centre) < 0.02)

    def _retreat(self, v: View) -> np.ndarray:
        return self._command(v, "retreat", v.eef + np.array([0.0, 0.0, 0.04]), v.yaw, -1.0, cap=0.5)

    # -- low level --------------------------------------------------------------------------------------------

    def _command(
        self,
        v: View,
        phase: str,
        target: np.ndarray,
        yaw: float,
        gripper: float,
        cap: float = 1.0,
        rot: np.ndarray | None = None,
    ) -> np.ndarray:
        """Move towards `target` with the hand top-down at `yaw` (or at orientation `rot`); `phase` names the
        step, for inspection."""
        target = np.asarray(target, dtype=np.float64)
        turn_cap = TURN_CAP
        if v.elbow < ELBOW_FOLDED:
            # The elbow is at its stop (the hand too near the robot): the controller cannot follow any more.
            # Back away from the shoulder and up, without turning, before anything else.
            away = v.eef[:2] - v.shoulder[:2]
            away /= max(float(np.linalg.norm(away)), 1e-6)
            target = v.eef + np.array([0.05 * away[0], 0.05 * away[1], 0.02])
            phase, turn_cap = phase + " (unfold)", 0.0
        elif v.elbow > ELBOW_STRAIGHT and v.eef[2] + PANDA_FLANGE + GRIPPER_LENGTH > v.shoulder[2]:
            # The arm is straight with the hand above the shoulder: it reaches farther lower down.
            target = np.array([target[0], target[1], min(target[2], v.eef[2] - 0.04)])
            phase += " (reach)"
        self.phase, self.target = phase, target
        move = (target - v.eef) / POS_SCALE * GAIN
        norm = float(np.linalg.norm(move))
        if norm > cap:
            move *= cap / norm
        turn = rotation_vector((top_down(yaw) if rot is None else rot) @ v.rot.T) / ROT_SCALE * 1.5
        norm = float(np.linalg.norm(turn))
        if norm > turn_cap:
            turn *= turn_cap / norm
        return np.concatenate([move, turn, [gripper]])
