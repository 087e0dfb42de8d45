"""Configuration of the grasp executor (frozen dataclasses; defaults run with no file).

Units are in the field names (m, rad, s, N, Hz). Frames follow DESIGN.md: ``b`` robot base
(= world, Panda base at the origin), ``o`` object, ``g`` grasp/TCP frame.

TCP definition (measured on pybullet_data's ``franka_panda/panda.urdf``, checked in
``tests/unit/test_planning_scene.py``): the grasp frame ``g`` is pybullet link 11
``panda_grasptarget``, fixed 0.105 m along the hand's z from ``panda_hand``. Its z axis points
from the palm towards the fingertips (the approach direction) and the two fingers slide along
its +y / -y axis (``panda_finger_joint1`` axis +y, ``joint2`` axis -y), so ``y`` is the closing
direction and the origin lies midway between the finger pads. Hence ``T_link11_g`` is the
identity; it is still a config field (``TcpConfig``) so another hand can change it.

Finger geometry (from ``meshes/collision/finger.obj``): each pad's inner face lies on the
finger-joint plane, so the opening width is the sum of the two finger joint positions
(0..0.08 m); the pad spans z_g in [-0.013, +0.007] m and x_g in [-0.0087, +0.0087] m; the
fingertips end 0.0072 m beyond the TCP; the hand's collision body starts 0.039 m behind the
TCP (along -z_g).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from grasp_executor.gain import ESTIMATE_MODELS, check_gain, gain_matrix
from messages.hardware import PANDA_AMAX_RAD_S2, PANDA_READY_Q_RAD, PANDA_VMAX_RAD_S, HardwareConfig
from messages.scenario import ScenarioConfig
from messages.se3 import exp_so3, make_T
from messages.validate import require as _check

__all__ = [
    "CollisionConfig",
    "ExecutorConfig",
    "GraspGenConfig",
    "GripperConfig",
    "IKConfig",
    "PANDA_AMAX_RAD_S2",
    "PANDA_READY_Q_RAD",
    "PANDA_VMAX_RAD_S",
    "SceneConfig",
    "ApproachConfig",
    "GraspDBConfig",
    "HandBodyConfig",
    "OmplPlannerConfig",
    "UncertaintyConfig",
    "ViewPlanningConfig",
    "WristCameraModel",
    "PLANNER_NAMES",
    "SelectionConfig",
    "TcpConfig",
]

# OMPL geometric planners grasp_executor.ompl_planner maps these names to (see its table of
# what each solved on the pick scene).
PLANNER_NAMES = (
    "rrtconnect",
    "rrt",
    "rrtstar",
    "informedrrtstar",
    "prm",
    "prmstar",
    "kpiece",
    "bkpiece",
    "lbkpiece",
    "bitstar",
)


@dataclass(frozen=True)
class TcpConfig:
    """Grasp frame g relative to pybullet link ``link_index`` (identity for the Panda)."""

    link_index: int = 11  # panda_grasptarget
    offset_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # T_link11_g translation
    rotvec_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)  # T_link11_g rotation vector

    def __post_init__(self) -> None:
        _check(len(self.offset_xyz_m) == 3, "tcp.offset_xyz_m needs 3 values")
        _check(len(self.rotvec_rad) == 3, "tcp.rotvec_rad needs 3 values")


@dataclass(frozen=True)
class GripperConfig:
    """Parallel-jaw geometry in the grasp frame g (see module docstring)."""

    max_width_m: float = 0.08
    pad_length_m: float = 0.020  # along z_g
    pad_width_m: float = 0.0175  # along x_g
    pad_center_z_m: float = -0.003  # pad centre on z_g relative to the TCP
    tcp_to_fingertip_m: float = 0.0072  # fingertips beyond the TCP along +z_g
    tcp_to_palm_m: float = 0.039  # hand collision body starts this far along -z_g

    def __post_init__(self) -> None:
        for name in ("max_width_m", "pad_length_m", "pad_width_m", "tcp_to_palm_m"):
            _check(getattr(self, name) > 0.0, f"gripper.{name} must be > 0")


@dataclass(frozen=True)
class GraspGenConfig:
    """Antipodal box-grasp generation (see grasps.py for the quality criterion)."""

    width_margin_m: float = 0.005  # object width must be < max_width - margin
    depths_m: tuple[float, ...] = (0.015, 0.025, 0.034)  # TCP depth below the entry face
    lateral_offsets_m: tuple[float, ...] = (-0.015, 0.0, 0.015)  # along the face, from centre
    palm_clearance_m: float = 0.004  # depth <= tcp_to_palm - clearance
    min_contact_fraction: float = 0.5  # of the pad area that must lie on the face
    slack_ref_m: float = 0.010  # per-side opening slack that earns the full slack score
    gravity_m_s2: float = 9.81

    def __post_init__(self) -> None:
        _check(len(self.depths_m) > 0, "grasp_gen.depths_m must not be empty")
        _check(min(self.depths_m) > 0.0, "grasp_gen.depths_m must be > 0")
        _check(len(self.lateral_offsets_m) > 0, "grasp_gen.lateral_offsets_m must not be empty")
        _check(0.0 < self.min_contact_fraction <= 1.0, "grasp_gen.min_contact_fraction in (0,1]")
        _check(self.slack_ref_m > 0.0, "grasp_gen.slack_ref_m must be > 0")


@dataclass(frozen=True)
class IKConfig:
    """PyBullet IK settings; every solution is verified by FK against the tolerances."""

    max_iterations: int = 100
    residual_threshold: float = 1e-5
    refine_iterations: int = 30  # damped Gauss-Newton steps after PyBullet's answer
    refine_damping: float = 1e-3
    refine_max_step_rad: float = 0.2
    restarts: int = 3  # extra seeds: seed + uniform perturbation, the last one is home
    restart_perturbation_rad: float = 0.4
    random_restarts: int = 6  # then uniform seeds within the joint limits (other IK branches)
    position_tol_m: float = 1e-4  # 0.1 mm
    rotation_tol_rad: float = math.radians(0.1)
    seed: int = 0  # restarts draw from numpy.random.default_rng(seed): deterministic

    def __post_init__(self) -> None:
        _check(self.max_iterations > 0, "ik.max_iterations must be > 0")
        _check(self.refine_iterations >= 0, "ik.refine_iterations must be >= 0")
        _check(self.refine_damping > 0 and self.refine_max_step_rad > 0, "ik refine params > 0")
        _check(self.restarts >= 0 and self.random_restarts >= 0, "ik restarts must be >= 0")
        _check(self.position_tol_m > 0 and self.rotation_tol_rad > 0, "ik tolerances must be > 0")


@dataclass(frozen=True)
class CollisionConfig:
    env_margin_m: float = 0.003  # robot vs table/objects: collision if distance < margin
    self_margin_m: float = 0.0  # robot vs itself (non-adjacent links)
    joint_path_resolution_rad: float = 0.02  # max joint step between checked configs

    def __post_init__(self) -> None:
        _check(self.env_margin_m >= 0 and self.self_margin_m >= 0, "margins must be >= 0")
        _check(self.joint_path_resolution_rad > 0, "joint_path_resolution_rad must be > 0")


@dataclass(frozen=True)
class SceneConfig:
    """The executor's own model of the workcell (base frame b)."""

    table_min_xyz_m: tuple[float, float, float] = (-0.4, -0.7, -0.05)
    table_max_xyz_m: tuple[float, float, float] = (1.0, 0.7, 0.0)  # top at z = 0

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.table_min_xyz_m), np.asarray(self.table_max_xyz_m)
        _check(lo.shape == (3,) and hi.shape == (3,), "table bounds need 3 values")
        _check(bool(np.all(hi > lo)), "scene.table_max_xyz_m must exceed table_min_xyz_m")


