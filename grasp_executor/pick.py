"""One pick attempt, on top of the executor node's I/O (:class:`grasp_executor.node._Executor`).

estimate -> select (grasp database x reachability x clearance x P(success)) -> open -> OMPL
transit to the pre-grasp -> closed-loop approach (a correction per new estimate, see
:mod:`grasp_executor.closed_loop`) -> close -> closure check (width band and finger contact) ->
lift -> re-perception (the object rose with the hand) -> place. Every failure raises
:class:`ExecutionError` with its class:

* ``missed``: closed on nothing (width below the band, or no finger contact);
* ``blocked``: stopped on something wider; ``slipped`` / ``dropped``: did not rise with the hand
  or fell out of it (``dropped`` also when it left the fingers during the transit to the place:
  it is then retried); ``unverified``: not re-perceived after the lift;
* ``misplaced``: set down further than ``place_tolerance_m`` from the place position (not
  retried);
* ``unreachable`` / ``no_plan``: no grasp with verified IK / with free paths;
* ``too_uncertain``: the grasps left were refused for their P(success);
* ``approach_refused``: the approach controller refused a step (error too large, no IK, ...).

Before the next attempt (and when the estimate is too uncertain) :func:`look_again` moves the
wrist camera, if there is one, to the view that most reduces the covariance along the chosen
grasp's critical axes, and waits for the estimate to absorb it.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

import numpy as np

from grasp_executor.errors import ExecutionError
from grasp_executor.uncertainty import grasp_frame_covariance
from messages.se3 import inv, make_T
from messages.types import CARRYING_STATES, ObjectEstimate

if TYPE_CHECKING:
    from grasp_executor.node import _Executor

__all__ = ["attempt", "failure_class_of", "look_again"]

log = logging.getLogger("grasp_executor.node")

LIFTING, PLACING = CARRYING_STATES  # the states the back end and front end treat as carrying
CHECK_TIMEOUT_S = 4.0  # sim s to wait for a re-perceived estimate after the lift / the place
STEP_ESTIMATE_WAIT_S = 1.0  # sim s an approach step waits for a new estimate (else reuses the last)
VIEW_SETTLE_OBSERVATIONS = 3  # wrist-camera observations to wait for at a new view
VIEW_SETTLE_TIMEOUT_S = 10.0  # sim s for them (the first at a new view may need a global registration)


def failure_class_of(rejections: dict[str, int]) -> str:
    """Why no grasp was left: "no_plan" if some grasp failed only at the paths (they are checked
    after P(success): that grasp was certain and reachable enough, and more observations would
    not help it), else "too_uncertain" if some grasp was refused for its P(success), else
    "unreachable" (kinematics / collisions)."""
    if any(k.endswith("_path_infeasible") or k == "transit_no_plan" for k in rejections):
        return "no_plan"
    if rejections.get("estimate_too_uncertain"):
        return "too_uncertain"
    return "unreachable"


def _p_success_fn(ex: _Executor, cov_o: np.ndarray):
    """P(success) of a grasp under the estimate's covariance, with the refusal reason."""
    from grasp_executor.uncertainty import check_p_success, tolerance_region

    ucfg = ex.cfg.uncertainty

    def fn(grasp, T_bg):
        region = tolerance_region(grasp, ex.margins[grasp.grasp_id], ex.cfg, ucfg)
        return check_p_success(grasp.T_og, cov_o, region, ucfg)

    return fn


def _select(ex: _Executor, est: ObjectEstimate):
    from grasp_executor.selection import rank_grasps, select_grasp

    cfg = ex.cfg
    ex.scene.set_object(ex.object_id, ex.model, est.T_bo)
    q0 = ex.q_now()
    p_success = _p_success_fn(ex, est.cov_bo)
    sel = select_grasp(ex.grasps, est.T_bo, ex.scene, q0, cfg, object_id=ex.object_id, p_success=p_success)
    if sel is not None:
        return sel
    _, rej = rank_grasps(
        ex.grasps, est.T_bo, ex.scene, q0, cfg, object_id=ex.object_id, p_success=p_success, validate_all=True
    )
    counts: dict[str, int] = {}
    for r in rej:
        counts[r.reason] = counts.get(r.reason, 0) + 1
    raise ExecutionError(failure_class_of(counts), f"no feasible grasp of {len(ex.grasps)}: {counts}")


