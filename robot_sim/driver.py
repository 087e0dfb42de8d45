"""The robot driver's command state machine: the reference a real Panda driver must match.

Pure: no Zenoh, no PyBullet, no wall clock. It talks to the robot through
:class:`DriverWorld` (what :class:`robot_sim.bullet_world.SimWorld` offers) and answers on
an injected ``emit(CommandStatus)`` sink, in order; the node publishes what it is given.
Time is the world's sim time (s); every status is stamped ``world.time_s`` when it is made.

The driver contract
-------------------
Commands are joint trajectories, gripper commands, stops and malformed messages
(:class:`InvalidCommand`, one that failed to decode), each with the publisher's sequence
number ``seq``; statuses name the command kind (``trajectory`` | ``gripper`` | ``stop``),
its ``seq``, a state and a reason.

* Every trajectory or gripper command is answered ``accepted`` or ``rejected`` with a reason,
  then, if accepted, exactly once ``succeeded`` or ``aborted``. A malformed message is
  ``rejected`` with ``"malformed message: <why>"`` under the kind of its topic.
* A stop cannot be refused: it is answered ``succeeded`` ("holding position") at once, with
  no ``accepted`` before it.
* Stale: a command stamped more than ``max_command_age_s`` before now is rejected
  (``"stale: stamped <age> s ago (max_command_age_s <max>)"``). Stamp 0 means now.
* A trajectory is checked (joint names, limits, NaN, timing, velocity limits, start near the
  current state) and rejected with the world's reason if invalid. One stamped in the future
  (more than half a physics step ahead) is checked now, ``accepted`` as ``"scheduled to start
  at <stamp> s"`` and started at its stamp; if it cannot start then it is ``aborted``
  (``"could not start at its stamp: <why>"``). Otherwise it starts now and is ``accepted``
  with ``"<N> points, <duration> s"``. It ends ``succeeded`` if the world reports it reached
  its goal, else ``aborted``, with ``"<world state>, final error <e> rad"``.
* A newer trajectory replaces the active one (``aborted``, ``"replaced by #<seq>"``), when
  it starts; a newer accepted gripper command replaces the active gripper command the same way.
* A stop holds the arm where it is, aborts every scheduled trajectory (``"canceled by a stop
  command"``) and the active one (``"stopped by a stop command"``); the gripper is untouched.
* A gripper command outside the world's width/force range is rejected with its reason. An
  accepted one succeeds once at least 0.05 s passed and the fingers stopped moving, either at
  the target width (within ``gripper_width_tolerance_m``: ``"reached ..."``) or stalled
  (``"stalled (blocked) ..."``, e.g. on a grasped object); it is aborted if it has not
  after ``gripper_timeout_s`` (``"did not settle in <timeout> s"``).
* Commands wait in a bounded queue (``max_pending``, 256) between the receiving threads and
  the stepping thread; one arriving when it is full is dropped, logged and counted under
  ``commands_dropped``, and gets no status.

Per physics step the stepping thread calls :meth:`CommandDriver.before_step` (queued
commands, then scheduled trajectories that are due), steps the world, then
:meth:`CommandDriver.after_step` (trajectory and gripper outcomes). Only :meth:`submit`
may be called from other threads.
"""

from __future__ import annotations

import logging
import queue
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from messages.types import CommandStatus, GripperCommand, JointTrajectory, RobotStop
from robot_sim.trajectory import TrajectoryStatus

__all__ = [
    "Command",
    "CommandDriver",
    "DriverConfig",
    "DriverWorld",
    "GripperReading",
    "InvalidCommand",
    "command_kind",
]

log = logging.getLogger(__name__)

#: an accepted gripper command is not judged before this much sim time (s) has passed
GRIPPER_MIN_SETTLE_S = 0.05
#: default bound of the command queue (commands waiting for the stepping thread)
MAX_PENDING = 256


