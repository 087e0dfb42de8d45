"""Configuration of the grasp executor (frozen dataclasses; defaults run with no file).

The executor reads the shared ``[hardware]`` (the arm's home and limits, the hand's geometry and
TCP, the table: :mod:`messages.hardware`) and ``[scenario]`` (the target object, the place pose,
the cameras: :mod:`messages.scenario`); ``[executor]`` holds what a user sets for a pick (forces,
speeds, attempts, safety deadlines, place tolerance, the wrist camera to look again with) and
``[executor.advanced]`` the tuning of its parts (:class:`ExecutorAdvanced`).

Units are in the field names (m, rad, s, N, Hz). Frames follow DESIGN.md: ``b`` robot base
(= world, Panda base at the origin), ``o`` object, ``g`` grasp/TCP frame (z_g approach, y_g
closing; see ``messages.hardware.HandDescription``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from grasp_executor.config_approach import ApproachConfig, ViewPlanningConfig
from grasp_executor.config_grasps import GraspDBConfig, GraspGenConfig, UncertaintyConfig
from grasp_executor.config_motion import (
    PLANNER_NAMES,
    CollisionConfig,
    IKConfig,
    OmplPlannerConfig,
    SceneConfig,
    SelectionConfig,
)
from grasp_executor.task_spec import Task, parse_task, place_spots
from messages.hardware import HardwareConfig
from messages.scenario import ScenarioConfig
from messages.validate import require as _check

__all__ = [
    "PLANNER_NAMES",
    "ApproachConfig",
    "CollisionConfig",
    "ExecutorAdvanced",
    "ExecutorConfig",
    "GraspDBConfig",
    "GraspGenConfig",
    "IKConfig",
    "OmplPlannerConfig",
    "SceneConfig",
    "SelectionConfig",
    "UncertaintyConfig",
    "ViewPlanningConfig",
]


@dataclass(frozen=True)
class ExecutorAdvanced:
    """``[executor.advanced]``: the tuning of the executor's parts.

    ``trajectory_rate_hz``: the sampling of time-parameterised trajectories. ``table_padding_m``:
    the planning scene's table box grows by this on every side (a safety margin; the hardware's
    table is the true one).
    """

    trajectory_rate_hz: float = 100.0
    table_padding_m: float = 0.0
    grasp_gen: GraspGenConfig = field(default_factory=GraspGenConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    planner: OmplPlannerConfig = field(default_factory=OmplPlannerConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)
    grasp_db: GraspDBConfig = field(default_factory=GraspDBConfig)
    approach: ApproachConfig = field(default_factory=ApproachConfig)
    view: ViewPlanningConfig = field(default_factory=ViewPlanningConfig)

    def __post_init__(self) -> None:
        _check(self.trajectory_rate_hz >= 20.0, "trajectory_rate_hz must be >= 20")
        _check(self.table_padding_m >= 0.0, "table_padding_m must be >= 0")


@dataclass(frozen=True)
class ExecutorConfig:
    """The grasp executor: the shared ``[hardware]`` and ``[scenario]``, ``[executor]`` and
    ``[executor.advanced]``.

    Safety: halt and hold (robot/stop) when the newest joint state is older than
    ``joint_state_deadline_s`` (sim s) while moving, or when the estimate an approach starts from is
    older than ``estimate_deadline_s`` (during the approach an estimate that goes stale, the hand
    hiding the object, stops the corrections: the approach ends on the last one); abort an execution
    still running at ``overrun_factor`` x its planned time + ``overrun_slack_s``. Before planning
    (robot at rest) a stale estimate is not yet a failure: wait up to ``estimate_fresh_wait_s`` (sim
    s) for a fresh one, then halt "stale_estimate". After a verified grasp, with ``place``, carry
    the object to the scenario's place pose and set it down; the place counts when the re-perceived
    object lies within ``place_tolerance_m`` of it. At the pre-place the arm waits up to
    ``in_hand_check_s`` (sim s; 0 = never) for the cameras to see the held object and, when it lies
    in the hand measurably away from the grasp (by more than 3 standard deviations of that estimate,
    at most ``max_in_hand_correction_m`` / ``max_in_hand_correction_rad``: beyond that the sighting
    is distrusted), sets it down from where it is seen. ``wrist_camera_id`` ("" = none): the
    scenario camera the executor moves to the next-best view after a failed attempt.
    """

    hardware: HardwareConfig = field(default_factory=HardwareConfig)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    pregrasp_offset_m: float = 0.10  # back-off along -z_g from the grasp pose
    lift_height_m: float = 0.15  # along +z_b after closing
    gripper_open_width_m: float = 0.08
    grasp_force_n: float = 40.0
    velocity_fraction: float = 0.5  # of joint_vmax for joint-space moves
    acceleration_fraction: float = 0.5  # of joint_amax
    cartesian_velocity_fraction: float = 0.2  # approach / lift moves (slower, near contact)
    min_estimate_observations: int = 3  # fused observations before planning a grasp
    success_width_band_m: float = 0.008  # |measured - expected width| tolerated at closure
    min_rise_fraction: float = 0.5  # object must rise >= this x lift_height
    # after the lift: fail "unverified" when no estimate shows the object risen (True), or accept
    # the gripper's evidence (width still in the band, contact) when the hand hides it (False)
    lift_check_needs_estimate: bool = False
    max_attempts: int = 3
    joint_state_deadline_s: float = 0.25
    estimate_deadline_s: float = 3.0
    estimate_fresh_wait_s: float = 5.0
    overrun_factor: float = 1.1
    overrun_slack_s: float = 0.5
    place: bool = True
    place_tolerance_m: float = 0.02
    # how far the place may turn from the scenario's place yaw when that yaw has no plan
    place_yaw_tolerance_rad: float = math.pi
    # the held object seen at the pre-place corrects the descent (a grasp that slipped in the hand)
    in_hand_check_s: float = 3.0
    max_in_hand_correction_m: float = 0.04
    max_in_hand_correction_rad: float = 0.6
    wrist_camera_id: str = ""
    # the task (grasp_executor.task_spec): "" the scenario's target, "pick ID [ID ...]", "clear";
    # every object after the first is set down at its own spot: a grid of place_spacing_m in
    # place_region_xy_m = (x_min, x_max, y_min, y_max) through the scenario's place pose
    task: str = ""
    place_spacing_m: float = 0.1
    # (a row at y = -0.30: the fixed camera sees y = -0.40 only for x <= 0.45, and objects 10 cm
    # apart along its view hide each other)
    place_region_xy_m: tuple[float, float, float, float] = (0.35, 0.65, -0.30, -0.30)
    # clear: the next object is the one with the fewest estimated neighbours this close (m)
    clear_crowd_radius_m: float = 0.1
    advanced: ExecutorAdvanced = field(default_factory=ExecutorAdvanced)

    def __post_init__(self) -> None:
        for name in ("velocity_fraction", "acceleration_fraction", "cartesian_velocity_fraction"):
            _check(0.0 < getattr(self, name) <= 1.0, f"{name} must be in (0, 1]")
        _check(self.pregrasp_offset_m > 0, "pregrasp_offset_m must be > 0")
        _check(self.lift_height_m > 0, "lift_height_m must be > 0")
        _check(
            0.0 < self.gripper_open_width_m <= self.hardware.hand.max_width_m,
            "gripper_open_width_m must be in (0, hardware.hand.max_width_m]",
        )
        _check(self.grasp_force_n > 0, "grasp_force_n must be > 0")
        _check(self.min_estimate_observations >= 1, "min_estimate_observations must be >= 1")
        _check(self.success_width_band_m > 0, "success_width_band_m must be > 0")
        _check(0.0 < self.min_rise_fraction <= 1.0, "min_rise_fraction must be in (0, 1]")
        _check(self.max_attempts >= 1, "max_attempts must be >= 1")
        _check(self.joint_state_deadline_s > 0, "joint_state_deadline_s must be > 0")
        _check(self.estimate_deadline_s > 0, "estimate_deadline_s must be > 0")
        _check(self.estimate_fresh_wait_s >= 0, "estimate_fresh_wait_s must be >= 0")
        _check(self.overrun_factor >= 1.0, "overrun_factor must be >= 1")
        _check(self.overrun_slack_s >= 0.0, "overrun_slack_s must be >= 0")
        _check(self.place_tolerance_m > 0, "place_tolerance_m must be > 0")
        _check(0.0 <= self.place_yaw_tolerance_rad <= math.pi, "place_yaw_tolerance_rad must be in [0, pi]")
        _check(self.in_hand_check_s >= 0.0, "in_hand_check_s must be >= 0 (0: no check)")
        _check(self.max_in_hand_correction_m > 0.0, "max_in_hand_correction_m must be > 0")
        _check(
            0.0 < self.max_in_hand_correction_rad <= math.pi, "max_in_hand_correction_rad must be in (0, pi]"
        )
        if self.wrist_camera_id:
            self.scenario.camera(self.wrist_camera_id)  # ValueError naming the known cameras
        _check(
            len(self.place_region_xy_m) == 4 and all(math.isfinite(v) for v in self.place_region_xy_m),
            "place_region_xy_m needs 4 finite values (x_min, x_max, y_min, y_max)",
        )
        _check(self.place_spacing_m > 0, "place_spacing_m must be > 0")
        _check(self.clear_crowd_radius_m >= 0, "clear_crowd_radius_m must be >= 0")
        task = self.parsed_task  # ValueError naming the problem (unknown ids: the known ones)
        if not task.single:
            place_spots(self.place_xyz_m, self.place_region_xy_m, self.place_spacing_m, len(task.object_ids))

    @property
    def parsed_task(self) -> Task:
        """The task (:func:`grasp_executor.task_spec.parse_task`) over the scenario's objects."""
        return parse_task(self.task, [o.object_id for o in self.scenario.objects], self.object_id)

    # the shared tables, under the names the executor's modules read
    @property
    def object_id(self) -> str:
        """The object model to pick: the scenario's target."""
        return self.scenario.target

    @property
    def home_q_rad(self) -> tuple[float, ...]:
        return self.hardware.arm.home_q_rad

    @property
    def place_xyz_m(self) -> tuple[float, float, float]:
        return self.scenario.place_xyz_m

    @property
    def place_yaw_rad(self) -> float:
        return self.scenario.place_yaw_rad

    def table_box_m(self) -> tuple[np.ndarray, np.ndarray]:
        """(min xyz, max xyz) of the planning scene's table box (frame b, m): the hardware's table
        grown by ``advanced.table_padding_m``."""
        t, pad = self.hardware.table, self.advanced.table_padding_m
        return np.asarray(t.min_xyz_m) - pad, np.asarray(t.max_xyz_m) + pad

    def vmax_rad_s(self, fraction: float | None = None) -> np.ndarray:
        """Joint velocity limits used for planning: ``fraction`` (default velocity_fraction)."""
        f = self.velocity_fraction if fraction is None else fraction
        return f * np.asarray(self.hardware.arm.joint_vmax_rad_s, dtype=float)

    def amax_rad_s2(self) -> np.ndarray:
        """Joint acceleration limits used for planning (acceleration_fraction x datasheet)."""
        return self.acceleration_fraction * np.asarray(self.hardware.arm.joint_amax_rad_s2, dtype=float)
