"""Plain dataclasses that nodes exchange; ``codec`` turns them into CDR and back.

Poses are 4x4 float64 ``T_ab``; covariances 6x6 in GTSAM order/frame (see
``messages.covariance``); stamps are sim time in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "Clock",
    "JointState",
    "DepthImage",
    "CameraInfo",
    "CameraExtrinsic",
    "JointTrajectory",
    "GripperCommand",
    "GripperState",
    "RobotStop",
    "CommandStatus",
    "PoseObservation",
    "ObjectEstimate",
    "ExecutorStatus",
    "ObjectPoses",
    "SceneObstacles",
    "Symmetry",
    "AlternativePose",
    "PoseHypothesis",
    "MAX_HYPOTHESES",
    "SYMMETRY_KINDS",
    "CARRYING_STATES",
    "COV_OK",
    "COV_UNAVAILABLE",
]

COV_OK = 0
COV_UNAVAILABLE = 1
#: ExecutorStatus states during which the executor carries its object (it is not static: the
#: back end does not fuse it, the front end does not track it from the stale estimate)
CARRYING_STATES = ("lifting", "placing")
#: Symmetry.kind values, in the order of the wire constants NONE = 0, DISCRETE = 1, CONTINUOUS = 2
SYMMETRY_KINDS = ("none", "discrete", "continuous")
MAX_SYMMETRY_TRANSFORMS = 64
#: at most this many alternatives per PoseObservation and hypotheses per ObjectEstimate
MAX_HYPOTHESES = 16


@dataclass(frozen=True)
class Symmetry:
    """An object's declared symmetry in its frame o (see ``messages/msg/Symmetry.msg``).

    ``transforms``: discrete 4x4 S (identity excluded) with ``T_bo @ S`` indistinguishable from
    ``T_bo``; ``axis``: unit 3-vector in o (through its origin) for ``kind == "continuous"``.
    """

    kind: str = "none"
    transforms: tuple[np.ndarray, ...] = ()
    axis: np.ndarray | None = None

    @classmethod
    def of_model(cls, model) -> Symmetry:
        """The declaration of a :class:`messages.objects.ObjectModel`."""
        axis = None if model.symmetry_axis is None else np.asarray(model.symmetry_axis, dtype=float)
        return cls(model.symmetry, tuple(np.asarray(S, dtype=float) for S in model.symmetries), axis)

    @property
    def is_symmetric(self) -> bool:
        return self.kind != "none"


@dataclass(frozen=True)
class AlternativePose:
    """A near-symmetric alternative of a :class:`PoseObservation`: ``T_co`` (4x4, camera optical
    frame) and its ``score`` (nats; ``score - PoseObservation.score`` is its log-likelihood ratio
    against the observation's pose, see ``messages/msg/PoseObservation.msg``)."""

    T_co: np.ndarray
    score: float


@dataclass(frozen=True)
class PoseHypothesis:
    """A live hypothesis of an :class:`ObjectEstimate`: ``T_bo`` (4x4, frame "base") and its
    ``probability`` in [0, 1]."""

    T_bo: np.ndarray
    probability: float


@dataclass(frozen=True)
class Clock:
    stamp_s: float


@dataclass(frozen=True)
class JointState:
    stamp_s: float
    names: tuple[str, ...]
    position: np.ndarray  # rad (revolute) / m (prismatic)
    velocity: np.ndarray
    effort: np.ndarray


@dataclass(frozen=True)
class DepthImage:
    stamp_s: float
    camera_id: str
    depth_m: np.ndarray  # (H, W) float32, NaN = no return


@dataclass(frozen=True)
class CameraInfo:
    stamp_s: float
    camera_id: str
    width_px: int
    height_px: int
    K: np.ndarray  # 3x3


@dataclass(frozen=True)
class CameraExtrinsic:
    stamp_s: float
    camera_id: str
    T_bc: np.ndarray
    cov_bc: np.ndarray  # 6x6 GTSAM convention


@dataclass(frozen=True)
class JointTrajectory:
    stamp_s: float
    joint_names: tuple[str, ...]
    positions: np.ndarray  # (N, J) rad
    times_from_start_s: np.ndarray  # (N,)
    velocities: np.ndarray | None = None  # (N, J) rad/s or None


@dataclass(frozen=True)
class GripperCommand:
    stamp_s: float
    width_m: float
    max_force_n: float


@dataclass(frozen=True)
class GripperState:
    stamp_s: float
    width_m: float
    force_n: float
    contact: bool
    stalled: bool
    moving: bool


@dataclass(frozen=True)
class RobotStop:
    stamp_s: float


@dataclass(frozen=True)
class CommandStatus:
    stamp_s: float
    command: str  # trajectory | gripper | stop
    command_seq: int
    state: str  # accepted | rejected | succeeded | aborted
    reason: str = ""


@dataclass(frozen=True)
class PoseObservation:
    stamp_s: float
    object_id: str
    camera_id: str
    T_co: np.ndarray
    cov_co: np.ndarray  # GTSAM convention, object body frame
    T_bc: np.ndarray
    cov_bc: np.ndarray  # GTSAM convention, camera body frame
    fitness: float
    inlier_rmse_m: float
    correspondences: int
    points_used: int
    symmetry: Symmetry = field(default_factory=Symmetry)
    # K x 6 unit directions of xi = [omega, v] (GTSAM order, object body frame, like cov_co)
    # that the frame barely constrains; cov_co along them is the weak-axis prior.
    weak_directions: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    info_eig_ratio: float = float("nan")  # unit-free, see estimator.frontend.registration.censi_covariance
    view_support: float = float("nan")  # fraction [0, 1], see estimator.frontend.registration.view_support
    # near-symmetric alternatives and the score (nats) of T_co (0 without alternatives)
    score: float = 0.0
    alternatives: tuple[AlternativePose, ...] = ()


@dataclass(frozen=True)
class ObjectEstimate:
    stamp_s: float
    object_id: str
    T_bo: np.ndarray
    cov_bo: np.ndarray | None  # GTSAM convention; None when unavailable
    status_reason: str = ""
    epoch: int = 0
    observations_fused: int = 0
    observations_rejected: int = 0
    symmetry: Symmetry = field(default_factory=Symmetry)
    # The calibration part of cov_bo (GTSAM convention, 6x6 PSD), None if not separated
    cov_calib: np.ndarray | None = None
    # The probability of T_bo and the other live near-symmetric hypotheses (sum <= 1)
    probability: float = 1.0
    hypotheses: tuple[PoseHypothesis, ...] = ()

    @property
    def covariance_status(self) -> int:
        return COV_OK if self.cov_bo is not None else COV_UNAVAILABLE


@dataclass(frozen=True)
class ExecutorStatus:
    stamp_s: float
    state: str
    attempt: int = 0
    object_id: str = ""
    grasp_id: str = ""
    T_bg: np.ndarray = field(default_factory=lambda: np.eye(4))
    last_error: str = ""
    detail: str = ""


@dataclass(frozen=True)
class ObjectPoses:
    stamp_s: float
    object_ids: tuple[str, ...]
    T_bo: tuple[np.ndarray, ...]


#: at most this many boxes in one SceneObstacles message
MAX_OBSTACLES = 64
#: an obstacle box edge is at most this long (m)
MAX_OBSTACLE_SIZE_M = 5.0


@dataclass(frozen=True)
class SceneObstacles:
    """Unknown obstacles seen by one camera (``estimator/obstacles``): box k has centre and axes
    ``T_bx[k]`` (frame b, z along z_b), edge lengths ``size_m[k]`` (3,) and ``n_points[k]``
    depth points behind it."""

    stamp_s: float
    camera_id: str
    T_bx: tuple[np.ndarray, ...] = ()
    size_m: tuple[np.ndarray, ...] = ()
    n_points: tuple[int, ...] = ()
