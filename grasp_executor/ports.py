"""The ports the pick sequence stands on: the robot (with its perception) and the planner.

:class:`Robot` is what a pick needs of the world, in sim time: the newest inputs (joints,
gripper, the object's estimate, when the wrist camera saw it), commands (a timed joint
trajectory, a gripper command, a halt) and their outcomes, the executor status it publishes,
and one wait. The Zenoh node (:mod:`grasp_executor.node`) implements it over the robot driver's
topics; ``tests/support/fake_robot.py`` implements it with a scripted world. Nothing here
knows about Zenoh, message keys or sequence numbers on a wire.

:class:`Planner` is the executor's own planning scene seen from the pick (selection, the
closed-loop approach, the lift, the place, the next wrist view); :mod:`grasp_executor.planner`
implements it with PyBullet + OMPL.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol, TypeVar

import numpy as np

from messages.types import CommandStatus, ExecutorStatus, GripperState, ObjectEstimate, SceneObstacles

__all__ = ["Approach", "Command", "JointReading", "Planner", "Robot", "SceneView", "ViewPath"]

T = TypeVar("T")


@dataclass(frozen=True, eq=False)
class JointReading:
    """The newest arm joint state: ``q_rad`` (7,) the arm joints, ``stamp_s`` its sim-time stamp,
    ``wall_age_s`` the wall seconds since it arrived (a stalled robot also stops the sim clock,
    so only the wall clock sees that joint states stopped)."""

    q_rad: np.ndarray
    stamp_s: float
    wall_age_s: float


@dataclass(frozen=True, eq=False)
class SceneView:
    """What else the estimator sees on the table: the newest estimate of every other object
    (``neighbours``, by object id) and each camera's newest unknown-obstacle report that is
    recent enough (``obstacles``)."""

    neighbours: Mapping[str, ObjectEstimate] = field(default_factory=dict)
    obstacles: tuple[SceneObstacles, ...] = ()


class Command(NamedTuple):
    """A command sent to the robot: ``kind`` "trajectory" or "gripper", ``seq`` its number."""

    kind: str
    seq: int


class Robot(Protocol):
    """The robot, its gripper and the estimator's output, as one pick uses them (sim time)."""

    def wait_for_robot(self) -> bool:
        """True once sim time and a joint state are known; False when none came within the
        startup timeout (measured in wall time: without a robot there is no sim clock)."""
        ...

    def now(self) -> float:
        """Sim time (s); 0.0 before the first clock."""
        ...

    def joints(self) -> JointReading | None:
        """The newest arm joint state, or None before the first."""
        ...

    def gripper(self) -> GripperState | None:
        """The newest gripper state (width m, force N, contact), or None before the first."""
        ...

    def estimate(self) -> ObjectEstimate | None:
        """The newest estimate of the executor's object (frame b), or None before the first."""
        ...

    def wrist_observations_since(self, t_s: float) -> tuple[float, ...]:
        """Stamps (sim s, oldest first) of the wrist camera's observations of the object since
        ``t_s``; () without a wrist camera."""
        ...

    def focus(self, object_id: str) -> None:
        """From now on :meth:`estimate` and :meth:`wrist_observations_since` are of ``object_id``
        (a task picks one object after another); "" = none (every estimate a neighbour)."""
        ...

    def scene(self) -> SceneView:
        """The other objects and the unknown obstacles the estimator reports (sim time: an
        obstacle report older than ``executor.advanced.scene.obstacle_max_age_s`` is left out)."""
        ...

    def wait(self, ready: Callable[[], T | None], timeout_s: float) -> T | None:
        """Wait until ``ready()`` returns a true value (returned), re-evaluated whenever an input
        arrives and at least every 50 ms; None after ``timeout_s`` of sim time. Raises
        ExecutionError("stopped") when the process is stopping. ``ready`` may raise."""
        ...

    def send_trajectory(self, positions_rad: np.ndarray, times_from_start_s: np.ndarray) -> Command:
        """Command the arm along ``positions_rad`` (N, 7) at ``times_from_start_s`` (N,), now."""
        ...

    def send_gripper(self, width_m: float, max_force_n: float) -> Command:
        """Command the fingers to ``width_m`` with at most ``max_force_n``."""
        ...

    def outcome(self, command: Command) -> CommandStatus | None:
        """The command's final status (rejected, succeeded or aborted, with the reason), or
        None while it is pending or running."""
        ...

    def halt(self, failure_class: str) -> None:
        """Stop the robot now (it cancels any trajectory and holds position); counted per class."""
        ...

    def publish(self, status: ExecutorStatus) -> None:
        """Publish the executor's status (kept and re-sent as a heartbeat by the node)."""
        ...