def _approach(ex: _Executor, c, est: ObjectEstimate) -> dict:
    """Pre-grasp -> grasp: with ``approach.closed_loop`` one controller step per new estimate
    (each a short trajectory), else the straight path planned at selection."""
    from grasp_executor.closed_loop import ApproachController, final_command

    cfg, ac = ex.cfg, ex.cfg.approach
    if not ac.closed_loop:
        path = c.approach_path_q if c.approach_path_q is not None else c.q_grasp[None, :]
        ex.move(path, cfg.cartesian_velocity_fraction)
        # the command is the plan's: its error is the planning estimate's (grasp frame)
        cov_g = grasp_frame_covariance(c.grasp.T_og, est.cov_bo)
        return {"closed_loop": False, "final_command": final_command(c.grasp.T_og, c.T_bg, cov_g)}
    ctl = ApproachController(ex.scene, ac, c.grasp.T_og, ex.object_id, ex.model)
    ctl.start(est.T_bo, est.cov_bo, ex.q_now(), est.cov_calib)
    last, steps = est, 0
    while not ctl.complete:
        try:
            e = ex.wait_estimate(
                1, min_epoch=last.epoch, newer_than_s=last.stamp_s, timeout_s=STEP_ESTIMATE_WAIT_S
            )
        except ExecutionError as err:
            if err.failure_class != "timeout":
                raise
            e = last  # no new estimate in time: go on with the newest (it is still checked for age)
        ex.check_estimate_fresh(e, "approach")
        step = ctl.update(e.T_bo, e.cov_bo, ex.q_now(), e.cov_calib)
        if not step.ok:
            raise ExecutionError("approach_refused", f"step {steps}: {step.status}: {step.reason}")
        ex.move(step.q[None, :], cfg.cartesian_velocity_fraction)
        last, steps = e, steps + 1
    return {"closed_loop": True, "approach_steps": steps, **ctl.report()}


def _lift_path(ex: _Executor, width_m: float) -> np.ndarray:
    """Straight up by ``lift_height_m`` from where the hand is now (the closed loop moved it)."""
    from grasp_executor.motion import cartesian_path

    cfg, sc = ex.cfg, ex.cfg.selection
    q = ex.q_now()
    T_now = ex.scene.fk(q)
    T_up = make_T(t=(0.0, 0.0, cfg.lift_height_m)) @ T_now
    path = cartesian_path(
        ex.scene,
        T_now,
        T_up,
        q,
        sc.cartesian_step_m,
        max_joint_step_rad=sc.max_joint_step_rad,
        merge_tol_m=sc.cartesian_merge_tol_m,
        finger_width_m=min(width_m, cfg.gripper_open_width_m),
        ignore_object=ex.object_id,
    )
    if path is None:
        raise ExecutionError("no_plan", "no straight lift from the grasp pose")
    return path


