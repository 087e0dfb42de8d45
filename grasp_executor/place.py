"""Place planning: carry the held object to the configured place pose and set it down (pure).

The object keeps the face it rested on: its place pose is its pre-grasp pose turned about base
z to ``place_yaw_rad`` and moved to ``place_xyz_m`` (the object centre, frame b; the height
is the one it rested at before, so it lands on the same face). With the grasp ``T_og`` held,
the hand must reach ``T_bg_place = T_bo_place @ T_og``; the pre-place is ``lift_height_m``
above it. The plan: OMPL transit from the lifted configuration to the pre-place, a straight
Cartesian descent, (open), and a straight retreat back up. The carried object is the scene's
attached object (:meth:`PlanningScene.attach`): the transit and the descent are checked with
it (the descent may let it touch the table); the retreat, after the release, with the arm and
the open fingers only.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import numpy as np

from grasp_executor.config import ExecutorConfig
from grasp_executor.motion import cartesian_path
from grasp_executor.planning_scene import PlanningScene
from messages.se3 import make_T, rot_z

__all__ = ["PlacePlan", "place_pose", "plan_place"]


@dataclass(frozen=True, eq=False)
class PlacePlan:
    """Joint paths (N, 7) rad for the place; ``reason`` is "" when it is feasible."""

    T_bo_place: np.ndarray
    T_bg_place: np.ndarray
    transit_q: np.ndarray | None
    descend_q: np.ndarray | None
    retreat_q: np.ndarray | None
    reason: str = ""

    @property
    def ok(self) -> bool:
        return not self.reason


def place_pose(T_bo_before: np.ndarray, cfg: ExecutorConfig) -> np.ndarray:
    """Object pose at the place: ``T_bo_before`` turned about base z to ``place_yaw_rad``
    (yaw of its x axis projected on the table) at ``place_xyz_m`` (its rest height kept)."""
    R = np.asarray(T_bo_before, dtype=float)[:3, :3]
    yaw_now = math.atan2(R[1, 0], R[0, 0])
    R_place = rot_z(cfg.place_yaw_rad - yaw_now) @ R
    x, y, _ = cfg.place_xyz_m
    return make_T(R_place, (x, y, float(T_bo_before[2, 3])))


def plan_place(
    scene: PlanningScene,
    cfg: ExecutorConfig,
    T_og: np.ndarray,
    T_bo_before: np.ndarray,
    q_lift: np.ndarray,
    held_width_m: float,
) -> PlacePlan:
    """The place motion from the lifted configuration ``q_lift`` (see the module docstring)."""
    from grasp_executor.ompl_planner import plan_joint_path  # OMPL, late

    T_bo = place_pose(T_bo_before, cfg)
    T_bg = T_bo @ np.asarray(T_og, dtype=float)
    T_pre = make_T(t=(0.0, 0.0, cfg.lift_height_m)) @ T_bg
    sc = cfg.advanced.selection
    width = min(held_width_m, cfg.gripper_open_width_m)

    def fail(reason: str) -> PlacePlan:
        return PlacePlan(T_bo, T_bg, None, None, None, reason)

    if not (scene.reach_ok(T_pre[:3, 3]) and scene.reach_ok(T_bg[:3, 3])):
        return fail("place pose out of reach")
    held = scene.attached
    free = lambda q: not scene.in_collision(q, width)  # noqa: E731
    q_pre = scene.ik(T_pre, q_lift, accept=free)
    if q_pre is None:
        return fail("no collision-free IK for the pre-place pose")
    plan = plan_joint_path(scene, q_lift, q_pre, width, cfg.advanced.planner)
    if not plan.ok:
        return fail(f"no transit to the pre-place: {plan.status}: {plan.reason}")
    with contextlib.ExitStack() as stack:  # setting it down: the held object meets the table
        for oid in held:
            stack.enter_context(scene.table_contact_allowed(oid))
        descend = cartesian_path(
            scene,
            T_pre,
            T_bg,
            q_pre,
            sc.cartesian_step_m,
            max_joint_step_rad=sc.max_joint_step_rad,
            merge_tol_m=sc.cartesian_merge_tol_m,
            finger_width_m=width,
        )
    if descend is None:
        return fail("no straight descent to the place pose")
    retreat = cartesian_path(
        scene,
        T_bg,
        T_pre,
        descend[-1],
        sc.cartesian_step_m,
        max_joint_step_rad=sc.max_joint_step_rad,
        merge_tol_m=sc.cartesian_merge_tol_m,
    )
    if retreat is None:
        return fail("no straight retreat from the place pose")
    return PlacePlan(T_bo, T_bg, plan.waypoints_q, descend, retreat)