class Approach(Protocol):
    """The closed-loop approach of one grasp (:class:`grasp_executor.closed_loop.ApproachController`)."""

    @property
    def complete(self) -> bool: ...

    def start(
        self,
        T_bo_plan: np.ndarray,
        cov_o_plan: np.ndarray,
        q_start: np.ndarray,
        cov_calib_plan: np.ndarray | None = None,
    ) -> None: ...

    def update(
        self,
        T_bo_hat: np.ndarray,
        cov_o: np.ndarray,
        q_current: np.ndarray,
        cov_calib: np.ndarray | None = None,
    ): ...

    def report(self) -> dict: ...


class ViewPath(NamedTuple):
    """A wrist view and the joint path to it: ``waypoints_q`` (N, 7) rad, ``std_post_g`` (6,)
    the predicted grasp-frame std there (rad, m)."""

    waypoints_q: np.ndarray
    std_post_g: np.ndarray


class Planner(Protocol):
    """The executor's own model of the scene (frame b), as the pick sequence uses it.

    ``select`` raises ExecutionError ("no_plan", "too_uncertain" or "unreachable") when no grasp
    is left; the others return None (or a PlacePlan with a reason) when they find no motion.
    """

    def select(self, est: ObjectEstimate, q_rad: np.ndarray, min_p_success: float | None = None):
        """The chosen :class:`grasp_executor.selection.Selection` for estimate ``est`` from ``q_rad``
        (grasps below ``min_p_success`` refused; default the configured threshold)."""
        ...

    def update_scene(
        self, view: SceneView, T_bo_target: np.ndarray | None, q_rad: np.ndarray, width_m: float
    ) -> str:
        """Put ``view`` into the planning scene (the neighbours at their estimates with margins
        from their covariances, the obstacle boxes; the target at ``T_bo_target`` keeps its own
        place; what the arm at ``q_rad`` with the fingers at ``width_m`` touches is left out),
        replacing the previous view; a one-line summary for the log."""
        ...

    def clear_scene(self) -> None:
        """Take out of the planning scene what :meth:`update_scene` put in (another object's
        planner takes over the scene)."""
        ...

    def approach(self, grasp) -> Approach:
        """A closed-loop approach controller for ``grasp`` (a Grasp of the database)."""
        ...

    def onto_limits(self, q_rad: np.ndarray) -> np.ndarray:
        """``q_rad`` with a joint a hair past its limit (a measured state held at a limit) put on
        the limit: a trajectory must not start outside the limits."""
        ...

    def lift_path(self, q_rad: np.ndarray, width_m: float) -> np.ndarray | None:
        """Straight up by ``lift_height_m`` from ``q_rad`` with the fingers at ``width_m``."""
        ...

    def retreat_path(self, q_rad: np.ndarray, width_m: float) -> np.ndarray | None:
        """Straight back along -z_g by ``pregrasp_offset_m`` from ``q_rad`` (the fingers at
        ``width_m``): out of a grasp the way its approach came in."""
        ...

    def hold(self, grasp, T_og: np.ndarray | None = None) -> None:
        """The object is in the hand from now on (held at ``grasp``; at ``T_og`` when the held
        object was seen elsewhere in the hand)."""
        ...

    def in_hand_offset(self, grasp, q_rad: np.ndarray, seen: ObjectEstimate):
        """The held object's sighting ``seen`` against ``grasp``, the hand at ``q_rad``: a
        :class:`grasp_executor.in_hand.InHandOffset` (up to the object's symmetries)."""
        ...

    def plan_place(self, T_og: np.ndarray, T_bo_before: np.ndarray, q_rad: np.ndarray, held_width_m: float):
        """A :class:`grasp_executor.place.PlacePlan` for the held object (``ok`` or a reason)."""
        ...

    def plan_descent_rest(self, plan, q_rad: np.ndarray, held_width_m: float):
        """The rest of ``plan`` after a halt in its descent, from ``q_rad``: a PlacePlan whose
        transit is ``q_rad`` alone (``ok`` or a reason)."""
        ...

    def release(self, T_bo: np.ndarray) -> None:
        """The held object was let go at ``T_bo`` (frame b)."""
        ...

    def forget_held(self) -> None:
        """If the object is still held in the model, remove it: where it is now is unknown."""
        ...

    def grasp_failed(self, grasp, failure_class: str) -> None:
        """``grasp`` was executed and failed (``failure_class``: blocked, missed, ...): the next
        selections do not choose it, nor a grasp next to it on the object, again."""
        ...

    def best_by_quality(self):
        """The database's best grasp by quality (the wrist view's target before any selection)."""
        ...

    def view_path(self, est: ObjectEstimate, grasp, q_rad: np.ndarray) -> ViewPath | None:
        """The best reachable wrist view for ``grasp`` under ``est`` with a planned path from
        ``q_rad``, or None when none is reachable."""
        ...
