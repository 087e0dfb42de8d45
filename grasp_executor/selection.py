"""Grasp selection: filter candidates by kinematics/collision, rank, choose (pure numpy).

For each grasp, ``T_bg = T_bo_hat @ T_og``, the pre-grasp ``T_bg @ translation(0, 0,
-pregrasp_offset_m)`` (backed off along the approach) and the lift ``+lift_height_m`` along z_b.

1. Free checks on every grasp: approach direction ("approach_from_below"), pre-grasp height
   ("pregrasp_below_table"), the reach bound ("out_of_reach"), and the optional ``grasp_check``
   on the object's geometry ("finger_blocked": a finger would meet the object above its pad).
2. A prior score ``quality * P`` orders the survivors: P is ``p_bound(grasp, T_bg)`` (a cheap
   upper bound of P(success)) if given, else ``p_success`` (computed here, once), else 1.
3. Lazy IK, in the round-robin order of :mod:`grasp_executor.selection_order` (best first within
   bins of the approach direction z_g in b, one grasp of each equivalence class before a second
   of any, the bins taken in turn; a bin that failed
   ``demote_bin_after_failures`` times in a row waits until only such bins are left): verified IK for the
   pre-grasp (seeded from ``q_current``), the grasp (seeded from the pre-grasp) and the lift.
   Every IK search only accepts collision-free answers: open gripper at the pre-grasp, finger
   contacts with the target allowed at the grasp and lift (gripper at the object width). Then
   P(success) if not known yet; a ``p_success`` that returns a reason refuses the grasp
   ("estimate_too_uncertain", below ``uncertainty.min_p_success``: refused only once reachable,
   so that more observations could help it). The search stops after
   ``selection.ik_feasible_target`` feasible candidates, or when ``max_ik_calls`` IK solves (or
   ``max_ik_wall_s`` of the injected ``clock``) are spent; the candidates it never reached get
   "ik_budget_spent" (or "not_reached" when a grasp was chosen before their turn). Feasible
   candidates are scored

    score = quality * joint_margin_factor * travel_factor * p_success

* ``joint_margin_factor = 1 - exp(-m / joint_margin_ref)``, m the smallest normalised distance
  to a joint limit, ``min_j min(q_j - lo_j, hi_j - q_j) / ((hi_j - lo_j) / 2)`` in [0, 1],
  over the pre-grasp and grasp configurations (room for corrections near the object);
* ``travel_factor = exp(-sum_j |q_pre_j - q_current_j| / travel_ref_rad)``;
* ``p_success`` from the optional ``p_success(grasp, T_bg)`` callable (1 when absent): the
  probability the grasp-frame pose error stays inside the gripper's tolerance
  (:mod:`grasp_executor.uncertainty`).

4. Then, best first, the expensive checks run until one candidate passes: the straight-line
   approach (pre-grasp -> grasp) and lift Cartesian paths and the collision-free joint-space
   transit ``q_current -> q_pregrasp`` (the straight segment if it is free, else planned with
   OMPL: :func:`grasp_executor.ompl_planner.plan_joint_path`, ``cfg.advanced.planner``). If none
   passes, step 3 goes on for another ``ik_feasible_target`` while the budget lasts.

Every discarded grasp gets a :class:`Rejection` with its score (the candidate's score once IK
succeeded, its prior score before; quality alone before P(success) is known). The result
depends only on the inputs (IK and OMPL are seeded) unless ``max_ik_wall_s`` binds.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from grasp_executor.config import ExecutorConfig
from grasp_executor.grasps import Grasp
from grasp_executor.planning_scene import PlanningScene
from grasp_executor.selection_order import RoundRobinSearch, best_per_reason
from grasp_executor.selection_stages import (
    Candidate,
    GraspCheckFn,
    PBoundFn,
    PSuccessFn,
    Rejection,
    ik_stage,
    path_stage,
    prescreen,
)

__all__ = [
    "Candidate",
    "REJECTION_REASONS",
    "Rejection",
    "SearchResult",
    "Selection",
    "best_rejections",
    "rank_grasps",
    "search_grasps",
    "select_grasp",
]

REJECTION_REASONS = (
    "approach_from_below",
    "pregrasp_below_table",
    "out_of_reach",
    "finger_blocked",
    "estimate_too_uncertain",
    "ik_budget_spent",
    "not_reached",
    "ik_pregrasp_failed",
    "pregrasp_in_collision",
    "ik_grasp_failed",
    "grasp_in_collision",
    "ik_lift_failed",
    "lift_in_collision",
    "zero_score",
    "approach_path_infeasible",
    "lift_path_infeasible",
    "transit_no_plan",
)


@dataclass(frozen=True)
class Selection:
    """The chosen, fully validated candidate plus the ranked rest and all rejections."""

    chosen: Candidate
    alternatives: tuple[Candidate, ...]  # passed IK, paths not yet checked
    rejections: tuple[Rejection, ...]


@dataclass(frozen=True)
class SearchResult:
    """What one selection did: the selection (None: nothing feasible), every rejection, the IK
    solves spent and why the IK search stopped ("target": a grasp was chosen;
    else "exhausted", "calls" or "wall_time")."""

    selection: Selection | None
    rejections: tuple[Rejection, ...]
    ik_calls: int
    stopped: str
    counts: dict[str, int] = field(default_factory=dict)  # rejections per reason


def _feasible(search: RoundRobinSearch, rejections: list[Rejection]) -> Iterator[Candidate]:
    """The candidates with verified IK, lazily; the rejected ones go to ``rejections``."""
    for r in search.run():
        if isinstance(r, Rejection):
            rejections.append(r)
        else:
            yield r


def _close(search: RoundRobinSearch, cfg: ExecutorConfig, chosen: bool, rejections: list[Rejection]) -> None:
    """Reject the candidates the search never reached (budget spent, or a grasp chosen first)."""
    sc = cfg.advanced.selection
    if chosen:
        reason, why = "not_reached", "a grasp was chosen before its turn"
    elif search.stopped == "wall_time":
        reason, why = "ik_budget_spent", f"IK wall-time budget {sc.max_ik_wall_s:.1f} s spent"
    else:
        reason, why = "ik_budget_spent", f"IK budget spent ({search.calls} of {sc.max_ik_calls} solves)"
    rejections += [Rejection(c.grasp.grasp_id, reason, why, c.prior) for c in search.remaining()]


def _search(pre, scene, q_current, cfg, object_id, p_success, clock) -> RoundRobinSearch:
    sc = cfg.advanced.selection
    return RoundRobinSearch(
        pre,
        lambda c: c.prior,
        lambda c: c.grasp.grasp_id,
        lambda c: c.bin,
        lambda c: ik_stage(c, scene, q_current, cfg, object_id, p_success),
        lambda r: isinstance(r, Candidate),
        sc.max_ik_calls,
        sc.demote_bin_after_failures,
        sc.max_ik_wall_s if clock is not None else 0.0,
        clock,
        group=lambda c: c.grasp.equivalence_class,
        within=lambda c: c.turn_rad,
    )


def _counts(rejections: Sequence[Rejection]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for r in rejections:
        counts[r.reason] = counts.get(r.reason, 0) + 1
    return counts


def _check_inputs(T_bo_hat: np.ndarray, q_current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    T_bo_hat = np.asarray(T_bo_hat, dtype=float)
    if T_bo_hat.shape != (4, 4) or not np.all(np.isfinite(T_bo_hat)):
        raise ValueError("T_bo_hat must be a finite 4x4 array")
    return T_bo_hat, np.asarray(q_current, dtype=float).reshape(7)


def search_grasps(
    grasps: Sequence[Grasp],
    T_bo_hat: np.ndarray,
    scene: PlanningScene,
    q_current: np.ndarray,
    cfg: ExecutorConfig | None = None,
    *,
    object_id: str | None = None,
    p_success: PSuccessFn | None = None,
    p_bound: PBoundFn | None = None,
    clock: Callable[[], float] | None = None,
    grasp_check: GraspCheckFn | None = None,
) -> SearchResult:
    """The whole selection (module docstring) with its account: every grasp is chosen, an
    alternative (feasible, paths not checked) or rejected. ``clock`` (s, e.g. time.monotonic)
    is only read for ``max_ik_wall_s``; ``grasp_check`` (grasp -> reason or "") refuses grasps
    on the object's geometry before any IK ("finger_blocked")."""
    cfg = cfg or scene.cfg
    T_bo_hat, q_current = _check_inputs(T_bo_hat, q_current)
    sc = cfg.advanced.selection
    rejections: list[Rejection] = []
    pre = prescreen(grasps, T_bo_hat, scene, q_current, cfg, p_success, p_bound, rejections, grasp_check)
    search = _search(pre, scene, q_current, cfg, object_id, p_success, clock)
    feasible = _feasible(search, rejections)
    chosen: Selection | None = None
    while chosen is None:
        batch = [c for _, c in zip(range(sc.ik_feasible_target), feasible, strict=False)]
        if not batch:
            break
        batch.sort(key=lambda c: (-c.score, c.grasp.grasp_id))
        for i, c in enumerate(batch):
            r = path_stage(c, scene, q_current, cfg, object_id) if sc.check_paths else c
            if isinstance(r, Candidate):
                chosen = Selection(r, tuple(batch[i + 1 :]), ())
                break
            rejections.append(r)
    _close(search, cfg, chosen is not None, rejections)
    if chosen is not None:
        chosen = Selection(chosen.chosen, chosen.alternatives, tuple(rejections))
    stopped = "target" if chosen is not None else search.stopped
    return SearchResult(chosen, tuple(rejections), search.calls, stopped, _counts(rejections))


