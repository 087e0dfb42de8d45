"""The executor's own kinematic/collision model (the only grasp_executor module using PyBullet).

Like MoveIt's planning scene: a private PyBullet client in DIRECT mode holding pybullet_data's
``franka_panda/panda.urdf`` fixed at the origin of the base frame ``b``, the table as a box
(top at z = 0) and each estimated object at its *estimated* pose with the collision model the
simulator gives it (``robot_sim.bullet_world``): the file ``model.collision_path`` scaled by
``model.mesh_scale`` and placed by ``model.T_o_mesh`` in frame o, which PyBullet builds as one
convex hull per ``o`` part of a multi-part OBJ (a single-part mesh: its convex hull), with
PyBullet's 1 mm mesh margin. Shapes are built once per model and shared by every body using
them. :meth:`PlanningScene.set_box` adds a plain box obstacle; either may carry a margin of its
own on top of the configured one (an uncertain neighbour is kept further from). An object the hand holds is
*attached* (:meth:`PlanningScene.attach`): it follows the grasp frame in every collision
query and is checked against the table, the other objects and the arm (not the hand and
fingers holding it), so a transit that would drag the carried object through something fails.

Every query (FK, IK, collision) sets joint states, computes, then restores the previous
joint state, so queries never leak into one another. Units: m, rad.
"""

from __future__ import annotations

import contextlib
import itertools
import math
from collections.abc import Callable, Iterator

import numpy as np
import pybullet as p
import pybullet_data

from grasp_executor.config import ExecutorConfig
from messages.hardware import PANDA_URDF
from messages.objects import ObjectModel
from messages.se3 import R_to_quat, exp_so3, inv, log_so3, make_T, quat_to_R, rotation_angle_rad