def attempt(ex: _Executor, k: int) -> dict:
    """One attempt; returns its report (JSON-ready) or raises ExecutionError."""
    from grasp_executor.success import assess_closure, assess_grasp

    cfg = ex.cfg
    ex.set_state("waiting_for_estimate", attempt=k, object_id=ex.object_id, last_error="", detail="")
    epoch0 = ex.estimate.epoch if ex.estimate is not None else 0
    est = ex.wait_estimate(max(cfg.min_estimate_observations, ex.need_fused), min_epoch=epoch0)
    est = ex.wait_fresh_estimate(est, "planning")
    sd_mm = 1e3 * float(np.sqrt(np.trace(est.cov_bo[3:, 3:])))
    ex.set_state(
        "planning", detail=f"estimate: {est.observations_fused} fused, translation std {sd_mm:.2f} mm"
    )
    w0 = time.monotonic()
    sel = _select(ex, est)
    plan_wall_s = time.monotonic() - w0
    c = sel.chosen
    ex.last_grasp = c.grasp
    log.info(
        "chose grasp %s (score %.3f, %s) in %.2f s wall; %d alternatives, %d rejected",
        c.grasp.grasp_id,
        c.score,
        dict(c.factors),
        plan_wall_s,
        len(sel.alternatives),
        len(sel.rejections),
    )
    ex.set_state(
        "pregrasp",
        grasp_id=c.grasp.grasp_id,
        T_bg=c.T_bg,
        detail=f"grasp {c.grasp.grasp_id}, score {c.score:.3f}",
    )
    ex.grip(cfg.gripper_open_width_m, cfg.grasp_force_n)
    ex.move(
        c.transit_path_q if c.transit_path_q is not None else c.q_pregrasp[None, :], cfg.velocity_fraction
    )
    ex.set_state("approach")
    approach = _approach(ex, c, est)
    ex.set_state("closing")
    ex.grip(0.0, cfg.grasp_force_n)
    g = ex.gripper
    closure = assess_closure(g.width_m, c.grasp.width_m, cfg.success_width_band_m)
    if not closure.success:
        raise ExecutionError(closure.failure_class, closure.reason)
    if not g.contact:
        raise ExecutionError("missed", f"no finger contact after closing ({g.force_n:.1f} N)")
    z_before = float(est.T_bo[2, 3])
    epoch_before = ex.estimate.epoch if ex.estimate is not None else est.epoch
    ex.set_state(LIFTING, detail=f"closed at {1e3 * g.width_m:.1f} mm, {g.force_n:.1f} N")
    ex.move(_lift_path(ex, g.width_m), cfg.cartesian_velocity_fraction)
    t_lifted = ex.now()
    ex.set_state("checking")
    try:
        after = ex.wait_estimate(
            1, min_epoch=epoch_before + 1, newer_than_s=t_lifted, timeout_s=CHECK_TIMEOUT_S
        )
        z_after = float(after.T_bo[2, 3])
    except ExecutionError:
        z_after = None
    g2 = ex.gripper
    out = assess_grasp(
        g.width_m,
        c.grasp.width_m,
        cfg.success_width_band_m,
        z_before,
        z_after,
        cfg.lift_height_m,
        width_after_lift_m=g2.width_m,
        min_rise_fraction=cfg.min_rise_fraction,
    )
    if not out.success:
        raise ExecutionError(out.failure_class, out.reason)
    if not g2.contact:
        raise ExecutionError("dropped", f"no finger contact after the lift ({g2.force_n:.1f} N)")
    ex.picked = True  # from here on a failure is not retried: the object is in the hand
    place = _place(ex, c, est, g2.width_m) if cfg.place else {}
    return {
        "grasp_id": c.grasp.grasp_id,
        "score": round(c.score, 4),
        "factors": {n: round(v, 4) for n, v in c.factors},
        "width_mm": round(1e3 * g2.width_m, 2),
        "force_n": round(g2.force_n, 1),
        "rise_mm": round(1e3 * (z_after - z_before), 1),
        "plan_wall_s": round(plan_wall_s, 3),
        "observations_fused_before_grasp": est.observations_fused,
        "estimate_std_t_mm": round(sd_mm, 3),
        "outcome": out.reason,
        "approach": approach,
        **place,
    }


def _place(ex: _Executor, c, est: ObjectEstimate, held_width_m: float) -> dict:
    """Carry the held object to the place pose, set it down, release, retreat and check the
    re-perceived object lies within ``place_tolerance_m`` of the place position."""
    from grasp_executor.place import plan_place

    cfg = ex.cfg
    ex.set_state(PLACING, detail=f"to {list(cfg.place_xyz_m)}")
    ex.scene.attach(ex.object_id, ex.model, inv(c.grasp.T_og))  # it is in the hand now
    try:
        plan = plan_place(ex.scene, cfg, c.grasp.T_og, est.T_bo, ex.q_now(), held_width_m)
        if not plan.ok:
            raise ExecutionError("no_place_plan", plan.reason)
        ex.move(plan.transit_q, cfg.velocity_fraction)
        _check_held(ex, held_width_m, "the transit to the place")
        ex.move(plan.descend_q, cfg.cartesian_velocity_fraction)
        # lost while being set down: where it came to rest is judged by the place check below
        left_early = _lost(ex, held_width_m)
        ex.grip(cfg.gripper_open_width_m, cfg.grasp_force_n)
        ex.scene.detach(ex.object_id, plan.T_bo_place)  # released where it was set down
    finally:
        if ex.object_id in ex.scene.attached:  # failed while holding it: where it is is unknown
            ex.scene.remove_object(ex.object_id)
    ex.move(plan.retreat_q, cfg.cartesian_velocity_fraction)
    t_released = ex.now()
    epoch = ex.estimate.epoch if ex.estimate is not None else 0
    ex.set_state("verifying_place")
    ex.move(np.asarray(cfg.home_q_rad)[None, :], cfg.velocity_fraction)
    after = ex.wait_estimate(1, min_epoch=epoch + 1, newer_than_s=t_released, timeout_s=CHECK_TIMEOUT_S)
    err = float(np.linalg.norm(after.T_bo[:2, 3] - np.asarray(cfg.place_xyz_m[:2])))
    if err > cfg.place_tolerance_m:
        raise ExecutionError(
            "misplaced",
            f"object {1e3 * err:.1f} mm from the place position > {1e3 * cfg.place_tolerance_m:.0f} mm"
            + (f"; it left the fingers before the release: {left_early}" if left_early else ""),
        )
    return {
        "left_fingers_before_release": left_early,
        "place_error_mm": round(1e3 * err, 1),
        "placed_at": [round(float(v), 4) for v in after.T_bo[:3, 3]],
    }


