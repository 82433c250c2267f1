"""One LIBERO task's scene, built once and reset for any number of episodes.

`LiberoScene(suite, task, variations=..., cameras=...)` builds the LIBERO
environment once, adds what the variations need (a spotlight, a patch geom and
its texture) to the scene XML, compiles it, and from then on changes only the
compiled model and data: `reset(init_index, variation, params)` starts an
episode, `step(action)` advances it, `observe()` returns what the policy sees.

What the policy sees is taken where stock LIBERO takes it (`observed_at`
"robosuite"): robosuite samples its observables on a clock of its own, within
the step's physics substeps (after the 24th of 25), while success is
judged on the state at the end of the step. `SampleClock` keeps that clock.

Every reset goes through the same path (mj_resetData, a fresh controller, the
gripper's command cleared, the init state, the variation), so an episode is a
function of (init state, variation, params, actions) alone, however many
episodes the scene served before.
"""

from __future__ import annotations

import copy
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from evabench.errors import UserError
from evabench.harness.records import short_digest
from evabench.seeding import derive_seed, isolated_global_rng
from evabench.sim import memory
from evabench.sim import suites as libero_suites
from evabench.sim.render import STOCK_DRAWING, AddedLight, Camera, Drawing, SceneRenderer
from evabench.variations import Variation, make_variation

#: The action that holds the arm still with the gripper open (LIBERO's OSC_POSE convention).
HOLD_ACTION = np.array([0, 0, 0, 0, 0, 0, -1], dtype=np.float64)
ACTION_DIM = 7


#: When within a control step the policy's observation is taken: "robosuite", where stock LIBERO takes it
#: (robosuite's observable clock, `SampleClock`), or "step_end", after the step's last physics substep, as
#: evabench did before; results recorded then cite specs that name it.
OBSERVATION_INSTANTS = ("robosuite", "step_end")


class SampleClock:
    """robosuite's observable clock (`Observable.update`, no delay), operation for operation, so that its
    floating-point wrap-around falls where robosuite's does.

    Each physics substep is one update of `tick` seconds. An update samples when the clock has not sampled
    in the current period of `period` seconds, or when forced; once the clock passes the period it wraps by
    modulo and a new period begins. A forced update also advances the clock: stock LIBERO forces one in
    `reset()` and one in `set_init_state()`, so its first period ends after the 23rd substep and it samples
    after the 24th, as it then does at every step (over 12,000 steps in tests/test_scene.py); keeping the
    clock itself, rather than that number, keeps any wrap the float modulo shifts where robosuite has it."""

    def __init__(self, period: float, tick: float):
        self.period = period
        self.tick = tick
        self.elapsed = 0.0
        self.sampled = False

    def restart(self) -> None:
        """As stock's `reset()` then `set_init_state()`: the clock zeroed, then two forced samples."""
        self.elapsed = 0.0
        self.update(force=True)
        self.update(force=True)

    def update(self, *, force: bool = False) -> bool:
        """One substep: whether it samples."""
        self.elapsed += self.tick
        takes = force or (not self.sampled and self.period >= self.elapsed)
        if takes:
            self.sampled = True
        if self.elapsed >= self.period:
            takes = takes or not self.sampled  # robosuite samples late then (and warns)
            self.elapsed %= self.period
            self.sampled = False
        return takes


@dataclass(frozen=True)
class TableTop:
    """The surface the task happens on: origin at its centre, axes along the world's."""

    origin: np.ndarray
    half_extent: tuple[float, float]
    geom: str

    def to_world(self, x: float, y: float, z: float = 0.0) -> np.ndarray:
        return self.origin + np.array([x, y, z])