@dataclass(frozen=True)
class SelectionConfig:
    """Grasp candidate filtering and ranking (selection.py)."""

    max_approach_up_cos: float = 0.1  # reject if z_g . z_b > this (approach from below)
    min_pregrasp_height_m: float = 0.02  # pre-grasp TCP height above the table top
    joint_margin_ref: float = 0.15  # normalised joint-limit margin scale of the score
    travel_ref_rad: float = 6.0  # sum |dq| scale of the travel factor
    check_lift: bool = True
    check_paths: bool = True  # approach / lift Cartesian paths and transit joint path
    cartesian_step_m: float = 0.01
    # straight TCP paths keep only the waypoints a joint-space segment cannot skip within this
    # (m; 0.5 deg in rotation): the trajectory stops at every waypoint (0 = keep them all)
    cartesian_merge_tol_m: float = 0.001
    max_joint_step_rad: float = 0.2  # per Cartesian step; larger = IK branch flip
    follow_up_ik_seeds: int = 3  # grasp / lift IK: seeds tried near the previous solution
    # IK is tried for at most this many grasps (the best by quality that do not approach from
    # below); a database holds ~500 per object and each IK check costs ~8 ms.
    max_ik_candidates: int = 120

    def __post_init__(self) -> None:
        _check(-1.0 <= self.max_approach_up_cos <= 1.0, "max_approach_up_cos in [-1, 1]")
        _check(self.joint_margin_ref > 0 and self.travel_ref_rad > 0, "score refs must be > 0")
        _check(self.cartesian_step_m > 0, "cartesian_step_m must be > 0")
        _check(self.cartesian_merge_tol_m >= 0, "cartesian_merge_tol_m must be >= 0")
        _check(self.max_joint_step_rad > 0, "max_joint_step_rad must be > 0")
        _check(self.follow_up_ik_seeds >= 1, "follow_up_ik_seeds must be >= 1")
        _check(self.max_ik_candidates >= 1, "max_ik_candidates must be >= 1")


