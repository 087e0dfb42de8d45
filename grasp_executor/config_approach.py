"""Approach and view tuning of the executor (``[executor.advanced]`` tables ``approach``,
``view``): the closed-loop correction and the next-best wrist view. The wrist camera itself is
the scenario's (``[[scenario.cameras]]``, ``messages.camera_model.CameraConfig``).
Units are in the field names (m, rad)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from grasp_executor.gain import ESTIMATE_MODELS, check_gain, gain_matrix

__all__ = ["ApproachConfig", "ViewPlanningConfig"]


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
class ViewPlanningConfig:
    """Next-best-view settings (m, rad unless the name says deg), see view_planning.py.

    ``axis_weights`` (order AXES, grasp frame g): m^2/rad^2 for rotations (a lever squared),
    1 for translations; the default weighs the closing axis y_g, the approach axis z_g and the
    rotation about z_g with a 5 cm lever. Views scoring within ``near_best_fraction`` of the
    best are ranked by joint travel from the current configuration. ``max_reachable`` > 0
    stops the (costly) IK checks once that many reachable views are found, in score order.
    """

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
    # with near-symmetric hypotheses: views predicted to separate them by this expected
    # log-likelihood ratio (nats, view_separation.py; the front end's noise margin is 3) all decide
    separation_target_nats: float = 10.0

    def __post_init__(self) -> None:
        if not self.distances_m or min(self.distances_m) <= 0:
            raise ValueError("view.distances_m must be a non-empty tuple of positive distances")
        if not self.elevations_deg or not all(-90.0 < e < 90.0 for e in self.elevations_deg):
            raise ValueError("view.elevations_deg must be in (-90, 90) deg")
        if self.n_azimuths < 1 or self.n_surface_samples < 10 or not self.roll_offsets_rad:
            raise ValueError("view needs n_azimuths >= 1, n_surface_samples >= 10, a roll offset")
        if len(self.axis_weights) != 6 or min(self.axis_weights) < 0 or max(self.axis_weights) <= 0:
            raise ValueError("view.axis_weights needs 6 values >= 0, not all 0")
        if not self.separation_target_nats > 0.0:
            raise ValueError("view.separation_target_nats must be > 0")
        if not 0.0 <= self.near_best_fraction < 1.0:
            raise ValueError("view.near_best_fraction must be in [0, 1)")
        if not 0.0 <= self.min_incidence_cos < 1.0 or self.info_scale <= 0 or self.max_reachable < 0:
            raise ValueError("view: min_incidence_cos in [0, 1), info_scale > 0, max_reachable >= 0")