@dataclass
class Observation:
    """What a policy sees after a reset or a step."""

    images: dict[str, np.ndarray]
    """Camera name -> uint8 image (H, W, 3), upright."""
    proprio: dict[str, np.ndarray]
    """eef_pos (3), eef_quat (4), grip_quat (4), gripper_qpos (2), joint_pos (7), joint_vel (7).

    As robosuite's observations: eef_pos is the grip site's position, eef_quat the
    hand body's orientation (`robot0_eef_quat`, x y z w). grip_quat is the grip
    site's orientation (x y z w), the hand's frame turned by -90 degrees about z.
    """
    objects: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    """Privileged: movable object or fixture -> {'pos': (3,), 'quat': (4, w x y z),
    'size': (3,) half extents of its collision geoms in its own frame}."""
    sites: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    """Privileged: BDDL region site -> {'pos', 'quat' (w x y z), 'size'}."""
    joints: dict[str, float] = field(default_factory=dict)
    """Privileged: fixture joint (drawer, knob, door) -> position."""


@dataclass
class EpisodeStart:
    """What a reset did, for the episode record."""

    init_index: int
    variation: str | None
    params: dict[str, float]
    applied: dict[str, Any]


def find_table_top(model: mujoco.MjModel, data: mujoco.MjData, workspace: np.ndarray) -> TableTop:
    """The large static horizontal surface under LIBERO's workspace origin.

    Among geoms fixed to the world whose footprint covers the workspace origin's
    (x, y) and is at least table-sized, take the highest top that is not far
    above the workspace origin (cabinets and racks are smaller; walls do not
    cover the centre). Floors count: LIBERO-Object's scenes happen on the floor.
    """
    best: tuple[float, int, tuple[float, float]] | None = None
    x0, y0, z0 = workspace
    for g in range(model.ngeom):
        if model.body_weldid[model.geom_bodyid[g]] != 0:
            continue
        if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
            continue
        pos, rot = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3)
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
            sx, sy = model.geom_size[g][:2]
            half = np.array([sx or 1e3, sy or 1e3, 0.0])
            centre, top = pos, pos[2]
        else:
            local_c, local_h = model.geom_aabb[g][:3], model.geom_aabb[g][3:]
            centre = pos + rot @ local_c
            half = np.abs(rot) @ local_h
            top = centre[2] + half[2]
        covers = abs(x0 - centre[0]) <= half[0] and abs(y0 - centre[1]) <= half[1]
        big = 4 * half[0] * half[1] >= 0.25
        if covers and big and top <= z0 + 0.3 and (best is None or top > best[0]):
            extent = (float(half[0] - abs(x0 - centre[0])), float(half[1] - abs(y0 - centre[1])))
            best = (float(top), g, extent)
    if best is None:
        raise RuntimeError("no table or floor found under the workspace")
    top, g, extent = best
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
    return TableTop(origin=np.array([x0, y0, top]), half_extent=extent, geom=name)


def body_half_extent(model: mujoco.MjModel, data: mujoco.MjData, body: int) -> np.ndarray:
    """Half extents, in the body's own frame, of the box around its subtree's collision geoms."""
    inside = np.zeros(model.nbody, dtype=bool)
    inside[body] = True
    for b in range(body + 1, model.nbody):
        inside[b] = inside[model.body_parentid[b]]
    geoms = [
        g
        for g in range(model.ngeom)
        if inside[model.geom_bodyid[g]] and (model.geom_contype[g] or model.geom_conaffinity[g])
    ]
    if not geoms:
        return np.zeros(3)
    rot = data.xmat[body].reshape(3, 3)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for g in geoms:
        centre = data.geom_xpos[g] + data.geom_xmat[g].reshape(3, 3) @ model.geom_aabb[g][:3]
        local_rot = rot.T @ data.geom_xmat[g].reshape(3, 3)
        half = np.abs(local_rot) @ model.geom_aabb[g][3:]
        local = rot.T @ (centre - data.xpos[body])
        lo, hi = np.minimum(lo, local - half), np.maximum(hi, local + half)
    return (hi - lo) / 2


def _already_forward() -> None:
    """In place of MjSim.forward while a step's controller runs: mj_step1 has just computed what it reads."""


