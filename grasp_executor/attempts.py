"""The executor's run: attempts, retries, recovery and the new wrist view, over the ports.

:func:`run_picks` waits for the robot, then runs up to ``max_attempts`` pick attempts
(:func:`grasp_executor.pick.attempt`). After a failed attempt: state "attempt_failed" (the class
and reason); a failure with the object in the hand (``picked``, e.g. ``misplaced``) is final;
after a grasp failed when executed (blocked, missed, slipped, dropped) the planner leaves it and
its neighbours out of the next selections; after "too_uncertain" the next selection waits for
TOO_UNCERTAIN_MORE_OBSERVATIONS more fused observations; before the next attempt
:func:`release` opens the hand where it is and, when the attempt failed with the hand at the
object (approach, closing, lift), backs it out along the approach line; then :func:`look_again`
moves the wrist camera (if there is one) to the view that most reduces the covariance along the
chosen grasp's critical axes and waits for the estimate to absorb it, and :func:`recover` returns
home.
The run ends "succeeded" (detail: the attempt's JSON report) or "failed" (the last class).
"""

from __future__ import annotations

import json
import logging

import numpy as np

from grasp_executor import pick
from grasp_executor.config import ExecutorConfig
from grasp_executor.context import PickContext
from grasp_executor.errors import ExecutionError
from grasp_executor.ports import Planner, Robot
from grasp_executor.uncertainty import grasp_frame_covariance

__all__ = [
    "GRASP_FAILURES",
    "PICKED_AGAIN",
    "TOO_UNCERTAIN_MORE_OBSERVATIONS",
    "look_again",
    "pick_object",
    "recover",
    "release",
    "run_picks",
    "start",
]

log = logging.getLogger("grasp_executor.node")

#: failures of a grasp that was executed: the next attempt chooses another (Planner.grasp_failed)
GRASP_FAILURES = ("blocked", "missed", "slipped", "dropped")
# Failures after the pick that leave the object on the table, released: the next attempt picks it
# again from where it lies (the task is the object at the place pose, not one pass at it).
# Measured on held-out sets b and c (e18fbe8): 7 of 93 trials ended "misplaced", 4 by 20.8-45 mm
# and 3 by 278-385 mm; in a rerun of one (rnd_700, 21.9 mm) the bench's evaluation put the estimate
# after the place within 1.1 mm of the object: it lay there (where it moved, in the fingers or set
# down, is not traced).
PICKED_AGAIN = ("misplaced",)
# A move into the grasp that the arm could not finish in time: the hand stopped against the object
# or the table on the way in, so that grasp is not chosen again either. Measured (assets mug at
# 5b0bf8b): one grasp chosen in all three attempts, each approach halted "overrun" (a 0.10 s step
# still running at 0.66 s).
BLOCKED_APPROACH = ("overrun",)
BLOCKED_APPROACH_STATES = ("approach", "closing")
# States whose failure leaves the hand at the object (in the approach, closed on it or on the
# first part of the lift): the open hand backs out along the approach line before anything else
# moves the arm. The way home from there is a joint-space move that swept the open fingers
# through the object (held-out set d at 01e3281, rnd_125: blocked at 63 mm, then knocked away).
AT_OBJECT_STATES = ("approach", "closing", pick.LIFTING)
TOO_UNCERTAIN_MORE_OBSERVATIONS = 5  # a refused estimate: re-select after this many more fused
VIEW_SETTLE_OBSERVATIONS = 3  # wrist-camera observations to wait for at a new view
VIEW_SETTLE_TIMEOUT_S = 10.0  # sim s for them (the first at a new view may need a global registration)


def run_picks(cfg: ExecutorConfig, robot: Robot, planner: Planner) -> int:
    """The whole run; 0 after a verified pick (and place), 1 when it failed or was stopped."""
    ex = PickContext(cfg, robot, planner)
    if not start(ex):
        return 1
    outcome, info = pick_object(ex)
    if outcome == "stopped":
        return 1
    if outcome == "succeeded":
        ex.set_state("succeeded", last_error="", detail=json.dumps(info))
        return 0
    ex.set_state(
        "failed", last_error=info["class"], detail=f"{info['attempts']} attempt(s): {info['reason']}"
    )
    return 1


def start(ex: PickContext) -> bool:
    """State "starting" until the robot is there; False (state "failed" when it never came)
    when it did not come or the process is stopping."""
    ex.set_state("starting", detail="waiting for clock and joint states")
    try:
        if not ex.robot.wait_for_robot():
            ex.set_state("failed", last_error="no_robot", detail="no clock/joint states")
            return False
    except ExecutionError as e:  # stopped while waiting
        log.info("not started: %s", e)
        return False
    return True


