"""One pick attempt over the ports (:class:`grasp_executor.context.PickContext`: robot + planner).

estimate -> select (grasp database x reachability x clearance x P(success)) -> open -> OMPL
transit to the pre-grasp -> closed-loop approach (a correction per new estimate, see
:mod:`grasp_executor.closed_loop`) -> close -> closure check (width band and finger contact) ->
lift -> re-perception (the object rose with the hand) -> place (the held object, seen at the
pre-place, corrects the descent when it slipped in the hand). Every failure raises
:class:`ExecutionError` with its class:

* ``missed``: closed on nothing (width below the band, or no finger contact);
* ``blocked``: stopped on something wider; ``slipped`` / ``dropped``: did not rise with the hand
  or fell out of it (``dropped`` also when it left the fingers during the transit to the place:
  it is then retried); ``unverified``: not re-perceived after the lift;
* ``misplaced``: set down further than ``place_tolerance_m`` from the place position (the
  next attempt picks it again from where it lies: :data:`grasp_executor.attempts.PICKED_AGAIN`);
* ``unreachable`` / ``no_plan``: no grasp with verified IK / with free paths;
* ``too_uncertain``: the grasps left were refused for their P(success);
* ``approach_refused``: the approach controller refused a step (error too large, no IK, ...).

The attempt loop around it (retries, recovery, the new wrist view) is
:mod:`grasp_executor.attempts`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time

import numpy as np

from grasp_executor.context import PickContext
from grasp_executor.errors import ExecutionError
from grasp_executor.success import assess_closure, assess_grasp
from grasp_executor.uncertainty import grasp_frame_covariance
from messages.se3 import inv, make_T
from messages.types import CARRYING_STATES, GripperState, ObjectEstimate

__all__ = [
    "CHECK_TIMEOUT_S",
    "DESCENT_STOPPED_SHORT",
    "IN_HAND",
    "PLACE_CHECK_TIMEOUT_S",
    "attempt",
    "check_held",
    "last_resort_min_p",
    "lost_reason",
]

log = logging.getLogger("grasp_executor.node")

LIFTING, PLACING = CARRYING_STATES  # the states the back end and front end treat as carrying
# Failures on the lift, on the way to or back from the place that leave the arm holding (the
# object in the hand, or just released): the lift resumes, the place is planned again, or the
# retreat and the way home resumed, from where the arm stopped, at most PLACE_RESUMES times in
# all (the lift's count is its own). Measured on
# held-out set b (2 cores, real-time factor 2): 3 of 15 failed trials had carried the object and
# then failed on a joint state 0.1-0.2 s (wall) late or a command 0.78 s stale.
PLACE_TRANSIENT_FAILURES = ("stale_joint_state", "trajectory_rejected")
PLACE_RESUMES = 3
CHECK_TIMEOUT_S = 4.0  # sim s to wait for a re-perceived estimate after the lift
# ... after the place: the front end has no prior there (it forgot the estimate while the object
# was carried) and must register globally. A placed mug reported "timeout" after 4 s in a bench
# run at real-time factor 2 (its logs were not kept, so the cause is not traced: bench pick
# --keep-failed keeps them now)
PLACE_CHECK_TIMEOUT_S = 10.0
# A descent halted for running over its time: the held object met the table before the place
# pose (it sits lower in the hand than the grasp), so it is let go there.
DESCENT_STOPPED_SHORT = ("overrun",)
IN_HAND = "checking_in_hand"  # at the pre-place, at rest: the cameras see the held object
STEP_ESTIMATE_WAIT_S = 1.0  # sim s an approach step waits for a new estimate (else reuses the last)


def _approach(ex: PickContext, c, est: ObjectEstimate) -> dict:
    """Pre-grasp -> grasp: with ``approach.closed_loop`` one controller step per new estimate
    (each a short trajectory), else the straight path planned at selection. The closed loop
    starts from the newest estimate, which must be fresh (waited for at the pre-grasp, at rest);
    once the estimates stop (older than
    ``estimate_deadline_s``: the hand hides the object) its steps go on without corrections
    (``blind_steps`` in the report)."""
    from grasp_executor.closed_loop import final_command

    cfg, ac = ex.cfg, ex.cfg.advanced.approach
    if not ac.closed_loop:
        path = c.approach_path_q if c.approach_path_q is not None else c.q_grasp[None, :]
        ex.move(path, cfg.cartesian_velocity_fraction)
        # the command is the plan's: its error is the planning estimate's (grasp frame)
        cov_g = grasp_frame_covariance(c.grasp.T_og, est.cov_bo)
        return {"closed_loop": False, "final_command": final_command(c.grasp.T_og, c.T_bg, cov_g)}
    newest = ex.estimate()
    fresh = est
    if newest is not None and newest.epoch == est.epoch and newest.stamp_s > est.stamp_s:
        fresh = newest  # the first step corrects towards it
    # the approach starts on a fresh estimate: the arm is at rest at the pre-grasp, so a stale
    # one (the arm's transit hid the object, or slow frames) is waited for first, then halts
    fresh = ex.wait_fresh_estimate(fresh, "approach")
    ctl = ex.planner.approach(c.grasp)  # from the pre-grasp of the plan's estimate
    try:
        ctl.start(est.T_bo, est.cov_bo, ex.q_now(), est.cov_calib)
    except ValueError as err:  # the arm is not at the pre-grasp the approach starts from
        raise ExecutionError("approach_refused", str(err)) from err
    last, steps, blind = est, 0, 0
    while not ctl.complete:
        try:
            e = ex.wait_estimate(
                1, min_epoch=last.epoch, newer_than_s=last.stamp_s, timeout_s=STEP_ESTIMATE_WAIT_S
            )
        except ExecutionError as err:
            if err.failure_class != "timeout":
                raise
            e = last  # no new estimate in time: go on with the newest
        if ex.now() - e.stamp_s > cfg.estimate_deadline_s:
            # The hand near the object hides it from the cameras: the corrections stop, the
            # approach does not (the open-loop baseline's straight line, on the last estimate)
            if not blind:
                log.info(
                    "approach step %d: estimate %.2f s old (the hand may hide %s): no more "
                    "corrections, finishing on the last estimate",
                    steps, ex.now() - e.stamp_s, ex.object_id,
                )  # fmt: skip
            blind += 1
        step = ctl.update(e.T_bo, e.cov_bo, ex.q_now(), e.cov_calib)
        if not step.ok:
            raise ExecutionError("approach_refused", f"step {steps}: {step.status}: {step.reason}")
        if step.reason:  # a correction held back
            log.info("approach step %d: %s", steps, step.reason)
        ex.move(step.q[None, :], cfg.cartesian_velocity_fraction)
        last, steps = e, steps + 1
    return {"closed_loop": True, "approach_steps": steps, "blind_steps": blind, **ctl.report()}


def _epoch(ex: PickContext, default: int) -> int:
    e = ex.estimate()
    return e.epoch if e is not None else default


def last_resort_min_p(ex: PickContext, k: int) -> float | None:
    """The refusal threshold of attempt ``k`` when it is a last resort, else None (the configured
    one): the last attempt after one refused as too uncertain. The estimate did not get certain
    enough from the observations waited for in between (its floor is the cameras' calibration,
    which more frames of the same view do not lower), so the best grasp down to
    ``uncertainty.last_resort_min_p_success`` is tried instead of none."""
    ucfg = ex.cfg.advanced.uncertainty
    if k < ex.cfg.max_attempts or k < 2 or ex.last_failure != "too_uncertain":
        return None
    if ucfg.last_resort_min_p_success >= ucfg.min_p_success:
        return None
    log.info(
        "last attempt after a too-uncertain one: grasps down to P(success) %.2f (configured %.2f)",
        ucfg.last_resort_min_p_success, ucfg.min_p_success,
    )  # fmt: skip
    return ucfg.last_resort_min_p_success


def attempt(ex: PickContext, k: int) -> dict:
    """One attempt; returns its report (JSON-ready) or raises ExecutionError."""
    cfg = ex.cfg
    ex.set_state("waiting_for_estimate", attempt=k, object_id=ex.object_id, last_error="", detail="")
    epoch0 = _epoch(ex, 0)
    est = ex.wait_estimate(max(cfg.min_estimate_observations, ex.need_fused), min_epoch=epoch0)
    est = ex.wait_fresh_estimate(est, "planning")
    sd_mm = 1e3 * float(np.sqrt(np.trace(est.cov_bo[3:, 3:])))
    min_p = last_resort_min_p(ex, k)
    ex.set_state(
        "planning",
        detail=f"estimate: {est.observations_fused} fused, translation std {sd_mm:.2f} mm"
        + ("" if min_p is None else f"; last attempt: grasps down to P(success) {min_p:.2f}"),
    )
    ex.update_scene(est.T_bo)
    w0 = time.monotonic()  # compute time of the selection, reported only
    sel = ex.planner.select(est, ex.q_now(), min_p_success=min_p)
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
        detail=f"grasp {c.grasp.grasp_id}, score {c.score:.3f}"
        + (
            f", P(success) {p_success:.4f}"
            if (p_success := dict(c.factors).get("p_success")) is not None
            else ""
        ),
    )
    ex.grip(cfg.gripper_open_width_m, cfg.grasp_force_n)
    ex.move(
        c.transit_path_q if c.transit_path_q is not None else c.q_pregrasp[None, :], cfg.velocity_fraction
    )
    ex.set_state("approach")
    approach = _approach(ex, c, est)
    ex.set_state("closing")
    ex.grip(0.0, cfg.grasp_force_n)
    g = ex.gripper()
    closure = assess_closure(g.width_m, c.grasp.width_m, cfg.success_width_band_m)
    if not closure.success:
        raise ExecutionError(closure.failure_class, closure.reason)
    if not g.contact:
        raise ExecutionError("missed", f"no finger contact after closing ({g.force_n:.1f} N)")
    z_before = float(est.T_bo[2, 3])
    epoch_before = _epoch(ex, est.epoch)
    ex.set_state(LIFTING, detail=f"closed at {1e3 * g.width_m:.1f} mm, {g.force_n:.1f} N")
    lift = ex.planner.lift_path(ex.q_now(), g.width_m)
    if lift is None:
        raise ExecutionError("no_plan", "no straight lift from the grasp pose")
    # a halt for late joint states (or a command found stale) mid-lift holds the object in the
    # air: the lift resumes from where the arm stopped instead of failing the attempt, whose
    # recovery would open the hand and drop it (assets duck at 5645782: dropped from mid-lift,
    # then lost)
    _move_resuming(ex, lift, cfg.cartesian_velocity_fraction, LIFTING, [])
    t_lifted = ex.now()
    ex.set_state("checking")
    try:
        after = ex.wait_estimate(
            1, min_epoch=epoch_before + 1, newer_than_s=t_lifted, timeout_s=CHECK_TIMEOUT_S
        )
        z_after = float(after.T_bo[2, 3])
    except ExecutionError:
        z_after = None
    g2 = ex.gripper()
    out = assess_grasp(
        g.width_m,
        c.grasp.width_m,
        cfg.success_width_band_m,
        z_before,
        z_after,
        cfg.lift_height_m,
        width_after_lift_m=g2.width_m,
        min_rise_fraction=cfg.min_rise_fraction,
        require_observation=cfg.lift_check_needs_estimate,
    )
    if not out.success:
        raise ExecutionError(out.failure_class, out.reason)
    if not g2.contact:
        raise ExecutionError("dropped", f"no finger contact after the lift ({g2.force_n:.1f} N)")
    ex.picked = True  # from here on a failure is not retried (the object is in the hand) unless it
    # leaves it on the table (attempts.PICKED_AGAIN)
    place = _place(ex, c, est, g2.width_m) if cfg.place else {}
    return {
        "grasp_id": c.grasp.grasp_id,
        "score": round(c.score, 4),
        "factors": {n: round(v, 4) for n, v in c.factors},
        "width_mm": round(1e3 * g2.width_m, 2),
        "force_n": round(g2.force_n, 1),
        "rise_mm": None if z_after is None else round(1e3 * (z_after - z_before), 1),
        "plan_wall_s": round(plan_wall_s, 3),
        "observations_fused_before_grasp": est.observations_fused,
        "estimate_std_t_mm": round(sd_mm, 3),
        "min_p_success": cfg.advanced.uncertainty.min_p_success if min_p is None else min_p,
        "outcome": out.reason,
        "approach": approach,
        **place,
    }


def _place(ex: PickContext, c, est: ObjectEstimate, held_width_m: float) -> dict:
    """Carry the held object to the place pose, set it down, release, retreat and check the
    re-perceived object lies within ``place_tolerance_m`` of the place position."""
    cfg, planner = ex.cfg, ex.planner
    ex.set_state(PLACING, detail=f"to {list(cfg.place_xyz_m)}")
    planner.hold(c.grasp)  # it is in the hand now
    resumed: list[str] = []
    descending = False  # a halt stopped the arm in the descent: only its rest is planned again
    plan, in_hand, stopped_short = None, None, ""
    try:
        while True:
            if descending and plan is not None:
                plan = planner.plan_descent_rest(plan, ex.q_now(), held_width_m)
            else:
                ex.update_scene(None)
                plan = planner.plan_place(c.grasp.T_og, est.T_bo, ex.q_now(), held_width_m)
            if not plan.ok:
                raise ExecutionError("no_place_plan", plan.reason)
            try:
                if not descending:
                    ex.move(plan.transit_q, cfg.velocity_fraction)
                    check_held(ex, held_width_m, "the transit to the place")
                    if in_hand is None:
                        plan, in_hand = _check_in_hand(ex, c, plan, held_width_m)
                descending = True
                ex.move(plan.descend_q, cfg.cartesian_velocity_fraction)
                break
            except ExecutionError as e:
                if descending and e.failure_class in DESCENT_STOPPED_SHORT:
                    # the held object met the table above the place pose (it sits lower in the
                    # hand than planned): it is set down where it stopped (assets mug at 1489411:
                    # the descent overran and the attempt failed with the mug in the hand)
                    stopped_short = e.reason
                    log.warning("the descent stopped short (%s): setting the object down here", e.reason)
                    ex.wait_fresh_joint_states("fresh joint states before letting go")
                    ex.set_state(PLACING, detail=f"set down where the descent stopped: {e.reason}")
                    break
                # a halt for late joint states or a command the robot found stale: the arm holds
                # with the object in the hand; with fresh states again, plan from where it stopped
                # (in the descent the held object may already touch the table: the descent goes on)
                _resume_after(ex, e, resumed, PLACING)
                check_held(ex, held_width_m, "the halt on the way to the place")
        # lost while being set down: where it came to rest is judged by the place check below
        left_early = lost_reason(ex.gripper(), held_width_m, cfg.success_width_band_m)
        ex.grip(cfg.gripper_open_width_m, cfg.grasp_force_n)
        planner.release(plan.T_bo_place)  # released where it was set down
        ex.picked = False  # on the table again: a failure from here on is retried from where it lies
    finally:
        planner.forget_held()  # failed while holding it: where it is is unknown
    retreat = plan.retreat_q
    if stopped_short:  # out along the approach from where the hand stopped, not from the place pose
        q = ex.q_now()
        retreat = planner.retreat_path(q, cfg.gripper_open_width_m)
        if retreat is None:
            retreat = planner.lift_path(q, cfg.gripper_open_width_m)
        if retreat is None:
            raise ExecutionError("no_place_plan", "no straight retreat from where the descent stopped")
    _move_resuming(ex, retreat, cfg.cartesian_velocity_fraction, PLACING, resumed)
    t_released = ex.now()
    epoch = _epoch(ex, 0)
    ex.set_state("verifying_place")
    _move_resuming(ex, np.asarray(cfg.home_q_rad)[None, :], cfg.velocity_fraction, "verifying_place", resumed)
    # judged on as many fused observations as a pick is planned on: one registration of the set
    # down object can be wrong (a mug judged 41.7 mm off on one observation had been misregistered
    # by 37 mm, as the bench's evaluation showed)
    after = ex.wait_estimate(
        cfg.min_estimate_observations,
        min_epoch=epoch + 1,
        newer_than_s=t_released,
        timeout_s=PLACE_CHECK_TIMEOUT_S,
    )
    err = float(np.linalg.norm(after.T_bo[:2, 3] - np.asarray(cfg.place_xyz_m[:2])))
    if err > cfg.place_tolerance_m:
        raise ExecutionError(
            "misplaced",
            f"object {1e3 * err:.1f} mm from the place position > {1e3 * cfg.place_tolerance_m:.0f} mm"
            + (f"; it left the fingers before the release: {left_early}" if left_early else ""),
        )
    return {
        "place_resumed_after": resumed,
        "in_hand": in_hand or {},
        "descent_stopped_short": stopped_short,
        "left_fingers_before_release": left_early,
        "place_error_mm": round(1e3 * err, 1),
        "placed_at": [round(float(v), 4) for v in after.T_bo[:3, 3]],
    }


def _check_in_hand(ex: PickContext, c, plan, held_width_m: float):
    """At the pre-place, at rest: wait up to ``in_hand_check_s`` for the cameras to see the held
    object (state IN_HAND, in which the estimators fuse it: a new epoch) and, when it slipped in
    the hand (:func:`grasp_executor.in_hand.in_hand_offset`), plan the rest of the place from the
    grasp as seen: the descent that puts the object at the place pose, else (that descent has no
    path) the hand moved by the object's offset, keeping its orientation, else the plan as it
    was. Returns (plan, report)."""
    cfg, planner = ex.cfg, ex.planner
    if cfg.in_hand_check_s <= 0.0:
        return plan, {"checked": False}
    epoch, t0 = _epoch(ex, 0), ex.now()
    ex.set_state(IN_HAND, detail="the held object, seen at the pre-place")
    try:
        seen = ex.wait_estimate(1, min_epoch=epoch + 1, newer_than_s=t0, timeout_s=cfg.in_hand_check_s)
    except ExecutionError as e:
        if e.failure_class != "timeout":
            raise
        seen = None
    ex.set_state(PLACING, detail="descending")
    if seen is None:
        log.info(
            "the held object not seen at the pre-place in %.1f s: set down as grasped", cfg.in_hand_check_s
        )
        return plan, {"checked": True, "seen": False}
    q = ex.q_now()
    off = planner.in_hand_offset(c.grasp, q, seen)
    report = {"checked": True, "seen": True, "observations": seen.observations_fused, **off.report()}
    if off.verdict != "slipped":
        log.info("held object seen %.1f mm / %.1f deg from the grasp: %s", 1e3 * off.offset_m,
                 math.degrees(off.angle_rad), off.verdict)  # fmt: skip
        return plan, {**report, "applied": "none"}
    T_bo_seen_there = plan.T_bg_place @ inv(off.T_og_seen)  # where the object would land as planned
    shift = plan.T_bo_place[:3, 3] - T_bo_seen_there[:3, 3]
    candidates = (
        ("pose", plan.T_bo_place @ off.T_og_seen),  # the object at the place pose, as it rested
        ("position", make_T(plan.T_bg_place[:3, :3], plan.T_bg_place[:3, 3] + shift)),
    )
    planner.hold(c.grasp, off.T_og_seen)
    for applied, T_bg in candidates:
        rest = planner.plan_descent_rest(dataclasses.replace(plan, T_bg_place=T_bg), q, held_width_m)
        if rest.ok:
            log.info(
                "held object slipped %.1f mm / %.1f deg in the hand: the descent corrected (%s)",
                1e3 * off.offset_m, math.degrees(off.angle_rad), applied,
            )  # fmt: skip
            return rest, {**report, "applied": applied}
    log.warning("held object slipped %.1f mm in the hand, but no corrected descent has a path: "
                "set down as grasped", 1e3 * off.offset_m)  # fmt: skip
    return plan, {**report, "applied": "none (no path)"}


def _resume_after(ex: PickContext, e: ExecutionError, resumed: list[str], state: str) -> None:
    """After ``e`` on the way to or back from the place: re-raise it unless it is transient (the
    arm halted or a command found stale; PLACE_TRANSIENT_FAILURES) and resumes are left; else wait
    for fresh joint states and publish ``state`` again (a halt published "halted": while carrying
    the estimators must not fuse the object)."""
    if e.failure_class not in PLACE_TRANSIENT_FAILURES or len(resumed) >= PLACE_RESUMES:
        raise e
    log.warning("place interrupted (%s: %s); resuming from here", e.failure_class, e.reason)
    resumed.append(e.failure_class)
    ex.wait_fresh_joint_states("fresh joint states before resuming the place")
    ex.set_state(state, detail=f"resumed after {e.failure_class}: {e.reason}")


def _move_resuming(ex: PickContext, waypoints, vel_fraction: float, state: str, resumed: list[str]) -> None:
    """``ex.move`` through ``waypoints``; after a transient failure (:func:`_resume_after`) on
    from where the arm stopped, through the waypoints after the one nearest it."""
    W = np.asarray(waypoints, dtype=float)
    while True:
        try:
            return ex.move(W, vel_fraction)
        except ExecutionError as e:
            _resume_after(ex, e, resumed, state)
            k = int(np.argmin(np.linalg.norm(W - ex.q_now(), axis=1)))
            W = W[min(k + 1, len(W) - 1) :]


def lost_reason(g: GripperState | None, held_width_m: float, band_m: float) -> str:
    """Why the fingers no longer hold the object ("" while they do): the opening fell below
    the held width by more than ``band_m``, or the contact is gone. "" also without a
    gripper state (nothing to judge by; the place check still runs)."""
    if g is None or (g.width_m >= held_width_m - band_m and g.contact):
        return ""
    return (
        f"width {1e3 * g.width_m:.1f} mm (held at {1e3 * held_width_m:.1f} mm), "
        f"contact {g.contact}, {g.force_n:.1f} N"
    )


def check_held(ex: PickContext, held_width_m: float, where: str) -> None:
    """Raise ``dropped`` if the fingers lost the object during ``where``. The object is then
    no longer in the hand, so the attempt may be retried (``ex.picked`` is cleared)."""
    why = lost_reason(ex.gripper(), held_width_m, ex.cfg.success_width_band_m)
    if why:
        ex.picked = False
        raise ExecutionError("dropped", f"the object left the fingers during {where}: {why}")