class LiberoScene:
    """A LIBERO task's scene with runtime variations; see the module docstring."""

    def __init__(
        self,
        suite: str,
        task: int,
        *,
        variations: Mapping[str, Any] | Iterable[Any] = (),
        cameras: Sequence[Camera] = (),
        drawing: Drawing = STOCK_DRAWING,
        observed_at: str = "robosuite",
    ):
        from libero.libero.envs.env_wrapper import ControlEnv

        if observed_at not in OBSERVATION_INSTANTS:
            raise ValueError(f"observed_at must be one of {', '.join(OBSERVATION_INSTANTS)}, not {observed_at!r}")

        self.task = libero_suites.task_info(suite, task)
        self.init_states = libero_suites.init_states(suite, task)
        settings = variations.values() if isinstance(variations, Mapping) else variations
        self.variations: dict[str, Variation] = {s.kind: make_variation(s) for s in settings}

        # LIBERO places fixtures (cabinets, stoves, racks) with the global
        # generator at every reset; we place them once, from a seed fixed per
        # task, so every episode, run and policy sees the same layout.
        with isolated_global_rng(derive_seed(0, "fixtures", suite, task)):
            self._control = ControlEnv(
                bddl_file_name=self.task.bddl_file,
                has_renderer=False,
                has_offscreen_renderer=False,
                use_camera_obs=False,
                hard_reset=False,
                camera_names=[],
            )
            self.env = self._control.env
            self.env.reset()
        self.fixture_poses = self._fixture_poses()
        self.table = find_table_top(self.model, self.data, np.asarray(self.env.workspace_offset, dtype=float))
        self.xml_compiles = 1
        if any(v.adds_xml for v in self.variations.values()):
            self._extend_xml()
        for v in self.variations.values():
            v.bind(self)

        self._index_privileged()
        self.robot = self.env.robots[0]
        self._fresh_robot: dict[str, dict[str, Any]] | None = None
        self._hand_body = self.model.body(self.robot.robot_model.eef_name).id
        self._substeps = int(round(self.env.control_timestep / self.env.model_timestep))
        # Where the observation is taken mid-step, it is a copy of the data at that substep: 0.05-0.07 ms a copy,
        # about 16 MB more resident per scene (LIBERO-Object task 0, measured 2026-12-21).
        self.observed_at = observed_at
        self._clock = SampleClock(1.0 / self.env.control_freq, self.env.model_timestep)
        self._snapshot = mujoco.MjData(self.model) if observed_at == "robosuite" else None
        # The build's leftovers go back, and the model data only a renderer reads moves to disk, whence the
        # renderer's upload reads it (evabench/sim/memory.py): a LIBERO-Object scene holds 0.8 GiB less.
        memory.keep_render_data_on_disk(self.model)
        memory.give_back_build_memory()
        self.renderer = (
            SceneRenderer(self.model, cameras, drawing=drawing, added_light=self.added_light) if cameras else None
        )
        memory.trim()  # the uploads' scratch
        self.steps = 0

    @property
    def added_light(self) -> Callable[[], AddedLight | None] | None:
        """What gives the light evabench draws in the current episode (the variation's that adds one)."""
        return next((v.light for v in self.variations.values() if v.adds_light), None)

    def _fixture_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        m = self.model
        return {
            name: (m.body_pos[body].copy(), m.body_quat[body].copy())
            for name in self.env.fixtures_dict
            for body in [self.env.obj_body_id[name]]
        }

    def _extend_xml(self) -> None:
        root = ET.fromstring(self.env.model.get_xml())
        for v in self.variations.values():
            v.extend_xml(root, self)
        self.env.reset_from_xml_string(ET.tostring(root, encoding="unicode"))
        self.xml_compiles += 1
        # A reload from XML places no fixtures: put back the layout chosen at build.
        m = self.model
        for name, (pos, quat) in self.fixture_poses.items():
            body = self.env.obj_body_id[name]
            m.body_pos[body] = pos
            m.body_quat[body] = quat
        self.forward()

    @property
    def model(self) -> mujoco.MjModel:
        return self.env.sim.model._model

    @property
    def data(self) -> mujoco.MjData:
        return self.env.sim.data._data

    @property
    def num_init_states(self) -> int:
        return int(self.init_states.shape[0])

    def forward(self) -> None:
        mujoco.mj_forward(self.model, self.data)

    def reset(
        self, init_index: int, variation: str | None = None, params: Sequence[float] | None = None
    ) -> EpisodeStart:
        """Start an episode from an official init state, with one variation applied (or none)."""
        if not 0 <= init_index < self.num_init_states:
            raise UserError(f"init state {init_index} out of range (0-{self.num_init_states - 1})")
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        for v in self.variations.values():
            v.clear(self)
        self._reset_robot()
        self.robot.gripper.current_action = np.zeros(self.robot.gripper.dof)
        self.env.sim.set_state_from_flattened(self.init_states[init_index])
        self.forward()
        self.env.timestep = 0
        self.env.cur_time = 0.0
        self.env.done = False
        self.env._post_process()
        self.steps = 0
        applied: dict[str, Any] = {}
        values: dict[str, float] = {}
        if variation is not None:
            if variation not in self.variations:
                known = ", ".join(self.variations) or "none"
                raise UserError(f"variation '{variation}' is not installed in this scene (installed: {known})")
            v = self.variations[variation]
            physical = np.asarray(params, dtype=np.float64)
            if physical.shape != (v.space.dim,):
                raise UserError(f"{variation} takes {v.space.dim} parameters ({', '.join(v.space.names)})")
            applied = v.apply(self, physical)
            values = v.space.as_dict(physical)
        self.steps = 0
        self._clock.restart()  # the episode starts here, its variation applied (and settled), as stock's does
        self._observe_now()
        return EpisodeStart(init_index=init_index, variation=variation, params=values, applied=applied)

    def _reset_robot(self) -> None:
        """robosuite's deterministic robot reset, without building a new controller every episode.

        `Robot.reset` builds a fresh OSC controller, whose constructor runs the physics forward three
        times: about 30 of a 35 ms reset. What it builds is the same every episode (the robot in its
        initial posture after mj_resetData, whatever ran before), so the first reset keeps the fresh
        controller's attributes and the robot's fresh buffers, and later resets put copies of them back.
        The episode state afterwards is the same bit for bit (tests/test_scene.py).
        """
        robot = self.robot
        if self._fresh_robot is None:
            robot.reset(deterministic=True)
            self._fresh_robot = {
                "controller": {k: copy.deepcopy(v) for k, v in vars(robot.controller).items() if k != "sim"},
                "robot": {
                    k: copy.deepcopy(v)
                    for k, v in vars(robot).items()
                    if k.startswith("recent_") or k in ("base_pos", "base_ori")
                },  # fmt: skip
            }
            return
        robot.sim.data.qpos[robot._ref_joint_pos_indexes] = robot.init_qpos
        controller, fresh = robot.controller, self._fresh_robot["controller"]
        for extra in set(vars(controller)) - set(fresh) - {"sim"}:  # made during an episode: gone when fresh
            delattr(controller, extra)
        for target, state in ((controller, fresh), (robot, self._fresh_robot["robot"])):
            for key, value in state.items():
                setattr(target, key, copy.deepcopy(value))

    def step(self, action: Sequence[float]) -> None:
        """Advance one control step (20 Hz) with a 7-D OSC_POSE action."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"action must have shape ({ACTION_DIM},), got {action.shape}")
        sim, env, m, d = self.env.sim, self.env, self.model, self.data
        # robosuite's substep is forward, controller (which runs forward again), mj_step (whose first half is a
        # third forward): three passes over what the state alone decides. MuJoCo's split step computes it once:
        # mj_step1's position and velocity stages are what the controller reads (poses, Jacobians, the mass
        # matrix, the bias forces), its own forward is skipped, and mj_step2 finishes the step from them with
        # the new controls. Bit for bit robosuite's step (tests/test_scene.py against its env.step,
        # tests/test_fidelity.py against stock LIBERO's whole episodes), in less time (`python -m bench --only
        # physics`).
        policy_step = True
        sim.forward = _already_forward
        try:
            for _ in range(self._substeps):
                mujoco.mj_step1(m, d)
                env._pre_action(action, policy_step)
                mujoco.mj_step2(m, d)
                policy_step = False
                if self._clock.update():
                    self._observe_now()
        finally:
            del sim.forward  # robosuite's own again
        env.timestep += 1
        env.cur_time += env.control_timestep
        env._post_process()
        self.steps += 1

    def _observe_now(self) -> None:
        """The policy's next observation is the data as it is now (robosuite's sampling instant)."""
        if self._snapshot is not None:
            mujoco.mj_copyData(self._snapshot, self.model, self.data)

    @property
    def _seen(self) -> mujoco.MjData:
        """The data the policy's observation is taken from."""
        return self.data if self._snapshot is None else self._snapshot

    def settle(self, steps: int) -> None:
        """Hold the arm still with the gripper open for `steps` control steps."""
        for _ in range(steps):
            self.step(HOLD_ACTION)

    def success(self) -> bool:
        return bool(self.env._check_success())

    def observe(self, *, privileged: bool = False, images: bool = True) -> Observation:
        """What a policy sees: the scene's cameras, proprioception, and object state if privileged, all at the
        instant the scene observes (`observed_at`). `images=False` draws nothing: for a policy that observes no
        camera in a scene built for one that does (the oracle in the search, evabench.harness.feasible)."""
        drawn = self.renderer.render(self._seen) if self.renderer is not None and images else {}
        if not privileged:
            return Observation(images=drawn, proprio=self.proprio())
        return Observation(
            images=drawn,
            proprio=self.proprio(),
            objects=self.object_poses(),
            sites=self.site_poses(),
            joints=self.fixture_joints(),
        )

    def proprio(self) -> dict[str, np.ndarray]:
        d, robot = self._seen, self.robot
        site = robot.eef_site_id
        grip = np.zeros(4)
        mujoco.mju_mat2Quat(grip, d.site_xmat[site])
        return {
            "eef_pos": d.site_xpos[site].copy(),
            "eef_quat": d.xquat[self._hand_body][[1, 2, 3, 0]],
            "grip_quat": grip[[1, 2, 3, 0]],
            "gripper_qpos": d.qpos[robot._ref_gripper_joint_pos_indexes].copy(),
            "joint_pos": d.qpos[robot._ref_joint_pos_indexes].copy(),
            "joint_vel": d.qvel[robot._ref_joint_vel_indexes].copy(),
        }

    def object_poses(self) -> dict[str, dict[str, np.ndarray]]:
        d = self._seen
        return {
            name: {"pos": d.xpos[body].copy(), "quat": d.xquat[body].copy(), "size": self._sizes[name]}
            for name, body in self.env.obj_body_id.items()
        }

    def site_poses(self) -> dict[str, dict[str, np.ndarray]]:
        d, out = self._seen, {}
        for name, site in self._sites.items():
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, d.site_xmat[site])
            out[name] = {"pos": d.site_xpos[site].copy(), "quat": quat, "size": self.model.site_size[site].copy()}
        return out

    def fixture_joints(self) -> dict[str, float]:
        return {name: float(self._seen.qpos[adr]) for name, adr in self._fixture_joints.items()}

    def _index_privileged(self) -> None:
        """Ids and constant sizes behind the privileged observation, looked up once."""
        m = self.model
        self._sizes = {name: body_half_extent(m, self.data, body) for name, body in self.env.obj_body_id.items()}
        self._sites = {}
        for name in self.env.object_sites_dict:
            site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
            if site >= 0:
                self._sites[name] = site
        self._fixture_joints = {}
        for name in self.env.fixtures_dict:
            for joint in getattr(self.env.fixtures_dict[name], "joints", []):
                jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint)
                if jid >= 0 and int(m.jnt_type[jid]) in (
                    int(mujoco.mjtJoint.mjJNT_HINGE),
                    int(mujoco.mjtJoint.mjJNT_SLIDE),
                ):
                    self._fixture_joints[joint] = int(m.jnt_qposadr[jid])

    def sim_state(self) -> np.ndarray:
        """Everything that determines the future of the episode, as one float vector."""
        d = self.data
        return np.concatenate([[d.time], d.qpos, d.qvel, d.act, d.qacc_warmstart, d.ctrl])

    def state_digest(self) -> str:
        """A short digest of `sim_state()`, as episode records keep one per step."""
        return short_digest(self.sim_state().tobytes())

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
        memory.return_render_data_to_memory(self.model)  # before the model is freed: see evabench/sim/memory.py
        self._control.close()

    def __enter__(self) -> LiberoScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