def pick_object(ex: PickContext) -> tuple[str, dict]:
    """Up to ``max_attempts`` attempts at ``ex``'s object, with the recovery between them:
    ("succeeded", the attempt's report with ``stage_sim_s``, ``sim_time_to_success_s`` and the new
    ``views``), ("failed", {"class", "reason", "attempts"}) or ("stopped", {})."""
    cfg, planner = ex.cfg, ex.planner
    t0 = ex.now()
    last = ("", "")
    for k in range(1, cfg.max_attempts + 1):
        try:
            info = pick.attempt(ex, k)
        except ExecutionError as e:
            if e.failure_class == "stopped":
                return "stopped", {}
            last = (e.failure_class, e.reason)
            ex.last_failure = e.failure_class
            failed_in = ex.halted_in if ex.status.state == "halted" else ex.status.state
            log.warning("attempt %d failed in %s: %s", k, failed_in, e)
            ex.set_state("attempt_failed", last_error=e.failure_class, detail=e.reason)
            if ex.picked:
                if e.failure_class not in PICKED_AGAIN:  # failed with it in the hand: nothing to retry
                    break
                ex.picked = False  # set down off the place position: picked again from where it lies
            blocked_in = e.failure_class in BLOCKED_APPROACH and ex.halted_in in BLOCKED_APPROACH_STATES
            if (e.failure_class in GRASP_FAILURES or blocked_in) and ex.last_grasp is not None:
                planner.grasp_failed(ex.last_grasp, e.failure_class)  # not that grasp again
            est = ex.estimate()
            if e.failure_class == "too_uncertain" and est is not None:
                ex.need_fused = est.observations_fused + TOO_UNCERTAIN_MORE_OBSERVATIONS
            release(ex, failed_in)
            if k < cfg.max_attempts:
                try:
                    ex.views.append(look_again(ex))
                except ExecutionError as ve:
                    log.warning("new view failed: %s", ve)
            recover(ex)
            continue
        ex.close_stage()
        info["stage_sim_s"] = {s: round(v, 3) for s, v in ex.stage_s.items()}
        info["sim_time_to_success_s"] = round(ex.now() - t0, 2)
        if ex.views:
            info["views"] = ex.views
        return "succeeded", info
    return "failed", {"class": last[0], "reason": last[1], "attempts": k}


def release(ex: PickContext, failed_in: str) -> None:
    """After a failed attempt, first: open the hand where it is (only with fresh joint states:
    after a halt for stale ones, wait for them first) and, if the attempt failed in one of
    AT_OBJECT_STATES, back it out straight along the approach line (``Planner.retreat_path``;
    straight up if that line is blocked), so that no later move sweeps the fingers through the
    object."""
    cfg = ex.cfg
    try:
        ex.wait_fresh_joint_states("fresh joint states before recovering")
        ex.grip(cfg.gripper_open_width_m, cfg.grasp_force_n)
        if failed_in not in AT_OBJECT_STATES:
            return
        q, w = ex.q_now(), cfg.gripper_open_width_m
        path = ex.planner.retreat_path(q, w)
        if path is None:
            log.warning("no straight retreat along the approach: backing out straight up")
            path = ex.planner.lift_path(q, w)
        if path is None:
            log.warning("no straight way out of the grasp: going home from here")
            return
        ex.move(path, cfg.cartesian_velocity_fraction)
    except ExecutionError as e:
        log.warning("release failed: %s", e)


def recover(ex: PickContext) -> None:
    """After a failed attempt (and :func:`release`): return home (only with fresh joint states)."""
    cfg = ex.cfg
    try:
        ex.wait_fresh_joint_states("fresh joint states before going home")
        ex.move(np.asarray(cfg.home_q_rad)[None, :], cfg.velocity_fraction)
    except ExecutionError as e:
        log.warning("recovery move failed: %s", e)
    # the object may have been disturbed: the back end opens a new epoch on "lifting";
    # here we just let it re-observe before the next attempt.


def look_again(ex: PickContext) -> dict:
    """Move the wrist camera to the next-best view for the last chosen grasp (or the best one by
    quality) and wait for ``VIEW_SETTLE_OBSERVATIONS`` more fused observations; {} without a
    wrist camera (``executor.wrist_camera_id`` empty) or estimate."""
    cfg, est = ex.cfg, ex.estimate()
    if not cfg.wrist_camera_id or est is None or est.cov_bo is None:
        return {}
    grasp = ex.last_grasp or ex.planner.best_by_quality()
    ex.set_state("new_view", detail=f"planning a wrist view for grasp {grasp.grasp_id}")
    ex.update_scene(est.T_bo)
    view = ex.planner.view_path(est, grasp, ex.q_now())
    if view is None:
        return {"view": "none reachable"}
    ex.move(view.waypoints_q, cfg.velocity_fraction)
    t_arrived = ex.now()

    def absorbed():
        """VIEW_SETTLE_OBSERVATIONS wrist observations since arriving, and an estimate at least as
        new as the last of them (other cameras' observations do not count: they saw nothing new)."""
        seen = ex.robot.wrist_observations_since(t_arrived)
        e = ex.estimate()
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
