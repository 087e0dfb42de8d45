"""A scripted robot and world behind :class:`grasp_executor.ports.Robot`, for unit tests.

Time is simulated: nothing happens between two calls of ``wait``, and each poll of a wait
advances the fake's wall clock and (unless the robot stalls) its sim clock by ``POLL_S``.
The world behaves like the real processes in the ways a pick depends on:

* **Estimates** (the back end): one every ``Script.estimate_period_s`` of the object's
  current pose (plus ``Script.estimate_offset``), one more observation fused each time, with
  covariance ``Script.cov_bo(fused)``, stamped ``Script.estimate_lag_s`` before it arrives;
  none while the executor reports a carrying state, and a new epoch (fused count restarting)
  when it stops carrying; none in ``Script.silent_states``.
* **Trajectories** (the driver): accepted and finished at their last time from start, the arm
  at their last point, unless ``Script.trajectories[(state, n)]`` (the n-th trajectory, from 0,
  sent while the executor's status is ``state``) says otherwise: "rejected", "stale" (the
  driver's reason for a command that arrived too late), "start_rejected"
  (the driver's reason when the first point is off its current state), "aborted" (half way),
  "overrun" (runs at half speed), "crawl" (at a tenth: a short step held back by contact),
  "stale_joints" (joint states keep their stamp from the send on: they no longer arrive) or
  "stall" (the sim clock and the joint states stop; only
  wall time passes). With ``Script.joint_lag_s`` every joint state arrives that late (its stamp
  and the arm's position then), the command statuses on time. A halt cancels the trajectory and
  restores the joint states and the clock.
* **Gripper**: a command finishes after ``GRIP_S`` (``Script.grippers[(state, n)]``: "rejected",
  "stale" or "aborted" instead); opening releases the object; each closing
  takes the next :class:`Close` of ``Script.closes`` (the last one repeats): the width it stops
  at, the contact, whether the object rises with the hand and where it is lost.
* **Object**: rises by ``lift_height_m`` when held through the lift, lands at the configured
  place position + ``Script.place_offset_m`` when set down (the first ``Script.offset_places``
  times, None = always), and lies back at its start pose
  after a failed attempt that did not place it. With ``Script.in_hand_slip`` (a 4x4: the held
  object lies at ``inv(T_og) @ in_hand_slip`` in the hand, not at the grasp) the held object
  moves with the hand (forward kinematics ``fk``): it is seen there while the executor checks it
  in the hand (state "checking_in_hand"), and lands where the hand lets it go.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from grasp_executor.config import ExecutorConfig
from grasp_executor.ports import Command, JointReading, SceneView
from messages.types import CARRYING_STATES, CommandStatus, ExecutorStatus, GripperState, ObjectEstimate

__all__ = ["Close", "FakeRobot", "POLL_S", "Script"]

POLL_S = 0.05  # sim and wall s per poll of a wait
GRIP_S = 0.5  # sim s a gripper command takes
MAX_WALL_S = 600.0  # a run longer than this (fake wall s) is a test bug
START_REJECTION = (
    "first point (t=0) is 0.0830 rad from the current state at joint panda_joint6 (tolerance 0.05 rad); "
    "start at t > 0"
)
STALE_REJECTION = "stale: stamped 0.638 s ago (max_command_age_s 0.5)"  # the driver's words


@dataclass(frozen=True)
class Close:
    """What one closing of the fingers meets. ``width_m`` None: the chosen grasp's width less
    ``squeeze_m`` (the pads squeeze the object); ``rises``: it rises with the hand in the lift;
    ``lost_in``: the executor state ("lifting" or "placing") during whose first trajectory the
    object leaves the fingers (they close to 0 without contact)."""

    width_m: float | None = None
    contact: bool = True
    force_n: float = 40.0
    squeeze_m: float = 0.001
    rises: bool = True
    lost_in: str = ""


def _default_cov(fused: int) -> np.ndarray:
    return np.diag([1e-5] * 3 + [1e-6] * 3)  # 3 mrad / 1 mm


@dataclass
class Script:
    """The scripted world (see the module docstring); ``T_bo`` the object's true start pose (frame b)."""

    T_bo: np.ndarray
    cov_bo: Callable[[int], np.ndarray] = _default_cov  # fused count -> 6x6 (GTSAM order, frame o)
    estimate_period_s: float = 0.2
    estimate_lag_s: float = 0.0
    estimate_offset: np.ndarray = field(default_factory=lambda: np.eye(4))  # T_bo_est = T_bo @ this
    offset_from_state: str = ""  # the offset applies once this state was published ("": always)
    silent_states: tuple[str, ...] = ()
    trajectories: dict[tuple[str, int], str] = field(default_factory=dict)
    grippers: dict[tuple[str, int], str] = field(default_factory=dict)  # "rejected" / "aborted"
    closes: tuple[Close, ...] = (Close(),)
    place_offset_m: tuple[float, float] = (0.0, 0.0)
    offset_places: int | None = None  # the offset applies to the first this many places (None: all)
    # joint states arrive this late (sim s): the newest one shows the arm as it was then, while
    # the command statuses are current (a status overtaking the joint states)
    joint_lag_s: float = 0.0
    robot_present: bool = True
    wrist_camera: bool = False  # wrist observations of the object while at a new view
    in_hand_slip: np.ndarray | None = None  # the held object at inv(T_og) @ this in the hand
    scene: SceneView = field(default_factory=SceneView)  # the other objects and obstacles reported