@dataclass(frozen=True)
class OmplPlannerConfig:
    """OMPL joint-space planning settings (rad, s). Defaults run with no file."""

    planner: str = "rrtconnect"  # one of PLANNER_NAMES (OMPL geometric planners)
    time_limit_s: float = 2.0  # per attempt (anytime planners use all of it)
    max_attempts: int = 3  # solve + simplify + dense check, repeated on failure
    validity_resolution_rad: float = 0.02  # Euclidean joint distance between checked states
    range_rad: float = 0.0  # planner extension step (RRT, KPIECE families); 0: per-planner default
    try_straight_line: bool = True  # accept the straight segment if it passes the dense check
    simplify: bool = True
    simplify_time_s: float = 1.0  # bound on the simplification rounds of one attempt
    simplify_max_rounds: int = 20
    simplify_min_gain: float = 0.01  # stop when a round shortens the path by less (fraction)
    smooth_bspline: bool = False  # many short segments: slow with a stop-at-waypoint profile
    final_check_resolution_rad: float = 0.01  # max joint step of the dense re-check
    seed: int = 1  # >= 1: OMPL RNG seed set before each plan; 0: leave OMPL unseeded

    def __post_init__(self) -> None:
        _check(self.planner in PLANNER_NAMES, f"planner {self.planner!r} not in {sorted(PLANNER_NAMES)}")
        _check(math.isfinite(self.time_limit_s) and self.time_limit_s > 0, "time_limit_s must be > 0")
        _check(self.max_attempts >= 1, "max_attempts must be >= 1")
        _check(
            math.isfinite(self.validity_resolution_rad) and 0 < self.validity_resolution_rad <= 0.5,
            "validity_resolution_rad must be in (0, 0.5] rad",
        )
        _check(math.isfinite(self.range_rad) and self.range_rad >= 0, "range_rad must be >= 0")
        _check(
            math.isfinite(self.simplify_time_s) and self.simplify_time_s >= 0,
            "simplify_time_s must be >= 0",
        )
        _check(self.simplify_max_rounds >= 1, "simplify_max_rounds must be >= 1")
        _check(0 <= self.simplify_min_gain < 1, "simplify_min_gain must be in [0, 1)")
        _check(
            math.isfinite(self.final_check_resolution_rad) and 0 < self.final_check_resolution_rad <= 0.5,
            "final_check_resolution_rad must be in (0, 0.5] rad",
        )
        _check(0 <= self.seed < 2**32, "seed must be in [0, 2**32) (0 = unseeded)")


