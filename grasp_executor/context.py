"""What one pick run holds and the safe steps it is made of, over the ports.

:class:`PickContext` keeps the published status (and the sim time spent in each state), the
run's memory across attempts (the object is held, the last chosen grasp, the observations to
wait for after "too_uncertain", the new views) and offers the steps a pick is made of: move
along joint waypoints, grip, wait for an estimate, halt. Every wait is in sim time through
:meth:`grasp_executor.ports.Robot.wait`; every command is watched by the rules of
:mod:`grasp_executor.safety` and halted (robot stopped, state "halted" published with the
class and the reason) when one of them fails.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import TypeVar

import numpy as np

from grasp_executor import safety
from grasp_executor.config import ExecutorConfig
from grasp_executor.errors import ExecutionError
from grasp_executor.motion import time_parameterize
from grasp_executor.ports import Command, Planner, Robot
from messages.types import CommandStatus, ExecutorStatus, GripperState, ObjectEstimate

__all__ = ["ARRIVED_TIMEOUT_S", "ESTIMATE_TIMEOUT_S", "GRIPPER_PLANNED_S", "PickContext"]

log = logging.getLogger("grasp_executor.node")

ESTIMATE_TIMEOUT_S = 30.0  # sim s to wait for a confident estimate
GRIPPER_PLANNED_S = 3.0  # sim s a gripper command is planned to take
ARRIVED_TIMEOUT_S = 1.0  # sim s for a joint state stamped after a finished trajectory
# A command the driver refused as stale ("stale: stamped ... ago": it arrived after
# max_command_age_s, nothing was done) is sent again this many times: on 2 cores at real-time
# factor 2 a gripper command arrived 0.64 s late once in 56 trials (assets, the release at the
# place: the pick was lost).
STALE_RESENDS = 2


def _stale_rejection(e: ExecutionError) -> bool:
    return e.failure_class.endswith("_rejected") and e.reason.startswith("stale:")


START_RETRIES = 2  # a trajectory whose start the driver rejected is sent again this often
REST_TOL_RAD = 0.002  # the arm is at rest: no joint moved more than this ...
REST_DT_S = 0.05  # ... between two readings this far apart (sim s)
REST_TIMEOUT_S = 1.0  # sim s to wait for rest before sending anyway
_STATUS_FIELDS = ("attempt", "object_id", "grasp_id", "T_bg", "last_error", "detail")

T = TypeVar("T")


class PickContext:
    """One executor run for ``cfg.object_id`` over ``robot`` and ``planner``."""

    def __init__(self, cfg: ExecutorConfig, robot: Robot, planner: Planner) -> None:
        self.cfg, self.robot, self.planner, self.object_id = cfg, robot, planner, cfg.object_id
        self.status = ExecutorStatus(0.0, "starting")
        self.stage_s: dict[str, float] = {}
        self._stage: tuple[str, float] | None = None  # (state, sim time it began)
        self.picked = False  # a grasp was verified (the object is held or being placed)
        self.need_fused = 0  # after "too_uncertain": wait for a better estimate (more observations)
        self.last_grasp = None  # the grasp chosen by the last selection (for the next view)
        self.views: list[dict] = []  # what each new view after a failure did
        self.halted_in = ""  # the state the last halt stopped (e.g. "approach")
        self.last_failure = ""  # the failure class of the last failed attempt
        self._scene_summary = ""  # the planning scene's last summary (logged when it changes)

    # ------------------------------------------------------------ inputs
    def now(self) -> float:
        return self.robot.now()

    def q_now(self) -> np.ndarray:
        """The arm's joints (7,) rad now; ExecutionError "no_joint_state" before the first."""
        js = self.robot.joints()
        if js is None:
            raise ExecutionError("no_joint_state", "no joint state received")
        return js.q_rad

    def gripper(self) -> GripperState | None:
        return self.robot.gripper()

    def estimate(self) -> ObjectEstimate | None:
        return self.robot.estimate()

    def update_scene(self, T_bo_target: np.ndarray | None) -> None:
        """Give the planning scene the estimator's newest view of the rest of the table (the
        other objects, the unknown obstacles) before planning; the target at ``T_bo_target``
        (None while it is held)."""
        g = self.gripper()
        w_max = self.cfg.hardware.hand.max_width_m
        width = self.cfg.gripper_open_width_m if g is None else min(max(g.width_m, 0.0), w_max)
        summary = self.planner.update_scene(self.robot.scene(), T_bo_target, self.q_now(), width)
        if summary != self._scene_summary:
            log.info("planning scene: %s", summary)
            self._scene_summary = summary

    # ------------------------------------------------------------ status
    def close_stage(self) -> None:
        """Add the sim time since the current state began to its total in ``stage_s``."""
        if self._stage is not None:
            name, t0 = self._stage
            self.stage_s[name] = self.stage_s.get(name, 0.0) + (self.now() - t0)
            self._stage = None

    def set_state(self, state: str, **kw) -> None:
        """Publish ``state``; the other status fields keep their values unless given in ``kw``."""
        t = self.now()
        self.close_stage()
        self._stage = (state, t)
        fields = {k: getattr(self.status, k) for k in _STATUS_FIELDS}
        fields.update(kw)
        self.status = ExecutorStatus(stamp_s=t, state=state, **fields)
        self.robot.publish(self.status)
        log.info(
            "state %s (attempt %d)%s",
            state,
            self.status.attempt,
            f": {self.status.detail}" if kw.get("detail") else "",
        )

    def halt(self, failure_class: str, reason: str) -> None:
        """Stop and hold the robot, publish the abort (state "halted", last_error = the class,
        detail = the reason) and raise ExecutionError: the attempt fails and may be retried."""
        self.robot.halt(failure_class)
        self.halted_in = self._stage[0] if self._stage is not None else self.status.state
        log.warning("abort (%s): %s", failure_class, reason)
        self.set_state("halted", last_error=failure_class, detail=reason)
        raise ExecutionError(failure_class, reason)

    # ------------------------------------------------------------ waits
    def wait_until(self, ready: Callable[[], T | None], timeout_sim_s: float, what: str) -> T:
        """``ready()``'s first true value; ExecutionError "timeout" after ``timeout_sim_s`` sim s."""
        r = self.robot.wait(ready, timeout_sim_s)
        if not r:
            raise ExecutionError("timeout", f"{what}: nothing within {timeout_sim_s:.1f} s")
        return r

    def wait_estimate(
        self,
        min_fused: int,
        min_epoch: int = 0,
        newer_than_s: float = -1.0,
        timeout_s: float = ESTIMATE_TIMEOUT_S,
        max_age_s: float = math.inf,
    ) -> ObjectEstimate:
        """The first estimate (newest first) with a covariance, of epoch >= ``min_epoch``, at least
        ``min_fused`` observations, stamped after ``newer_than_s`` and at most ``max_age_s`` (sim s)
        old; ExecutionError "timeout" after ``timeout_s`` sim s."""

        def ok() -> ObjectEstimate | None:
            e = self.robot.estimate()
            if (
                e is not None
                and e.cov_bo is not None
                and e.epoch >= min_epoch
                and e.observations_fused >= min_fused
                and e.stamp_s > newer_than_s
                and self.now() - e.stamp_s <= max_age_s
            ):
                return e
            return None

        return self.wait_until(ok, timeout_s, f"estimate of {self.object_id} (>= {min_fused} fused)")

    def check_estimate_fresh(self, e: ObjectEstimate, what: str) -> None:
        """Halt "stale_estimate" when the estimate a step relies on is older than ``estimate_deadline_s``."""
        why = safety.estimate_too_old(e, self.now(), self.cfg.estimate_deadline_s, what)
        if why:
            self.halt("stale_estimate", why)

    def wait_fresh_estimate(self, e: ObjectEstimate, what: str) -> ObjectEstimate:
        """``e`` if it is within ``estimate_deadline_s``, else the first newer estimate of the same
        epoch and at least as many fused observations that is, within ``estimate_fresh_wait_s``;
        halts "stale_estimate" (check_estimate_fresh) when none arrives. For a robot at rest."""
        cfg = self.cfg
        if self.now() - e.stamp_s <= cfg.estimate_deadline_s:
            return e
        try:
            return self.wait_estimate(
                e.observations_fused,
                min_epoch=e.epoch,
                timeout_s=cfg.estimate_fresh_wait_s,
                max_age_s=cfg.estimate_deadline_s,
            )
        except ExecutionError as err:
            if err.failure_class != "timeout":
                raise
        latest = self.robot.estimate()
        latest = latest if latest is not None else e
        self.check_estimate_fresh(latest, what)  # halts
        return latest

    def wait_fresh_joint_states(self, what: str, timeout_s: float = ESTIMATE_TIMEOUT_S) -> None:
        """Wait (sim s) until the newest joint state is within ``joint_state_deadline_s``: after a
        halt for stale ones, before moving again."""

        def fresh() -> bool:  # the test the moving arm halts on (check_joint_state_fresh), passed
            return not safety.joint_state_too_old(
                self.robot.joints(), self.now(), self.cfg.joint_state_deadline_s, what
            )

        self.wait_until(fresh, timeout_s, what)

    def check_joint_state_fresh(self, what: str) -> None:
        """Halt "stale_joint_state" when the joint states are too old to move on (sim or wall time)."""
        why = safety.joint_state_too_old(
            self.robot.joints(), self.now(), self.cfg.joint_state_deadline_s, what
        )
        if why:
            self.halt("stale_joint_state", why)

    # ------------------------------------------------------------ commands
    def await_command(self, cmd: Command, planned_s: float) -> CommandStatus:
        """Wait for the robot to finish ``cmd``; a trajectory is watched: stale joint states halt
        it, and one still running at overrun_factor x its planned time + overrun_slack_s is halted
        ("overrun"). A command rejected or aborted fails the attempt ("<kind>_<state>")."""
        t_start = self.now()
        limit = safety.command_limit_s(cmd.kind, planned_s, self.cfg)
        what = f"{cmd.kind} #{cmd.seq}"

        def done() -> CommandStatus | None:
            s = self.robot.outcome(cmd)
            if s is not None:
                return s
            if cmd.kind == "trajectory":
                self.check_joint_state_fresh(what)
            return None

        try:
            s = self.wait_until(done, limit, what)
        except ExecutionError as e:
            if cmd.kind != "trajectory" or e.failure_class != "timeout":
                raise
            self.halt("overrun", safety.overrun_reason(cmd.seq, self.now() - t_start, planned_s, limit))
        if s.state != "succeeded":
            raise ExecutionError(f"{cmd.kind}_{s.state}", s.reason)
        return s

    def move(self, waypoints: np.ndarray, vel_fraction: float) -> None:
        """Move through joint ``waypoints`` (N, 7) rad from where the arm is, at ``vel_fraction``
        of the joint velocity limits (time-optimal trapezoids), and wait until it arrived.

        The driver rejects a trajectory whose first point is off its current state (the arm was
        still moving when the state was read: settling after the last command, sagging under a
        load): then wait until the arm is at rest (:meth:`wait_at_rest`) and send it again from
        there, at most ``START_RETRIES`` times."""
        for k in range(START_RETRIES + 1):
            try:
                return self._move_once(waypoints, vel_fraction)
            except ExecutionError as e:
                if _stale_rejection(e) and k < START_RETRIES:  # arrived late, never started
                    log.warning("trajectory refused as stale (%s): sent again", e.reason)
                    continue
                if e.failure_class != "trajectory_rejected" or "from the current state" not in e.reason:
                    raise
                if k == START_RETRIES:
                    raise
                log.warning(
                    "trajectory start rejected (%s): waiting for the arm to rest, then again", e.reason
                )
                self.wait_at_rest()

    def _move_once(self, waypoints: np.ndarray, vel_fraction: float) -> None:
        cfg = self.cfg
        q0 = self.planner.onto_limits(self.q_now())  # held at a limit it may read a hair past it
        W = np.vstack([q0, np.asarray(waypoints, dtype=float)])
        keep = np.r_[True, np.linalg.norm(np.diff(W, axis=0), axis=1) > 1e-9]  # planned paths start at q0
        W = W[keep]
        P, t = time_parameterize(
            W, cfg.vmax_rad_s(vel_fraction), cfg.amax_rad_s2(), rate_hz=cfg.advanced.trajectory_rate_hz
        )
        if len(P) < 2:
            return
        cmd = self.robot.send_trajectory(P, t)
        done = self.await_command(cmd, float(t[-1]))
        # the status can overtake the joint states: the next step reads where the arm is, so wait
        # for a state of the arm at rest (stamped at or after the end); measured: the approach
        # began from a state 42 mm short of the pre-grasp (held-out b, cross_prism, on 2 cores)

        def arrived() -> bool:
            js = self.robot.joints()
            return js is not None and js.stamp_s >= done.stamp_s

        self.wait_until(arrived, ARRIVED_TIMEOUT_S, f"a joint state after trajectory #{cmd.seq} finished")

    def wait_at_rest(self, tol_rad: float = REST_TOL_RAD, timeout_s: float = REST_TIMEOUT_S) -> None:
        """Until two joint readings ``REST_DT_S`` (sim s) apart differ by at most ``tol_rad`` in
        every joint, or ``timeout_s`` (sim s) passed (then go on: the driver judges)."""
        prev = [self.q_now(), self.now()]

        def still() -> bool:
            q, t = self.q_now(), self.now()
            if t - prev[1] < REST_DT_S:
                return False
            ok = float(np.max(np.abs(q - prev[0]))) <= tol_rad
            prev[:] = [q, t]
            return ok

        try:
            self.wait_until(still, timeout_s, "the arm at rest")
        except ExecutionError as e:
            if e.failure_class != "timeout":
                raise

    def grip(self, width_m: float, force_n: float) -> CommandStatus:
        """Command the fingers to ``width_m`` (m) with at most ``force_n`` (N) and wait for it; a
        command the driver refused as stale (it arrived late: nothing was done) is sent again,
        at most ``STALE_RESENDS`` times."""
        for _ in range(STALE_RESENDS):
            try:
                return self.await_command(self.robot.send_gripper(width_m, force_n), GRIPPER_PLANNED_S)
            except ExecutionError as e:
                if not _stale_rejection(e):
                    raise
                log.warning("gripper command refused as stale (%s): sent again", e.reason)
        return self.await_command(self.robot.send_gripper(width_m, force_n), GRIPPER_PLANNED_S)
