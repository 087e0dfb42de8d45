"""The depth-camera model shared by the simulator and whoever predicts what a camera sees.

One description of a camera (:class:`CameraConfig`: resolution, intrinsics, mount, rate, the
published calibration covariance and, for the simulator, an injected calibration error) and of
its depth noise (:class:`DepthNoiseConfig`, Nguyen et al. 2012, with the standard deviations
:func:`depth_sigma_total_m`). The simulator renders and draws noise with it; the executor's view
planning predicts a view's information with the same model. Pure numpy.

Camera frame ``c`` is the ROS optical frame (x right, y down, z forward, m); pixel coordinates
follow OpenCV (integer values are pixel centres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from messages.validate import require as _check

__all__ = [
    "QUANTISATION_MODES",
    "CameraConfig",
    "DepthNoiseConfig",
    "T_bc_from_look_at",
    "T_from_xyz_rpy",
    "axial_sigma_clamped_m",
    "axial_sigma_m",
    "depth_quantisation_step_m",
    "depth_sigma_total_m",
    "extrinsic_covariance",
    "intrinsics",
]

QUANTISATION_MODES = ("disparity", "step", "none")


def _finite_ge0(x: float) -> bool:
    return math.isfinite(x) and x >= 0.0


@dataclass(frozen=True)
class DepthNoiseConfig:
    """Depth noise parameters; defaults model a Kinect-class sensor (Nguyen et al. 2012).

    Angles are incidence angles (0 = surface facing the camera), in degrees where the name says so.
    ``enabled=False`` returns the input unchanged (as float32). ``perfect()`` switches every
    term off.
    """

    enabled: bool = True
    # Axial: sigma_z = s0 + k (z - z0)^2 [+ c / sqrt(z) * theta^2 / (pi/2 - theta)^2 if angle terms].
    axial_sigma0_m: float = 0.0012
    axial_k_per_m2: float = 0.0019
    axial_z0_m: float = 0.4
    angle_terms_enabled: bool = False  # Nguyen's angle-dependent axial and lateral terms
    axial_angle_coeff_m_sqrtm: float = 0.0001  # c in m * sqrt(m)
    lateral_angle_coeff_px: float = 0.035  # sigma_L = sigma_L0 + c * theta / (pi/2 - theta)
    angle_term_max_deg: float = 80.0  # theta is clamped here (the terms diverge at 90 deg)
    # Lateral (edge) noise.
    lateral_sigma_px: float = 0.8
    edge_jump_rel: float = 0.03  # 4-neighbour jump > this x nearer depth = discontinuity
    # Quantisation.
    quantisation_mode: str = "disparity"
    baseline_m: float = 0.075
    disparity_subpixel_px: float = 0.125
    quant_step_m: float = 0.001
    # Dropouts.
    grazing_enabled: bool = True
    grazing_start_deg: float = 70.0
    grazing_full_deg: float = 80.0
    missing_prob: float = 0.002
    speckle_center_prob: float = 0.0
    speckle_radius_px: int = 2
    min_range_m: float = 0.2
    max_range_m: float = 4.0

    def __post_init__(self) -> None:
        for name in ("enabled", "angle_terms_enabled", "grazing_enabled"):
            _check(isinstance(getattr(self, name), bool), f"{name} must be a bool")
        for name in (
            "axial_sigma0_m",
            "axial_k_per_m2",
            "axial_z0_m",
            "axial_angle_coeff_m_sqrtm",
            "lateral_angle_coeff_px",
            "lateral_sigma_px",
        ):
            _check(_finite_ge0(getattr(self, name)), f"{name} must be finite and >= 0: {getattr(self, name)}")
        _check(
            0.0 < self.angle_term_max_deg < 90.0,
            f"angle_term_max_deg must be in (0, 90): {self.angle_term_max_deg}",
        )
        _check(self.lateral_sigma_px <= 10.0, f"lateral_sigma_px must be <= 10: {self.lateral_sigma_px}")
        _check(
            math.isfinite(self.edge_jump_rel) and self.edge_jump_rel > 0.0,
            f"edge_jump_rel must be > 0: {self.edge_jump_rel}",
        )
        _check(
            self.quantisation_mode in QUANTISATION_MODES,
            f"quantisation_mode must be one of {QUANTISATION_MODES}: {self.quantisation_mode!r}",
        )
        for name in ("baseline_m", "disparity_subpixel_px", "quant_step_m"):
            v = getattr(self, name)
            _check(math.isfinite(v) and v > 0.0, f"{name} must be finite and > 0: {v}")
        _check(
            0.0 <= self.grazing_start_deg <= self.grazing_full_deg <= 90.0,
            "need 0 <= grazing_start_deg <= grazing_full_deg <= 90: "
            f"{self.grazing_start_deg}, {self.grazing_full_deg}",
        )
        for name in ("missing_prob", "speckle_center_prob"):
            v = getattr(self, name)
            _check(0.0 <= v <= 1.0, f"{name} must be a probability in [0, 1]: {v}")
        _check(
            isinstance(self.speckle_radius_px, int) and 0 <= self.speckle_radius_px <= 50,
            f"speckle_radius_px must be an int in [0, 50]: {self.speckle_radius_px}",
        )
        _check(
            _finite_ge0(self.min_range_m) and self.min_range_m < self.max_range_m,
            f"need 0 <= min_range_m < max_range_m: {self.min_range_m}, {self.max_range_m}",
        )

    @classmethod
    def perfect(cls) -> DepthNoiseConfig:
        """A noiseless sensor: disabled, and every term zero/off (identity even if re-enabled)."""
        return cls(
            enabled=False,
            axial_sigma0_m=0.0,
            axial_k_per_m2=0.0,
            angle_terms_enabled=False,
            lateral_sigma_px=0.0,
            quantisation_mode="none",
            grazing_enabled=False,
            missing_prob=0.0,
            speckle_center_prob=0.0,
            min_range_m=0.0,
            max_range_m=math.inf,
        )


def axial_sigma_m(z: np.ndarray | float, cfg: DepthNoiseConfig, theta: np.ndarray | float | None = None):
    """Axial noise std (m) at z depth ``z`` (m) and incidence angle ``theta`` (rad, 0 = head-on).

    ``s0 + k (z - z0)^2``, plus ``c / sqrt(z) * t^2 / (pi/2 - t)^2`` with t = theta clamped to
    ``[0, angle_term_max_deg]`` (NaN -> 0) when ``cfg.angle_terms_enabled`` and ``theta`` is given.
    This is the configured model; it does not look at ``cfg.enabled``. Broadcasts; NaN z -> NaN.
    """
    z = np.asarray(z, dtype=np.float64)
    t = None
    if cfg.angle_terms_enabled and theta is not None:
        t = np.asarray(theta, dtype=np.float64)
        t = np.clip(np.nan_to_num(t, nan=0.0), 0.0, np.deg2rad(cfg.angle_term_max_deg))
    return axial_sigma_clamped_m(z, cfg, t)


def axial_sigma_clamped_m(z: np.ndarray, cfg: DepthNoiseConfig, t: np.ndarray | None) -> np.ndarray:
    """axial_sigma_m with ``t`` already clamped (or None for no angle term)."""
    sigma = z - cfg.axial_z0_m
    sigma *= sigma
    sigma *= cfg.axial_k_per_m2
    sigma += cfg.axial_sigma0_m
    if t is not None and cfg.axial_angle_coeff_m_sqrtm > 0.0:
        ratio = t / (0.5 * np.pi - t)
        ratio *= ratio
        ratio *= cfg.axial_angle_coeff_m_sqrtm
        with np.errstate(divide="ignore", invalid="ignore"):
            sigma = sigma + ratio / np.sqrt(z)
    return sigma


def depth_quantisation_step_m(z: np.ndarray | float, cfg: DepthNoiseConfig, focal_px: float):
    """Depth quantisation step (m) at z (m): ``z^2 / (f b) * subpixel`` (disparity), constant, or 0."""
    z = np.asarray(z, dtype=np.float64)
    if cfg.quantisation_mode == "disparity":
        return z**2 / (focal_px * cfg.baseline_m) * cfg.disparity_subpixel_px
    if cfg.quantisation_mode == "step":
        return np.full_like(z, cfg.quant_step_m)
    return np.zeros_like(z)


def depth_sigma_total_m(
    z: np.ndarray | float, cfg: DepthNoiseConfig, focal_px: float, theta: np.ndarray | float | None = None
):
    """Std (m) of a measured depth: ``sqrt(sigma_axial^2 + step^2 / 12)`` (valid for sigma >~ step/2)."""
    step = depth_quantisation_step_m(z, cfg, focal_px)
    return np.sqrt(axial_sigma_m(z, cfg, theta) ** 2 + step**2 / 12.0)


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


def intrinsics(cfg: CameraConfig) -> np.ndarray:
    """3x3 pinhole matrix K (px): ``cfg.intrinsics_px`` (fx, fy, cx, cy) when given, else
    from the vertical FOV with square pixels and a centred axis."""
    if cfg.intrinsics_px:
        fx, fy, cx, cy = (float(x) for x in cfg.intrinsics_px)
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    fy = 0.5 * cfg.height_px / np.tan(0.5 * np.deg2rad(cfg.fov_y_deg))
    cx = 0.5 * cfg.width_px - 0.5
    cy = 0.5 * cfg.height_px - 0.5
    return np.array([[fy, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def T_bc_from_look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Camera pose T_bc (optical frame) at ``eye`` looking at ``target`` (base frame, m).

    The optical z axis points from eye to target, x is horizontal (perpendicular to
    ``up``) pointing right, y points down in the image. Raises ValueError when the view
    direction is degenerate or parallel to ``up``.
    """
    eye, target, up = (np.asarray(a, dtype=float).reshape(3) for a in (eye, target, up))
    fwd = target - eye
    n = np.linalg.norm(fwd)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError("look-at: eye and target coincide")
    z = fwd / n
    right = np.cross(z, up)
    nr = np.linalg.norm(right)
    if nr < 1e-6:
        raise ValueError("look-at: view direction is parallel to the up vector")
    x = right / nr
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = eye
    return T


def T_from_xyz_rpy(xyz_m: np.ndarray, rpy_rad: np.ndarray) -> np.ndarray:
    """4x4 transform from a translation (m) and URDF roll-pitch-yaw (rad, fixed axes:
    R = Rz(yaw) @ Ry(pitch) @ Rx(roll))."""
    r, p, y = (float(a) for a in np.asarray(rpy_rad, dtype=float).reshape(3))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    T = np.eye(4)
    T[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    T[:3, 3] = np.asarray(xyz_m, dtype=float).reshape(3)
    return T


def extrinsic_covariance(cfg: CameraConfig) -> np.ndarray:
    """6x6 covariance of T_bc in GTSAM order [rotation (rad), translation (m)].

    Right perturbation ``T_bc = T_bc_hat @ exp_se3(xi)``, isotropic per block.
    """
    var = [cfg.extrinsic_sigma_r_rad**2] * 3 + [cfg.extrinsic_sigma_t_m**2] * 3
    return np.diag(var)