@dataclass(frozen=True)
class HandBodyConfig:
    """Panda hand collision boxes in the grasp frame g (m), measured on pybullet_data's
    ``franka_panda/meshes/collision/{hand,finger}.obj`` (finger joint at 0.0584 m, TCP at
    0.105 m along the hand's z)."""

    finger_width_m: float = 0.021  # along x_g
    finger_thickness_m: float = 0.0264  # along y_g, outwards from the pad face
    finger_base_z_m: float = -0.0465  # finger body spans z_g in [base, tcp_to_fingertip]
    palm_half_x_m: float = 0.0316
    palm_half_y_m: float = 0.104
    palm_depth_m: float = 0.092  # along -z_g behind the palm face (z_g = -tcp_to_palm)

    def __post_init__(self) -> None:
        for name in ("finger_width_m", "finger_thickness_m", "palm_half_x_m", "palm_half_y_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"hand.{name} must be > 0")
        if not self.palm_depth_m > 0.0 or not self.finger_base_z_m < 0.0:
            raise ValueError("hand.palm_depth_m must be > 0 and hand.finger_base_z_m < 0")


@dataclass(frozen=True)
class UncertaintyConfig:
    """P(success) under the pose covariance (grasp_executor/uncertainty.py)."""

    min_p_success: float = 0.9  # candidates below are refused with REFUSAL_REASON
    rotation_share: float = 0.5  # of each translation constraint's room the rotations may use
    finger_clearance_m: float = 0.0  # kept free between open finger and object (per side)
    max_rotation_rad: float = 0.3  # validity range of the first-order region
    method: str = "closed_form"  # or "monte_carlo"
    mc_samples: int = 20000
    seed: int = 0  # Monte-Carlo samples and the scipy box-CDF integration
    hand: HandBodyConfig = field(default_factory=HandBodyConfig)

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_p_success <= 1.0:
            raise ValueError(f"min_p_success must be in [0, 1], got {self.min_p_success}")
        if not 0.0 < self.rotation_share < 1.0:
            raise ValueError(f"rotation_share must be in (0, 1), got {self.rotation_share}")
        if self.finger_clearance_m < 0.0 or not self.max_rotation_rad > 0.0:
            raise ValueError("finger_clearance_m must be >= 0 and max_rotation_rad > 0")
        if self.method not in ("closed_form", "monte_carlo"):
            raise ValueError(f"method must be 'closed_form' or 'monte_carlo', got {self.method!r}")
        if self.mc_samples < 100:
            raise ValueError("mc_samples must be >= 100")


@dataclass(frozen=True)
class GraspDBConfig:
    """Grasp-database generation (grasp_executor/grasp_db.py)."""

    mesh_source: str = "collision"  # "collision": what the pads touch in physics; or "visual"
    friction_mu: float = 0.0  # 0: the model's friction coefficient
    n_seeds: int = 1500
    n_approach: int = 12
    min_width_m: float = 0.005
    pad_samples: tuple[int, int] = (5, 4)  # along z_g, x_g
    contact_tol_m: float = 0.0015
    finger_clearance_m: float = 0.002
    pregrasp_offset_m: float = 0.0  # 0: ExecutorConfig.pregrasp_offset_m
    n_body_points: int = 8000
    dedupe_dist_m: float = 0.006
    dedupe_angle_rad: float = math.radians(20.0)
    max_grasps: int = 500
    min_quality: float = 0.05
    min_shift_room_m: float = 0.001  # a kept grasp tolerates this shift along x_g and z_g
    quality_resolution: float = 0.02  # qualities closer than this rank as equal
    evals_per_turn: int = 40  # evaluations a bin may spend per round-robin turn
    n_axis_steps: int = 12
    seed: int = 0
    hand: HandBodyConfig = field(default_factory=HandBodyConfig)

    def __post_init__(self) -> None:
        if self.mesh_source not in ("collision", "visual"):
            raise ValueError(
                f"grasp_db.mesh_source must be 'collision' or 'visual', got {self.mesh_source!r}"
            )
        if not self.friction_mu >= 0.0 or not self.pregrasp_offset_m >= 0.0:
            raise ValueError("grasp_db.friction_mu and pregrasp_offset_m must be >= 0 (0: the default)")
        for name in (
            "n_seeds",
            "n_approach",
            "n_body_points",
            "max_grasps",
            "n_axis_steps",
            "evals_per_turn",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"grasp_db.{name} must be >= 1")
        if len(self.pad_samples) != 2 or min(self.pad_samples) < 1:
            raise ValueError("grasp_db.pad_samples needs two counts >= 1")
        for name in (
            "min_width_m",
            "contact_tol_m",
            "dedupe_dist_m",
            "dedupe_angle_rad",
            "quality_resolution",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"grasp_db.{name} must be > 0")
        if not 0.0 < self.min_quality <= 1.0:
            raise ValueError("grasp_db.min_quality must be in (0, 1]")


@dataclass(frozen=True)
class ApproachConfig:
    """Closed-loop approach settings (m, rad), see grasp_executor/closed_loop.py.

    ``gain``: 6 values (diagonal K, order [rx, ry, rz, tx, ty, tz]) or 36 (row-major 6x6).
    The default 0.5 gives rho(I - K) = 0.5: an initial error shrinks 2x per estimate (to 5%
    in 4.3 steps, to 0.1% over the 10 steps of a 10 cm approach at 1 cm), while independent
    estimate noise is averaged to a true-error variance of k/(2-k) = 1/3 of a single
    estimate's (std 0.58x). A smaller k averages more (0.3: std 0.42x) but leaves 3% of the
    initial error after 10 steps; k = 1 is open-loop re-targeting (no averaging), k >= 2
    is unstable.

    ``max_error_*``: a measured error above these is refused (the estimate disagrees with the
    command too much to correct on the approach line: re-plan). ``hold_steps``: updates at
    the grasp depth (s = 0) before the approach is complete (1 = the step reaching it).
    ``estimate_model``: how the estimates' errors correlate ("independent" or "fused", see the
    module docstring); it only affects the prediction, never the motion.
    """

    closed_loop: bool = True
    gain: tuple[float, ...] = (0.5, 0.5, 0.5, 0.5, 0.5, 0.5)
    step_m: float = 0.01
    max_joint_step_rad: float = 0.2
    settle_steps: int = 3
    max_steps: int = 40
    hold_steps: int = 1
    max_error_translation_m: float = 0.03
    max_error_rotation_rad: float = 0.3
    estimate_model: str = "fused"  # the back end publishes fused estimates
    ik_seeds: int = 2  # seeds per step near the current q (stay on its IK branch)

    def __post_init__(self) -> None:
        if self.closed_loop:
            check_gain(self.gain)
        else:
            gain_matrix(self.gain)
        for name in ("step_m", "max_joint_step_rad", "max_error_translation_m", "max_error_rotation_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"approach.{name} must be finite and > 0, got {v}")
        if self.settle_steps < 0 or self.hold_steps < 1 or self.ik_seeds < 1:
            raise ValueError("approach needs settle_steps >= 0, hold_steps >= 1 and ik_seeds >= 1")
        if self.max_steps < self.hold_steps:
            raise ValueError(f"approach.max_steps {self.max_steps} must be >= hold_steps")
        if self.estimate_model not in ESTIMATE_MODELS:
            raise ValueError(f"approach.estimate_model must be one of {ESTIMATE_MODELS}")

    def K(self) -> np.ndarray:
        """The 6x6 gain actually applied (zero when ``closed_loop`` is off)."""
        return gain_matrix(self.gain) if self.closed_loop else np.zeros((6, 6))


@dataclass(frozen=True)
class WristCameraModel:
    """The simulator's wrist depth camera (``robot_sim.config.CameraConfig`` mounted on
    ``panda_hand`` + ``robot_sim.depth_noise.DepthNoiseConfig``), same defaults.

    Optical frame at ``mount_xyz_m`` / ``mount_rpy_rad`` (URDF fixed-axis rpy,
    R = Rz Ry Rx) in link ``mount_link``: by default 5 cm beside the hand axis (hand +x), 4 cm
    along it, optical z = the approach axis. Intrinsics ``(fx, fy, cx, cy)`` px, or empty for
    square pixels from ``fov_y_deg`` with a centred axis (OpenCV pixel centres). Depth is
    returned for ``max(near_m, min_range_m) <= z <= min(far_m, max_range_m)``. Axial noise std
    ``s0 + k (z - z0)^2`` with the disparity quantisation ``z^2 / (f b) * subpixel`` added in
    quadrature (step^2 / 12).
    """

    mount_link: str = "panda_hand"
    mount_xyz_m: tuple[float, float, float] = (0.05, 0.0, 0.04)
    mount_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    width_px: int = 320
    height_px: int = 240
    fov_y_deg: float = 45.0
    intrinsics_px: tuple[float, ...] = ()
    near_m: float = 0.1
    far_m: float = 3.0
    min_range_m: float = 0.2
    max_range_m: float = 4.0
    axial_sigma0_m: float = 0.0012
    axial_k_per_m2: float = 0.0019
    axial_z0_m: float = 0.4
    quantisation: bool = True
    baseline_m: float = 0.075
    disparity_subpixel_px: float = 0.125
    grazing_start_deg: float = 70.0  # the sim starts dropping returns beyond this incidence

    def __post_init__(self) -> None:
        if self.width_px <= 0 or self.height_px <= 0 or not 0.0 < self.fov_y_deg < 180.0:
            raise ValueError("camera: image size must be > 0 and fov_y_deg in (0, 180)")
        if len(self.intrinsics_px) not in (0, 4):
            raise ValueError(f"camera.intrinsics_px must be empty or (fx, fy, cx, cy): {self.intrinsics_px}")
        if not 0.0 < self.min_depth_m < self.max_depth_m:
            raise ValueError("camera: need 0 < max(near, min_range) < min(far, max_range)")
        if min(self.axial_sigma0_m, self.axial_k_per_m2, self.baseline_m) < 0:
            raise ValueError("camera noise parameters must be >= 0")

    @property
    def K(self) -> np.ndarray:
        """3x3 pinhole matrix (px), as ``robot_sim.camera.intrinsics``."""
        if self.intrinsics_px:
            fx, fy, cx, cy = (float(v) for v in self.intrinsics_px)
        else:
            fx = fy = 0.5 * self.height_px / math.tan(0.5 * math.radians(self.fov_y_deg))
            cx, cy = 0.5 * self.width_px - 0.5, 0.5 * self.height_px - 0.5
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def T_link_c(self) -> np.ndarray:
        """Optical frame in the mount link frame (4x4)."""
        r, p, y = self.mount_rpy_rad
        R = exp_so3([0.0, 0.0, y]) @ exp_so3([0.0, p, 0.0]) @ exp_so3([r, 0.0, 0.0])
        return make_T(R, self.mount_xyz_m)

    @property
    def min_depth_m(self) -> float:
        return max(self.near_m, self.min_range_m)

    @property
    def max_depth_m(self) -> float:
        return min(self.far_m, self.max_range_m)

    def sigma_z_m(self, z: np.ndarray) -> np.ndarray:
        """Std (m) of a depth measurement at z depth ``z`` (m)."""
        z = np.asarray(z, dtype=float)
        s = self.axial_sigma0_m + self.axial_k_per_m2 * (z - self.axial_z0_m) ** 2
        if self.quantisation and self.baseline_m > 0:
            step = z**2 / (self.K[0, 0] * self.baseline_m) * self.disparity_subpixel_px
            s = np.sqrt(s**2 + step**2 / 12.0)
        return s


@dataclass(frozen=True)
class ViewPlanningConfig:
    """Next-best-view settings (m, rad unless the name says deg), see view_planning.py.

    ``axis_weights`` (order AXES, grasp frame g): m^2/rad^2 for rotations (a lever squared),
    1 for translations; the default weighs the closing axis y_g, the approach axis z_g and the
    rotation about z_g with a 5 cm lever. Views scoring within ``near_best_fraction`` of the
    best are ranked by joint travel from the current configuration. ``max_reachable`` > 0
    stops the (costly) IK checks once that many reachable views are found, in score order.
    """

    camera: WristCameraModel = field(default_factory=WristCameraModel)
    distances_m: tuple[float, ...] = (0.30, 0.40)
    elevations_deg: tuple[float, ...] = (35.0, 50.0, 65.0, 80.0)
    n_azimuths: int = 12
    roll_offsets_rad: tuple[float, ...] = (0.0,)
    n_surface_samples: int = 3000
    seed: int = 0
    min_incidence_cos: float = math.cos(math.radians(70.0))
    min_visible_pixels: float = 200.0
    pooled_residual: bool = True
    info_scale: float = 1.0  # e.g. 1 / the front end's covariance inflation
    axis_weights: tuple[float, ...] = (0.0, 0.0, 0.05**2, 0.0, 1.0, 1.0)
    table_z_m: float = 0.0
    min_camera_height_m: float = 0.05
    max_reachable: int = 0
    occlusion_depth_tol_m: float = 0.01
    near_best_fraction: float = 0.05  # views within this of the best score: least joint travel first

    def __post_init__(self) -> None:
        if not self.distances_m or min(self.distances_m) <= 0:
            raise ValueError("view.distances_m must be a non-empty tuple of positive distances")
        if not self.elevations_deg or not all(-90.0 < e < 90.0 for e in self.elevations_deg):
            raise ValueError("view.elevations_deg must be in (-90, 90) deg")
        if self.n_azimuths < 1 or self.n_surface_samples < 10 or not self.roll_offsets_rad:
            raise ValueError("view needs n_azimuths >= 1, n_surface_samples >= 10, a roll offset")
        if len(self.axis_weights) != 6 or min(self.axis_weights) < 0 or max(self.axis_weights) <= 0:
            raise ValueError("view.axis_weights needs 6 values >= 0, not all 0")
        if not 0.0 <= self.near_best_fraction < 1.0:
            raise ValueError("view.near_best_fraction must be in [0, 1)")
        if not 0.0 <= self.min_incidence_cos < 1.0 or self.info_scale <= 0 or self.max_reachable < 0:
            raise ValueError("view: min_incidence_cos in [0, 1), info_scale > 0, max_reachable >= 0")


@dataclass(frozen=True)
class ExecutorConfig:
    """Everything the grasp executor core needs. Frames/units in the field names."""

    hardware: HardwareConfig = field(default_factory=HardwareConfig)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    pregrasp_offset_m: float = 0.10  # back-off along -z_g from the grasp pose
    lift_height_m: float = 0.15  # along +z_b after closing
    gripper_open_width_m: float = 0.08
    grasp_force_n: float = 40.0
    velocity_fraction: float = 0.5  # of joint_vmax for joint-space moves
    acceleration_fraction: float = 0.5  # of joint_amax
    cartesian_velocity_fraction: float = 0.2  # approach / lift moves (slower, near contact)
    trajectory_rate_hz: float = 100.0  # sampling of time-parameterised trajectories
    min_estimate_observations: int = 3  # fused observations before planning a grasp
    success_width_band_m: float = 0.008  # |measured - expected width| tolerated at closure
    min_rise_fraction: float = 0.5  # object must rise >= this x lift_height
    max_attempts: int = 3
    # Safety: halt and hold (robot/stop) when the newest joint state is older than this (sim s)
    # while moving, or when the estimate an approach relies on is older than estimate_deadline_s;
    # abort an execution still running at overrun_factor x its planned time + overrun_slack_s.
    joint_state_deadline_s: float = 0.25
    estimate_deadline_s: float = 3.0
    # Before planning (robot at rest) a stale estimate is not yet a failure: wait up to this long
    # (sim s) for one within estimate_deadline_s (e.g. the first estimate came from a slow global
    # registration and tracking is about to refresh it), then halt "stale_estimate".
    estimate_fresh_wait_s: float = 5.0
    overrun_factor: float = 1.1
    overrun_slack_s: float = 0.5
    # After a verified grasp: carry the object to this pose and set it down (place = False:
    # the pick ends holding it up). The place counts when the re-perceived object lies within
    # place_tolerance_m of place_xyz_m (its centre, frame b; the height is its rest height).
    place: bool = True
    # The wrist camera's id ("" = none): after a failed attempt the executor moves it to the view
    # that most reduces the covariance along the chosen grasp's critical axes (view planning).
    wrist_camera_id: str = ""
    place_tolerance_m: float = 0.02
    tcp: TcpConfig = field(default_factory=TcpConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)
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
        for name in ("velocity_fraction", "acceleration_fraction", "cartesian_velocity_fraction"):
            _check(0.0 < getattr(self, name) <= 1.0, f"{name} must be in (0, 1]")
        _check(self.pregrasp_offset_m > 0, "pregrasp_offset_m must be > 0")
        _check(self.lift_height_m > 0, "lift_height_m must be > 0")
        _check(
            0.0 < self.gripper_open_width_m <= self.gripper.max_width_m,
            "gripper_open_width_m must be in (0, gripper.max_width_m]",
        )
        _check(self.grasp_force_n > 0, "grasp_force_n must be > 0")
        _check(self.trajectory_rate_hz >= 20.0, "trajectory_rate_hz must be >= 20")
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

    # the shared tables, under the names the executor's modules read
    @property
    def object_id(self) -> str:
        """The object model to pick: the scenario's target."""
        return self.scenario.target

    @property
    def home_q_rad(self) -> tuple[float, ...]:
        return self.hardware.arm.home_q_rad

    @property
    def joint_vmax_rad_s(self) -> tuple[float, ...]:
        return self.hardware.arm.joint_vmax_rad_s

    @property
    def joint_amax_rad_s2(self) -> tuple[float, ...]:
        return self.hardware.arm.joint_amax_rad_s2

    @property
    def place_xyz_m(self) -> tuple[float, float, float]:
        return self.scenario.place_xyz_m

    @property
    def place_yaw_rad(self) -> float:
        return self.scenario.place_yaw_rad

    def vmax_rad_s(self, fraction: float | None = None) -> np.ndarray:
        """Joint velocity limits used for planning: ``fraction`` (default velocity_fraction)."""
        f = self.velocity_fraction if fraction is None else fraction
        return f * np.asarray(self.joint_vmax_rad_s, dtype=float)

    def amax_rad_s2(self) -> np.ndarray:
        """Joint acceleration limits used for planning (acceleration_fraction x datasheet)."""
        return self.acceleration_fraction * np.asarray(self.joint_amax_rad_s2, dtype=float)
