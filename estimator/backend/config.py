"""Configuration of the factor-graph back end (units in names)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from scipy.stats import chi2

from estimator.backend.hypotheses import HypothesisConfig
from messages.hardware import HardwareConfig
from messages.scenario import ScenarioConfig
from messages.types import CARRYING_STATES

__all__ = [
    "BackendConfig",
    "BackendNodeConfig",
    "CALIBRATION_MODELS",
    "OBS_LOG_FILE_NAME",
    "ObsLogConfig",
    "ROBUST_KERNELS",
]

#: how camera-calibration covariance enters the fusion (BackendConfig.calibration_model)
CALIBRATION_MODELS = ("common", "independent")

#: robust kernels on the observation factors (GTSAM mEstimators; "tls" = TruncatedLeastSquares)
ROBUST_KERNELS = ("none", "huber", "cauchy", "tls")

#: the observation log's file in its directory
OBS_LOG_FILE_NAME = "backend.obslog"


@dataclass(frozen=True)
class BackendConfig:
    # Robust kernel on each observation factor: "none", "huber", "cauchy" or "tls" (truncated
    # least squares: weight 1 inside kernel_k, 0 outside, so inliers keep their full information
    # and the marginal stays consistent). kernel_k is in units of the whitened residual norm
    # (sigma) of the 6-vector; 0 = the kernel's default: huber 3.55 (chi2_6 95%), cauchy 3.0,
    # tls sqrt(2 chi2_6 at gate_probability) (6.7 at 0.999): iSAM2 first linearises a new
    # factor at the estimate before it, where its residual is the innovation (covariance
    # P + Sigma <= 2 Sigma once P <= Sigma), so an observation the gate passed is not zeroed.
    robust_kernel: str = "tls"
    kernel_k: float = 0.0
    # iSAM2 relinearization: forced every update (DESIGN.md: the default 0.1/10
    # leaves a robust kernel stuck after an early outlier). Cheap: the window bounds the factors.
    relinearize_threshold: float = 0.0
    relinearize_skip: int = 1
    # Chi-square gate on each new observation's innovation (6 dof), applied once the epoch is
    # bootstrapped (see bootstrap_gnc) or, without GNC, has at least gate_min_fused observations.
    gate_enabled: bool = True
    gate_probability: float = 0.999
    gate_min_fused: int = 3
    # Bootstrap of each epoch with GTSAM's GNC (TLS loss, inlier threshold chi2_6 at
    # gate_probability): while the epoch has no consensus, GNC runs over its observations after
    # each one; once gate_min_fused of them agree, the others are removed (counted as rejected)
    # and the gate opens. After bootstrap_max observations without consensus the gate opens anyway.
    bootstrap_gnc: bool = True
    bootstrap_max: int = 10
    # Fixed lag: each epoch keeps its last window_factors raw observation factors; when
    # condense_batch more have arrived the oldest condense_batch are condensed (at the current
    # estimate, with their robust weights) into one Gaussian prior. 0 = keep every factor
    # (the full graph: per-update time grows with the number of observations). Nothing is
    # condensed while an epoch bootstraps (at most bootstrap_max raw factors).
    window_factors: int = 4
    condense_batch: int = 4
    # After this many consecutive gated observations that agree with each other the
    # object is taken to have moved: a new pose epoch starts.
    epoch_after_consistent_rejects: int = 4
    # Random walk between consecutive epochs (loose: the object may have moved anywhere
    # in the workspace). The previous epoch is marginalised into the new one's prior.
    epoch_walk_sigma_t_m: float = 0.5
    epoch_walk_sigma_r_rad: float = 3.0
    # Executor states during which the executor's object is being moved: its observations
    # are not fused; the first other state afterwards opens a new pose epoch.
    moving_states: tuple[str, ...] = CARRYING_STATES
    # How each observation's camera-calibration covariance (PoseObservation.camera_pose) enters:
    # "common": the calibration error of a camera is one fixed offset shared by all its
    # observations (a Schmidt "consider" parameter per camera_id): factors carry only the
    # registration noise, and the estimate's covariance adds the calibration term through each
    # camera's sensitivity, so it does not shrink below the calibration as observations are
    # fused (see estimator/backend/core.py). "independent": folded into every factor as if
    # drawn anew per frame (shrinks as 1/N; right only for per-frame extrinsic noise).
    calibration_model: str = "common"
    # How often (sim s) the estimate of every object is republished without new data (0 = never).
    republish_period_s: float = 1.0
    # An object no frame has observed for this long (sim s; not while the executor moves it) is
    # republished as lost (status_reason "lost: ..."): taken away, or hidden. 0 = never.
    lost_after_s: float = 10.0
    # Near-symmetric hypotheses: kept apart, weighed, published (estimator/backend/hypotheses.py)
    hypotheses: HypothesisConfig = field(default_factory=HypothesisConfig)

    def __post_init__(self) -> None:
        if self.robust_kernel not in ROBUST_KERNELS:
            raise ValueError(f"robust_kernel must be one of {ROBUST_KERNELS}, got {self.robust_kernel!r}")
        if not 0.5 < self.gate_probability < 1.0:
            raise ValueError(f"gate_probability must be in (0.5, 1), got {self.gate_probability}")
        if not (math.isfinite(self.kernel_k) and self.kernel_k >= 0):
            raise ValueError(f"kernel_k must be >= 0 (0 = the kernel's default), got {self.kernel_k}")
        if self.epoch_after_consistent_rejects < 1:
            raise ValueError("epoch_after_consistent_rejects must be >= 1")
        if self.gate_min_fused < 1:
            raise ValueError(f"gate_min_fused must be >= 1, got {self.gate_min_fused}")
        if self.relinearize_threshold < 0 or self.relinearize_skip < 1:
            raise ValueError("relinearize_threshold must be >= 0 and relinearize_skip >= 1")
        if self.window_factors < 0 or self.condense_batch < 1:
            raise ValueError(
                f"window_factors must be >= 0 (0 = no fixed lag) and condense_batch >= 1, got "
                f"{self.window_factors} and {self.condense_batch}"
            )
        if self.bootstrap_max < self.gate_min_fused:
            raise ValueError(f"bootstrap_max ({self.bootstrap_max}) must be >= gate_min_fused")
        if self.calibration_model not in CALIBRATION_MODELS:
            raise ValueError(
                f"calibration_model must be one of {CALIBRATION_MODELS}, got {self.calibration_model!r}"
            )
        if not (math.isfinite(self.lost_after_s) and self.lost_after_s >= 0):
            raise ValueError(f"lost_after_s must be >= 0 (0 = never), got {self.lost_after_s}")
        if self.epoch_walk_sigma_t_m <= 0 or self.epoch_walk_sigma_r_rad <= 0:
            raise ValueError("epoch_walk_sigma_t_m and epoch_walk_sigma_r_rad must be > 0")

    @property
    def kernel_threshold(self) -> float:
        """The kernel's k (whitened sigma) after applying the per-kernel default for 0."""
        if self.kernel_k > 0:
            return self.kernel_k
        return {
            "none": 0.0,
            "huber": math.sqrt(chi2.ppf(0.95, 6)),
            "cauchy": 3.0,
            "tls": math.sqrt(2.0 * chi2.ppf(self.gate_probability, 6)),
        }[self.robust_kernel]


