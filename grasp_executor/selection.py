"""Grasp selection: filter candidates by kinematics/collision, rank, choose (pure numpy).

For each grasp, ``T_bg = T_bo_hat @ T_og`` and the pre-grasp ``T_bg @ translation(0, 0,
-pregrasp_offset_m)`` (backed off along the approach). Cheap checks run on every candidate:
approach direction, pre-grasp height, reach bound, verified IK for pre-grasp (seeded from
``q_current``), grasp (seeded from the pre-grasp) and lift (``+lift_height_m`` along z_b).
Every IK search only accepts collision-free answers: open gripper at the pre-grasp, finger
contacts with the target allowed at the grasp and lift (gripper at the object width).
Survivors are scored

    score = quality * joint_margin_factor * travel_factor * p_success

* ``joint_margin_factor = 1 - exp(-m / joint_margin_ref)``, m the smallest normalised distance
  to a joint limit, ``min_j min(q_j - lo_j, hi_j - q_j) / ((hi_j - lo_j) / 2)`` in [0, 1],
  over the pre-grasp and grasp configurations (room for corrections near the object);
* ``travel_factor = exp(-sum_j |q_pre_j - q_current_j| / travel_ref_rad)``;
* ``p_success`` from the optional ``p_success(grasp, T_bg)`` callable (1 when absent): the
  probability the grasp-frame pose error stays inside the gripper's tolerance
  (:mod:`grasp_executor.uncertainty`); a callable that also returns a reason refuses the grasp
  ("estimate_too_uncertain", below ``uncertainty.min_p_success``).

Then, best first, the expensive checks run until one candidate passes: the straight-line
approach (pre-grasp -> grasp) and lift Cartesian paths and the collision-free joint-space
transit ``q_current -> q_pregrasp`` (the straight segment if it is free, else planned with
OMPL: :func:`grasp_executor.ompl_planner.plan_joint_path`, ``cfg.advanced.planner``). Every
discarded grasp gets a :class:`Rejection`.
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
from messages.se3 import make_T

__all__ = [
    "Candidate",
    "REJECTION_REASONS",
    "Rejection",
    "Selection",
    "rank_grasps",
    "select_grasp",
]

REJECTION_REASONS = (
    "approach_from_below",
    "below_ik_budget",
    "pregrasp_below_table",
    "out_of_reach",
    "ik_pregrasp_failed",
    "pregrasp_in_collision",
    "ik_grasp_failed",
    "grasp_in_collision",
    "ik_lift_failed",
    "lift_in_collision",
    "zero_score",
    "estimate_too_uncertain",
    "approach_path_infeasible",
    "lift_path_infeasible",
    "transit_no_plan",
)

# p_success(grasp, T_bg) -> P, or (P, refusal reason or None): a reason refuses the grasp
PSuccessFn = Callable[[Grasp, np.ndarray], "float | tuple[float, str | None]"]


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
    reason: str  # one of REJECTION_REASONS
    detail: str = ""


@dataclass(frozen=True)
class Selection:
    """The chosen, fully validated candidate plus the ranked rest and all rejections."""

    chosen: Candidate
    alternatives: tuple[Candidate, ...]  # passed the cheap checks, paths not yet checked
    rejections: tuple[Rejection, ...]


def _joint_margin(scene: PlanningScene, q: np.ndarray) -> float:
    lo, hi = scene.joint_lower_rad, scene.joint_upper_rad
    half = (hi - lo) / 2.0
    return float(np.clip(np.min(np.minimum(q - lo, hi - q) / half), 0.0, 1.0))


def _cheap_stage(
    grasp: Grasp,
    T_bo_hat: np.ndarray,
    scene: PlanningScene,
    q_current: np.ndarray,
    cfg: ExecutorConfig,
    object_id: str | None,
    p_success: PSuccessFn | None,
) -> Candidate | Rejection:
    sc = cfg.advanced.selection
    gid = grasp.grasp_id
    T_bg = T_bo_hat @ grasp.T_og
    z_up = float(T_bg[2, 2])
    if z_up > sc.max_approach_up_cos:
        return Rejection(gid, "approach_from_below", f"z_g . z_b = {z_up:.2f}")
    T_pre = T_bg @ make_T(t=(0.0, 0.0, -cfg.pregrasp_offset_m))
    table_z = float(cfg.table_box_m()[1][2])
    if T_pre[2, 3] < table_z + sc.min_pregrasp_height_m:
        return Rejection(gid, "pregrasp_below_table", f"pre-grasp TCP z = {T_pre[2, 3]:.3f} m")
    T_lift = make_T(t=(0.0, 0.0, cfg.lift_height_m)) @ T_bg
    for name, T in (("pregrasp", T_pre), ("grasp", T_bg), ("lift", T_lift)):
        if not scene.reach_ok(T[:3, 3]):
            dist = float(np.linalg.norm(T[:3, 3] - scene.shoulder_b))
            return Rejection(
                gid,
                "out_of_reach",
                f"{name} TCP {dist:.3f} m from shoulder > {scene.max_reach_m:.3f}",
            )
    w_open = cfg.gripper_open_width_m
    w_hold = min(grasp.width_m, w_open)
    steps = (
        ("pregrasp", T_pre, w_open, None),
        ("grasp", T_bg, w_open, object_id),
        ("lift", T_lift, w_hold, object_id),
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
                return Rejection(gid, f"{name}_in_collision", _fmt_hits(seen[0]))
            return Rejection(gid, f"ik_{name}_failed", "no verified IK solution")
        qs.append(q)
    q_pre, q_g = qs[0], qs[1]
    q_lift = qs[2] if sc.check_lift else q_g
    margin = min(_joint_margin(scene, q_pre), _joint_margin(scene, q_g))
    factors = [
        ("quality", grasp.quality),
        ("joint_margin", 1.0 - math.exp(-margin / sc.joint_margin_ref)),
        ("travel", math.exp(-float(np.sum(np.abs(q_pre - q_current))) / sc.travel_ref_rad)),
    ]
    if p_success is not None:
        p = p_success(grasp, T_bg)
        p, refusal = p if isinstance(p, tuple) else (p, None)
        if refusal:
            return Rejection(gid, "estimate_too_uncertain", refusal)
        factors.append(("p_success", float(np.clip(p, 0.0, 1.0))))
    score = float(np.prod([f for _, f in factors]))
    if score <= 0.0:
        return Rejection(gid, "zero_score", ", ".join(f"{k}={v:.3f}" for k, v in factors))
    return Candidate(grasp, T_bg, T_pre, T_lift, q_pre, q_g, q_lift, score, tuple(factors))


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


def _path_stage(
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
        return Rejection(gid, "approach_path_infeasible", "straight-line approach failed")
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
            return Rejection(gid, "lift_path_infeasible", "straight-line lift failed")
    from grasp_executor.ompl_planner import plan_joint_path  # OMPL: imported when first planning

    plan = plan_joint_path(scene, q_current, cand.q_pregrasp, cfg.gripper_open_width_m, cfg.advanced.planner)
    if not plan.ok:
        return Rejection(gid, "transit_no_plan", f"{plan.status}: {plan.reason}")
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


def _best_by_quality(
    grasps: Sequence[Grasp], T_bo_hat: np.ndarray, cfg: ExecutorConfig, rejections: list[Rejection]
) -> list[Grasp]:
    """The ``selection.max_ik_candidates`` best grasps by quality among those whose approach
    is not from below at this object pose (IK is the expensive part); the others get a
    "below_ik_budget" rejection."""
    sc = cfg.advanced.selection
    from_below = {id(g) for g in grasps if float((T_bo_hat @ g.T_og)[2, 2]) > sc.max_approach_up_cos}
    up = [g for g in grasps if id(g) not in from_below]
    if len(up) <= sc.max_ik_candidates:
        return list(grasps)
    kept = {id(g) for g in sorted(up, key=lambda g: (-g.quality, g.grasp_id))[: sc.max_ik_candidates]}
    for g in up:
        if id(g) not in kept:
            rejections.append(Rejection(g.grasp_id, "below_ik_budget", f"quality {g.quality:.3f}"))
    # those from below go on to be rejected with their own reason by the cheap stage
    return [g for g in grasps if id(g) in kept or id(g) in from_below]


def rank_grasps(
    grasps: Sequence[Grasp],
    T_bo_hat: np.ndarray,
    scene: PlanningScene,
    q_current: np.ndarray,
    cfg: ExecutorConfig | None = None,
    *,
    object_id: str | None = None,
    p_success: PSuccessFn | None = None,
    validate_all: bool = False,
) -> tuple[list[Candidate], list[Rejection]]:
    """Cheap checks on every grasp, sorted candidates (best first) and rejections.

    With ``validate_all`` every candidate also gets the path checks (diagnostics); otherwise
    only the selection does, lazily. ``object_id`` names the target in ``scene`` (finger
    contacts with it are allowed at the grasp pose); set it with ``scene.set_object`` first.
    """
    cfg = cfg or scene.cfg
    T_bo_hat = np.asarray(T_bo_hat, dtype=float)
    q_current = np.asarray(q_current, dtype=float).reshape(7)
    if T_bo_hat.shape != (4, 4) or not np.all(np.isfinite(T_bo_hat)):
        raise ValueError("T_bo_hat must be a finite 4x4 array")
    cands: list[Candidate] = []
    rejections: list[Rejection] = []
    for g in _best_by_quality(grasps, T_bo_hat, cfg, rejections):
        r = _cheap_stage(g, T_bo_hat, scene, q_current, cfg, object_id, p_success)
        (cands if isinstance(r, Candidate) else rejections).append(r)  # type: ignore[arg-type]
    cands.sort(key=lambda c: (-c.score, c.grasp.grasp_id))
    if validate_all and cfg.advanced.selection.check_paths:
        done: list[Candidate] = []
        for c in cands:
            r = _path_stage(c, scene, q_current, cfg, object_id)
            (done if isinstance(r, Candidate) else rejections).append(r)  # type: ignore[arg-type]
        cands = done
    return cands, rejections


def select_grasp(
    grasps: Sequence[Grasp],
    T_bo_hat: np.ndarray,
    scene: PlanningScene,
    q_current: np.ndarray,
    cfg: ExecutorConfig | None = None,
    *,
    object_id: str | None = None,
    p_success: PSuccessFn | None = None,
) -> Selection | None:
    """The best grasp that passes every check, or None (use :func:`rank_grasps` for reasons).

    ``T_bo_hat`` is the estimated object pose (frame b); ``q_current`` (rad) the arm now.
    """
    cfg = cfg or scene.cfg
    cands, rejections = rank_grasps(
        grasps, T_bo_hat, scene, q_current, cfg, object_id=object_id, p_success=p_success
    )
    for i, c in enumerate(cands):
        r = _path_stage(c, scene, q_current, cfg, object_id) if cfg.advanced.selection.check_paths else c
        if isinstance(r, Candidate):
            return Selection(r, tuple(cands[i + 1 :]), tuple(rejections))
        rejections.append(r)
    return None
