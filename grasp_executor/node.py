"""Grasp-executor node: estimate in, pick out.

:class:`ZenohRobot` implements :class:`grasp_executor.ports.Robot` over the robot driver's and
the estimator's topics: it decodes and keeps the newest inputs, publishes commands and the
executor status (re-sent at 2 Hz), and waits on sim time from ``clock``. The pick itself (wait
for a confident estimate -> select a grasp in the executor's own planning scene -> open ->
pre-grasp -> approach -> close -> lift -> check -> place, retries) is
:func:`grasp_executor.attempts.run_picks`; it never reads the simulator's object poses.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from typing import TypeVar

import numpy as np

from grasp_executor.attempts import run_picks
from grasp_executor.config import ExecutorConfig
from grasp_executor.errors import ExecutionError
from grasp_executor.planner import ScenePlanner
from grasp_executor.ports import Command, JointReading, SceneView
from grasp_executor.task import run_task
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
    SceneObstacles,
)
from runtime.node import Node

__all__ = ["run", "ExecutionError", "ZenohRobot"]  # ExecutionError: grasp_executor.errors

log = logging.getLogger(__name__)

STARTUP_TIMEOUT_WALL_S = 60.0  # for the first clock / joint state
POLL_WALL_S = 0.05  # a wait re-checks at least this often (wall s)
HEARTBEAT_WALL_S = 0.5  # the status is re-sent this often (wall s)
_TERMINAL = ("rejected", "succeeded", "aborted")

T = TypeVar("T")


class ZenohRobot:
    """The executor's :class:`~grasp_executor.ports.Robot` on a :class:`runtime.node.Node`."""

    def __init__(self, cfg: ExecutorConfig, node: Node):
        self.cfg, self.node, self.object_id = cfg, node, cfg.object_id
        self.pub_traj = node.publisher("robot/joint_trajectory", JointTrajectory)
        self.pub_grip = node.publisher("robot/gripper/command", GripperCommand)
        self.pub_stop = node.publisher("robot/stop", RobotStop)
        self.pub_status = node.publisher("executor/status", ExecutorStatus)
        self._cv = threading.Condition()  # an RLock: ``ready`` of a wait may read the inputs
        self._estimates: dict[str, ObjectEstimate] = {}  # every object's newest estimate
        self._obstacles: dict[str, SceneObstacles] = {}  # camera id -> its newest report
        self._joints: JointState | None = None
        self._joints_wall = -float("inf")  # time.monotonic() of the newest joint state
        self._gripper: GripperState | None = None
        self._cmd: dict[tuple[str, int], list[CommandStatus]] = {}
        self._status: ExecutorStatus | None = None
        # stamps (sim s) of the wrist camera's observations of the object (the new view's data)
        self._wrist_obs_s: collections.deque[float] = collections.deque(maxlen=256)

    # ------------------------------------------------------------ subscriptions
    def subscribe(self) -> None:
        """Follow the clock and subscribe to the inputs (the wrist observations only with a wrist camera)."""
        node = self.node
        node.follow_clock()
        node.subscribe("estimator/estimates", ObjectEstimate, self.on_estimate)
        node.subscribe("estimator/obstacles", SceneObstacles, self.on_obstacles)
        if self.cfg.wrist_camera_id:
            node.subscribe("estimator/observations", PoseObservation, self.on_observation)
        node.subscribe("robot/joint_states", JointState, self.on_joints)
        node.subscribe("robot/gripper/state", GripperState, self.on_gripper)
        node.subscribe("robot/command_status", CommandStatus, self.on_command_status)

    def on_estimate(self, e: ObjectEstimate) -> None:
        with self._cv:
            self._estimates[e.object_id] = e
            if e.object_id == self.object_id:
                self._cv.notify_all()

    def on_obstacles(self, o: SceneObstacles) -> None:
        with self._cv:  # the newest report of each camera (scene() leaves out the too old)
            self._obstacles[o.camera_id] = o

    def on_observation(self, o: PoseObservation) -> None:
        """Front-end output: the executor only notes when the wrist camera saw its object."""
        if o.camera_id == self.cfg.wrist_camera_id and o.object_id == self.object_id:
            with self._cv:
                self._wrist_obs_s.append(o.stamp_s)
                self._cv.notify_all()

    def on_joints(self, js: JointState) -> None:
        self._joints = js
        self._joints_wall = time.monotonic()

    def on_gripper(self, g: GripperState) -> None:
        self._gripper = g

    def on_command_status(self, s: CommandStatus) -> None:
        with self._cv:
            self._cmd.setdefault((s.command, s.command_seq), []).append(s)
            self._cv.notify_all()

    # ------------------------------------------------------------ Robot: inputs
    def wait_for_robot(self) -> bool:
        t_end = time.monotonic() + STARTUP_TIMEOUT_WALL_S
        while self.node.clock.now() is None or self._joints is None:
            if self.node.stop.is_set():
                raise ExecutionError("stopped", "node stopping")
            if time.monotonic() > t_end:
                return False
            self.node.stop.wait(0.1)
        return True

    def now(self) -> float:
        return self.node.clock.now() or 0.0

    def joints(self) -> JointReading | None:
        js = self._joints
        if js is None:
            return None
        return JointReading(arm_and_gripper(js)[0], js.stamp_s, time.monotonic() - self._joints_wall)

    def gripper(self) -> GripperState | None:
        return self._gripper

    def estimate(self) -> ObjectEstimate | None:
        return self._estimates.get(self.object_id)

    def focus(self, object_id: str) -> None:
        with self._cv:
            if object_id != self.object_id:
                self._wrist_obs_s.clear()
            self.object_id = object_id

    def wrist_observations_since(self, t_s: float) -> tuple[float, ...]:
        with self._cv:
            return tuple(t for t in self._wrist_obs_s if t >= t_s)

    def scene(self) -> SceneView:
        now, max_age = self.now(), self.cfg.advanced.scene.obstacle_max_age_s
        with self._cv:
            fresh = tuple(o for o in self._obstacles.values() if abs(now - o.stamp_s) <= max_age)
            others = {k: e for k, e in self._estimates.items() if k != self.object_id}
            return SceneView(others, fresh)

    def wait(self, ready: Callable[[], T | None], timeout_s: float) -> T | None:
        t_end = self.now() + timeout_s
        with self._cv:
            while not self.node.stop.is_set():
                r = ready()
                if r:
                    return r
                if self.now() > t_end:
                    return None
                self._cv.wait(POLL_WALL_S)
        raise ExecutionError("stopped", "node stopping")

    # ------------------------------------------------------------ Robot: commands and status
    def send_trajectory(self, positions_rad: np.ndarray, times_from_start_s: np.ndarray) -> Command:
        msg = JointTrajectory(self.now(), PANDA_ARM_JOINTS, positions_rad, times_from_start_s)
        return Command("trajectory", self.pub_traj.put(msg))

    def send_gripper(self, width_m: float, max_force_n: float) -> Command:
        return Command("gripper", self.pub_grip.put(GripperCommand(self.now(), width_m, max_force_n)))

    def outcome(self, command: Command) -> CommandStatus | None:
        with self._cv:
            for s in self._cmd.get((command.kind, command.seq), []):
                if s.state in _TERMINAL:
                    return s
        return None

    def halt(self, failure_class: str) -> None:
        self.pub_stop.put(RobotStop(self.now()))
        self.node.count(f"aborts/{failure_class}")

    def publish(self, status: ExecutorStatus) -> None:
        self._status = status
        self.pub_status.put(status)

    def heartbeat(self) -> None:
        """Re-send the newest status, stamped now, every HEARTBEAT_WALL_S until the node stops."""
        while not self.node.stop.wait(HEARTBEAT_WALL_S):
            st = self._status
            if st is not None:
                self.pub_status.put(dataclasses.replace(st, stamp_s=self.now()))


def run(cfg: ExecutorConfig, node: Node) -> int:
    log.info("executor config: %s", cfg)
    task = cfg.parsed_task
    robot = ZenohRobot(cfg, node)
    if task.single:
        planner = ScenePlanner(cfg)
        robot.subscribe()
        threading.Thread(target=robot.heartbeat, daemon=True).start()
        rc = run_picks(cfg, robot, planner)
    else:
        log.info("task: %s %s", task.kind, list(task.object_ids))
        shared: list = []  # the one planning scene every object's planner shares

        def planner_for(cfg_i: ExecutorConfig) -> ScenePlanner:
            pl = ScenePlanner(cfg_i, scene=shared[0] if shared else None)
            shared[:] = [pl.scene]
            return pl

        robot.subscribe()
        threading.Thread(target=robot.heartbeat, daemon=True).start()
        rc = run_task(cfg, robot, planner_for)
    node.stop.wait(1.0)  # let the final status reach subscribers
    return rc
