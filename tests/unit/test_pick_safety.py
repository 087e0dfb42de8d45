"""Every safety halt of the executor, through the real pick sequence on a scripted fake robot.

A halt stops the robot (``Robot.halt``), publishes state "halted" with the class and the reason,
and fails the attempt (which is retried when the budget allows). The end-to-end counterpart with
the real simulator is tests/integration/test_executor_safety.py.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from grasp_executor import safety
from grasp_executor.config import ExecutorConfig
from grasp_executor.ports import JointReading
from messages.types import ObjectEstimate
from tests.support.fake_robot import Script
from tests.support.pick_rig import BOX_T_BO, fast_cfg, run_pick


def _halted(run, failure: str) -> str:
    """The reason of the one halt of ``failure``, checked to be published as the state
    "halted" right before the attempt failed with the same class."""
    assert run.rc == 1, run.final
    assert run.robot.halts == [failure]
    i = run.states.index("halted")
    halted, failed = run.robot.statuses[i], run.robot.statuses[i + 1]
    assert halted.last_error == failure and failed.state == "attempt_failed"
    assert failed.last_error == failure and failed.detail == halted.detail
    assert run.final.state == "failed" and run.final.last_error == failure
    return halted.detail


def test_no_robot_at_start():
    run = run_pick(Script(T_bo=BOX_T_BO, robot_present=False))
    assert run.rc == 1
    assert run.states == ["starting", "failed"]
    assert run.final.last_error == "no_robot" and run.final.detail == "no clock/joint states"
    assert run.robot.trajectories == [] and run.robot.grips == []


def test_stale_joint_states_halt_a_moving_robot():
    """The joint states stop arriving during the transit (the robot moves on)."""
    run = run_pick(
        Script(T_bo=BOX_T_BO, trajectories={("pregrasp", 0): "stale_joints"}), fast_cfg(max_attempts=1)
    )
    reason = _halted(run, "stale_joint_state")
    assert reason.startswith("trajectory #") and "deadline 0.25 s" in reason
    age_s = float(reason.split("newest joint state is ")[1].split(" s (sim)")[0])
    assert 0.25 <= age_s <= 0.25 + 0.05  # caught at the first poll past the deadline (printed to 1 ms)
    assert run.states[run.states.index("pregrasp") + 1] == "halted"  # the transit never finished


def test_a_stalled_robot_is_halted_in_wall_time():
    """The robot stalls: no joint states and no clock, so only wall time passes."""
    run = run_pick(Script(T_bo=BOX_T_BO, trajectories={("pregrasp", 0): "stall"}), fast_cfg(max_attempts=1))
    reason = _halted(run, "stale_joint_state")
    wall_s = float(reason.split(" s (sim) / ")[1].split(" s (wall)")[0])
    assert wall_s >= safety.JOINT_STATE_WALL_DEADLINE_S and "0.000 s (sim)" in reason


def test_a_trajectory_past_its_planned_time_is_halted():
    run = run_pick(Script(T_bo=BOX_T_BO, trajectories={("pregrasp", 0): "overrun"}), fast_cfg(max_attempts=1))
    reason = _halted(run, "overrun")
    planned = float(reason.split("planned ")[1].split(" s")[0])
    limit = float(reason.split("limit ")[1].split(" s")[0])
    assert limit == pytest.approx(1.1 * planned + 0.5, abs=0.01)
    running = float(reason.split("still running ")[1].split(" s")[0])
    assert limit - 0.005 < running <= limit + 0.06  # past the limit (both printed to 0.01 s)


def test_stale_estimate_at_planning_waits_then_halts():
    """Every estimate is 4 s old when it arrives (deadline 3 s): the executor waits
    estimate_fresh_wait_s (5 s) for a fresh one, then halts before any motion."""
    run = run_pick(Script(T_bo=BOX_T_BO, estimate_lag_s=4.0), fast_cfg(max_attempts=2))
    assert run.robot.halts == ["stale_estimate", "stale_estimate"]  # each attempt
    assert "pregrasp" not in run.states and run.states.count("halted") == 2
    detail = next(s.detail for s in run.robot.statuses if s.state == "halted")
    assert detail.startswith("planning: estimate of box_a is 4.") and detail.endswith("s old > 3.0 s")
    # the first estimate stamped after t = -1 s with 3 fused arrives at ~3 s; then it waited
    # estimate_fresh_wait_s (5 s of sim time) for a fresh one
    t_wait, t_halt = (
        next(s.stamp_s for s in run.robot.statuses if s.state == st)
        for st in ("waiting_for_estimate", "halted")
    )
    assert t_halt - t_wait == pytest.approx(3.0 + 5.0, abs=0.3)


def test_estimates_that_stop_during_the_approach_stop_the_corrections_not_the_approach():
    """No estimate arrives once the approach began (the hand hides the object): each step
    reuses the last one, and the steps after it is older than estimate_deadline_s go on
    without corrections; the pick completes."""
    run = run_pick(Script(T_bo=BOX_T_BO, silent_states=("approach",)), fast_cfg(max_attempts=1))
    assert run.rc == 0, run.failures()
    assert run.robot.halts == [] and "closing" in run.states
    approach = json.loads(run.final.detail)["approach"]
    assert approach["closed_loop"] and 0 < approach["blind_steps"] < approach["approach_steps"]


def test_an_approach_that_would_start_on_a_stale_estimate_halts():
    """The estimates stop at the pre-grasp: when the approach begins, the newest is older than
    estimate_deadline_s; the arm at rest waits estimate_fresh_wait_s for a fresh one, and the
    closed loop does not start on the stale one."""
    cfg = fast_cfg(max_attempts=1, estimate_deadline_s=0.3)
    run = run_pick(Script(T_bo=BOX_T_BO, silent_states=("pregrasp", "approach")), cfg)
    reason = _halted(run, "stale_estimate")
    assert reason.startswith("approach: estimate of box_a is ") and reason.endswith("s old > 0.3 s")
    assert "closing" not in run.states


def test_an_approach_whose_estimate_went_stale_in_the_transit_waits_for_a_fresh_one():
    """The estimates pause during the transit to the pre-grasp (the arm hides the object) and
    resume at rest: the approach waits for a fresh one instead of halting, and the pick completes."""
    cfg = fast_cfg(max_attempts=1, estimate_deadline_s=0.3)
    run = run_pick(Script(T_bo=BOX_T_BO, silent_states=("pregrasp",)), cfg)
    assert run.rc == 0, run.failures()
    assert run.robot.halts == [] and "closing" in run.states


@pytest.mark.parametrize("outcome", ["rejected", "aborted"])
def test_a_trajectory_the_robot_refuses_fails_the_attempt(outcome):
    """Rejected or aborted by the driver: the attempt fails with that class (the robot already
    stopped: no halt), and the next attempt starts from a recovery."""
    run = run_pick(Script(T_bo=BOX_T_BO, trajectories={("pregrasp", 0): outcome}), fast_cfg(max_attempts=2))
    assert run.rc == 0, run.failures()
    ((cls, reason),) = run.failures()
    assert cls == f"trajectory_{outcome}"
    assert reason == {"rejected": "scripted rejection", "aborted": "scripted abort"}[outcome]
    assert run.robot.halts == [] and "halted" not in run.states


def test_a_gripper_command_rejected_fails_the_attempt():
    run = run_pick(Script(T_bo=BOX_T_BO, grippers={("closing", 0): "rejected"}), fast_cfg(max_attempts=1))
    assert run.failures() == [("gripper_rejected", "scripted rejection")]


# ---------------------------------------------------------------- the rules themselves
def test_joint_state_rule():
    q = np.zeros(7)
    fresh = JointReading(q, stamp_s=10.0, wall_age_s=0.1)
    assert safety.joint_state_too_old(fresh, 10.2, 0.25, "x") == ""
    assert "0.300 s (sim)" in safety.joint_state_too_old(fresh, 10.3, 0.25, "x")
    wall = JointReading(q, stamp_s=10.0, wall_age_s=1.2)
    assert safety.joint_state_too_old(wall, 10.0, 0.25, "x").startswith("x: newest joint state is 0.000 s")
    assert "inf s (sim) / inf s (wall)" in safety.joint_state_too_old(None, 1.0, 0.25, "x")


def test_estimate_and_command_rules():
    e = ObjectEstimate(stamp_s=5.0, object_id="box_a", T_bo=np.eye(4), cov_bo=np.eye(6))
    assert safety.estimate_too_old(e, 8.0, 3.0, "planning") == ""
    assert (
        safety.estimate_too_old(e, 8.5, 3.0, "planning")
        == "planning: estimate of box_a is 3.50 s old > 3.0 s"
    )
    cfg = ExecutorConfig()
    assert safety.command_limit_s("trajectory", 2.0, cfg) == pytest.approx(2.7)
    assert safety.command_limit_s("gripper", 3.0, cfg) == pytest.approx(6.0)
