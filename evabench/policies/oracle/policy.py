"""The oracle's policy: which goal predicate to work on, judged from the observation as LIBERO would, and
the steps of each (pick and place, closing a drawer, turning a knob), as proportional OSC_POSE commands.
The package docstring says what it handles."""

from __future__ import annotations

import math
import re

import numpy as np

from evabench.policies.oracle.geometry import (
    FINGER_TIP,
    GRIPPER_LENGTH,
    NEAR,
    PANDA_FLANGE,
    WIDTH_EMPTY,
    WIDTH_OPEN,
    Box,
    Site,
    View,
    axis_angle_matrix,
    category,
    rotation_vector,
    top_down,
)
from evabench.policies.oracle.grasp import (
    Destination,
    clearance,
    free_yaw,
    plan_grasp,
    travel,
    yaw_target,
)
from evabench.policy import PolicyInterface, TaskContext
from evabench.sim.scene import Observation

#: Goal predicates the oracle works towards; others are left alone. "on"/"in": any movable object onto or
#: into an object or a BDDL region; "close": a LIBERO cabinet drawer; "turnon"/"turnoff": the flat stove.
HANDLED_PREDICATES: tuple[str, ...] = ("on", "in", "close", "turnon", "turnoff")

POS_SCALE = 0.05
"""Metres per unit of the position action (robosuite's OSC_POSE output limit)."""
ROT_SCALE = 0.5
"""Radians per unit of the rotation action."""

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
        passing = clearance(v, box.pos[:2], dest.xy, radius, skip, 0.035 + hang)
        clear = max(dest.top + 0.035 + hang, passing)
        err = float(np.linalg.norm(goal_xy - v.eef[:2]))
        lowering = v.eef[2] < clear - 0.02
        if err > (0.02 if lowering else dest.tolerance * 0.6 + 0.002):
            self._stalled = 0
            return self._command(v, "carry", travel(v, goal_xy, clear), free_yaw(v), 1.0)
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
        return self._command(v, "lower", target, free_yaw(v), 1.0, cap=0.6)

    def _approach(self, v: View, obj: str, box: Box, dest: Destination | None = None) -> np.ndarray:
        grasp = plan_grasp(v, obj, box, self._misses % 3, dest)
        hover = max(grasp.point[2] + 0.07, box.top + FINGER_TIP + 0.03)
        hover = max(hover, clearance(v, v.eef[:2], grasp.point[:2], 0.04, {obj}, FINGER_TIP + 0.03))
        # (Never above the arm's reach: an object stuck to the open hand would otherwise lead it up and up.)
        hover = min(hover, v.highest_reach(grasp.point[:2]))
        return self._reach_and_close(v, grasp.point, yaw_target(v, grasp.yaw), hover, box.distance(v.eef) < NEAR)

    def _reach_and_close(self, v: View, point: np.ndarray, yaw: float, hover: float, near: bool) -> np.ndarray:
        """Hand over `point` at `hover` (turned to `yaw`), open, straight down to it, then close.

        `near` says the thing to grasp is between the fingers, so a closing already begun goes on."""
        yaw_err = abs(yaw - v.yaw)
        err = float(np.linalg.norm(point[:2] - v.eef[:2]))
        descending = v.eef[2] < hover - 0.02
        opened = v.width > WIDTH_OPEN
        if err > (0.018 if descending else 0.008) or yaw_err > 0.15:
            return self._command(v, "to grasp", travel(v, point[:2], hover), yaw, -1.0)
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
        yaw = yaw_target(v, math.atan2(side[1], side[0]))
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
            return self._command(v, "to drawer", travel(v, point[:2], hover), yaw, 1.0)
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
        yaw = yaw_target(v, across, then=goal - q)
        hover = max(centre[2] + 0.07, clearance(v, v.eef[:2], centre[:2], 0.04, {stove}, FINGER_TIP + 0.03))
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
