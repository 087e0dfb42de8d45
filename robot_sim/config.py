"""Simulator configuration: frozen dataclasses whose defaults run with no file.

Units are in the field names (m, rad, s, Hz, N, kg). Positions and poses are in the
robot base frame ``b`` (= world; the Panda base sits at the origin, table top at z = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from messages.validate import require as _check
from robot_sim.depth_noise import DepthNoiseConfig

__all__ = ["CameraConfig", "ObjectSpawn", "SimConfig", "PANDA_READY_Q_RAD"]

PANDA_READY_Q_RAD = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)


@dataclass(frozen=True)
class CameraConfig:
    """One depth camera: fixed in the world or mounted on a robot link.

    Pose: with ``mount = "world"`` the camera sits at ``eye_m`` looking at ``target_m``
    (base frame, ``up`` is image-up). Otherwise ``mount`` names a robot link (e.g.
    ``"panda_hand"``) and the optical frame sits at ``mount_xyz_m`` / ``mount_rpy_rad`` in
    that link's frame (URDF fixed-axis roll-pitch-yaw, R = Rz Ry Rx); T_bc at each frame is
    the link's forward kinematics at the frame's stamp times that mount. The default mount
    is a wrist camera 5 cm beside the hand axis (hand +x), 4 cm along it, looking along the
    approach axis (optical z = hand z).

    Intrinsics: ``intrinsics_px = (fx, fy, cx, cy)`` (px, OpenCV: integer pixel centres), or
    empty to derive square pixels and a centred axis from ``fov_y_deg``.

    ``renderer``: ``"raycast"`` (Open3D ray casting of the link meshes at a physics
    snapshot, any thread) or ``"tiny"`` (PyBullet TinyRenderer, current state only).

    ``noise``: the depth sensor model (:mod:`robot_sim.depth_noise`; ``DepthNoiseConfig.perfect()``
    for exact depth).
    ``extrinsic_sigma_*`` is the calibration uncertainty published with T_bc (GTSAM order,
    right perturbation). Calibration error: the published extrinsic is the true one times
    ``T(calib_error_xyz_m, calib_error_rpy_rad)`` (camera frame, right-multiplied; for a
    mounted camera it is an error of the hand-eye mount), and with
    ``extrinsic_error_enabled`` also times one seeded sample of the published covariance.
    The render always uses the true pose.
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
    noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    extrinsic_sigma_t_m: float = 0.002
    extrinsic_sigma_r_rad: float = 0.002
    extrinsic_error_enabled: bool = False
    renderer: str = "raycast"
    intrinsics_px: tuple[float, ...] = ()
    mount: str = "world"
    mount_xyz_m: tuple[float, float, float] = (0.05, 0.0, 0.04)
    mount_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    calib_error_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    calib_error_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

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
        _check(
            self.extrinsic_sigma_t_m > 0.0 and self.extrinsic_sigma_r_rad > 0.0,
            "extrinsic sigmas must be positive (they form a covariance)",
        )
        _check(
            self.renderer in ("raycast", "tiny"),
            f"camera renderer must be 'raycast' or 'tiny', got {self.renderer!r}",
        )
        _check(
            len(self.intrinsics_px) in (0, 4),
            f"intrinsics_px must be empty or (fx, fy, cx, cy), got {self.intrinsics_px}",
        )
        if self.intrinsics_px:
            fx, fy, cx, cy = self.intrinsics_px
            _check(
                fx > 0.0 and fy > 0.0 and math.isfinite(cx) and math.isfinite(cy),
                f"intrinsics_px needs fx, fy > 0 and finite cx, cy: {self.intrinsics_px}",
            )
        _check(bool(self.mount), "camera mount must be 'world' or a robot link name")
        for name in ("mount_xyz_m", "mount_rpy_rad", "calib_error_xyz_m", "calib_error_rpy_rad"):
            v = getattr(self, name)
            _check(
                len(v) == 3 and all(math.isfinite(x) for x in v),
                f"{name} needs 3 finite values: {v}",
            )