def rank_grasps(
    grasps: Sequence[Grasp],
    T_bo_hat: np.ndarray,
    scene: PlanningScene,
    q_current: np.ndarray,
    cfg: ExecutorConfig | None = None,
    *,
    object_id: str | None = None,
    p_success: PSuccessFn | None = None,
    p_bound: PBoundFn | None = None,
    validate_all: bool = False,
    grasp_check: GraspCheckFn | None = None,
) -> tuple[list[Candidate], list[Rejection]]:
    """Steps 1-3 for every grasp within the IK budget (no feasible target): the feasible
    candidates sorted best first, and the rejections (diagnostics).

    With ``validate_all`` every candidate also gets the path checks. ``object_id`` names the
    target in ``scene`` (finger contacts with it are allowed at the grasp pose); set it with
    ``scene.set_object`` first.
    """
    cfg = cfg or scene.cfg
    T_bo_hat, q_current = _check_inputs(T_bo_hat, q_current)
    rejections: list[Rejection] = []
    pre = prescreen(grasps, T_bo_hat, scene, q_current, cfg, p_success, p_bound, rejections, grasp_check)
    search = _search(pre, scene, q_current, cfg, object_id, p_success, None)
    cands = sorted(_feasible(search, rejections), key=lambda c: (-c.score, c.grasp.grasp_id))
    _close(search, cfg, False, rejections)
    if validate_all and cfg.advanced.selection.check_paths:
        done: list[Candidate] = []
        for c in cands:
            r = path_stage(c, scene, q_current, cfg, object_id)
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
    p_bound: PBoundFn | None = None,
) -> Selection | None:
    """The best grasp that passes every check, or None (:func:`search_grasps` says why).

    ``T_bo_hat`` is the estimated object pose (frame b); ``q_current`` (rad) the arm now.
    """
    return search_grasps(
        grasps, T_bo_hat, scene, q_current, cfg, object_id=object_id, p_success=p_success, p_bound=p_bound
    ).selection


def best_rejections(rejections: Sequence[Rejection], n: int = 3) -> dict[str, list[Rejection]]:
    """The ``n`` best-scored rejections of each reason, the most frequent reason first."""
    return best_per_reason(rejections, n, lambda r: r.reason, lambda r: r.score)