__all__ = ["ARM_JOINTS", "FINGER_JOINTS", "LIMIT_SLACK_RAD", "PlanningScene"]

ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
# a measured joint this little past its limit is at the limit: the PD controller holding the arm
# at a limit overshoots it by ~1e-5 rad (assets jenga and duck: -2.96710 rad read at -2.9671)
LIMIT_SLACK_RAD = 1e-3
_HAND_LINK = 8
# Link indices with collision geometry (-1 = panda_link0; 7 = panda_link8 has none).
_GEOM_LINKS = (-1, 0, 1, 2, 3, 4, 5, 6, 8, 9, 10)
# Pairs that touch by construction (parent/child, link7-hand through the empty link8,
# hand-fingers, finger-finger when closed on nothing): never checked, as in an SRDF.
_ALLOWED_SELF = {(-1, 0), (0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (6, 8)}
_ALLOWED_SELF |= {(8, 9), (8, 10), (9, 10)}
_SELF_PAIRS = tuple(pr for pr in itertools.combinations(_GEOM_LINKS, 2) if pr not in _ALLOWED_SELF)
_TABLE_EXEMPT = (-1,)  # panda_link0 stands on the table


class PlanningScene:
    """Kinematic and collision queries for the Panda among the table and estimated objects.

    ``fk``/``ik`` use the grasp frame g (``cfg.tcp``); poses are 4x4 ``T_bg`` in the base frame.
    """

    def __init__(self, cfg: ExecutorConfig | None = None) -> None:
        self.cfg = cfg or ExecutorConfig()
        self._client = p.connect(p.DIRECT)
        c = self._client
        self._robot = p.loadURDF(
            pybullet_data.getDataPath() + "/" + PANDA_URDF,
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            useFixedBase=True,
            physicsClientId=c,
        )
        info = [p.getJointInfo(self._robot, j, physicsClientId=c) for j in ARM_JOINTS]
        self.joint_lower_rad = np.array([i[8] for i in info], dtype=float)
        self.joint_upper_rad = np.array([i[9] for i in info], dtype=float)
        self.link_names = {
            -1: "panda_link0",
            **{
                j: p.getJointInfo(self._robot, j, physicsClientId=c)[12].decode()
                for j in range(p.getNumJoints(self._robot, physicsClientId=c))
            },
        }
        self.tcp_link = self.cfg.hardware.hand.tcp_link_index
        self.T_link_g = make_T(
            exp_so3(np.asarray(self.cfg.hardware.hand.tcp_rotvec_rad)),
            np.asarray(self.cfg.hardware.hand.tcp_offset_xyz_m),
        )
        self._T_g_link = inv(self.T_link_g)
        # Reach bound: joint 2's origin (the shoulder) is fixed in b, and consecutive link-frame
        # origins are rigidly connected, so |p_tcp - shoulder| <= sum of those distances
        # (triangle inequality): a rigorous, cheap pre-check before IK.
        self._set_joints(np.asarray(self.cfg.home_q_rad, float), 0.0)
        origins = [self._link_T(j)[:3, 3] for j in (1, 2, 3, 4, 5, 6, 7, _HAND_LINK)]
        origins.append((self._link_T(self.tcp_link) @ self.T_link_g)[:3, 3])
        self.shoulder_b = origins[0].copy()
        self.max_reach_m = float(sum(np.linalg.norm(b - a) for a, b in itertools.pairwise(origins)))
        lo, hi = self.cfg.table_box_m()
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=((hi - lo) / 2).tolist(), physicsClientId=c)
        self._table = p.createMultiBody(0.0, shape, -1, ((hi + lo) / 2).tolist(), physicsClientId=c)
        self._objects: dict[str, tuple[int, tuple]] = {}  # object id -> (body, shape key)
        self._shapes: dict[tuple, int] = {}  # shape key -> PyBullet collision shape (per model)
        self._attached: dict[str, np.ndarray] = {}  # object id -> T_go (object in grasp frame)
        self._table_contact: set[str] = set()  # attached objects allowed to touch the table
        self._margins: dict[str, float] = {}  # object id -> collision margin on top of env_margin_m
        self._set_joints(np.asarray(self.cfg.home_q_rad, float), self.cfg.gripper_open_width_m)

    # -- lifecycle ---------------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the private PyBullet client (idempotent)."""
        if self._client is not None and p.isConnected(self._client):
            p.disconnect(self._client)
        self._client = None

    def __enter__(self) -> PlanningScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- world ---------------------------------------------------------------------------------
    def set_object(self, object_id: str, model: ObjectModel, T_bo: np.ndarray, margin_m: float = 0.0) -> None:
        """Add or move object ``object_id`` (model ``model``'s collision mesh) at pose ``T_bo``;
        the robot keeps ``margin_m`` more than ``env_margin_m`` from it (an uncertain neighbour)."""
        T = model.T_o_mesh
        key = ("mesh", str(model.collision_path), tuple(model.mesh_scale), tuple(np.round(T, 12).ravel()))
        self._place(object_id, key, T_bo, margin_m)

    def set_box(
        self, object_id: str, extent_m: tuple[float, float, float], T_bo: np.ndarray, margin_m: float = 0.0
    ) -> None:
        """Add or move a box obstacle of size ``extent_m`` (m, along its x/y/z) centred at ``T_bo``
        (``margin_m`` as in :meth:`set_object`)."""
        ext = tuple(float(e) for e in extent_m)
        if len(ext) != 3 or not all(math.isfinite(e) and e > 0 for e in ext):
            raise ValueError(f"set_box({object_id!r}): extent_m must be 3 positive lengths, got {extent_m}")
        self._place(object_id, ("box", ext), T_bo, margin_m)

    def _place(self, object_id: str, key: tuple, T_bo: np.ndarray, margin_m: float = 0.0) -> None:
        T_bo = np.asarray(T_bo, dtype=float)
        if T_bo.shape != (4, 4) or not np.all(np.isfinite(T_bo)):
            raise ValueError(f"set_object({object_id!r}): T_bo must be a finite 4x4 array")
        if not (math.isfinite(margin_m) and margin_m >= 0.0):
            raise ValueError(f"set_object({object_id!r}): margin_m must be finite and >= 0, got {margin_m}")
        if margin_m > 0.0:
            self._margins[object_id] = float(margin_m)
        else:
            self._margins.pop(object_id, None)
        if object_id in self._objects and self._objects[object_id][1] != key:
            self.remove_object(object_id)
        if object_id not in self._objects:
            pos, orn = T_bo[:3, 3].tolist(), R_to_quat(T_bo[:3, :3]).tolist()
            body = p.createMultiBody(0.0, self._shape(key), -1, pos, orn, physicsClientId=self._client)
            self._objects[object_id] = (body, key)
        else:
            self._move_body(object_id, T_bo)

    def _shape(self, key: tuple) -> int:
        """The collision shape of ``key`` (built once): a box, or a mesh as the simulator builds it."""
        if key not in self._shapes:
            c = self._client
            if key[0] == "box":
                shape = p.createCollisionShape(
                    p.GEOM_BOX, halfExtents=[e / 2 for e in key[1]], physicsClientId=c
                )
            else:
                T = np.asarray(key[3]).reshape(4, 4)
                shape = p.createCollisionShape(
                    p.GEOM_MESH,
                    fileName=key[1],
                    meshScale=list(key[2]),
                    collisionFramePosition=T[:3, 3].tolist(),
                    collisionFrameOrientation=R_to_quat(T[:3, :3]).tolist(),
                    physicsClientId=c,
                )
            if shape < 0:
                raise ValueError(f"PyBullet could not build the collision shape of {key[1]!r}")
            self._shapes[key] = shape
        return self._shapes[key]

    def _move_body(self, object_id: str, T_bo: np.ndarray) -> None:
        p.resetBasePositionAndOrientation(
            self._objects[object_id][0],
            T_bo[:3, 3].tolist(),
            R_to_quat(T_bo[:3, :3]).tolist(),
            physicsClientId=self._client,
        )

    def remove_object(self, object_id: str) -> None:
        """Remove an object (and its attachment); unknown ids raise ValueError."""
        if object_id not in self._objects:
            raise ValueError(f"remove_object: unknown object {object_id!r}")
        self._attached.pop(object_id, None)
        self._table_contact.discard(object_id)
        self._margins.pop(object_id, None)
        p.removeBody(self._objects.pop(object_id)[0], physicsClientId=self._client)

    def attach(self, object_id: str, model: ObjectModel, T_go: np.ndarray) -> None:
        """The hand holds ``object_id``: from now on it is at ``FK(q) @ T_go`` in every
        collision query (``T_go``: the object in the grasp frame, e.g. ``inv(T_og)``)."""
        T_go = np.asarray(T_go, dtype=float)
        if T_go.shape != (4, 4) or not np.all(np.isfinite(T_go)):
            raise ValueError(f"attach({object_id!r}): T_go must be a finite 4x4 array")
        self.set_object(object_id, model, self._link_T(self.tcp_link) @ self.T_link_g @ T_go)
        self._attached[object_id] = T_go.copy()

    def detach(self, object_id: str, T_bo: np.ndarray | None = None) -> None:
        """The hand let go: the object stays a static obstacle (at ``T_bo`` if given)."""
        if object_id not in self._attached:
            raise ValueError(f"detach: {object_id!r} is not attached")
        del self._attached[object_id]
        self._table_contact.discard(object_id)
        if T_bo is not None:
            self._move_body(object_id, np.asarray(T_bo, dtype=float))

    @property
    def attached(self) -> tuple[str, ...]:
        return tuple(self._attached)

    @contextlib.contextmanager
    def table_contact_allowed(self, object_id: str):
        """Within the block the attached ``object_id`` may touch the table (setting it down)."""
        if object_id not in self._attached:
            raise ValueError(f"table_contact_allowed: {object_id!r} is not attached")
        self._table_contact.add(object_id)
        try:
            yield self
        finally:
            self._table_contact.discard(object_id)

    @property
    def object_ids(self) -> tuple[str, ...]:
        return tuple(self._objects)

    # -- kinematics ----------------------------------------------------------------------------
    def onto_limits(self, q7: np.ndarray, slack_rad: float = LIMIT_SLACK_RAD) -> np.ndarray:
        """``q7`` with every joint within ``slack_rad`` past a limit put on that limit (a measured
        joint at its limit may read a hair past it: a path or trajectory must not start there)."""
        q = np.asarray(q7, dtype=float)
        lo, hi = self.joint_lower_rad, self.joint_upper_rad
        near = (q >= lo - slack_rad) & (q <= hi + slack_rad)
        return np.where(near, np.clip(q, lo, hi), q)

    def within_limits(self, q7: np.ndarray, tol_rad: float = 0.0) -> bool:
        """True if every arm joint is within its URDF limits (+- ``tol_rad``)."""
        q = np.asarray(q7, dtype=float)
        lo, hi = self.joint_lower_rad - tol_rad, self.joint_upper_rad + tol_rad
        return bool(np.all(q >= lo) and np.all(q <= hi))

    def fk(self, q7: np.ndarray) -> np.ndarray:
        """Forward kinematics: ``T_bg`` (4x4) of the grasp frame for arm joints ``q7`` (rad)."""
        q = self._check_q(q7)
        saved = self._get_joints()
        try:
            self._set_joints(q, None)
            return self._link_T(self.tcp_link) @ self.T_link_g
        finally:
            self._restore(saved)

    def link_poses(self, q7: np.ndarray, finger_width_m: float) -> dict[str, np.ndarray]:
        """``T_b<link>`` (URDF link frames) of every link, by URDF link name."""
        q = self._check_q(q7)
        saved = self._get_joints()
        try:
            self._set_joints(q, finger_width_m)
            out = {self.link_names[-1]: np.eye(4)}
            for j in range(len(self.link_names) - 1):
                out[self.link_names[j]] = self._link_T(j)
            return out
        finally:
            self._restore(saved)

    def reach_ok(self, p_b: np.ndarray) -> bool:
        """Cheap necessary condition for a TCP position (m, frame b) to be reachable."""
        return float(np.linalg.norm(np.asarray(p_b) - self.shoulder_b)) <= self.max_reach_m

    def pose_error(self, T_bg: np.ndarray, q7: np.ndarray) -> tuple[float, float]:
        """(position error m, rotation error rad) between FK(q7) and ``T_bg``."""
        T = self.fk(q7)
        e_t = float(np.linalg.norm(T[:3, 3] - T_bg[:3, 3]))
        return e_t, rotation_angle_rad(T[:3, :3].T @ T_bg[:3, :3])

    def ik(
        self,
        T_bg: np.ndarray,
        q_seed: np.ndarray,
        accept: Callable[[np.ndarray], bool] | None = None,
        max_seeds: int | None = None,
    ) -> np.ndarray | None:
        """Joint angles (7,) putting the grasp frame at ``T_bg``, or None.

        For each seed: PyBullet's damped-least-squares IK (``maxNumIterations`` /
        ``residualThreshold`` from ``cfg.advanced.ik``), clipped into the joint limits, then at most
        ``refine_iterations`` damped Gauss-Newton steps on the full 6-D pose error with
        PyBullet's Jacobian, each step clipped into the limits (PyBullet alone stops 0.1-1 mm
        short on ~70% of poses away from home). Seeds: ``q_seed``, ``restarts`` more (seed +
        uniform perturbation from ``default_rng(cfg.advanced.ik.seed)``, the last one home), then
        ``random_restarts`` uniform seeds within the limits (other IK branches). An answer is
        returned only if it is within the joint limits, FK reproduces ``T_bg`` to
        ``position_tol_m`` / ``rotation_tol_rad`` and ``accept(q)`` (if given, e.g.
        collision-free) holds; otherwise the search goes on. ``max_seeds`` caps the seeds
        tried (1 = only ``q_seed``: stay on its branch, e.g. along a Cartesian path).
        """
        T_bg = np.asarray(T_bg, dtype=float)
        if T_bg.shape != (4, 4) or not np.all(np.isfinite(T_bg)):
            raise ValueError("ik: T_bg must be a finite 4x4 array")
        q_seed = self._check_q(q_seed)
        ikc = self.cfg.advanced.ik
        T_blink = T_bg @ self._T_g_link
        pos = T_blink[:3, 3].tolist()
        orn = R_to_quat(T_blink[:3, :3]).tolist()
        lo, hi = self.joint_lower_rad, self.joint_upper_rad
        saved = self._get_joints()
        try:
            for k, seed in enumerate(self._ik_seeds(q_seed)):
                if max_seeds is not None and k >= max_seeds:
                    break
                self._set_joints(seed, None)
                sol = p.calculateInverseKinematics(
                    self._robot,
                    self.tcp_link,
                    pos,
                    orn,
                    maxNumIterations=ikc.max_iterations,
                    residualThreshold=ikc.residual_threshold,
                    physicsClientId=self._client,
                )
                q = np.asarray(sol[:7], dtype=float)
                if not np.all(np.isfinite(q)):
                    continue
                q = self._refine(T_blink, np.clip(q, lo, hi))
                self._set_joints(q, None)
                T = self._link_T(self.tcp_link) @ self.T_link_g
                e_t = float(np.linalg.norm(T[:3, 3] - T_bg[:3, 3]))
                e_r = rotation_angle_rad(T[:3, :3].T @ T_bg[:3, :3])
                if not self.within_limits(q) or e_t > ikc.position_tol_m:
                    continue
                if e_r > ikc.rotation_tol_rad:
                    continue
                if accept is None or accept(q):
                    return q
            return None
        finally:
            self._restore(saved)

    def _ik_seeds(self, q_seed: np.ndarray) -> Iterator[np.ndarray]:
        """Seeds in order (lazily: most IK calls succeed on the first)."""
        ikc = self.cfg.advanced.ik
        lo, hi = self.joint_lower_rad, self.joint_upper_rad
        rng = np.random.default_rng(ikc.seed)
        yield np.clip(q_seed, lo, hi)
        for k in range(ikc.restarts):
            if k == ikc.restarts - 1:
                yield np.asarray(self.cfg.home_q_rad, dtype=float)
            else:
                d = rng.uniform(-ikc.restart_perturbation_rad, ikc.restart_perturbation_rad, 7)
                yield np.clip(q_seed + d, lo, hi)
        for _ in range(ikc.random_restarts):
            yield rng.uniform(lo, hi)

    def _refine(self, T_blink: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Damped Gauss-Newton on the link pose error, projected onto the joint limits."""
        ikc = self.cfg.advanced.ik
        lo, hi = self.joint_lower_rad, self.joint_upper_rad
        lam2 = ikc.refine_damping**2
        zeros = [0.0] * 9
        e_prev, stalled = np.inf, 0
        for _ in range(ikc.refine_iterations):
            self._set_joints(q, None)
            T = self._link_T(self.tcp_link)
            R = T[:3, :3]
            e = np.concatenate([T_blink[:3, 3] - T[:3, 3], R @ log_so3(R.T @ T_blink[:3, :3])])
            e_t, e_r = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
            if e_t < 0.1 * ikc.position_tol_m and e_r < 0.1 * ikc.rotation_tol_rad:
                break
            # Gauss-Newton converges in 2-4 steps when it converges; stop when it stalls
            # (a joint limit or a local minimum) instead of burning the iteration budget.
            e_norm = e_t + 0.1 * e_r  # 0.1 m per rad
            stalled = stalled + 1 if e_norm > 0.8 * e_prev else 0
            if stalled >= 3:
                break
            e_prev = e_norm
            q9 = list(q) + [s[0] for s in self._finger_states()]
            J_lin, J_ang = p.calculateJacobian(
                self._robot,
                self.tcp_link,
                [0.0, 0.0, 0.0],
                q9,
                zeros,
                zeros,
                physicsClientId=self._client,
            )
            J = np.vstack([np.asarray(J_lin)[:, :7], np.asarray(J_ang)[:, :7]])
            dq = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(6), e)
            step = float(np.max(np.abs(dq)))
            if step > ikc.refine_max_step_rad:
                dq *= ikc.refine_max_step_rad / step
            q = np.clip(q + dq, lo, hi)
        return q

    def _finger_states(self) -> list[tuple]:
        return p.getJointStates(self._robot, FINGER_JOINTS, physicsClientId=self._client)

    # -- collision -----------------------------------------------------------------------------
    def collisions(
        self, q7: np.ndarray, finger_width_m: float, ignore_object: str | None = None
    ) -> list[tuple[str, str, float]]:
        """All violating pairs ``(robot link, other, distance m)`` at ``q7`` / ``finger_width_m``.

        Robot links vs the table and every object use ``cfg.advanced.collision.env_margin_m`` (a pair
        is reported if closer than the margin); non-adjacent robot link pairs use
        ``self_margin_m``. ``ignore_object`` skips finger-vs-that-object pairs (the object
        being grasped, at the grasp pose); the hand and arm are still checked against it.
        An attached object is first moved to ``FK(q7) @ T_go``; its pairs with the hand and the
        fingers are skipped, and it is checked against the table (unless in
        :meth:`table_contact_allowed`) and every other object, reported as
        ``(object id, other, distance)``.
        """
        q = self._check_q(q7)
        if not 0.0 <= finger_width_m <= self.cfg.hardware.hand.max_width_m + 1e-9:
            raise ValueError(f"finger_width_m {finger_width_m} outside [0, max_width_m]")
        if ignore_object is not None and ignore_object not in self._objects:
            raise ValueError(f"ignore_object: unknown object {ignore_object!r}")
        cc, c, r = self.cfg.advanced.collision, self._client, self._robot
        hits: list[tuple[str, str, float]] = []
        saved = self._get_joints()
        try:
            self._set_joints(q, finger_width_m)
            if self._attached:
                T_bg = self._link_T(self.tcp_link) @ self.T_link_g
                for oid, T_go in self._attached.items():
                    self._move_body(oid, T_bg @ T_go)
            others = [("table", self._table)] + [(k, v[0]) for k, v in self._objects.items()]
            for name, body in others:
                held = name in self._attached
                margin = cc.env_margin_m + self._margins.get(name, 0.0)
                for pt in p.getClosestPoints(r, body, margin, physicsClientId=c):
                    link = pt[3]
                    if name == "table" and link in _TABLE_EXEMPT:
                        continue
                    if (name == ignore_object or held) and link in FINGER_JOINTS:
                        continue
                    if held and link == _HAND_LINK:
                        continue
                    if pt[8] < margin:
                        hits.append((self.link_names[link], name, float(pt[8])))
            for oid in self._attached:
                body = self._objects[oid][0]
                for name, other in others:
                    if other == body or (name == "table" and oid in self._table_contact):
                        continue
                    margin = cc.env_margin_m + self._margins.get(name, 0.0)
                    for pt in p.getClosestPoints(body, other, margin, physicsClientId=c):
                        if pt[8] < margin:
                            hits.append((oid, name, float(pt[8])))
                            break
            for a, b in _SELF_PAIRS:
                for pt in p.getClosestPoints(r, r, cc.self_margin_m, a, b, physicsClientId=c):
                    if pt[8] < cc.self_margin_m:  # touching (0) is not a collision
                        hits.append((self.link_names[a], self.link_names[b], float(pt[8])))
            return hits
        finally:
            self._restore(saved)

    def finger_distance(self, object_id: str, T_og: np.ndarray, finger_width_m: float) -> float:
        """Smallest distance (m; <= 0: touching, the collision margins of the shapes included,
        as in the simulator's physics) between the fingers opened to ``finger_width_m`` and
        object ``object_id`` where the grasp ``T_og`` (frame o) puts it relative to the hand.

        Only the relative geometry counts: the object is moved for the query to the arm's
        current TCP times ``inv(T_og)``, then put back; the arm does not move. A grasp whose
        fingers touch the object at a width well above its own (a part wider than the pads'
        contacts, beyond the fingertips or beside the pads) closes "blocked" there."""
        if object_id not in self._objects:
            raise ValueError(f"finger_distance: unknown object {object_id!r}")
        if not 0.0 <= finger_width_m <= self.cfg.hardware.hand.max_width_m + 1e-9:
            raise ValueError(f"finger_width_m {finger_width_m} outside [0, max_width_m]")
        c, body = self._client, self._objects[object_id][0]
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=c)
        saved = self._get_joints()
        try:
            self._set_joints(np.asarray(saved[: len(ARM_JOINTS)]), finger_width_m)
            T_bg = self._link_T(self.tcp_link) @ self.T_link_g
            self._move_body(object_id, T_bg @ inv(np.asarray(T_og, dtype=float)))
            probe = 0.05  # m: farther than that is "far"
            d = probe
            for link in FINGER_JOINTS:
                for pt in p.getClosestPoints(self._robot, body, probe, linkIndexA=link, physicsClientId=c):
                    d = min(d, float(pt[8]))
            return d
        finally:
            p.resetBasePositionAndOrientation(body, pos, orn, physicsClientId=c)
            self._restore(saved)

    def in_collision(self, q7: np.ndarray, finger_width_m: float, ignore_object: str | None = None) -> bool:
        """True if :meth:`collisions` reports any pair."""
        return bool(self.collisions(q7, finger_width_m, ignore_object))

    # -- internals -----------------------------------------------------------------------------
    def _check_q(self, q7: np.ndarray) -> np.ndarray:
        q = np.asarray(q7, dtype=float).reshape(-1)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise ValueError(f"expected 7 finite joint angles, got {np.asarray(q7).shape}")
        return q

    def _get_joints(self) -> list[float]:
        states = p.getJointStates(self._robot, ARM_JOINTS + FINGER_JOINTS, physicsClientId=self._client)
        return [s[0] for s in states]

    def _restore(self, saved: list[float]) -> None:
        p.resetJointStatesMultiDof(
            self._robot,
            ARM_JOINTS + FINGER_JOINTS,
            [[v] for v in saved],
            physicsClientId=self._client,
        )

    def _set_joints(self, q7: np.ndarray, finger_width_m: float | None) -> None:
        joints, vals = list(ARM_JOINTS), [[float(v)] for v in q7]
        if finger_width_m is not None:
            joints += list(FINGER_JOINTS)
            vals += [[finger_width_m / 2.0]] * 2
        p.resetJointStatesMultiDof(self._robot, joints, vals, physicsClientId=self._client)

    def _link_T(self, link: int) -> np.ndarray:
        s = p.getLinkState(self._robot, link, computeForwardKinematics=True, physicsClientId=self._client)
        return make_T(quat_to_R(np.asarray(s[5])), np.asarray(s[4]))
