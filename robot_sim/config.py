"""Simulator configuration: frozen dataclasses whose defaults run with no file.

Units are in the field names (m, rad, s, Hz, N, kg). Positions and poses are in the
robot base frame ``b`` (= world; the Panda base sits at the origin, table top at z = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CameraConfig", "ObjectSpawn", "SimConfig", "PANDA_READY_Q_RAD"]

PANDA_READY_Q_RAD = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


@dataclass(frozen=True)
class CameraConfig:
    """One fixed depth camera looking from ``eye_m`` at ``target_m`` (base frame).

    Axial depth noise: ``sigma_z = noise_sigma0_m + noise_k_per_m * (z - noise_z0_m)^2``.
    ``extrinsic_sigma_*`` is the calibration uncertainty published with T_bc (GTSAM order,
    right perturbation); with ``extrinsic_error_enabled`` the published T_bc is the true
    pose times one seeded sample of that error (a fixed calibration error).
    """

    camera_id: str = "fixed"
    width_px: int = 320
    height_px: int = 240
    fov_y_deg: float = 45.0
    rate_hz: float = 5.0
    eye_m: tuple[float, float, float] = (1.05, 0.0, 0.55)
    target_m: tuple[float, float, float] = (0.5, 0.0, 0.05)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    near_m: float = 0.1
    far_m: float = 3.0
    noise_sigma0_m: float = 0.0012
    noise_k_per_m: float = 0.0019
    noise_z0_m: float = 0.4
    noise_enabled: bool = True
    extrinsic_sigma_t_m: float = 0.002
    extrinsic_sigma_r_rad: float = 0.002
    extrinsic_error_enabled: bool = False

    def __post_init__(self) -> None:
        _check(bool(self.camera_id), "camera_id must not be empty")
        _check(self.width_px > 0 and self.height_px > 0, "image size must be positive")
        _check(0.0 < self.fov_y_deg < 180.0, f"fov_y_deg must be in (0, 180): {self.fov_y_deg}")
        _check(self.rate_hz > 0.0, "camera rate_hz must be positive")
        _check(0.0 < self.near_m < self.far_m, "camera needs 0 < near_m < far_m")
        _check(
            len(self.eye_m) == 3 and len(self.target_m) == 3 and len(self.up) == 3,
            "eye_m, target_m, up must have 3 components",
        )
        _check(self.noise_sigma0_m >= 0.0 and self.noise_k_per_m >= 0.0, "noise must be >= 0")
        _check(
            self.extrinsic_sigma_t_m > 0.0 and self.extrinsic_sigma_r_rad > 0.0,
            "extrinsic sigmas must be positive (they form a covariance)",
        )


@dataclass(frozen=True)
class ObjectSpawn:
    """Where an object (``messages.objects`` model id) is spawned: base-frame pose.

    The seeded randomisation adds x, y ~ U(+-randomize_xy_m) and yaw ~ U(+-randomize_yaw_rad).
    """

    object_id: str = "box_a"
    xyz_m: tuple[float, float, float] = (0.5, 0.0, 0.055)
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.4)
    randomize_xy_m: float = 0.0
    randomize_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        _check(len(self.xyz_m) == 3 and len(self.rpy_rad) == 3, "xyz_m/rpy_rad need 3 values")
        _check(
            self.randomize_xy_m >= 0.0 and self.randomize_yaw_rad >= 0.0,
            "randomisation ranges must be >= 0",
        )


@dataclass(frozen=True)
class SimConfig:
    """The simulated world: physics, Panda, gripper, table, objects and cameras."""

    physics_hz: float = 240.0
    real_time_factor: float = 1.0
    joint_state_rate_hz: float = 100.0
    clock_rate_hz: float = 100.0
    truth_rate_hz: float = 10.0
    seed: int = 0
    settle_s: float = 0.5  # physics run after spawn (before time 0) so objects come to rest
    solver_iterations: int = 150
    home_q_rad: tuple[float, ...] = PANDA_READY_Q_RAD
    home_gripper_width_m: float = 0.08
    objects: tuple[ObjectSpawn, ...] = (ObjectSpawn(),)
    cameras: tuple[CameraConfig, ...] = (CameraConfig(),)
    # Table: a static box whose top is the plane z = 0.
    table_x_range_m: tuple[float, float] = (-0.4, 1.0)
    table_y_range_m: tuple[float, float] = (-0.7, 0.7)
    table_thickness_m: float = 0.05
    table_lateral_friction: float = 0.6
    # Arm position control (pybullet motor gains) and trajectory acceptance.
    arm_position_gain: float = 0.3
    arm_velocity_gain: float = 1.0
    trajectory_start_tolerance_rad: float = 0.05
    trajectory_velocity_margin: float = 1.05  # accept up to this factor x URDF velocity limit
    trajectory_goal_tolerance_rad: float = 0.01
    trajectory_goal_time_tolerance_s: float = 1.0
    # Gripper (Franka Hand): symmetric fingers, width = sum of both finger joints.
    gripper_max_width_m: float = 0.08
    gripper_max_force_n: float = 70.0
    gripper_speed_mps: float = 0.1  # rate of change of the width
    gripper_width_tolerance_m: float = 0.002  # |width - target| below this = reached
    gripper_stall_time_s: float = 0.1  # not moving for this long while short of target
    finger_coupling_max_force_n: float = 100.0  # gear constraint keeping the fingers symmetric
    finger_lateral_friction: float = 1.0
    finger_spinning_friction: float = 0.1
    object_spinning_friction: float = 0.01
    object_rolling_friction: float = 0.0

    def __post_init__(self) -> None:
        _check(self.physics_hz > 0.0, f"physics_hz must be positive: {self.physics_hz}")
        _check(self.real_time_factor > 0.0, "real_time_factor must be positive")
        for name in ("joint_state_rate_hz", "clock_rate_hz", "truth_rate_hz"):
            _check(getattr(self, name) > 0.0, f"{name} must be positive")
        _check(self.settle_s >= 0.0, "settle_s must be >= 0")
        _check(self.solver_iterations > 0, "solver_iterations must be positive")
        _check(len(self.home_q_rad) == 7, f"home_q_rad needs 7 values, got {len(self.home_q_rad)}")
        _check(
            0.0 <= self.home_gripper_width_m <= self.gripper_max_width_m,
            "home_gripper_width_m outside [0, gripper_max_width_m]",
        )
        ids = [o.object_id for o in self.objects]
        _check(len(set(ids)) == len(ids), f"object ids must be unique: {ids}")
        cams = [c.camera_id for c in self.cameras]
        _check(len(set(cams)) == len(cams), f"camera ids must be unique: {cams}")
        _check(self.table_x_range_m[0] < self.table_x_range_m[1], "empty table_x_range_m")
        _check(self.table_y_range_m[0] < self.table_y_range_m[1], "empty table_y_range_m")
        _check(self.table_thickness_m > 0.0, "table_thickness_m must be positive")
        _check(self.trajectory_velocity_margin >= 1.0, "trajectory_velocity_margin must be >= 1")
        _check(self.trajectory_goal_tolerance_rad > 0.0, "goal tolerance must be positive")
        _check(
            self.gripper_max_force_n > 0.0 and self.gripper_speed_mps > 0.0,
            "gripper force and speed must be positive",
        )