@dataclass(frozen=True)
class InvalidCommand:
    """A command message that failed to decode: its kind (``trajectory`` | ``gripper`` |
    ``stop``, from its topic) and the decoder's reason."""

    command: str
    reason: str


Command = JointTrajectory | GripperCommand | RobotStop | InvalidCommand
_KINDS: dict[type, str] = {JointTrajectory: "trajectory", GripperCommand: "gripper", RobotStop: "stop"}


def command_kind(command: Command) -> str:
    """The status topic's name for ``command``: ``trajectory`` | ``gripper`` | ``stop``."""
    if isinstance(command, InvalidCommand):
        return command.command
    kind = _KINDS.get(type(command))
    if kind is None:
        raise ValueError(f"not a driver command: {type(command).__name__}")
    return kind


class DriverConfig(Protocol):
    """The configuration the driver reads (:class:`DriverPolicy` of a SimConfig has it)."""

    @property
    def physics_hz(self) -> float: ...  # physics steps per second of sim time
    @property
    def max_command_age_s(self) -> float: ...  # older commands are rejected as stale
    @property
    def gripper_width_tolerance_m(self) -> float: ...  # |width - target| that counts as reached
    @property
    def gripper_timeout_s(self) -> float: ...  # an accepted gripper command must settle in this


class GripperReading(Protocol):
    """The gripper state the driver judges: widths (m), squeeze force (N) and flags."""

    @property
    def width_m(self) -> float: ...
    @property
    def target_width_m(self) -> float: ...
    @property
    def force_n(self) -> float: ...
    @property
    def moving(self) -> bool: ...
    @property
    def stalled(self) -> bool: ...


class DriverWorld(Protocol):
    """What the driver needs of the robot (``robot_sim.bullet_world.SimWorld`` has it).

    ``check_trajectory`` and ``start_trajectory`` raise ValueError with the reason if the
    trajectory is invalid (then nothing changes); ``start_trajectory`` replaces any active
    trajectory and returns its id; ``trajectory_state`` reports the most recent one;
    ``stop`` cancels it and holds; ``gripper_command`` raises ValueError if out of range.
    """

    @property
    def time_s(self) -> float: ...
    def check_trajectory(
        self, joint_names: Sequence[str], positions: np.ndarray, times_from_start_s: np.ndarray
    ) -> object: ...
    def start_trajectory(
        self, joint_names: Sequence[str], positions: np.ndarray, times_from_start_s: np.ndarray
    ) -> int: ...
    def trajectory_state(self) -> TrajectoryStatus: ...
    def stop(self) -> None: ...
    def gripper_command(self, width_m: float, max_force_n: float) -> None: ...
    def gripper_state(self) -> GripperReading: ...


@dataclass(frozen=True)
class DriverPolicy:
    """The driver's limits: physics steps per sim second, the age beyond which a command is stale
    (s), the width error that counts as reached (m) and the time a gripper command may take (s)."""

    physics_hz: float
    max_command_age_s: float
    gripper_width_tolerance_m: float
    gripper_timeout_s: float

    @classmethod
    def of(cls, cfg) -> DriverPolicy:
        """The policy of a :class:`robot_sim.config.SimConfig`."""
        a = cfg.advanced
        return cls(a.physics_hz, cfg.max_command_age_s, a.gripper_width_tolerance_m, a.gripper_timeout_s)


def _no_count(what: str) -> None:
    return None