@dataclass(frozen=True)
class ObjectSpawn:
    """One object instance to spawn: model ``object_id`` (``messages.objects``), pose in b.

    :func:`robot_sim.scenario.resolve_spawns` turns it into ``T_bo`` with
    ``R_bo = Rz(yaw) @ Ry(pitch) @ Rx(roll) @ R_face`` and:

    * x, y: ``xyz_m[:2]`` + U(+-randomize_xy_m) each, or, with ``region_xy_m`` =
      ``(x_min, x_max, y_min, y_max)``, the object origin uniform in that region;
    * yaw: ``rpy_rad[2]`` + U(+-randomize_yaw_rad), or U(-pi, pi) with ``random_yaw``;
    * R_face: identity, or with ``random_face`` one of the model's stable resting faces
      (the bounding-box faces it can stand on), uniformly;
    * z: with ``rest_on_table`` the lowest collision-mesh point sits ``spawn_drop_m``
      above the table (``xyz_m[2]`` is then ignored); otherwise ``xyz_m[2]``.

    A randomised spawn is redrawn until its footprint is clear of the others (see
    ``SimConfig.spawn_clearance_m``). ``name`` is the instance name (default: the
    model id); it must be unique in a scenario, so one model can be spawned twice.
    """

    object_id: str = "box_a"
    name: str = ""  # "" -> object_id
    xyz_m: tuple[float, float, float] = (0.5, 0.0, 0.055)
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.4)
    randomize_xy_m: float = 0.0
    randomize_yaw_rad: float = 0.0
    region_xy_m: tuple[float, ...] = ()  # () or (x_min, x_max, y_min, y_max), base frame
    random_yaw: bool = False
    random_face: bool = False
    rest_on_table: bool = True

    def __post_init__(self) -> None:
        _check(bool(self.object_id), "object_id must not be empty")
        if not self.name:
            object.__setattr__(self, "name", self.object_id)
        _check(len(self.xyz_m) == 3 and len(self.rpy_rad) == 3, "xyz_m/rpy_rad need 3 values")
        _check(
            self.randomize_xy_m >= 0.0 and self.randomize_yaw_rad >= 0.0,
            "randomisation ranges must be >= 0",
        )
        r = self.region_xy_m
        _check(len(r) in (0, 4), f"{self.name}: region_xy_m needs 4 values (x_min, x_max, y_min, y_max)")
        if r:
            _check(r[0] < r[1] and r[2] < r[3], f"{self.name}: empty region_xy_m {tuple(r)}")
            _check(
                self.randomize_xy_m == 0.0,
                f"{self.name}: region_xy_m replaces xyz_m x, y; leave randomize_xy_m at 0",
            )
        _check(
            not (self.random_yaw and self.randomize_yaw_rad > 0.0),
            f"{self.name}: random_yaw draws the whole yaw; leave randomize_yaw_rad at 0",
        )

    @property
    def randomized(self) -> bool:
        """True if any part of the pose is drawn from the seeded generator."""
        return bool(
            self.region_xy_m
            or self.randomize_xy_m > 0.0
            or self.randomize_yaw_rad > 0.0
            or self.random_yaw
            or self.random_face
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
    # Object placement (robot_sim.scenario.resolve_spawns): footprints (convex hulls of
    # the collision meshes projected on the table) stay spawn_clearance_m apart and from
    # the robot-base square |x| < keep_out[0], |y| < keep_out[1], and on the table.
    spawn_clearance_m: float = 0.02
    spawn_keep_out_half_xy_m: tuple[float, float] = (0.25, 0.25)
    # Resting objects start this far above the table: PyBullet mesh bodies rest ~1 mm above
    # their support (collision margin), so with 0.001 they start at rest.
    spawn_drop_m: float = 0.001
    spawn_max_tries: int = 2000  # random draws per object before giving up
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
    # Driver command policy: a command stamped more than max_command_age_s before the sim
    # time it arrives at is rejected as stale (never execute a command meant for a state long
    # gone); a trajectory stamped in the future starts at its stamp (the arm holds until
    # then); stamp 0 means "now". A gripper command that never settles is aborted.
    max_command_age_s: float = 0.5
    gripper_timeout_s: float = 4.0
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
        _check(self.max_command_age_s > 0.0, "max_command_age_s must be positive")
        _check(self.gripper_timeout_s > 0.0, "gripper_timeout_s must be positive")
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
        names = [o.name for o in self.objects]
        _check(len(set(names)) == len(names), f"object instance names must be unique: {names}")
        _check(self.spawn_clearance_m >= 0.0, "spawn_clearance_m must be >= 0")
        _check(min(self.spawn_keep_out_half_xy_m) >= 0.0, "spawn_keep_out_half_xy_m must be >= 0")
        _check(self.spawn_drop_m >= 0.0, "spawn_drop_m must be >= 0")
        _check(self.spawn_max_tries >= 1, "spawn_max_tries must be >= 1")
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
