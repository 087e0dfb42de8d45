"""Simulator configuration: frozen dataclasses whose defaults run with no file.

The simulator builds what ``[hardware]`` describes (arm, hand, table) and what ``[scenario]``
holds (objects, cameras); ``[sim]`` are the driver's rates and command policy, and
``[sim.advanced]`` the physics tuning. Units are in the field names (m, rad, s, Hz, N, kg).
Positions and poses are in the robot base frame ``b`` (= world; the Panda base sits at the
origin, table top at z = 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from messages.hardware import HardwareConfig
from messages.scenario import ScenarioConfig
from messages.validate import require as _check

__all__ = ["SimAdvanced", "SimConfig"]


@dataclass(frozen=True)
class SimAdvanced:
    """``[sim.advanced]``: physics, placement and actuator tuning of the simulated world."""

    physics_hz: float = 240.0
    settle_s: float = 0.5  # physics run after spawn (before time 0) so objects come to rest
    solver_iterations: int = 150
    # Object placement (robot_sim.scenario.resolve_spawns): footprints stay
    # ScenarioConfig.spawn_clearance_m apart, clear of the robot-base square |x| < keep_out[0],
    # |y| < keep_out[1], and on the table.
    spawn_keep_out_half_xy_m: tuple[float, float] = (0.25, 0.25)
    # Resting objects start this far above the table: PyBullet mesh bodies rest ~1 mm above
    # their support (collision margin), so with 0.001 they start at rest.
    spawn_drop_m: float = 0.001
    spawn_max_tries: int = 2000  # random draws per object before giving up
    table_lateral_friction: float = 0.6
    # Arm position control (pybullet motor gains) and trajectory acceptance.
    arm_position_gain: float = 0.3
    arm_velocity_gain: float = 1.0
    trajectory_start_tolerance_rad: float = 0.05
    trajectory_velocity_margin: float = 1.05  # accept up to this factor x URDF velocity limit
    trajectory_goal_tolerance_rad: float = 0.01
    trajectory_goal_time_tolerance_s: float = 1.0
    # Gripper (Franka Hand): symmetric fingers, width = sum of both finger joints. A gripper
    # command that never settles is aborted after gripper_timeout_s.
    gripper_timeout_s: float = 4.0
    gripper_speed_mps: float = 0.1  # rate of change of the width
    gripper_width_tolerance_m: float = 0.002  # |width - target| below this = reached
    gripper_stall_time_s: float = 0.1  # not moving for this long while short of target
    finger_coupling_max_force_n: float = 100.0  # gear constraint keeping the fingers symmetric
    finger_lateral_friction: float = 1.0
    finger_spinning_friction: float = 0.1
    object_spinning_friction: float = 0.01
    # Rolling resistance (m: the lever arm of the resisting torque per newton of normal force;
    # Bullet multiplies it by the other body's lateral friction, 0.6 on the table: 0.3 mm, a
    # rolling resistance coefficient of 0.012 for a 25 mm radius). At 0 a 24-sided bottle on its
    # side, nudged at 60 mm/s, gained speed on the level table (53 -> 109 mm/s in 5 s: Bullet's
    # facet contacts add energy) and rolled off it; held-out bottle_e, set down on its side, rolled
    # away from the place (509c6fa and b1c052c). At 0.0005 the same nudge stops within 7-37 mm
    # (tests/unit/test_sim_world.py).
    object_rolling_friction: float = 0.0005

    def __post_init__(self) -> None:
        _check(self.physics_hz > 0.0, f"physics_hz must be positive: {self.physics_hz}")
        _check(self.gripper_timeout_s > 0.0, "gripper_timeout_s must be positive")
        _check(self.settle_s >= 0.0, "settle_s must be >= 0")
        _check(self.solver_iterations > 0, "solver_iterations must be positive")
        for name in ("finger_lateral_friction", "finger_spinning_friction", "object_spinning_friction",
                     "object_rolling_friction"):  # fmt: skip
            _check(getattr(self, name) >= 0.0, f"{name} must be >= 0")
        _check(min(self.spawn_keep_out_half_xy_m) >= 0.0, "spawn_keep_out_half_xy_m must be >= 0")
        _check(self.spawn_drop_m >= 0.0, "spawn_drop_m must be >= 0")
        _check(self.spawn_max_tries >= 1, "spawn_max_tries must be >= 1")
        _check(self.trajectory_velocity_margin >= 1.0, "trajectory_velocity_margin must be >= 1")
        _check(self.trajectory_goal_tolerance_rad > 0.0, "goal tolerance must be positive")
        _check(self.gripper_speed_mps > 0.0, "gripper_speed_mps must be positive")


@dataclass(frozen=True)
class SimConfig:
    """The simulated robot driver: the shared ``[hardware]`` and ``[scenario]``, ``[sim]`` (the
    rates it publishes at, the real-time factor and its command policy) and ``[sim.advanced]``.

    Command policy: a command stamped more than ``max_command_age_s`` before the sim time it
    arrives at is rejected as stale (never execute a command meant for a state long gone); a
    trajectory stamped in the future starts at its stamp (the arm holds until then); stamp 0
    means "now".
    """

    hardware: HardwareConfig = field(default_factory=HardwareConfig)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    real_time_factor: float = 1.0
    joint_state_rate_hz: float = 100.0
    clock_rate_hz: float = 100.0
    truth_rate_hz: float = 10.0
    max_command_age_s: float = 0.5
    home_gripper_width_m: float = 0.08
    advanced: SimAdvanced = field(default_factory=SimAdvanced)

    def __post_init__(self) -> None:
        _check(self.max_command_age_s > 0.0, "max_command_age_s must be positive")
        _check(self.real_time_factor > 0.0, "real_time_factor must be positive")
        for name in ("joint_state_rate_hz", "clock_rate_hz", "truth_rate_hz"):
            _check(getattr(self, name) > 0.0, f"{name} must be positive")
        _check(
            0.0 <= self.home_gripper_width_m <= self.hardware.hand.max_width_m,
            "home_gripper_width_m outside [0, hardware.hand.max_width_m]",
        )