class CommandDriver:
    """The command state machine of the module docstring over ``world``.

    ``emit`` receives every :class:`CommandStatus` in order, from the stepping thread;
    ``count(name)`` is told of ``trajectories_rejected`` and ``commands_dropped``.
    """

    def __init__(
        self,
        world: DriverWorld,
        policy: DriverConfig,
        emit: Callable[[CommandStatus], object],
        count: Callable[[str], object] = _no_count,
        max_pending: int = MAX_PENDING,
    ) -> None:
        if max_pending < 1:
            raise ValueError(f"max_pending must be >= 1, got {max_pending}")
        self.world, self.policy, self._emit, self._count = world, policy, emit, count
        self._pending: queue.Queue[tuple[Command, int]] = queue.Queue(maxsize=max_pending)
        self._traj_active: tuple[int, int] | None = None  # (command seq, world trajectory id)
        self._grip_active: tuple[int, float] | None = None  # (command seq, start sim time s)
        self._scheduled: list[tuple[float, int, JointTrajectory]] = []  # (start stamp s, seq, traj)

    # ------------------------------------------------------------ state (read-only)
    @property
    def active_trajectory_seq(self) -> int | None:
        """Sequence number of the executing trajectory command, if any."""
        return self._traj_active[0] if self._traj_active else None

    @property
    def active_gripper_seq(self) -> int | None:
        """Sequence number of the gripper command still being judged, if any."""
        return self._grip_active[0] if self._grip_active else None

    @property
    def scheduled(self) -> tuple[tuple[float, int], ...]:
        """(start stamp s, seq) of the scheduled trajectories, earliest first."""
        return tuple((t, s) for t, s, _ in self._scheduled)

    # ------------------------------------------------------------ input
    def submit(self, command: Command, seq: int) -> bool:
        """Queue ``command`` for the stepping thread (any thread); False if the queue is full
        and it was dropped (logged, counted, never answered)."""
        kind = command_kind(command)
        try:
            self._pending.put_nowait((command, seq))
        except queue.Full:
            self._count("commands_dropped")
            log.error("command queue full: %s %d dropped", kind, seq)
            return False
        return True

    def before_step(self) -> None:
        """Stepping thread, before a physics step: handle the queued commands in arrival
        order, then start the scheduled trajectories whose stamp has come."""
        while True:
            try:
                command, seq = self._pending.get_nowait()
            except queue.Empty:
                break
            self.handle(command, seq)
        self.start_scheduled()

    def after_step(self) -> None:
        """Stepping thread, after a physics step: report finished trajectories and gripper
        commands."""
        self._check_trajectory()
        self._check_gripper()

    def handle(self, command: Command, seq: int) -> None:
        """Act on one command now (stepping thread)."""
        if isinstance(command, InvalidCommand):
            self._status(command.command, seq, "rejected", f"malformed message: {command.reason}")
        elif isinstance(command, JointTrajectory):
            self._on_trajectory(command, seq)
        elif isinstance(command, GripperCommand):
            self._on_gripper(command, seq)
        elif isinstance(command, RobotStop):
            self._on_stop(seq)
        else:
            raise ValueError(f"not a driver command: {type(command).__name__}")

    def start_scheduled(self) -> None:
        """Start every scheduled trajectory whose stamp is not after now, earliest first."""
        while self._scheduled and self._scheduled[0][0] <= self.world.time_s:
            _, seq, tr = self._scheduled.pop(0)
            self._start_trajectory(tr, seq, scheduled=True)

    # ------------------------------------------------------------ commands
    def _status(self, command: str, seq: int, state: str, reason: str = "") -> None:
        self._emit(CommandStatus(self.world.time_s, command, seq, state, reason))
        lvl = logging.WARNING if state in ("rejected", "aborted") else logging.INFO
        log.log(lvl, "%s #%d %s%s", command, seq, state, f": {reason}" if reason else "")

    def _stale(self, stamp_s: float) -> str:
        """Reason a command stamped ``stamp_s`` is too old to execute ("" if it is not)."""
        max_age_s = self.policy.max_command_age_s
        age = self.world.time_s - stamp_s
        if stamp_s > 0.0 and age > max_age_s:
            return f"stale: stamped {age:.3f} s ago (max_command_age_s {max_age_s})"
        return ""

    def _on_stop(self, seq: int) -> None:
        self.world.stop()
        for _, s_seq, _tr in self._scheduled:
            self._status("trajectory", s_seq, "aborted", "canceled by a stop command")
        self._scheduled.clear()
        if self._traj_active:
            self._status("trajectory", self._traj_active[0], "aborted", "stopped by a stop command")
            self._traj_active = None
        self._status("stop", seq, "succeeded", "holding position")

    def _on_trajectory(self, tr: JointTrajectory, seq: int) -> None:
        w = self.world
        why = self._stale(tr.stamp_s)
        if not why and tr.stamp_s > w.time_s + 0.5 / self.policy.physics_hz:
            # scheduled: checked now against the current state, and again when it starts
            try:
                w.check_trajectory(tr.joint_names, tr.positions, tr.times_from_start_s)
            except ValueError as e:
                why = str(e)
            else:
                self._scheduled.append((tr.stamp_s, seq, tr))
                self._scheduled.sort(key=lambda x: x[0])
                self._status("trajectory", seq, "accepted", f"scheduled to start at {tr.stamp_s:.3f} s")
                return
        if why:
            self._count("trajectories_rejected")
            self._status("trajectory", seq, "rejected", why)
            return
        self._start_trajectory(tr, seq, scheduled=False)

    def _start_trajectory(self, tr: JointTrajectory, seq: int, scheduled: bool) -> None:
        """Start ``tr`` now. A fresh command that fails is rejected; a scheduled one (already
        accepted) that cannot start at its stamp is aborted."""
        try:
            tid = self.world.start_trajectory(tr.joint_names, tr.positions, tr.times_from_start_s)
        except ValueError as e:
            if scheduled:
                self._status("trajectory", seq, "aborted", f"could not start at its stamp: {e}")
            else:
                self._count("trajectories_rejected")
                self._status("trajectory", seq, "rejected", str(e))
            return
        if self._traj_active:
            self._status("trajectory", self._traj_active[0], "aborted", f"replaced by #{seq}")
        self._traj_active = (seq, tid)
        if not scheduled:
            dur = float(tr.times_from_start_s[-1])
            self._status("trajectory", seq, "accepted", f"{len(tr.positions)} points, {dur:.2f} s")

    def _on_gripper(self, g: GripperCommand, seq: int) -> None:
        why = self._stale(g.stamp_s)
        if why:
            self._status("gripper", seq, "rejected", why)
            return
        try:
            self.world.gripper_command(g.width_m, g.max_force_n)
        except ValueError as e:
            self._status("gripper", seq, "rejected", str(e))
            return
        if self._grip_active:
            self._status("gripper", self._grip_active[0], "aborted", f"replaced by #{seq}")
        self._grip_active = (seq, self.world.time_s)
        self._status("gripper", seq, "accepted", f"width {g.width_m:.3f} m, force {g.max_force_n:.0f} N")

    # ------------------------------------------------------------ progress
    def _check_trajectory(self) -> None:
        if not self._traj_active:
            return
        st = self.world.trajectory_state()
        seq, tid = self._traj_active
        if st.trajectory_id == tid and st.state in ("succeeded", "aborted", "canceled"):
            state = "succeeded" if st.state == "succeeded" else "aborted"
            self._status("trajectory", seq, state, f"{st.state}, final error {st.error_rad:.4f} rad")
            self._traj_active = None

    def _check_gripper(self) -> None:
        if not self._grip_active:
            return
        w = self.world
        seq, t0 = self._grip_active
        gs = w.gripper_state()
        if w.time_s - t0 > GRIPPER_MIN_SETTLE_S and not gs.moving:
            reached = abs(gs.width_m - gs.target_width_m) <= self.policy.gripper_width_tolerance_m
            if reached or gs.stalled:
                why = "reached" if reached else "stalled (blocked)"
                self._status(
                    "gripper",
                    seq,
                    "succeeded",
                    f"{why} at width {gs.width_m:.4f} m, force {gs.force_n:.1f} N",
                )
                self._grip_active = None
                return
        if w.time_s - t0 > self.policy.gripper_timeout_s:
            self._status("gripper", seq, "aborted", f"did not settle in {self.policy.gripper_timeout_s} s")
            self._grip_active = None
