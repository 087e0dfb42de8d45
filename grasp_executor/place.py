"""Place planning: carry the held object to the configured place pose and set it down (pure).

The object keeps the face it rested on: its place pose is its pre-grasp pose turned about base
z to ``place_yaw_rad`` and moved to ``place_xyz_m`` (the object centre, frame b; the height
is the one it rested at before, so it lands on the same face). When that yaw has no plan (the
hand would have to turn a wrist past its limit, a finger would meet the table on the retreat),
the yaws within ``place_yaw_tolerance_rad`` of it are tried in steps of 45 deg, nearest first
(:func:`place_yaws`); the place check judges the position only. With the grasp ``T_og`` held,
the hand must reach ``T_bg_place = T_bo_place @ T_og``; the pre-place is ``lift_height_m``
above it. The plan: OMPL transit from the lifted configuration to the pre-place, a straight
Cartesian descent, (open), and a straight retreat: back out along the approach (the reverse
of the pick's approach, which the open fingers swept clear of the object), then up to the
pre-place height (straight up when that has no path). The carried object is the scene's
attached object (:meth:`PlanningScene.attach`): the transit and the descent are checked with
it (the descent may let it touch the table); the retreat is not collision-checked (it leaves
the way the fingers came in).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from grasp_executor.config import ExecutorConfig
from grasp_executor.motion import cartesian_path
from grasp_executor.planning_scene import PlanningScene
from messages.se3 import make_T, rot_z

__all__ = ["PlacePlan", "place_pose", "place_yaws", "plan_descent_rest", "plan_place"]

_VERTICAL_COS = math.cos(math.radians(5.0))  # an approach this near vertical backs out straight up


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


def place_pose(T_bo_before: np.ndarray, cfg: ExecutorConfig, yaw_rad: float | None = None) -> np.ndarray:
    """Object pose at the place: ``T_bo_before`` turned about base z to ``yaw_rad`` (default
    ``place_yaw_rad``; the yaw of its x axis projected on the table) at ``place_xyz_m`` (its
    rest height kept)."""
    R = np.asarray(T_bo_before, dtype=float)[:3, :3]
    yaw_now = math.atan2(R[1, 0], R[0, 0])
    yaw = cfg.place_yaw_rad if yaw_rad is None else yaw_rad
    R_place = rot_z(yaw - yaw_now) @ R
    x, y, _ = cfg.place_xyz_m
    return make_T(R_place, (x, y, float(T_bo_before[2, 3])))


def place_yaws(cfg: ExecutorConfig) -> list[float]:
    """The place yaws to try: ``place_yaw_rad`` first, then +-45 deg steps, nearest first, as
    far as ``place_yaw_tolerance_rad`` (at most a half turn each way: 8 yaws)."""
    out = [cfg.place_yaw_rad]
    for k in range(1, 5):
        d = k * math.pi / 4
        if d > cfg.place_yaw_tolerance_rad + 1e-9:
            break
        out += [cfg.place_yaw_rad + d] + ([cfg.place_yaw_rad - d] if k < 4 else [])
    return out


def plan_place(
    scene: PlanningScene,
    cfg: ExecutorConfig,
    T_og: np.ndarray,
    T_bo_before: np.ndarray,
    q_lift: np.ndarray,
    held_width_m: float,
) -> PlacePlan:
    """The place motion from the lifted configuration ``q_lift`` (see the module docstring): the
    first yaw of :func:`place_yaws` that has one; else the configured yaw's failure, its reason
    saying how many other yaws failed too."""
    yaws = place_yaws(cfg)
    first = None
    for yaw in yaws:
        plan = _plan_place_at(scene, cfg, T_og, place_pose(T_bo_before, cfg, yaw), q_lift, held_width_m)
        if plan.ok:
            return plan
        first = first or plan
    if len(yaws) > 1:
        return dataclasses.replace(first, reason=f"{first.reason} (and at {len(yaws) - 1} other yaws)")
    return first


def plan_descent_rest(
    scene: PlanningScene, cfg: ExecutorConfig, plan: PlacePlan, q_now: np.ndarray, held_width_m: float
) -> PlacePlan:
    """What is left of ``plan`` after a halt stopped the arm in its descent, at ``q_now``: the
    straight descent from there to the place pose (the held object may touch the table, as in
    the descent) and the retreat from its end; ``transit_q`` is ``q_now`` alone (no transit left).
    A fresh :func:`plan_place` from there would start with the held object at the table, inside
    the collision margin, and find no transit (box_a at 5b0bf8b: "start in collision: box_a-table
    0.0 mm" at every yaw after a halt for a late joint state in the descent)."""
    width = min(held_width_m, cfg.gripper_open_width_m)
    T_pre = make_T(t=(0.0, 0.0, cfg.lift_height_m)) @ plan.T_bg_place
    q_now = np.asarray(q_now, dtype=float)
    descend = _descent(scene, cfg, scene.fk(q_now), plan.T_bg_place, q_now, width)
    if descend is None:
        return dataclasses.replace(plan, reason="no straight descent to the place pose from where it halted")
    retreat = _retreat(scene, cfg, plan.T_bg_place, T_pre, descend[-1])
    if retreat is None:
        return dataclasses.replace(plan, reason="no straight retreat from the place pose")
    return PlacePlan(plan.T_bo_place, plan.T_bg_place, q_now[None, :], descend, retreat)


def _plan_place_at(
    scene: PlanningScene, cfg: ExecutorConfig, T_og: np.ndarray, T_bo: np.ndarray, q_lift: np.ndarray,
    held_width_m: float,
) -> PlacePlan:  # fmt: skip
    """The place motion that sets the object down at ``T_bo``."""
    from grasp_executor.ompl_planner import plan_joint_path  # OMPL, late

    T_bg = T_bo @ np.asarray(T_og, dtype=float)
    T_pre = make_T(t=(0.0, 0.0, cfg.lift_height_m)) @ T_bg
    width = min(held_width_m, cfg.gripper_open_width_m)

    def fail(reason: str) -> PlacePlan:
        return PlacePlan(T_bo, T_bg, None, None, None, reason)

    if not (scene.reach_ok(T_pre[:3, 3]) and scene.reach_ok(T_bg[:3, 3])):
        return fail("place pose out of reach")
    free = lambda q: not scene.in_collision(q, width)  # noqa: E731
    q_pre = scene.ik(T_pre, q_lift, accept=free)
    if q_pre is None:
        return fail("no collision-free IK for the pre-place pose")
    plan = plan_joint_path(scene, q_lift, q_pre, width, cfg.advanced.planner)
    if not plan.ok:
        return fail(f"no transit to the pre-place: {plan.status}: {plan.reason}")
    descend = _descent(scene, cfg, T_pre, T_bg, q_pre, width)
    if descend is None:
        return fail("no straight descent to the place pose")
    retreat = _retreat(scene, cfg, T_bg, T_pre, descend[-1])
    if retreat is None:
        return fail("no straight retreat from the place pose")
    return PlacePlan(T_bo, T_bg, plan.waypoints_q, descend, retreat)


def _descent(
    scene: PlanningScene, cfg: ExecutorConfig, T_from: np.ndarray, T_bg: np.ndarray, q_from: np.ndarray,
    width_m: float,
) -> np.ndarray | None:  # fmt: skip
    """The straight descent from ``T_from`` (at ``q_from``) to the place pose ``T_bg``: setting it
    down, the held objects may meet the table."""
    sc = cfg.advanced.selection
    with contextlib.ExitStack() as stack:
        for oid in scene.attached:
            stack.enter_context(scene.table_contact_allowed(oid))
        return cartesian_path(
            scene,
            T_from,
            T_bg,
            q_from,
            sc.cartesian_step_m,
            max_joint_step_rad=sc.max_joint_step_rad,
            merge_tol_m=sc.cartesian_merge_tol_m,
            finger_width_m=width_m,
        )


def _retreat(
    scene: PlanningScene, cfg: ExecutorConfig, T_bg: np.ndarray, T_pre: np.ndarray, q_place: np.ndarray
) -> np.ndarray | None:
    """Joint waypoints from the released grasp pose ``T_bg`` (at ``q_place``) back out along the
    approach (-z_g, ``pregrasp_offset_m``: the reverse of the pick's approach, which the open
    fingers swept clear of the object) and then straight up to the pre-place height; else, when
    that has no path, straight up to ``T_pre`` (an angled grasp's fingers then slide sideways
    past the object, and may take a wider part of it along)."""
    sc = cfg.advanced.selection

    def line(T_a: np.ndarray, T_b: np.ndarray, q_a: np.ndarray) -> np.ndarray | None:
        return cartesian_path(
            scene, T_a, T_b, q_a, sc.cartesian_step_m,
            max_joint_step_rad=sc.max_joint_step_rad, merge_tol_m=sc.cartesian_merge_tol_m,
        )  # fmt: skip

    if -float(T_bg[2, 2]) >= _VERTICAL_COS or cfg.pregrasp_offset_m <= 0:
        return line(T_bg, T_pre, q_place)  # a vertical approach: backing out is going up
    T_back = T_bg @ make_T(t=(0.0, 0.0, -cfg.pregrasp_offset_m))
    out = line(T_bg, T_back, q_place)
    if out is not None:
        rise = float(T_pre[2, 3] - T_back[2, 3])
        if rise > 1e-3:
            up = line(T_back, make_T(t=(0.0, 0.0, rise)) @ T_back, out[-1])
            out = None if up is None else np.vstack([out, up[1:]])
        if out is not None:
            return out
    return line(T_bg, T_pre, q_place)
