"""Grasp-executor node: estimate in, pick out.

A sequential state machine on the node's main thread: wait for a confident
estimate -> select a grasp in the executor's own planning scene -> open ->
move to pre-grasp -> approach -> close -> lift -> check success from the gripper
width and the object rising in the next estimate -> retry on failure. Every
state change is published on ``executor/status`` (and re-sent at 2 Hz). Waits are
on sim time from ``clock``; it never reads the simulator's object poses.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import math
import threading
import time

import numpy as np

from grasp_executor import pick
from grasp_executor.config import ExecutorConfig
from grasp_executor.errors import ExecutionError
from messages.objects import load_object_model
from messages.robot import PANDA_ARM_JOINTS, arm_and_gripper
from messages.types import (
    CommandStatus,
    ExecutorStatus,
    GripperCommand,
    GripperState,
    JointState,
    JointTrajectory,
    ObjectEstimate,
    PoseObservation,
    RobotStop,
)
from runtime.node import Node

__all__ = ["run", "ExecutionError"]  # ExecutionError: grasp_executor.errors

log = logging.getLogger(__name__)

STARTUP_TIMEOUT_WALL_S = 60.0  # for the first clock / joint state
ESTIMATE_TIMEOUT_S = 30.0  # sim s to wait for a confident estimate
JOINT_STATE_WALL_DEADLINE_S = 1.0  # wall s without any joint state while moving: halt
COMMAND_SLACK_S = 3.0  # sim s beyond a command's planned duration before it counts as lost
TOO_UNCERTAIN_MORE_OBSERVATIONS = 5  # a refused estimate: re-select after this many more fused


class _Executor:
    def __init__(self, cfg: ExecutorConfig, node: Node):
        from grasp_executor.grasp_db import StaleDatabaseError, load_database
        from grasp_executor.planning_scene import PlanningScene  # pybullet, late

        self.cfg, self.node, self.object_id = cfg, node, cfg.object_id
        self.model = load_object_model(cfg.object_id)
        try:
            self.db = load_database(cfg.object_id, cfg)
        except StaleDatabaseError as e:  # e.g. another gripper config: generate it here (seconds)
            log.warning("%s; generating the grasp database in memory", e)
            self.db = load_database(cfg.object_id, cfg, on_stale="regenerate")
        self.grasps = list(self.db.grasps)
        self.margins = {g.grasp_id: self.db.margins_of(i) for i, g in enumerate(self.grasps)}
        self.last_grasp = None  # the grasp chosen by the last selection (for the next view)
        self.scene = PlanningScene(cfg)
        self.pub_traj = node.publisher("robot/joint_trajectory", JointTrajectory)
        self.pub_grip = node.publisher("robot/gripper/command", GripperCommand)
        self.pub_stop = node.publisher("robot/stop", RobotStop)
        self.pub_status = node.publisher("executor/status", ExecutorStatus)
        self._cv = threading.Condition()
        self.estimate: ObjectEstimate | None = None
        self.n_estimates = 0
        self.joints: JointState | None = None
        self._joints_wall = -float("inf")  # time.monotonic() of the newest joint state
        self.gripper: GripperState | None = None
        self.cmd: dict[tuple[str, int], list[CommandStatus]] = {}
        self.status = ExecutorStatus(0.0, "starting")
        self.stage_s: dict[str, float] = {}
        self._stage: tuple[str, float] | None = None  # (state, sim time it began)
        self.picked = False  # a grasp was verified (the object is held or being placed)
        self.need_fused = 0  # after "too_uncertain": wait for a better estimate (more observations)
        self.views: list[dict] = []  # what each new view after a failure did
        # stamps (sim s) of the wrist camera's observations of the object (the new view's data)
        self.wrist_obs_s: collections.deque[float] = collections.deque(maxlen=256)

    # ------------------------------------------------------------ inputs
    def on_estimate(self, e: ObjectEstimate) -> None:
        if e.object_id != self.object_id:
            return
        with self._cv:
            self.estimate = e
            self.n_estimates += 1
            self._cv.notify_all()

    def on_observation(self, o: PoseObservation) -> None:
        """Front-end output: the executor only notes when the wrist camera saw its object."""
        if o.camera_id == self.cfg.wrist_camera_id and o.object_id == self.object_id:
            with self._cv:
                self.wrist_obs_s.append(o.stamp_s)
                self._cv.notify_all()

    def on_joints(self, js: JointState) -> None:
        self.joints = js
        self._joints_wall = time.monotonic()

    def on_gripper(self, g: GripperState) -> None:
        self.gripper = g

    def on_command_status(self, s: CommandStatus) -> None:
        with self._cv:
            self.cmd.setdefault((s.command, s.command_seq), []).append(s)
            self._cv.notify_all()

    # ------------------------------------------------------------ helpers
    def now(self) -> float:
        return self.node.clock.now() or 0.0

    def q_now(self) -> np.ndarray:
        js = self.joints
        if js is None:
            raise ExecutionError("no_joint_state", "no joint state received")
        return arm_and_gripper(js)[0]

    def _close_stage(self) -> None:
        if self._stage is not None:
            name, t0 = self._stage
            self.stage_s[name] = self.stage_s.get(name, 0.0) + (self.now() - t0)
            self._stage = None

    def set_state(self, state: str, **kw) -> None:
        t = self.now()
        self._close_stage()
        self._stage = (state, t)
        fields = {
            k: getattr(self.status, k)
            for k in ("attempt", "object_id", "grasp_id", "T_bg", "last_error", "detail")
        }
        fields.update(kw)
        self.status = ExecutorStatus(stamp_s=t, state=state, **fields)
        self.pub_status.put(self.status)
        log.info(
            "state %s (attempt %d)%s",
            state,
            self.status.attempt,
            f": {self.status.detail}" if kw.get("detail") else "",
        )

    def heartbeat(self) -> None:
        while not self.node.stop.wait(0.5):
            st = self.status
            self.pub_status.put(dataclasses.replace(st, stamp_s=self.now()))

    def wait_until(self, pred, timeout_sim_s: float, what: str):
        """Wait until pred() returns a true value (returned) or timeout in sim time."""
        t_end = self.now() + timeout_sim_s
        with self._cv:
            while not self.node.stop.is_set():
                r = pred()
                if r:
                    return r
                if self.now() > t_end:
                    raise ExecutionError("timeout", f"{what}: nothing within {timeout_sim_s:.1f} s")
                self._cv.wait(0.05)
        raise ExecutionError("stopped", "node stopping")

    def _command(self, kind: str, seq: int, duration_s: float) -> CommandStatus:
        """Wait for the robot to finish command ``seq``; a trajectory is watched: stale joint
        states halt it, and one still running at overrun_factor x its planned time +
        overrun_slack_s is aborted (both published with the reason)."""
        key = (kind, seq)
        cfg = self.cfg
        t_start = self.now()

        def done():
            for s in self.cmd.get(key, []):
                if s.state in ("rejected", "succeeded", "aborted"):
                    return s
            if kind == "trajectory":
                self._check_joint_state_fresh(f"trajectory #{seq}")
            return None

        if kind != "trajectory":
            s = self.wait_until(done, duration_s + COMMAND_SLACK_S, f"{kind} #{seq}")
        else:
            limit = cfg.overrun_factor * duration_s + cfg.overrun_slack_s
            try:
                s = self.wait_until(done, limit, f"trajectory #{seq}")
            except ExecutionError as e:
                if e.failure_class != "timeout":
                    raise
                self.halt(
                    "overrun",
                    f"trajectory #{seq} still running {self.now() - t_start:.2f} s after it started: "
                    f"planned {duration_s:.2f} s, limit {limit:.2f} s",
                )
        if s.state != "succeeded":
            raise ExecutionError(f"{kind}_{s.state}", s.reason)
        return s

    def _check_joint_state_fresh(self, what: str) -> None:
        """Halt if the newest joint state is older than the deadline in sim time, or if none
        arrived for JOINT_STATE_WALL_DEADLINE_S of wall time (a stalled robot stops the clock
        too, so sim time alone would never see it)."""
        js, lim = self.joints, self.cfg.joint_state_deadline_s
        age = self.now() - js.stamp_s if js is not None else float("inf")
        wall_age = time.monotonic() - self._joints_wall
        if age > lim or wall_age > max(lim, JOINT_STATE_WALL_DEADLINE_S):
            self.halt(
                "stale_joint_state",
                f"{what}: newest joint state is {age:.3f} s (sim) / {wall_age:.2f} s (wall) old, "
                f"deadline {lim} s",
            )

    def check_estimate_fresh(self, e: ObjectEstimate, what: str) -> None:
        """Halt when the estimate a step relies on is older than ``estimate_deadline_s``."""
        age = self.now() - e.stamp_s
        if age > self.cfg.estimate_deadline_s:
            self.halt(
                "stale_estimate",
                f"{what}: estimate of {e.object_id} is {age:.2f} s old > {self.cfg.estimate_deadline_s} s",
            )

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
        latest = self.estimate if self.estimate is not None else e
        self.check_estimate_fresh(latest, what)  # halts
        return latest

    def halt(self, failure_class: str, reason: str) -> None:
        """Stop and hold the robot, publish the abort (state "halted", last_error = the class,
        detail = the reason) and raise ExecutionError: the attempt fails and may be retried."""
        self.pub_stop.put(RobotStop(self.now()))
        self.node.count(f"aborts/{failure_class}")
        log.warning("abort (%s): %s", failure_class, reason)
        self.set_state("halted", last_error=failure_class, detail=reason)
        raise ExecutionError(failure_class, reason)

    def move(self, waypoints: np.ndarray, vel_fraction: float) -> None:
        from grasp_executor.motion import time_parameterize

        q0 = self.q_now()
        W = np.vstack([q0, np.asarray(waypoints, dtype=float)])
        keep = np.r_[True, np.linalg.norm(np.diff(W, axis=0), axis=1) > 1e-9]  # planned paths start at q0
        W = W[keep]
        P, t = time_parameterize(
            W, self.cfg.vmax_rad_s(vel_fraction), self.cfg.amax_rad_s2(), rate_hz=self.cfg.trajectory_rate_hz
        )
        if len(P) < 2:
            return
        seq = self.pub_traj.put(JointTrajectory(self.now(), PANDA_ARM_JOINTS, P, t))
        self._command("trajectory", seq, float(t[-1]))

    def grip(self, width_m: float, force_n: float) -> CommandStatus:
        seq = self.pub_grip.put(GripperCommand(self.now(), width_m, force_n))
        return self._command("gripper", seq, 3.0)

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

        def ok():
            e = self.estimate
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

    def recover(self) -> None:
        """After a failed attempt: open, back off upward, return home (only with fresh joint
        states: after a halt for stale ones, wait for them first)."""
        try:
            self.wait_until(
                lambda: (
                    self.joints is not None
                    and self.now() - self.joints.stamp_s <= self.cfg.joint_state_deadline_s
                ),
                ESTIMATE_TIMEOUT_S,
                "fresh joint states before recovering",
            )
            self.grip(self.cfg.gripper_open_width_m, self.cfg.grasp_force_n)
            self.move(np.asarray(self.cfg.home_q_rad)[None, :], self.cfg.velocity_fraction)
        except ExecutionError as e:
            log.warning("recovery move failed: %s", e)
        # the object may have been disturbed: the back end opens a new epoch on "lifting";
        # here we just let it re-observe before the next attempt.

    def run(self) -> int:
        hb = threading.Thread(target=self.heartbeat, daemon=True)
        hb.start()
        self.set_state("starting", detail="waiting for clock and joint states")
        t_end = time.monotonic() + STARTUP_TIMEOUT_WALL_S
        while (self.node.clock.now() is None or self.joints is None) and not self.node.stop.is_set():
            if time.monotonic() > t_end:
                self.set_state("failed", last_error="no_robot", detail="no clock/joint states")
                return 1
            self.node.stop.wait(0.1)
        t0 = self.now()
        last = ("", "")
        for k in range(1, self.cfg.max_attempts + 1):
            try:
                info = pick.attempt(self, k)
            except ExecutionError as e:
                if e.failure_class == "stopped":
                    return 1
                last = (e.failure_class, e.reason)
                log.warning("attempt %d failed: %s", k, e)
                self.set_state("attempt_failed", last_error=e.failure_class, detail=e.reason)
                if self.picked:  # the place failed with the object in the hand: nothing to retry
                    break
                if e.failure_class == "too_uncertain" and self.estimate is not None:
                    self.need_fused = self.estimate.observations_fused + TOO_UNCERTAIN_MORE_OBSERVATIONS
                if k < self.cfg.max_attempts:
                    try:
                        self.views.append(pick.look_again(self))
                    except ExecutionError as ve:
                        log.warning("new view failed: %s", ve)
                self.recover()
                continue
            self._close_stage()
            info["stage_sim_s"] = {s: round(v, 3) for s, v in self.stage_s.items()}
            info["sim_time_to_success_s"] = round(self.now() - t0, 2)
            if self.views:
                info["views"] = self.views
            self.set_state("succeeded", last_error="", detail=json.dumps(info))
            return 0
        self.set_state("failed", last_error=last[0], detail=f"{k} attempt(s): {last[1]}")
        return 1


def run(cfg: ExecutorConfig, node: Node) -> int:
    log.info("executor config: %s", cfg)
    ex = _Executor(cfg, node)
    node.follow_clock()
    node.subscribe("estimator/estimates", ObjectEstimate, ex.on_estimate)
    if cfg.wrist_camera_id:
        node.subscribe("estimator/observations", PoseObservation, ex.on_observation)
    node.subscribe("robot/joint_states", JointState, ex.on_joints)
    node.subscribe("robot/gripper/state", GripperState, ex.on_gripper)
    node.subscribe("robot/command_status", CommandStatus, ex.on_command_status)
    rc = ex.run()
    node.stop.wait(1.0)  # let the final status reach subscribers
    return rc