@dataclass(frozen=True)
class ObsLogConfig:
    """``[backend.obs_log]``: the crash-safe observation log (``estimator/backend/obs_log.py``).

    Every input the back end fuses is appended (and fsynced) before it counts; a restarted back end
    replays it and publishes the same estimates. ``posegrasp backend --obs-log-dir`` overrides
    ``dir``.
    """

    dir: str = ""  # directory of the log; "" = no log (a killed back end restarts empty)
    # fsync every record before it counts as fused (off: survives a killed process, not a power loss)
    fsync: bool = True
    warn_size_mb: float = 100.0  # log a warning once when the log grows past this (MB)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.warn_size_mb) and self.warn_size_mb > 0):
            raise ValueError(f"obs_log.warn_size_mb must be > 0, got {self.warn_size_mb}")

    @property
    def enabled(self) -> bool:
        return bool(self.dir)

    @property
    def path(self) -> Path:
        return Path(self.dir) / OBS_LOG_FILE_NAME


@dataclass(frozen=True)
class BackendNodeConfig:
    """The back-end node: the shared ``[hardware]`` and ``[scenario]``, ``[backend]`` (its
    observation log) and ``[backend.advanced]`` (the fusion's tuning, :class:`BackendConfig`)."""

    hardware: HardwareConfig = field(default_factory=HardwareConfig)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    obs_log: ObsLogConfig = field(default_factory=ObsLogConfig)
    advanced: BackendConfig = field(default_factory=BackendConfig)
