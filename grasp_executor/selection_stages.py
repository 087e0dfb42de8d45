"""The stages of grasp selection (:mod:`grasp_executor.selection` composes them; pure numpy).

The free checks and the prior score of a grasp, its IK stage (verified, collision-checked IK for
the pre-grasp, grasp and lift, then the score) and its path stage (straight approach and lift,
planned transit). Units: m, rad; poses in frame b.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from grasp_executor.config import ExecutorConfig
from grasp_executor.grasps import Grasp
from grasp_executor.motion import cartesian_path
from grasp_executor.planning_scene import PlanningScene
from grasp_executor.selection_order import approach_bin
from messages.se3 import make_T, rotation_angle_rad

__all__ = [
    "Candidate",
    "PBoundFn",
    "PSuccessFn",
    "Prescreened",
    "Rejection",
    "ik_stage",
    "path_stage",
    "prescreen",
]

# p_success(grasp, T_bg) -> P, or (P, refusal reason or None): a reason refuses the grasp
PSuccessFn = Callable[[Grasp, np.ndarray], "float | tuple[float, str | None]"]
# p_bound(grasp, T_bg) -> an upper bound of P(success), cheap (orders the IK search)
PBoundFn = Callable[[Grasp, np.ndarray], float]
# grasp_check(grasp) -> why the grasp fails on the object's geometry ("" when it does not), cheap
GraspCheckFn = Callable[[Grasp], str]


@dataclass(frozen=True, eq=False)
class Candidate:
    """A kinematically feasible grasp with its robot configurations (rad) and score."""

    grasp: Grasp
    T_bg: np.ndarray  # grasp pose, frame b
    T_bg_pregrasp: np.ndarray
    T_bg_lift: np.ndarray
    q_pregrasp: np.ndarray
    q_grasp: np.ndarray
    q_lift: np.ndarray
    score: float
    factors: tuple[tuple[str, float], ...]  # the score's factors, multiplied
    approach_path_q: np.ndarray | None = None  # (N,7) pre-grasp -> grasp, once validated
    lift_path_q: np.ndarray | None = None  # (N,7) grasp -> lift, once validated
    transit_path_q: np.ndarray | None = None  # (N,7) current -> pre-grasp (OMPL), once planned


@dataclass(frozen=True)
class Rejection:
    grasp_id: str
    reason: str  # one of grasp_executor.selection.REJECTION_REASONS
    detail: str = ""
    # its score when rejected: the candidate's score after IK, quality x P(success) (or its
    # bound) before, quality alone before P(success) was known
    score: float = 0.0


@dataclass(frozen=True, eq=False)
class Prescreened:
    """A grasp that passed the free checks, with its prior score and approach bin."""

    grasp: Grasp
    T_bg: np.ndarray
    T_pre: np.ndarray
    T_lift: np.ndarray
    prior: float  # quality x P(success) or its bound (quality without either)
    p: float | None  # P(success) if known already, with the refusal reason p_success gave
    refusal: str | None
    bin: tuple[int, int]  # selection_order.approach_bin of z_g in b
    turn_rad: float  # rotation from the current TCP orientation to the pre-grasp's


def _joint_margin(scene: PlanningScene, q: np.ndarray) -> float:
    lo, hi = scene.joint_lower_rad, scene.joint_upper_rad
    half = (hi - lo) / 2.0
    return float(np.clip(np.min(np.minimum(q - lo, hi - q) / half), 0.0, 1.0))


def _free_checks(
    grasp: Grasp, T_bo_hat: np.ndarray, scene: PlanningScene, cfg: ExecutorConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | Rejection:
    """(T_bg, T_pre, T_lift), or the rejection of a check that needs no IK (score: quality)."""
    sc, gid, q = cfg.advanced.selection, grasp.grasp_id, grasp.quality
    T_bg = T_bo_hat @ grasp.T_og
    z_up = float(T_bg[2, 2])
    if z_up > sc.max_approach_up_cos:
        return Rejection(gid, "approach_from_below", f"z_g . z_b = {z_up:.2f}", q)
    T_pre = T_bg @ make_T(t=(0.0, 0.0, -cfg.pregrasp_offset_m))
    table_z = float(cfg.table_box_m()[1][2])
    if T_pre[2, 3] < table_z + sc.min_pregrasp_height_m:
        return Rejection(gid, "pregrasp_below_table", f"pre-grasp TCP z = {T_pre[2, 3]:.3f} m", q)
    T_lift = make_T(t=(0.0, 0.0, cfg.lift_height_m)) @ T_bg
    for name, T in (("pregrasp", T_pre), ("grasp", T_bg), ("lift", T_lift)):
        if not scene.reach_ok(T[:3, 3]):
            dist = float(np.linalg.norm(T[:3, 3] - scene.shoulder_b))
            why = f"{name} TCP {dist:.3f} m from shoulder > {scene.max_reach_m:.3f}"
            return Rejection(gid, "out_of_reach", why, q)
    return T_bg, T_pre, T_lift


def _p_of(p_success: PSuccessFn, grasp: Grasp, T_bg: np.ndarray) -> tuple[float, str | None]:
    p = p_success(grasp, T_bg)
    p, refusal = p if isinstance(p, tuple) else (p, None)
    return float(np.clip(p, 0.0, 1.0)), refusal


def prescreen(
    grasps: Sequence[Grasp],
    T_bo_hat: np.ndarray,
    scene: PlanningScene,
    q_current: np.ndarray,
    cfg: ExecutorConfig,
    p_success: PSuccessFn | None,
    p_bound: PBoundFn | None,
    rejections: list[Rejection],
    grasp_check: GraspCheckFn | None = None,
) -> list[Prescreened]:
    """Steps 1-2 of :mod:`grasp_executor.selection`: the grasps that pass the free checks (and
    ``grasp_check``: "finger_blocked"), with their prior score and approach bin (rejections of
    the others go to ``rejections``)."""
    bin_rad = math.radians(cfg.advanced.selection.approach_bin_deg)
    R_now = scene.fk(q_current)[:3, :3]
    out: list[Prescreened] = []
    for g in grasps:
        r = _free_checks(g, T_bo_hat, scene, cfg)
        if not isinstance(r, Rejection) and grasp_check is not None and (why := grasp_check(g)):
            r = Rejection(g.grasp_id, "finger_blocked", why, g.quality)
        if isinstance(r, Rejection):
            rejections.append(r)
            continue
        T_bg, T_pre, T_lift = r
        p, refusal = None, None
        if p_bound is not None:
            prior = g.quality * float(np.clip(p_bound(g, T_bg), 0.0, 1.0))
        elif p_success is not None:
            p, refusal = _p_of(p_success, g, T_bg)
            prior = g.quality * p
        else:
            prior = g.quality
        bin_ = approach_bin(T_bg[:3, 2], bin_rad)
        turn = rotation_angle_rad(R_now.T @ T_pre[:3, :3])
        out.append(Prescreened(g, T_bg, T_pre, T_lift, prior, p, refusal, bin_, turn))
    return out


def ik_stage(
    c: Prescreened,
    scene: PlanningScene,
    q_current: np.ndarray,
    cfg: ExecutorConfig,
    object_id: str | None,
    p_success: PSuccessFn | None,
) -> tuple[Candidate | Rejection, int]:
    """Step 3 for one candidate: (its Candidate or Rejection, the IK solves it used)."""
    sc, grasp, gid = cfg.advanced.selection, c.grasp, c.grasp.grasp_id
    prior = c.prior
    w_open = cfg.gripper_open_width_m
    w_hold = min(grasp.width_m, w_open)
    steps = (
        ("pregrasp", c.T_pre, w_open, None),
        ("grasp", c.T_bg, w_open, object_id),
        ("lift", c.T_lift, w_hold, object_id),
    )
    qs: list[np.ndarray] = []
    for name, T, width, ignore in steps[: 3 if sc.check_lift else 2]:
        seen: list[list[tuple[str, str, float]]] = []
        free = _collision_free_recorder(scene, width, ignore, seen)
        # pre-grasp: every seed (other branches too); grasp / lift: stay near the previous
        n_seeds = None if not qs else sc.follow_up_ik_seeds
        q = scene.ik(T, qs[-1] if qs else q_current, accept=free, max_seeds=n_seeds)
        if q is None:
            if seen:
                return Rejection(gid, f"{name}_in_collision", _fmt_hits(seen[0]), prior), len(qs) + 1
            return Rejection(gid, f"ik_{name}_failed", "no verified IK solution", prior), len(qs) + 1
        qs.append(q)
    q_pre, q_g = qs[0], qs[1]
    q_lift = qs[2] if sc.check_lift else q_g
    margin = min(_joint_margin(scene, q_pre), _joint_margin(scene, q_g))
    factors = [
        ("quality", grasp.quality),
        ("joint_margin", 1.0 - math.exp(-margin / sc.joint_margin_ref)),
        ("travel", math.exp(-float(np.sum(np.abs(q_pre - q_current))) / sc.travel_ref_rad)),
    ]
    p, refusal = c.p, c.refusal
    if p is None and p_success is not None:  # after IK: a refused grasp was reachable
        p, refusal = _p_of(p_success, grasp, c.T_bg)
    if p is not None:
        factors.append(("p_success", p))
    score = float(np.prod([f for _, f in factors]))
    if refusal:
        return Rejection(gid, "estimate_too_uncertain", refusal, score), len(qs)
    if score <= 0.0:
        why = ", ".join(f"{k}={v:.3f}" for k, v in factors)
        return Rejection(gid, "zero_score", why, score), len(qs)
    cand = Candidate(grasp, c.T_bg, c.T_pre, c.T_lift, q_pre, q_g, q_lift, score, tuple(factors))
    return cand, len(qs)


def _collision_free_recorder(
    scene: PlanningScene, width_m: float, ignore: str | None, seen: list
) -> Callable[[np.ndarray], bool]:
    """IK ``accept`` predicate: collision-free at ``width_m``; records each check's hits."""

    def free(q: np.ndarray) -> bool:
        hits = scene.collisions(q, width_m, ignore)
        seen.append(hits)
        return not hits

    return free


