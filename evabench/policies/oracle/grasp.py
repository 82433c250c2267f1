"""How the oracle takes an object and moves the hand: where an object goes, a top-down grasp chosen from the
object's pose and collision box, and paths and hand turns that keep clear of other objects and of the arm's
stops. Pure functions of one parsed observation (`geometry.View`); the policy keeps the state."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from evabench.policies.oracle.geometry import (
    FINGER_TIP,
    HAND_BOTTOM,
    HAND_HALF,
    MAX_PINCH,
    OPEN_WIDTH,
    RIM_DEPTH,
    RIM_INSET,
    Box,
    View,
    category,
    wrap_half_turn,
)

#: Objects too wide to pinch whole that have a handle to take instead: the point to pinch and the axis the
#: fingers close along, in the object's own frame.
HANDLES: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "moka_pot": ((0.0, 0.062, 0.058), (1.0, 0.0, 0.0)),
}

WRIST_SOFT_LIMIT = 2.4
"""Past this (rad; the stop is 2.9) the last joint is turned back while the hand's yaw is free."""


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


def plan_grasp(v: View, obj: str, box: Box, attempt: int, dest: Destination | None = None) -> Grasp:
    """A top-down pinch across the narrowest fitting width, or across the rim of a wide object.

    `attempt` counts the failed grasps before this one (modulo 3): each retry pinches a little higher, then a
    little deeper, and on a rim at another place."""
    others = [b for n, b in v.boxes.items() if n != obj]
    height = box.top - box.bottom
    # Pads a little below the top (the palm is HAND_BOTTOM above them); after a failed lift, try a
    # little higher, then a little deeper.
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
            cost += finger_clash(others, point, d, OPEN_WIDTH / 2 + 0.008)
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
    return plan_rim_grasp(v, box, others, attempt, dest)


def plan_rim_grasp(v: View, box: Box, others: list[Box], attempt: int, dest: Destination | None) -> Grasp:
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
        cost += finger_clash(others, point, u, OPEN_WIDTH / 2 + 0.008, sides=(1.0,))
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


def finger_clash(others: list[Box], point: np.ndarray, d: np.ndarray, reach: float, sides=(1.0, -1.0)) -> float:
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


def yaw_target(v: View, yaw: float, then: float = 0.0) -> float:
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


def free_yaw(v: View) -> float:
    """A yaw for when the grasp's yaw no longer matters (carrying): keep it, unless the wrist nears its stop."""
    if v.wrist > WRIST_SOFT_LIMIT:
        return v.yaw + 0.4
    if v.wrist < -WRIST_SOFT_LIMIT:
        return v.yaw - 0.4
    return v.yaw


def clearance(v: View, start: np.ndarray, end: np.ndarray, radius: float, skip: set[str], extra: float) -> float:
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


def travel(v: View, goal_xy: np.ndarray, height: float) -> np.ndarray:
    """A waypoint towards goal_xy at `height`: rise first, moving sideways only once nearly high enough."""
    below = height - float(v.eef[2])
    share = float(np.clip(1.0 - below / 0.04, 0.0, 1.0))
    xy = v.eef[:2] + share * (goal_xy - v.eef[:2])
    return np.array([xy[0], xy[1], height])
