"""Executor safety with the real simulator: every abort halts the robot (robot/stop) and is
published with its reason (state "halted", last_error, detail).

Constructed cases: an estimate deadline shorter than any estimate's age at planning through
`posegrasp up` (each attempt aborts "stale_estimate", the budget runs out); with the sim node
and the executor's robot port (grasp_executor.node.ZenohRobot) on loopback, a trajectory still
running past 1.1 x the time the executor planned + 0.5 s ("overrun") and joint states that stop
arriving while the arm moves ("stale_joint_state"). Every halt through the pick sequence on a
scripted robot: tests/unit/test_pick_safety.py.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from grasp_executor.errors import ExecutionError
from grasp_executor.ports import Command
from messages.types import CommandStatus, ExecutorStatus, JointState, RobotStop
from tests.support.configs import sim_config
from tests.support.pick_rig import assert_implements
from tests.support.run_up import run_up
from tests.support.zenoh_helpers import Collector, open_nodes, wait_for

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.integration


def test_the_zenoh_robot_implements_the_port():
    from grasp_executor.node import ZenohRobot
    from grasp_executor.ports import Robot

    assert_implements(Robot, ZenohRobot)


def test_stale_estimate_at_planning_aborts_with_reason(tmp_path):
    s = run_up(tmp_path / "a", "max_attempts = 2\nestimate_deadline_s = 1e-6\nestimate_fresh_wait_s = 0.5\n")
    assert s["result"] == "failed", s["_log"]
    assert s["states"].count("halted") == 2 and "pregrasp" not in s["states"], s["states"]
    assert s["reason"] == "stale_estimate", s


@pytest.fixture(scope="module")
def sim_and_executor():
    """The real sim node in a thread and the executor's Zenoh robot port on a second node, with a
    pick context over it (no pick loop, no planner)."""
    from grasp_executor.config import ExecutorConfig
    from grasp_executor.context import PickContext
    from grasp_executor.node import ZenohRobot
    from messages.camera_model import CameraConfig, DepthNoiseConfig
    from robot_sim import node as sim_node

    cfg = sim_config(cameras=(CameraConfig(rate_hz=1.0, noise=DepthNoiseConfig.perfect()),))
    with open_nodes("sim", "executor") as (n_sim, n_ex):
        t = threading.Thread(target=sim_node.run, args=(cfg, n_sim), daemon=True)
        t.start()
        robot = ZenohRobot(ExecutorConfig(), n_ex)
        ex = PickContext(ExecutorConfig(), robot, planner=None)
        n_ex.follow_clock()
        feed = {"joints": True}  # a test can silence the joint-state input of the port
        n_ex.subscribe("robot/joint_states", JointState, lambda js: feed["joints"] and robot.on_joints(js))
        n_ex.subscribe("robot/command_status", CommandStatus, robot.on_command_status)
        statuses = Collector()
        n_sim.subscribe("executor/status", ExecutorStatus, statuses)
        stops = Collector()
        n_sim.subscribe("robot/stop", RobotStop, stops)
        assert wait_for(lambda: robot.joints() is not None and n_ex.clock.now() is not None, 60), "no sim"
        yield ex, statuses, stops, feed
        n_sim.stop.set()
        t.join(30)


def _slow_trajectory(ex, duration_s: float) -> Command:
    q0 = ex.q_now()
    q1 = q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.3, 0.0])
    t = np.linspace(0.0, duration_s, 50)
    P = q0 + (t / duration_s)[:, None] * (q1 - q0)
    return ex.robot.send_trajectory(P, t)


def test_trajectory_past_its_planned_time_is_halted(sim_and_executor):
    """A 2 s trajectory the executor believes takes 0.5 s: aborted at 1.1 x 0.5 + 0.5 s."""
    ex, statuses, stops, _ = sim_and_executor
    n_stops = len(stops.snapshot())
    cmd = _slow_trajectory(ex, 2.0)
    t0 = ex.now()
    with pytest.raises(ExecutionError) as err:
        ex.await_command(cmd, 0.5)
    assert err.value.failure_class == "overrun" and "planned 0.50 s, limit 1.05 s" in err.value.reason
    assert 1.05 <= ex.now() - t0 < 1.6
    assert wait_for(lambda: len(stops.snapshot()) > n_stops, 10), "no robot/stop published"
    assert wait_for(
        lambda: any(s.state == "halted" and s.last_error == "overrun" for s in statuses.snapshot()), 10
    )
    # the sim cancelled the trajectory: the arm holds well short of its goal
    assert wait_for(lambda: (s := ex.robot.outcome(cmd)) is not None and s.state == "aborted", 10)


def test_stale_joint_states_halt_a_moving_robot(sim_and_executor):
    ex, statuses, stops, feed = sim_and_executor
    cmd = _slow_trajectory(ex, 2.0)
    feed["joints"] = False  # the robot keeps moving; its joint states no longer reach the port
    try:
        with pytest.raises(ExecutionError) as err:
            ex.await_command(cmd, 2.0)
    finally:
        feed["joints"] = True
    assert err.value.failure_class == "stale_joint_state" and "deadline 0.25 s" in err.value.reason
    assert wait_for(
        lambda: any(s.state == "halted" and s.last_error == "stale_joint_state" for s in statuses.snapshot()),
        10,
    )


def _estimate(ex, age_s: float, fused: int = 1):
    from messages.types import ObjectEstimate

    return ObjectEstimate(
        stamp_s=ex.now() - age_s,
        object_id=ex.object_id,
        T_bo=np.eye(4),
        cov_bo=np.eye(6) * 1e-6,
        observations_fused=fused,
    )


def test_stale_estimate_at_rest_waits_for_a_fresh_one_then_halts(sim_and_executor):
    """Before planning a stale estimate (e.g. a slow first global registration) is held on:
    the first fresh one is used; when none comes within estimate_fresh_wait_s it halts."""
    import dataclasses

    ex, statuses, _, _ = sim_and_executor
    cfg0 = ex.cfg
    ex.cfg = dataclasses.replace(cfg0, estimate_fresh_wait_s=1.5)
    try:
        stale = _estimate(ex, 2.0 * cfg0.estimate_deadline_s)
        ex.robot.on_estimate(stale)
        timer = threading.Timer(0.4, lambda: ex.robot.on_estimate(_estimate(ex, 0.1, fused=2)))
        timer.start()
        got = ex.wait_fresh_estimate(stale, "planning")
        timer.join()
        assert got.observations_fused == 2 and ex.now() - got.stamp_s < cfg0.estimate_deadline_s
        stale = _estimate(ex, 2.0 * cfg0.estimate_deadline_s)
        ex.robot.on_estimate(stale)
        t0 = ex.now()
        with pytest.raises(ExecutionError) as err:
            ex.wait_fresh_estimate(stale, "planning")
        assert err.value.failure_class == "stale_estimate" and "planning: estimate of" in err.value.reason
        assert ex.now() - t0 >= 1.5
        assert wait_for(
            lambda: any(
                s.state == "halted" and s.last_error == "stale_estimate" for s in statuses.snapshot()
            ),
            10,
        )
    finally:
        ex.cfg = cfg0
