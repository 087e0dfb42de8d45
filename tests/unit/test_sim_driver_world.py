"""The driver's command state machine over the real SimWorld (PyBullet DIRECT): a small
trajectory and a gripper close go through robot_sim.driver to succeeded."""

from __future__ import annotations

import numpy as np
import pytest

from messages.camera_model import CameraConfig, DepthNoiseConfig
from messages.robot import PANDA_ARM_JOINTS
from messages.types import CommandStatus, GripperCommand, JointTrajectory
from robot_sim.bullet_world import SimWorld
from robot_sim.driver import CommandDriver, DriverPolicy
from tests.support.configs import sim_config


def test_trajectory_and_gripper_close_succeed_on_the_real_world() -> None:
    cfg = sim_config(cameras=(CameraConfig(renderer="tiny", noise=DepthNoiseConfig.perfect()),))
    statuses: list[CommandStatus] = []
    with SimWorld(cfg) as world:
        driver = CommandDriver(world, DriverPolicy.of(world.cfg), statuses.append)
        q0 = world.joint_state().positions[:7]
        q1 = q0 + np.array([0.1, 0.0, 0.0, -0.05, 0.0, 0.0, 0.1])
        driver.submit(JointTrajectory(0.0, PANDA_ARM_JOINTS, np.vstack([q1]), np.array([0.5])), 1)
        driver.submit(GripperCommand(0.0, 0.02, 30.0), 1)
        while len(statuses) < 4 and world.time_s < 5.0:
            driver.before_step()
            world.step()
            driver.after_step()
        got = [(s.command, s.state) for s in statuses]
        assert got[:2] == [("trajectory", "accepted"), ("gripper", "accepted")]
        assert sorted(got[2:]) == [("gripper", "succeeded"), ("trajectory", "succeeded")]
        assert statuses[0].reason == "1 points, 0.50 s"
        assert statuses[1].reason == "width 0.020 m, force 30 N"
        reasons = {s.command: s.reason for s in statuses[2:]}
        assert reasons["gripper"].startswith("reached at width 0.02")
        assert reasons["trajectory"].startswith("succeeded, final error")
        np.testing.assert_allclose(
            world.joint_state().positions[:7], q1, atol=cfg.advanced.trajectory_goal_tolerance_rad
        )
        assert world.gripper_state().width_m == pytest.approx(
            0.02, abs=cfg.advanced.gripper_width_tolerance_m
        )
