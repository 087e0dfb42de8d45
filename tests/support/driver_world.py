"""A fake robot behind ``robot_sim.driver.DriverWorld`` for the driver's unit tests.

No physics: a started trajectory ends ``outcome`` (default "succeeded") once its duration
has passed; the fingers move at ``gripper_speed_mps`` toward the target and stop at
``block_width_m`` if set (stalled ``stall_after_s`` after the command), or never stop with
``stuck_moving``. ``check_error`` / ``start_error`` make the next check / start raise.
Every call that changes the robot is recorded in ``calls``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from messages.robot import PANDA_ARM_JOINTS
from messages.types import CommandStatus, GripperCommand, JointTrajectory, RobotStop
from robot_sim.driver import CommandDriver
from robot_sim.trajectory import TrajectoryStatus


@dataclass(frozen=True)
class FakeConfig:
    physics_hz: float = 100.0
    max_command_age_s: float = 0.5
    gripper_width_tolerance_m: float = 0.002
    gripper_timeout_s: float = 1.0
    gripper_max_width_m: float = 0.08
    gripper_max_force_n: float = 70.0


@dataclass(frozen=True)
class FakeGripperState:
    width_m: float
    target_width_m: float
    force_n: float
    moving: bool
    stalled: bool


class FakeWorld:
    """Implements ``robot_sim.driver.DriverWorld``; time advances only by :meth:`step`."""

    gripper_speed_mps = 0.1
    stall_after_s = 0.1

    def __init__(self, cfg: FakeConfig | None = None) -> None:
        self.cfg = cfg or FakeConfig()
        self.steps = 0
        self.calls: list[tuple] = []
        self.outcome = "succeeded"
        self.check_error = ""
        self.start_error = ""
        self.block_width_m: float | None = None
        self.stuck_moving = False
        self._status = TrajectoryStatus("idle", 0, math.nan)
        self._next_id = 1
        self._end_s = 0.0
        self._width_m = self._target_m = 0.08
        self._grip_t0 = 0.0
        self._moving = False

    @property
    def time_s(self) -> float:
        return self.steps / self.cfg.physics_hz

    def step(self, n: int = 1) -> None:
        dt = 1.0 / self.cfg.physics_hz
        for _ in range(n):
            self.steps += 1
            if self._status.state == "executing" and self.time_s >= self._end_s - 1e-12:
                self._status = TrajectoryStatus(self.outcome, self._status.trajectory_id, 0.0)
            goal = self._target_m
            if self.block_width_m is not None and self._target_m < self.block_width_m:
                goal = self.block_width_m
            gap = goal - self._width_m
            self._width_m += math.copysign(min(abs(gap), self.gripper_speed_mps * dt), gap)
            self._moving = self.stuck_moving or abs(gap) > 1e-12

    # ------------------------------------------------------------ arm
    def check_trajectory(
        self, joint_names: Sequence[str], positions: np.ndarray, times_from_start_s: np.ndarray
    ) -> object:
        if self.check_error:
            raise ValueError(self.check_error)
        if not np.all(np.isfinite(positions)):
            raise ValueError("trajectory positions are not finite")
        return None

    def start_trajectory(
        self, joint_names: Sequence[str], positions: np.ndarray, times_from_start_s: np.ndarray
    ) -> int:
        if self.start_error:
            raise ValueError(self.start_error)
        self.check_trajectory(joint_names, positions, times_from_start_s)
        tid, self._next_id = self._next_id, self._next_id + 1
        self._status = TrajectoryStatus("executing", tid, math.nan)
        self._end_s = self.time_s + float(times_from_start_s[-1])
        self.calls.append(("start", tid, self.time_s))
        return tid

    def trajectory_state(self) -> TrajectoryStatus:
        return self._status

    def stop(self) -> None:
        self.calls.append(("stop", self.time_s))
        if self._status.state == "executing":
            self._status = TrajectoryStatus("canceled", self._status.trajectory_id, 0.1)

    # ------------------------------------------------------------ gripper
    def gripper_command(self, width_m: float, max_force_n: float) -> None:
        c = self.cfg
        if not (math.isfinite(width_m) and 0.0 <= width_m <= c.gripper_max_width_m):
            raise ValueError(f"gripper width {width_m} m outside [0, {c.gripper_max_width_m}]")
        if not (math.isfinite(max_force_n) and 0.0 < max_force_n <= c.gripper_max_force_n):
            raise ValueError(f"gripper force {max_force_n} N outside (0, {c.gripper_max_force_n}]")
        self._target_m, self._grip_t0 = width_m, self.time_s
        self.calls.append(("gripper", width_m, self.time_s))

    def gripper_state(self) -> FakeGripperState:
        short = abs(self._width_m - self._target_m) > self.cfg.gripper_width_tolerance_m
        waited = self.time_s - self._grip_t0 >= self.stall_after_s
        stalled = short and not self._moving and waited
        force = 20.0 if self.block_width_m is not None and short else 0.0
        return FakeGripperState(self._width_m, self._target_m, force, self._moving, stalled)


class Rig:
    """A :class:`CommandDriver` over a :class:`FakeWorld`, recording statuses and counts."""

    def __init__(self, cfg: FakeConfig | None = None, max_pending: int = 256) -> None:
        self.world = FakeWorld(cfg)
        self.statuses: list[CommandStatus] = []
        self.counts: list[str] = []
        self.driver = CommandDriver(
            self.world, self.world.cfg, self.statuses.append, self.counts.append, max_pending
        )
        self._seq = 0

    def send(self, command, seq: int | None = None) -> int:
        """Submit ``command`` with the next sequence number (or ``seq``); returns it."""
        if seq is None:
            self._seq += 1
            seq = self._seq
        self.driver.submit(command, seq)
        return seq

    def tick(self, n: int = 1) -> None:
        """``n`` stepping-loop iterations: before_step, world step, after_step."""
        for _ in range(n):
            self.driver.before_step()
            self.world.step()
            self.driver.after_step()

    def run_until(self, t_s: float) -> None:
        while self.world.time_s < t_s - 1e-9:
            self.tick()

    def of(self, command: str, seq: int) -> list[tuple[str, str]]:
        """(state, reason) of every status of one command, in order."""
        return [(s.state, s.reason) for s in self.statuses if s.command == command and s.command_seq == seq]

    def states(self, command: str, seq: int) -> list[str]:
        return [state for state, _ in self.of(command, seq)]


def trajectory(
    stamp_s: float = 0.0, duration_s: float = 1.0, n: int = 2, bad: bool = False
) -> JointTrajectory:
    """An ``n``-point arm trajectory lasting ``duration_s``; ``bad`` puts a NaN in it."""
    P = np.zeros((n, 7))
    if bad:
        P[-1, 0] = np.nan
    return JointTrajectory(stamp_s, PANDA_ARM_JOINTS, P, np.linspace(duration_s / n, duration_s, n))


def gripper(width_m: float = 0.02, force_n: float = 30.0, stamp_s: float = 0.0) -> GripperCommand:
    return GripperCommand(stamp_s, width_m, force_n)


def stop(stamp_s: float = 0.0) -> RobotStop:
    return RobotStop(stamp_s)