def _lost(ex: _Executor, held_width_m: float) -> str:
    """Why the fingers no longer hold the object ("" while they do): the opening fell below
    the held width by more than the success band, or the contact is gone. "" also without a
    gripper state (nothing to judge by; the place check still runs)."""
    g, band = ex.gripper, ex.cfg.success_width_band_m
    if g is None or (g.width_m >= held_width_m - band and g.contact):
        return ""
    return (
        f"width {1e3 * g.width_m:.1f} mm (held at {1e3 * held_width_m:.1f} mm), "
        f"contact {g.contact}, {g.force_n:.1f} N"
    )


def _check_held(ex: _Executor, held_width_m: float, where: str) -> None:
    """Raise ``dropped`` if the fingers lost the object during ``where``. The object is then
    no longer in the hand, so the attempt may be retried (``ex.picked`` is cleared)."""
    why = _lost(ex, held_width_m)
    if why:
        ex.picked = False
        raise ExecutionError("dropped", f"the object left the fingers during {where}: {why}")


def look_again(ex: _Executor) -> dict:
    """Move the wrist camera to the next-best view for the last chosen grasp (or the best one by
    quality) and wait for ``VIEW_SETTLE_OBSERVATIONS`` more fused observations; {} without a
    wrist camera (``executor.wrist_camera_id`` empty) or estimate."""
    from grasp_executor.ompl_planner import plan_joint_path
    from grasp_executor.view_planning import ViewPlanner

    cfg, est = ex.cfg, ex.estimate
    if not cfg.wrist_camera_id or est is None or est.cov_bo is None:
        return {}
    grasp = ex.last_grasp or max(ex.grasps, key=lambda g: g.quality)
    ex.set_state("new_view", detail=f"planning a wrist view for grasp {grasp.grasp_id}")
    ex.scene.set_object(ex.object_id, ex.model, est.T_bo)
    plan = ViewPlanner(ex.scene, cfg.view).plan(est.T_bo, est.cov_bo, ex.model, grasp.T_og, ex.q_now())
    for view in plan.ranked:
        path = plan_joint_path(ex.scene, ex.q_now(), view.q, cfg.gripper_open_width_m, cfg.planner)
        if path.ok:
            break
    else:
        log.info("no reachable wrist view with a plan (%d ranked)", len(plan.ranked))
        return {"view": "none reachable"}
    ex.move(path.waypoints_q, cfg.velocity_fraction)
    t_arrived = ex.now()

    def absorbed():
        """VIEW_SETTLE_OBSERVATIONS wrist observations since arriving, and an estimate at least as
        new as the last of them (other cameras' observations do not count: they saw nothing new)."""
        seen = [t for t in ex.wrist_obs_s if t >= t_arrived]
        e = ex.estimate
        if len(seen) >= VIEW_SETTLE_OBSERVATIONS and e is not None and e.stamp_s >= seen[-1]:
            return e
        return None

    out = {"view_predicted_std_g": [round(float(v), 6) for v in view.std_post_g]}
    try:
        e = ex.wait_until(
            absorbed, VIEW_SETTLE_TIMEOUT_S, f"{VIEW_SETTLE_OBSERVATIONS} observations at the wrist view"
        )
    except ExecutionError as err:
        if err.failure_class != "timeout":
            raise
        log.info("the wrist view gave no estimate in time: %s", err.reason)
        return {**out, "view_absorbed": False}
    g_std = np.sqrt(np.diag(grasp_frame_covariance(grasp.T_og, e.cov_bo))) if e.cov_bo is not None else None
    return {
        **out,
        "view_absorbed": True,
        "std_g_after": None if g_std is None else [round(float(v), 6) for v in g_std],
    }