@dataclass
class _Motion:
    cmd: Command
    P: np.ndarray
    t: np.ndarray
    t_start: float
    speed: float
    ends_s: float
    outcome: str


class FakeRobot:
    """:class:`grasp_executor.ports.Robot` over a :class:`Script`; records what the executor did."""

    def __init__(
        self,
        cfg: ExecutorConfig,
        script: Script,
        grasp_widths: dict[str, float],
        grasp_poses: dict[str, np.ndarray] | None = None,
        fk: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        self.cfg, self.script, self.grasp_widths = cfg, script, grasp_widths
        self.grasp_poses, self.fk = grasp_poses or {}, fk  # T_og by grasp id; q -> T_bg
        if script.in_hand_slip is not None and (fk is None or not self.grasp_poses):
            raise ValueError("Script.in_hand_slip needs grasp_poses and fk")
        self.t = self.wall = 0.0
        self.q = np.asarray(cfg.home_q_rad, dtype=float)
        self.T_bo = np.asarray(script.T_bo, dtype=float).copy()
        self.statuses: list[ExecutorStatus] = []
        self.halts: list[str] = []
        self.trajectories: list[tuple[str, np.ndarray, np.ndarray]] = []  # (state, P, t)
        self.grips: list[tuple[str, float]] = []  # (state, width_m)
        self.commands: list[tuple[str, str]] = []  # (state, "trajectory" / "gripper"), in order sent
        self._results: dict[Command, CommandStatus] = {}
        self._seq = 0
        self._motion: _Motion | None = None
        self._grip: tuple[Command, float, float, str] | None = None  # cmd, ends, width, outcome
        self._gripper = GripperState(0.0, cfg.gripper_open_width_m, 0.0, False, False, False)
        self._close: Close | None = None  # the closing that holds the object
        self._n_closes = 0
        self._state, self._grasp_id, self._seen_states = "", "", set()
        self._estimate: ObjectEstimate | None = None
        self._epoch, self._fused, self._next_estimate_s = 0, 0, 0.0
        self._carrying = False
        self._joint_stamp: float | None = None  # frozen stamp of stale joint states
        self._n_places = 0  # objects set down at the place so far
        self._joint_wall = 0.0  # wall time of the newest joint state
        self._q_hist: list[tuple[float, np.ndarray]] = []  # (sim s, q) per step, for joint_lag_s
        self._stalled = False
        self._wrist: list[float] = []
        self._sent: dict[tuple[str, str], int] = {}

    # ------------------------------------------------------------ inputs
    def wait_for_robot(self) -> bool:
        return self.script.robot_present

    def now(self) -> float:
        return self.t

    def joints(self) -> JointReading | None:
        if not self.script.robot_present:
            return None
        stamp = self.t if self._joint_stamp is None else self._joint_stamp
        lag = self.script.joint_lag_s
        if lag > 0.0 and self._joint_stamp is None:
            past = [(t, q) for t, q in self._q_hist if t <= self.t - lag]
            if past:
                return JointReading(past[-1][1].copy(), past[-1][0], self.wall - self._joint_wall)
        return JointReading(self._q_at(self.t), stamp, self.wall - self._joint_wall)

    def gripper(self) -> GripperState | None:
        return self._gripper

    def estimate(self) -> ObjectEstimate | None:
        return self._estimate

    def wrist_observations_since(self, t_s: float) -> tuple[float, ...]:
        return tuple(t for t in self._wrist if t >= t_s)

    def scene(self) -> SceneView:
        return self.script.scene

    def focus(self, object_id: str) -> None:
        self.focused = object_id  # one scripted object: what a task focused on is only recorded

    def wait(self, ready, timeout_s: float):
        t_end = self.t + timeout_s
        while True:
            r = ready()
            if r:
                return r
            if self.t > t_end:
                return None
            self._step()

    # ------------------------------------------------------------ commands
    def _command(self, kind: str) -> Command:
        self._seq += 1
        self.commands.append((self._state, kind))
        return Command(kind, self._seq)

    def _nth(self, kind: str) -> int:
        n = self._sent.get((kind, self._state), 0)
        self._sent[(kind, self._state)] = n + 1
        return n

    def send_trajectory(self, positions_rad: np.ndarray, times_from_start_s: np.ndarray) -> Command:
        P, t = np.asarray(positions_rad, float), np.asarray(times_from_start_s, float)
        assert P.shape == (len(t), 7) and np.all(np.diff(t) > 0), "malformed trajectory"
        assert np.allclose(P[0], self._q_at(self.t), atol=1e-6), "trajectory does not start at the arm"
        assert self._motion is None, "a trajectory sent while another one runs"
        cmd = self._command("trajectory")
        self.trajectories.append((self._state, P, t))
        outcome = self.script.trajectories.get((self._state, self._nth("trajectory")), "succeeded")
        if outcome in ("rejected", "start_rejected", "stale"):
            why = {"rejected": "scripted rejection", "stale": STALE_REJECTION}.get(outcome, START_REJECTION)
            self._results[cmd] = CommandStatus(self.t, "trajectory", cmd.seq, "rejected", why)
            return cmd
        speed = {"overrun": 0.5, "crawl": 0.1}.get(outcome, 1.0)
        ends = self.t + float(t[-1]) / speed * (0.5 if outcome == "aborted" else 1.0)
        self._motion = _Motion(cmd, P, t, self.t, speed, ends, outcome)
        if outcome == "stale_joints":
            self._joint_stamp = self.t
        elif outcome == "stall":
            self._stalled = True
        return cmd

    def send_gripper(self, width_m: float, max_force_n: float) -> Command:
        assert self._grip is None, "a gripper command sent while another one runs"
        cmd = self._command("gripper")
        self.grips.append((self._state, float(width_m)))
        outcome = self.script.grippers.get((self._state, self._nth("gripper")), "succeeded")
        if outcome in ("rejected", "stale"):
            why = STALE_REJECTION if outcome == "stale" else "scripted rejection"
            self._results[cmd] = CommandStatus(self.t, "gripper", cmd.seq, "rejected", why)
        else:
            self._grip = (cmd, self.t + GRIP_S, float(width_m), outcome)
        return cmd

    def outcome(self, command: Command) -> CommandStatus | None:
        return self._results.get(command)

    def halt(self, failure_class: str) -> None:
        self.halts.append(failure_class)
        m = self._motion
        if m is not None:
            self.q = self._q_at(self.t)
            self._finish(m.cmd, "aborted", "stopped")
        self._joint_stamp, self._stalled = None, False  # the driver answers again
        self._joint_wall = self.wall

    def publish(self, status: ExecutorStatus) -> None:
        self.statuses.append(status)
        prev, self._state = self._state, status.state
        self._seen_states.add(status.state)
        if status.grasp_id:
            self._grasp_id = status.grasp_id
        if status.state in CARRYING_STATES:
            self._carrying = True
        elif self._carrying:  # stopped carrying: the back end opens a new epoch
            self._carrying, self._epoch, self._fused = False, self._epoch + 1, 0
        c = self._close
        if status.state == "checking" and c is not None and c.rises and c.lost_in != "lifting":
            self.T_bo = self.T_bo.copy()
            self.T_bo[2, 3] += self.cfg.lift_height_m
        elif status.state == "attempt_failed" and prev != "verifying_place":
            self.T_bo = np.asarray(self.script.T_bo, dtype=float).copy()  # it lies where it was
            self._close = None

    @property
    def states(self) -> list[str]:
        return [s.state for s in self.statuses]

    # ------------------------------------------------------------ the world
    def _q_at(self, t_s: float) -> np.ndarray:
        m = self._motion
        if m is None:
            return self.q
        tau = (t_s - m.t_start) * m.speed
        return np.array([np.interp(tau, m.t, m.P[:, j]) for j in range(7)])

    def _finish(self, cmd: Command, state: str, reason: str = "") -> None:
        self._results[cmd] = CommandStatus(self.t, cmd.kind, cmd.seq, state, reason)
        if cmd.kind == "trajectory":
            self._motion = None

    def _step(self) -> None:
        self.wall += POLL_S
        assert self.wall < MAX_WALL_S, "the fake robot ran for too long: the executor is stuck"
        if self._stalled:
            return
        self.t += POLL_S
        if self._joint_stamp is None:
            self._joint_wall = self.wall
        m = self._motion
        if self.script.joint_lag_s > 0.0:
            self._q_hist = [*self._q_hist[-200:], (self.t, self._q_at(self.t))]
        if m is not None and self.t >= m.ends_s - 1e-9:
            if m.outcome == "aborted":
                self.q = self._q_at(self.t)
                self._finish(m.cmd, "aborted", "scripted abort")
            else:
                self.q = m.P[-1].copy()
                self._finish(m.cmd, "succeeded")
                self._after_motion()
        if self._grip is not None and self.t >= self._grip[1] - 1e-9:
            self._gripper_done()
        if self.t >= self._next_estimate_s:
            self._next_estimate_s = self.t + self.script.estimate_period_s
            self._publish_estimate()

    def _after_motion(self) -> None:
        c = self._close
        if c is not None and c.lost_in == self._state and self._gripper.contact:
            self._gripper = GripperState(self.t, 0.0, 0.0, False, True, False)

    def _held_pose(self) -> np.ndarray:
        """Where the held object is: with the hand, at ``inv(T_og) @ in_hand_slip`` from it."""
        T_og = np.asarray(self.grasp_poses[self._grasp_id], dtype=float)
        return self.fk(self.q) @ np.linalg.inv(T_og) @ np.asarray(self.script.in_hand_slip, dtype=float)

    def _gripper_done(self) -> None:
        cmd, _, width, outcome = self._grip
        self._grip = None
        if outcome == "aborted":
            self._finish(cmd, "aborted", "scripted abort")
            return
        if width >= self._gripper.width_m or width >= self.cfg.gripper_open_width_m - 1e-9:
            self._gripper = GripperState(self.t, width, 0.0, False, False, False)
            if self._close is not None and self._state != "closing":  # let go of it
                if self._state == "placing" and self.script.in_hand_slip is not None:
                    self._n_places += 1
                    self.T_bo = self._held_pose()
                    self.T_bo[2, 3] = self.script.T_bo[2, 3]  # it drops onto the table
                elif self._state == "placing":
                    x, y, _ = self.cfg.place_xyz_m
                    dx, dy = self.script.place_offset_m
                    if self.script.offset_places is not None and self._n_places >= self.script.offset_places:
                        dx = dy = 0.0
                    self._n_places += 1
                    self.T_bo = self.T_bo.copy()
                    self.T_bo[:3, 3] = (x + dx, y + dy, self.script.T_bo[2, 3])
                self._close = None
        else:
            closes = self.script.closes
            c = closes[min(self._n_closes, len(closes) - 1)]
            self._n_closes += 1
            w = c.width_m if c.width_m is not None else self.grasp_widths[self._grasp_id] - c.squeeze_m
            self._gripper = GripperState(self.t, w, c.force_n if c.contact else 0.0, c.contact, True, False)
            self._close = c if c.contact and c.width_m is None else None
        self._finish(cmd, "succeeded")

    def _publish_estimate(self) -> None:
        s = self.script
        if self._carrying or self._state in s.silent_states:
            return
        if self._state == "new_view" and s.wrist_camera and self._motion is None:
            self._wrist.append(self.t)
        self._fused += 1
        off = (
            s.estimate_offset
            if (not s.offset_from_state or s.offset_from_state in self._seen_states)
            else None
        )
        T = self.T_bo if off is None else self.T_bo @ off
        if self._state == "checking_in_hand" and self._close is not None and s.in_hand_slip is not None:
            T = self._held_pose()
        self._estimate = ObjectEstimate(
            stamp_s=self.t - s.estimate_lag_s,
            object_id=self.cfg.object_id,
            T_bo=T.copy(),
            cov_bo=np.asarray(s.cov_bo(self._fused), dtype=float),
            epoch=self._epoch,
            observations_fused=self._fused,
        )
