"""The simulated world: PyBullet physics with a Panda arm, its hand, a table, objects
and depth cameras. The only module of ``robot_sim`` that imports pybullet.

Frames: ``b`` robot base = world (Panda base at the origin, table top at z = 0),
``c`` camera optical frame, ``o`` object (mesh) frame, ``g`` TCP (``panda_grasptarget``:
z approach, y finger closing direction). Units: m, rad, s, N. Time is sim time
(``steps / physics_hz``, 0 after the initial settling); nothing here reads a wall clock.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pybullet as p
import pybullet_data

from messages.camera_model import (
    CameraConfig,
    T_bc_from_look_at,
    T_from_xyz_rpy,
    extrinsic_covariance,
    intrinsics,
)
from messages.hardware import PANDA_URDF
from messages.objects import ObjectDirs
from messages.robot import PANDA_ARM_JOINTS, PANDA_FINGER_JOINTS
from messages.se3 import R_to_quat, exp_se3, inv, make_T, quat_to_R
from robot_sim.camera import DepthFrame, gl_depth_to_metric, gl_projection_matrix, gl_view_matrix
from robot_sim.config import SimConfig
from robot_sim.depth_noise import apply_depth_noise
from robot_sim.raycast import CameraRays, RaycastRenderer, Shape
from robot_sim.scenario import place_objects
from robot_sim.trajectory import (
    JointLimits,
    Trajectory,
    TrajectoryStatus,
    sample_trajectory,
    validate_trajectory,
)

__all__ = ["DepthFrame", "GripperState", "JointState", "SimWorld", "Snapshot", "TrajectoryStatus"]

ARM_JOINTS = PANDA_ARM_JOINTS
FINGER_JOINTS = PANDA_FINGER_JOINTS
_TCP_LINK = "panda_grasptarget"
_MOVING_MPS = 0.002  # finger speed (width rate) above which the gripper counts as moving
_SETTLED_RAD_S = 0.05  # arm speed below which a finished trajectory counts as settled
# TinyRenderer samples pixel i at window coordinate i (not i + 0.5); measured: with this
# offset back-projected pixels land on the rendered surfaces to ~1e-7 m.
_TINY_SAMPLE_OFFSET_PX = 0.0
_OBJECT_RGBA = (0.2, 0.4, 0.8, 1.0)
_GEOM_KINDS = {
    p.GEOM_MESH: "mesh",
    p.GEOM_BOX: "box",
    p.GEOM_SPHERE: "sphere",
    p.GEOM_CYLINDER: "cylinder",
    p.GEOM_CAPSULE: "capsule",
    p.GEOM_PLANE: "plane",
}


class JointState(NamedTuple):
    """Arm joints 1..7 then the two fingers: positions (rad | m), velocities, efforts (Nm | N)."""

    names: tuple[str, ...]
    positions: np.ndarray
    velocities: np.ndarray
    efforts: np.ndarray


@dataclass(frozen=True)
class GripperState:
    """Width between the fingers (m), squeeze force (N, mean of both fingers) and flags.

    ``stalled``: short of the commanded width, not moving, commanded at least
    ``gripper_stall_time_s`` ago (e.g. blocked by a grasped object).
    """

    width_m: float
    force_n: float
    contact: bool
    stalled: bool
    moving: bool
    target_width_m: float


@dataclass(frozen=True)
class Snapshot:
    """Physics state a frame is rendered from: sim time (s), physics step count and the
    world pose T_b_link (4x4) of every link slot (every link of every body, base included;
    read-only array). Taken by :meth:`SimWorld.snapshot` in the physics thread."""

    stamp_s: float
    step: int
    T_b_links: np.ndarray


class _Camera(NamedTuple):
    cfg: CameraConfig
    K: np.ndarray
    mount_slot: int  # link slot the camera is mounted on, -1 = world
    T_mc_true: np.ndarray  # camera optical frame in the mount frame (world: = T_bc)
    T_mc_published: np.ndarray
    rays: CameraRays | None  # raycast renderer only
    proj_gl: list[float]  # column-major, as pybullet wants
    rng: np.random.Generator  # depth noise, one stream per camera


def _poses_to_T(pos: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """N x 4 x 4 transforms from N positions (m) and N unit quaternions [x, y, z, w]."""
    q = np.asarray(quat_xyzw, dtype=float)
    x, y, z, w = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    T = np.zeros((len(pos), 4, 4))
    T[:, 0, :3] = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], 1)
    T[:, 1, :3] = np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], 1)
    T[:, 2, :3] = np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], 1)
    T[:, :3, 3] = pos
    T[:, 3, 3] = 1.0
    return T


class SimWorld:
    """A PyBullet DIRECT world stepped explicitly by :meth:`step`."""

    def __init__(self, cfg: SimConfig | None = None, assets_dir: ObjectDirs = None) -> None:
        self.cfg = cfg = cfg or SimConfig()
        self._cid = p.connect(p.DIRECT)
        self._kw = kw = {"physicsClientId": self._cid}
        self._dt = 1.0 / cfg.advanced.physics_hz
        self._steps = 0
        p.setGravity(0.0, 0.0, -9.81, **kw)
        p.setTimeStep(self._dt, **kw)
        p.setPhysicsEngineParameter(numSolverIterations=cfg.advanced.solver_iterations, **kw)
        self._make_table()
        self._load_robot()
        self._objects = self._spawn_objects(assets_dir)
        self._make_slots()
        self._cameras = self._make_cameras()
        raycast = any(cc.renderer == "raycast" for cc in cfg.scenario.cameras)
        self._raycaster = self._make_raycaster() if raycast else None
        self._traj: Trajectory | None = None
        self._traj_t0 = 0.0
        self._status = TrajectoryStatus("idle", 0, float("nan"))
        self._next_id = 1
        self._grip_target_m = cfg.home_gripper_width_m
        self._grip_t0 = 0.0
        self._hold(np.asarray(cfg.hardware.arm.home_q_rad, dtype=float))
        self.gripper_command(cfg.home_gripper_width_m, cfg.hardware.hand.max_force_n)
        for _ in range(int(round(cfg.advanced.settle_s * cfg.advanced.physics_hz))):
            p.stepSimulation(**kw)
        self._steps = 0
        self._grip_t0 = 0.0

    # ----------------------------------------------------------------- setup
    def _make_table(self) -> None:
        c = self.cfg
        half = [
            0.5 * (c.hardware.table.x_range_m[1] - c.hardware.table.x_range_m[0]),
            0.5 * (c.hardware.table.y_range_m[1] - c.hardware.table.y_range_m[0]),
            0.5 * c.hardware.table.thickness_m,
        ]
        centre = [
            0.5 * (c.hardware.table.x_range_m[0] + c.hardware.table.x_range_m[1]),
            0.5 * (c.hardware.table.y_range_m[0] + c.hardware.table.y_range_m[1]),
            -0.5 * c.hardware.table.thickness_m,
        ]
        kw = self._kw
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, **kw)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.6, 0.5, 0.4, 1], **kw)
        self._table = p.createMultiBody(0.0, col, vis, basePosition=centre, **kw)
        p.changeDynamics(self._table, -1, lateralFriction=c.advanced.table_lateral_friction, **kw)

    def _load_robot(self) -> None:
        c, kw = self.cfg, self._kw
        urdf = Path(pybullet_data.getDataPath()) / PANDA_URDF
        flags = p.URDF_ENABLE_CACHED_GRAPHICS_SHAPES
        self._robot = p.loadURDF(str(urdf), [0, 0, 0], useFixedBase=True, flags=flags, **kw)
        info = {}
        for j in range(p.getNumJoints(self._robot, **kw)):
            ji = p.getJointInfo(self._robot, j, **kw)
            info[ji[1].decode()] = (j, ji[8], ji[9], ji[10], ji[11])
            if ji[12].decode() == _TCP_LINK:
                self._tcp_link = j
        self._arm = [info[n][0] for n in ARM_JOINTS]
        self._fingers = [info[n][0] for n in FINGER_JOINTS]
        self._all = self._arm + self._fingers
        self._arm_effort = [info[n][3] for n in ARM_JOINTS]
        self.joint_limits = JointLimits(
            names=ARM_JOINTS,
            lower_rad=tuple(info[n][1] for n in ARM_JOINTS),
            upper_rad=tuple(info[n][2] for n in ARM_JOINTS),
            velocity_rad_s=tuple(info[n][4] for n in ARM_JOINTS),
        )
        for j, q in zip(self._arm, c.hardware.arm.home_q_rad, strict=True):
            p.resetJointState(self._robot, j, q, **kw)
        for j in self._fingers:
            p.resetJointState(self._robot, j, 0.5 * c.home_gripper_width_m, **kw)
            p.changeDynamics(
                self._robot,
                j,
                lateralFriction=c.advanced.finger_lateral_friction,
                spinningFriction=c.advanced.finger_spinning_friction,
                **kw,
            )
        # The Franka Hand's fingers are mechanically coupled (URDF mimic, which pybullet
        # ignores): a gear constraint keeps them symmetric, so a squeezed object cannot
        # drift sideways with both finger motors at their force limit.
        gear = p.createConstraint(
            self._robot,
            self._fingers[0],
            self._robot,
            self._fingers[1],
            p.JOINT_GEAR,
            [1, 0, 0],
            [0, 0, 0],
            [0, 0, 0],
            **kw,
        )
        coupling_n = c.advanced.finger_coupling_max_force_n
        p.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=coupling_n, **kw)
        self._kp = [c.advanced.arm_position_gain] * 7
        self._kd = [c.advanced.arm_velocity_gain] * 7

    def _spawn_objects(self, assets_dir: ObjectDirs) -> dict[str, int]:
        """Spawn the scenario's objects (placed by :func:`robot_sim.scenario.place_objects`:
        fixed or seeded-random, resting on the table, not overlapping); keyed by instance name."""
        c, kw = self.cfg, self._kw
        bodies = {}
        for placed in place_objects(c, assets_dir):
            m, T = placed.model, placed.T_bo
            pos, q = m.T_o_mesh[:3, 3].tolist(), R_to_quat(m.T_o_mesh[:3, :3]).tolist()
            scale = list(m.mesh_scale)
            col = p.createCollisionShape(
                p.GEOM_MESH,
                fileName=str(m.collision_path),
                meshScale=scale,
                collisionFramePosition=pos,
                collisionFrameOrientation=q,
                **kw,
            )
            vis = p.createVisualShape(
                p.GEOM_MESH,
                fileName=str(m.mesh_path),
                meshScale=scale,
                visualFramePosition=pos,
                visualFrameOrientation=q,
                rgbaColor=_OBJECT_RGBA,
                **kw,
            )
            body = p.createMultiBody(
                m.mass_kg, col, vis, T[:3, 3].tolist(), R_to_quat(T[:3, :3]).tolist(), **kw
            )
            p.changeDynamics(
                body,
                -1,
                lateralFriction=m.friction,
                spinningFriction=c.advanced.object_spinning_friction,
                rollingFriction=c.advanced.object_rolling_friction,
                **kw,
            )
            bodies[placed.name] = body
        return bodies

    def _make_slots(self) -> None:
        """Index every link of every body (base first) as a 'link slot' for snapshots."""
        kw = self._kw
        self._bodies: list[tuple[int, int, int, np.ndarray]] = []  # body, slot0, n_links, T_com_link
        self._slot_of: dict[tuple[int, int], int] = {}
        n = 0
        for i in range(p.getNumBodies(**kw)):
            body = p.getBodyUniqueId(i, **kw)
            nj = p.getNumJoints(body, **kw)
            di = p.getDynamicsInfo(body, -1, **kw)  # base pose is reported at its inertial frame
            T_link_com = make_T(quat_to_R(di[4]), di[3])
            self._bodies.append((body, n, nj, inv(T_link_com)))
            for link in range(-1, nj):
                self._slot_of[(body, link)] = n + 1 + link
            n += 1 + nj
        self._n_slots = n

    def _shape(self, slot: int, geom: int, dims, path: bytes, T_ls: np.ndarray) -> Shape:
        kind = _GEOM_KINDS.get(geom, f"pybullet geometry {geom}")
        if kind == "mesh":
            return Shape(slot, kind, T_ls, (), path.decode(), tuple(dims[:3]))
        if kind == "box":
            return Shape(slot, kind, T_ls, tuple(dims[:3]))
        if kind == "sphere":
            return Shape(slot, kind, T_ls, (dims[0],))
        return Shape(slot, kind, T_ls, tuple(dims[:2]))  # cylinder / capsule: length, radius

    def _make_raycaster(self) -> RaycastRenderer:
        visual, collision, n_slots = self.scene_shapes()
        return RaycastRenderer(visual, n_slots, fallback=collision)

    def scene_shapes(self) -> tuple[list[Shape], list[Shape], int]:
        """(visual shapes, collision shapes, number of link slots) of every body, in link
        frames, indexed like :attr:`Snapshot.T_b_links` — what the ray caster renders (a
        body without visual shapes is drawn from its collision shapes; a link whose visual
        mesh cannot be read, e.g. .dae, falls back to its collision shapes). Picklable, so
        another process can build its own :class:`RaycastRenderer` and render snapshots."""
        kw = self._kw
        # Visual frames come in the link frame, collision frames in the inertial frame.
        visual, collision = [], []
        for body, slot0, nj, _ in self._bodies:
            vis = p.getVisualShapeData(body, **kw)
            for v in vis:
                T_ls = make_T(quat_to_R(v[6]), v[5])
                visual.append(self._shape(self._slot_of[(body, v[1])], v[2], v[3], v[4], T_ls))
            for link in range(-1, nj):
                di = p.getDynamicsInfo(body, link, **kw)
                T_l_com = make_T(quat_to_R(di[4]), di[3])
                for c in p.getCollisionShapeData(body, link, **kw):
                    T_ls = T_l_com @ make_T(quat_to_R(c[6]), c[5])
                    shape = self._shape(slot0 + 1 + link, c[2], c[3], c[4], T_ls)
                    (collision if vis else visual).append(shape)
        return visual, collision, self._n_slots

    def _mount_slot(self, mount: str) -> int:
        if mount == "world":
            return -1
        kw = self._kw
        names = {p.getBodyInfo(self._robot, **kw)[0].decode(): -1}
        for j in range(p.getNumJoints(self._robot, **kw)):
            names[p.getJointInfo(self._robot, j, **kw)[12].decode()] = j
        if mount not in names:
            raise ValueError(f"camera mount {mount!r} is not 'world' or a robot link: {sorted(names)}")
        return self._slot_of[(self._robot, names[mount])]

    def _make_cameras(self) -> dict[str, _Camera]:
        rng = np.random.default_rng([self.cfg.scenario.seed, 2])
        cams = {}
        for i, cc in enumerate(self.cfg.scenario.cameras):
            K = intrinsics(cc)
            slot = self._mount_slot(cc.mount)
            if slot < 0:
                T_true = T_bc_from_look_at(cc.eye_m, cc.target_m, cc.up)
            else:
                T_true = T_from_xyz_rpy(cc.mount_xyz_m, cc.mount_rpy_rad)
            T_pub = T_true @ T_from_xyz_rpy(cc.calib_error_xyz_m, cc.calib_error_rpy_rad)
            if cc.extrinsic_error_enabled:
                xi = rng.multivariate_normal(np.zeros(6), extrinsic_covariance(cc))
                T_pub = T_pub @ exp_se3(xi)
            rays = None
            if cc.renderer == "raycast":
                rays = CameraRays(K, cc.width_px, cc.height_px, cc.near_m, cc.far_m)
            proj = gl_projection_matrix(
                K, cc.width_px, cc.height_px, cc.near_m, cc.far_m, _TINY_SAMPLE_OFFSET_PX
            )
            noise_rng = np.random.default_rng([self.cfg.scenario.seed, 1, i])
            cams[cc.camera_id] = _Camera(
                cc, K, slot, T_true, T_pub, rays, proj.flatten(order="F").tolist(), noise_rng
            )
        return cams

    # ------------------------------------------------------------- lifecycle
    def close(self) -> None:
        """Disconnect from the physics server (idempotent)."""
        if self._cid >= 0:
            p.disconnect(**self._kw)
            self._cid = -1

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def time_s(self) -> float:
        """Sim time (s): physics steps since the end of settling / physics_hz."""
        return self._steps * self._dt

    @property
    def step_count(self) -> int:
        return self._steps

    # ------------------------------------------------------------ simulation
    def step(self, n_steps: int = 1) -> None:
        """Advance ``n_steps`` physics steps, applying the active trajectory."""
        for _ in range(n_steps):
            executing = self._status.state == "executing"
            if executing:
                q, qd = sample_trajectory(self._traj, self.time_s - self._traj_t0)
                self._command_arm(q, qd)
            p.stepSimulation(**self._kw)
            self._steps += 1
            if executing and self.time_s - self._traj_t0 >= self._traj.duration_s:
                self._check_goal()

    def _command_arm(self, q: np.ndarray, qd: np.ndarray) -> None:
        p.setJointMotorControlArray(
            self._robot,
            self._arm,
            p.POSITION_CONTROL,
            targetPositions=q.tolist(),
            targetVelocities=qd.tolist(),
            forces=self._arm_effort,
            positionGains=self._kp,
            velocityGains=self._kd,
            **self._kw,
        )

    def _hold(self, q: np.ndarray) -> None:
        self._command_arm(np.asarray(q, dtype=float), np.zeros(7))

    def _arm_qv(self) -> tuple[np.ndarray, np.ndarray]:
        s = p.getJointStates(self._robot, self._arm, **self._kw)
        return np.array([x[0] for x in s]), np.array([x[1] for x in s])

    def _check_goal(self) -> None:
        c, traj = self.cfg, self._traj
        q, qd = self._arm_qv()
        err = float(np.max(np.abs(q - traj.final_rad)))
        tid = self._status.trajectory_id
        if err <= c.advanced.trajectory_goal_tolerance_rad and np.max(np.abs(qd)) <= _SETTLED_RAD_S:
            self._status = TrajectoryStatus("succeeded", tid, err)
            self._hold(traj.final_rad)  # drop the last segment's velocity feed-forward
        elif self.time_s - self._traj_t0 > traj.duration_s + c.advanced.trajectory_goal_time_tolerance_s:
            self._status = TrajectoryStatus("aborted", tid, err)
            self._hold(q)

    # ----------------------------------------------------------- arm control
    def start_trajectory(
        self,
        joint_names: Sequence[str],
        positions: np.ndarray,
        times_from_start_s: np.ndarray,
    ) -> int:
        """Validate and start a joint trajectory now; returns its id (1, 2, ...).

        ``positions`` (N x 7, rad) columns follow ``joint_names`` (a permutation of
        panda_joint1..7); ``times_from_start_s`` (N,) count from this call. Replaces
        (cancels) any active trajectory. Raises ValueError with the reason if invalid
        (see :func:`robot_sim.trajectory.validate_trajectory`); nothing changes then.
        """
        traj = self.check_trajectory(joint_names, positions, times_from_start_s)
        tid = self._next_id
        self._next_id += 1
        self._traj, self._traj_t0 = traj, self.time_s
        self._status = TrajectoryStatus("executing", tid, float("nan"))
        return tid

    def check_trajectory(
        self,
        joint_names: Sequence[str],
        positions: np.ndarray,
        times_from_start_s: np.ndarray,
    ) -> Trajectory:
        """The validated trajectory (canonical joint order) as if started now; ValueError if invalid."""
        q_now, _ = self._arm_qv()
        return validate_trajectory(
            joint_names,
            positions,
            times_from_start_s,
            q_now,
            self.joint_limits,
            start_tolerance_rad=self.cfg.advanced.trajectory_start_tolerance_rad,
            velocity_margin=self.cfg.advanced.trajectory_velocity_margin,
        )

    def trajectory_state(self) -> TrajectoryStatus:
        """Status of the most recent trajectory (see :class:`TrajectoryStatus`)."""
        return self._status

    def stop(self) -> None:
        """Cancel any active trajectory and hold the arm where it is now."""
        q, _ = self._arm_qv()
        self._hold(q)
        if self._status.state == "executing":
            err = float(np.max(np.abs(q - self._traj.final_rad)))
            self._status = TrajectoryStatus("canceled", self._status.trajectory_id, err)

    # --------------------------------------------------------------- gripper
    def gripper_command(self, width_m: float, max_force_n: float) -> None:
        """Move both fingers to ``width_m / 2`` (0..0.08 m total) pushing at most
        ``max_force_n`` (0 < F <= gripper_max_force_n) each; raises ValueError otherwise."""
        c = self.cfg
        w, f = float(width_m), float(max_force_n)
        if not (np.isfinite(w) and 0.0 <= w <= c.hardware.hand.max_width_m):
            raise ValueError(f"gripper width {width_m} m outside [0, {c.hardware.hand.max_width_m}]")
        if not (np.isfinite(f) and 0.0 < f <= c.hardware.hand.max_force_n):
            raise ValueError(f"gripper force {max_force_n} N outside (0, {c.hardware.hand.max_force_n}]")
        for j in self._fingers:
            p.setJointMotorControl2(
                self._robot,
                j,
                p.POSITION_CONTROL,
                targetPosition=0.5 * w,
                force=f,
                maxVelocity=0.5 * c.advanced.gripper_speed_mps,
                **self._kw,
            )
        self._grip_target_m, self._grip_t0 = w, self.time_s

    def gripper_state(self) -> GripperState:
        """Current gripper width, squeeze force and contact / stall / motion flags."""
        kw = self._kw
        s = p.getJointStates(self._robot, self._fingers, **kw)
        width = s[0][0] + s[1][0]
        rate = abs(s[0][1]) + abs(s[1][1])
        force = 0.5 * (abs(s[0][3]) + abs(s[1][3]))
        contact = False
        for j in self._fingers:
            pts = p.getContactPoints(bodyA=self._robot, linkIndexA=j, **kw)
            contact |= any(pt[2] != self._robot for pt in pts)
        moving = rate > _MOVING_MPS
        short = abs(width - self._grip_target_m) > self.cfg.advanced.gripper_width_tolerance_m
        waited = self.time_s - self._grip_t0 >= self.cfg.advanced.gripper_stall_time_s
        stalled = short and not moving and waited
        return GripperState(width, force, contact, stalled, moving, self._grip_target_m)

    # ------------------------------------------------------------- sensing
    def joint_state(self) -> JointState:
        """Positions, velocities and motor efforts of panda_joint1..7 and both fingers."""
        s = p.getJointStates(self._robot, self._all, **self._kw)
        a = np.array([(x[0], x[1], x[3]) for x in s])
        return JointState(ARM_JOINTS + FINGER_JOINTS, a[:, 0], a[:, 1], a[:, 2])

    def tcp_pose(self) -> np.ndarray:
        """T_bg of the TCP frame (panda_grasptarget) from the simulator's kinematics."""
        ls = p.getLinkState(
            self._robot, self._tcp_link, computeForwardKinematics=True, physicsClientId=self._cid
        )
        return make_T(quat_to_R(ls[5]), ls[4])

    @property
    def camera_ids(self) -> tuple[str, ...]:
        return tuple(self._cameras)

    def snapshot(self) -> Snapshot:
        """Sim time and the world pose of every link now (physics thread; ~0.1 ms).

        Render and calibration calls given this snapshot use it and make no pybullet call,
        so they may run on another thread while the physics steps on.
        """
        kw = self._kw
        pos = np.empty((self._n_slots, 3))
        quat = np.empty((self._n_slots, 4))
        for body, slot0, nj, _ in self._bodies:
            pos[slot0], quat[slot0] = p.getBasePositionAndOrientation(body, **kw)
            if nj:
                ls = p.getLinkStates(body, list(range(nj)), computeForwardKinematics=True, **kw)
                pos[slot0 + 1 : slot0 + 1 + nj] = [s[4] for s in ls]
                quat[slot0 + 1 : slot0 + 1 + nj] = [s[5] for s in ls]
        T = _poses_to_T(pos, quat)
        for _, slot0, _, T_com_link in self._bodies:
            T[slot0] = T[slot0] @ T_com_link
        T.flags.writeable = False
        return Snapshot(self.time_s, self._steps, T)

    def _camera(self, camera_id: str) -> _Camera:
        if camera_id not in self._cameras:
            raise ValueError(f"unknown camera {camera_id!r}; have {sorted(self._cameras)}")
        return self._cameras[camera_id]

    def _camera_poses(self, cam: _Camera, snap: Snapshot | None) -> tuple[np.ndarray, np.ndarray]:
        """(true, published) T_bc of a camera at a snapshot (taken now when None)."""
        if cam.mount_slot < 0:
            return cam.T_mc_true, cam.T_mc_published
        T_bl = (snap or self.snapshot()).T_b_links[cam.mount_slot]
        return T_bl @ cam.T_mc_true, T_bl @ cam.T_mc_published

    def camera_calibration(
        self, camera_id: str, snapshot: Snapshot | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K 3x3 px, published T_bc 4x4 at ``snapshot`` (now when None), 6x6 covariance
        of T_bc [rotation, translation], right perturbation).

        A mounted camera's T_bc is the mount link's forward kinematics at the snapshot
        times the published hand-eye mount; the covariance is that of the mount.
        """
        cam = self._camera(camera_id)
        return cam.K.copy(), self._camera_poses(cam, snapshot)[1].copy(), extrinsic_covariance(cam.cfg)

    def render_depth(self, camera_id: str, snapshot: Snapshot | None = None) -> DepthFrame:
        """Depth frame of ``snapshot`` (taken now when None), with noise if enabled.

        The frame is stamped with the snapshot's time and carries the published T_bc at
        that time. ``renderer = "raycast"``: no pybullet call when a snapshot is given, so
        it may run on another thread than the physics (one thread per camera: each camera
        has its own noise generator). ``"tiny"``: TinyRenderer draws the current physics
        state, so a snapshot from an earlier step raises ValueError.
        """
        cam = self._camera(camera_id)
        cc = cam.cfg
        snap = snapshot or self.snapshot()
        T_true, T_pub = self._camera_poses(cam, snap)
        if cam.rays is not None:
            img = self._raycaster.render(snap.T_b_links, cam.rays, T_true)
            depth, cos = img.depth_m, img.cos_incidence
        else:
            if snap.step != self._steps:
                raise ValueError(
                    f"the tiny renderer draws the current state (step {self._steps}), "
                    f"not snapshot step {snap.step}; use renderer = 'raycast'"
                )
            img = p.getCameraImage(
                cc.width_px,
                cc.height_px,
                viewMatrix=gl_view_matrix(T_true).flatten(order="F").tolist(),
                projectionMatrix=cam.proj_gl,
                renderer=p.ER_TINY_RENDERER,
                flags=p.ER_NO_SEGMENTATION_MASK,
                **self._kw,
            )
            buf = np.asarray(img[3], dtype=np.float64).reshape(cc.height_px, cc.width_px)
            depth, cos = gl_depth_to_metric(buf, cc.near_m, cc.far_m), None
        depth = apply_depth_noise(depth, cos, cam.K, cc.noise, cam.rng)
        return DepthFrame(camera_id, snap.stamp_s, depth, cam.K.copy(), T_pub.copy(), cos)

    # ----------------------------------------------------------------- truth
    def object_poses(self) -> dict[str, np.ndarray]:
        """Ground truth T_bo of every object (for the truth topic only)."""
        out = {}
        for oid, body in self._objects.items():
            pos, quat = p.getBasePositionAndOrientation(body, **self._kw)
            out[oid] = make_T(quat_to_R(quat), pos)
        return out

    def true_camera_poses(self, snapshot: Snapshot | None = None) -> dict[str, np.ndarray]:
        """Ground truth T_bc of every camera at ``snapshot`` (now when None); differs from
        the published one by the configured calibration error."""
        snap = snapshot or self.snapshot()
        return {cid: self._camera_poses(cam, snap)[0].copy() for cid, cam in self._cameras.items()}