def _fmt_hits(hits: list[tuple[str, str, float]], n: int = 3) -> str:
    return "; ".join(f"{a}-{b} {d * 1e3:.1f} mm" for a, b, d in hits[:n])


def path_stage(
    cand: Candidate,
    scene: PlanningScene,
    q_current: np.ndarray,
    cfg: ExecutorConfig,
    object_id: str | None,
) -> Candidate | Rejection:
    sc, gid = cfg.advanced.selection, cand.grasp.grasp_id
    approach = cartesian_path(
        scene,
        cand.T_bg_pregrasp,
        cand.T_bg,
        cand.q_pregrasp,
        sc.cartesian_step_m,
        max_joint_step_rad=sc.max_joint_step_rad,
        merge_tol_m=sc.cartesian_merge_tol_m,
        finger_width_m=cfg.gripper_open_width_m,
        ignore_object=object_id,
    )
    if approach is None:
        return Rejection(gid, "approach_path_infeasible", "straight-line approach failed", cand.score)
    q_grasp = approach[-1]
    lift = None
    if sc.check_lift:
        lift = cartesian_path(
            scene,
            cand.T_bg,
            cand.T_bg_lift,
            q_grasp,
            sc.cartesian_step_m,
            max_joint_step_rad=sc.max_joint_step_rad,
            merge_tol_m=sc.cartesian_merge_tol_m,
            finger_width_m=min(cand.grasp.width_m, cfg.gripper_open_width_m),
            ignore_object=object_id,
        )
        if lift is None:
            return Rejection(gid, "lift_path_infeasible", "straight-line lift failed", cand.score)
    from grasp_executor.ompl_planner import plan_joint_path  # OMPL: imported when first planning

    plan = plan_joint_path(scene, q_current, cand.q_pregrasp, cfg.gripper_open_width_m, cfg.advanced.planner)
    if not plan.ok:
        return Rejection(gid, "transit_no_plan", f"{plan.status}: {plan.reason}", cand.score)
    return Candidate(
        cand.grasp,
        cand.T_bg,
        cand.T_bg_pregrasp,
        cand.T_bg_lift,
        cand.q_pregrasp,
        q_grasp,
        lift[-1] if lift is not None else cand.q_lift,
        cand.score,
        cand.factors,
        approach,
        lift,
        plan.waypoints_q,
    )
