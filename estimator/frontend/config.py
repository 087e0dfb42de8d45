"""Configuration of the ICP front end (frozen dataclasses; the defaults run with no file).

Every section validates itself on construction and raises ``ValueError`` saying what was
wrong. Frames: ``b`` robot base (= world), ``c`` camera optical frame, ``o`` object.
Units are in the field names (m, rad, deg, counts).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from estimator.frontend.hypothesis_config import HypothesisConfig
from messages.hardware import HardwareConfig
from messages.scenario import ScenarioConfig

__all__ = [
    "ClusterConfig",
    "HypothesisConfig",
    "CovarianceConfig",
    "FrontendConfig",
    "FrontendNodeConfig",
    "GateConfig",
    "IcpConfig",
    "InitConfig",
    "ObstacleConfig",
    "PlaneConfig",
    "SelfFilterConfig",
    "WorkspaceConfig",
]


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")


def _non_negative(name: str, value: float) -> None:
    if not value >= 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")


def _fraction(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")


@dataclass(frozen=True)
class WorkspaceConfig:
    """Axis-aligned crop box in the base frame b (m); points outside are dropped."""

    x_min_m: float = 0.2
    x_max_m: float = 0.9
    y_min_m: float = -0.5  # the place region reaches y = -0.40 (an object there to -0.45)
    y_max_m: float = 0.5
    z_min_m: float = -0.02
    z_max_m: float = 0.6

    def __post_init__(self) -> None:
        for axis in "xyz":
            lo, hi = getattr(self, f"{axis}_min_m"), getattr(self, f"{axis}_max_m")
            if not lo < hi:
                raise ValueError(f"workspace {axis}_min_m ({lo}) must be < {axis}_max_m ({hi})")


@dataclass(frozen=True)
class SelfFilterConfig:
    """Robot self filter: padded boxes around the Panda links, hand and fingers.

    ``pad_m`` inflates every robot box on all sides (conservative: it removes points near
    the robot); ``finger_inner_pad_m`` is the smaller padding on the finger faces that look
    into the gap between the fingers, so an object held there survives the filter.
    ``base_xyz_m`` / ``base_yaw_rad`` place the Panda base (link0) in frame b.
    """

    enabled: bool = True
    pad_m: float = 0.015
    finger_inner_pad_m: float = 0.002
    base_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        _non_negative("self_filter.pad_m", self.pad_m)
        _non_negative("self_filter.finger_inner_pad_m", self.finger_inner_pad_m)
        if len(self.base_xyz_m) != 3:
            raise ValueError(f"self_filter.base_xyz_m needs 3 values, got {self.base_xyz_m!r}")


@dataclass(frozen=True)
class PlaneConfig:
    """Table removal by RANSAC (Open3D ``segment_plane``) with a near-vertical normal.

    RANSAC runs on at most ``max_points`` points (a fixed-stride subset); the plane is
    refit by least squares on its inliers and applied to all points. Points within
    ``distance_threshold_m`` of the plane or lower than ``above_margin_m`` above it are
    dropped. A plane whose normal is more than ``max_normal_angle_deg`` from base +z is
    rejected and RANSAC retried without its inliers, up to ``max_attempts`` times; so is
    a plane whose inliers span less than ``min_extent_m`` (second PCA extent): an object's
    top face is not the table.
    """

    distance_threshold_m: float = 0.004
    ransac_n: int = 3
    num_iterations: int = 100
    max_points: int = 4000
    max_normal_angle_deg: float = 10.0
    max_attempts: int = 3
    min_inliers: int = 300
    min_extent_m: float = 0.25
    above_margin_m: float = 0.006
    require_plane: bool = True
    seed: int = 0

    @property
    def keep_above_m(self) -> float:
        """Height (m) above the plane below which a point is table: inlier band or margin."""
        return max(self.distance_threshold_m, self.above_margin_m)

    def __post_init__(self) -> None:
        _positive("plane.distance_threshold_m", self.distance_threshold_m)
        if self.ransac_n < 3:
            raise ValueError(f"plane.ransac_n must be >= 3, got {self.ransac_n}")
        for name in ("num_iterations", "max_points", "max_attempts", "min_inliers"):
            if getattr(self, name) < 1:
                raise ValueError(f"plane.{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.max_normal_angle_deg < 90.0:
            raise ValueError(
                f"plane.max_normal_angle_deg must be in (0, 90), got {self.max_normal_angle_deg}"
            )
        _non_negative("plane.above_margin_m", self.above_margin_m)
        _non_negative("plane.min_extent_m", self.min_extent_m)


@dataclass(frozen=True)
class ClusterConfig:
    """Euclidean clustering (Open3D DBSCAN) and selection of the object's cluster.

    A cluster is accepted if it has at least ``min_cluster_points`` points, its largest
    PCA extent is at most ``(1 + extent_tolerance)`` times the model's diagonal, its
    smallest PCA extent at most ``(1 + extent_tolerance)`` times the model's middle
    extent, and its largest extent at least ``min_extent_fraction`` times the model's
    middle extent (a partial view is smaller than the model, never much larger). Too few
    points in the accepted cluster is a separate gate (``GateConfig.min_points``).

    When no cluster fits, the points are clustered again with the radius times each of
    ``coarse_eps_factors`` in turn (the first scale at which one fits is used): a surface seen
    at a grazing angle, or far from the camera, has neighbouring pixels further apart than
    ``eps_m`` and falls apart into pieces each too small for the model.
    """

    eps_m: float = 0.01
    coarse_eps_factors: tuple[float, ...] = (2.0, 3.0)
    min_core_points: int = 8
    min_cluster_points: int = 30
    extent_tolerance: float = 0.25
    min_extent_fraction: float = 0.5
    # In clutter several clusters fit the model's size: register up to this many (ranked by
    # distance to the prior estimate, else by size) and keep the one that passes every gate with
    # the best fitness x view support; with a prior stop early at the first whose ICP fitness
    # reaches accept_fitness (without one every candidate is judged: a neighbour can pass the gates).
    max_candidates: int = 3
    accept_fitness: float = 0.9
    # Several models (estimator.frontend.multi): two observations whose model boxes, each shrunk
    # by this on every side, still overlap cannot both be right (objects touching stay apart)
    association_clearance_m: float = 0.005
    # ... and the points within another object's model box grown by this (it observed in this
    # frame, else its prior) are left out of an object's tracking window (two objects set down
    # 10 cm apart: box_a's points in cyl_a's window failed every cyl_a registration, high RMSE)
    neighbour_exclusion_m: float = 0.005

    def __post_init__(self) -> None:
        _positive("cluster.eps_m", self.eps_m)
        if any(not (f > 1.0) or not np.isfinite(f) for f in self.coarse_eps_factors):
            raise ValueError(
                f"cluster.coarse_eps_factors must be finite and > 1, got {self.coarse_eps_factors}"
            )
        if self.min_core_points < 1 or self.min_cluster_points < 1:
            raise ValueError("cluster.min_core_points and min_cluster_points must be >= 1")
        if self.max_candidates < 1:
            raise ValueError("cluster.max_candidates must be >= 1")
        _fraction("cluster.accept_fitness", self.accept_fitness)
        _non_negative("cluster.association_clearance_m", self.association_clearance_m)
        _non_negative("cluster.neighbour_exclusion_m", self.neighbour_exclusion_m)
        _non_negative("cluster.extent_tolerance", self.extent_tolerance)
        _fraction("cluster.min_extent_fraction", self.min_extent_fraction)


@dataclass(frozen=True)
class InitConfig:
    """Coarse initial pose from the cluster (PCA axes matched to the model's axes).

    The visible points' centroid lies in front of the object's centre; candidates push it
    along the viewing ray by each of ``view_push_fractions`` times the model's half-width
    along the ray. ``spin_angles_deg`` adds candidates rotated about the cluster's first
    principal axis (a partial view's minor axes are often off). Each distinct candidate
    (up to the model's symmetries) runs the first ICP stage on at most
    ``candidate_source_points`` points and is scored by fitness, then RMSE, at the last
    stage's distance; the ``refine_top_k`` best run the whole schedule on all points.
    """

    # With a prior estimate (the back end's T_bo), ICP is seeded from
    # T_co = T_bc^-1 T_bo_prior; without one, from global registration (FPFH + RANSAC). The PCA
    # candidates are tried too unless the seed alone passes (fast_path); the best after ICP wins.
    use_prior: bool = True
    global_when_no_prior: bool = True
    # Fast path: ICP from the seed alone first (the prior, or without one the global
    # registration); accepted if it passes every gate with fitness >= cluster.accept_fitness
    # (else every initial pose is tried).
    fast_path: bool = True
    # Tracking window: with a prior, only the pixels and points within roi_radius_factor x the
    # model's half-diagonal + roi_margin_m of its centre are processed first (the whole frame
    # only if that window gives no observation).
    roi_enabled: bool = True
    roi_radius_factor: float = 1.0
    roi_margin_m: float = 0.03
    # In that window first register, from the prior alone, the points within the model's
    # half-diagonal + track_direct_margin_m of the prior's centre (no clustering); accepted
    # only if it passes every gate with fitness >= cluster.accept_fitness.
    track_direct: bool = True
    track_direct_margin_m: float = 0.03
    # Tracking lost: after this many frames in a row without an observation the prior is
    # ignored for initialisation (global registration again) until an observation succeeds.
    reinit_after_failures: int = 3
    view_push_fractions: tuple[float, ...] = (0.5,)
    spin_angles_deg: tuple[float, ...] = (0.0, 45.0, -45.0, 90.0)
    extent_trim_fraction: float = 0.02
    candidate_source_points: int = 500
    refine_top_k: int = 2
    # With a table plane, also guesses of the object lying on it (registration.resting_candidates),
    # tried when a first detection's PCA guesses fail a gate (not while tracking from a prior):
    # its rest_max_poses most stable resting poses, each at rest_yaw_steps yaws (0: none). A pose
    # found from them must still lie on the table: its lowest point at most rest_max_gap_m above
    # the plane (the guess's premise). Without that check a 60 mm cube was accepted as the
    # 50 x 70 x 110 mm box from one of them in 3 of 60 RANSAC seeds (every other gate passed;
    # tests/unit/test_frontend_core.py::test_wrong_object_fails_the_icp_gates): the box on its
    # side floating 10 mm above the table, its extra length hidden behind the cube.
    rest_max_poses: int = 8
    rest_yaw_steps: int = 12
    rest_max_gap_m: float = 0.004
    # Several models per frame (estimator.frontend.multi): a model without a usable prior (never
    # seen, or lost for reinit_after_failures frames) is searched for on the whole frame, the
    # expensive step (global registration, ~150-200 ms). The first model (the target) is
    # searched in every frame; the others take turns for the remaining searches_per_frame - 1
    # slots, so a frame costs the tracked models plus at most this many searches.
    searches_per_frame: int = 2
    # ... and of the tracked models (a prior, ~20-40 ms each) at most this many per frame: the one
    # the executor works on, then those processed longest ago
    tracked_per_frame: int = 4

    def __post_init__(self) -> None:
        if self.searches_per_frame < 1 or self.tracked_per_frame < 1:
            raise ValueError(
                f"init.searches_per_frame and tracked_per_frame must be >= 1, got {self.searches_per_frame}, "
                f"{self.tracked_per_frame}"
            )
        if not self.view_push_fractions:
            raise ValueError("init.view_push_fractions must not be empty")
        _positive("init.rest_max_gap_m", self.rest_max_gap_m)
        if self.reinit_after_failures < 1:
            raise ValueError("init.reinit_after_failures must be >= 1")
        if not self.spin_angles_deg:
            raise ValueError("init.spin_angles_deg must not be empty")
        if not 0.0 <= self.extent_trim_fraction < 0.5:
            raise ValueError(
                f"init.extent_trim_fraction must be in [0, 0.5), got {self.extent_trim_fraction}"
            )
        if not self.roi_radius_factor >= 1.0 or not self.roi_margin_m >= 0.0:
            raise ValueError(
                f"init.roi_radius_factor must be >= 1 and roi_margin_m >= 0, got "
                f"{self.roi_radius_factor}, {self.roi_margin_m}"
            )
        if self.rest_max_poses < 0 or self.rest_yaw_steps < 0:
            raise ValueError("init.rest_max_poses and rest_yaw_steps must be >= 0")
        if self.candidate_source_points < 10 or self.refine_top_k < 1:
            raise ValueError("init.candidate_source_points must be >= 10 and refine_top_k >= 1")


@dataclass(frozen=True)
class IcpConfig:
    """Point-to-plane ICP, scene cluster (camera frame) onto model samples (object frame).

    Stage k uses correspondence distance ``max_corr_dist_m[k]``, at most
    ``max_iterations[k]`` iterations and robust-kernel scale ``kernel_k_m[k]``
    (``kernel`` is "tukey", "huber", "cauchy" or "none"). The model target is
    ``model_samples`` area-uniform surface samples with exact mesh normals.

    After the schedule, up to ``ray_iterations`` Gauss-Newton steps fit the depth camera's own
    error model (:func:`estimator.frontend.registration.refine_along_rays`): each scene point is paired with
    the model surface ON ITS OWN PIXEL RAY (the mesh ray-cast at the current pose), not with the
    nearest model sample, because a depth camera's error lies along the ray; its residual gets the
    std that implies, ``sigma_z cos(incidence) |p| / z`` (cos at least ``ray_min_cos``; sigma_z
    estimated from the residuals), and Tukey's kernel at ``ray_tukey_c`` sigma. So grazing faces
    count for what they measure, pairs at edges are on the right face, and a pixel that took a
    neighbour's depth across the silhouette (lateral edge noise) pairs with nothing: its ray misses
    the model, or hits it more than ``ray_max_gap_m`` away. The pose moves only along directions
    whose information (rotation scaled by the model's half-diagonal) is at least
    ``ray_min_eig_ratio`` of the strongest. On 20 poses per object of ``bench frontend`` (prior
    1 cm / 5 deg, default noise) the rms error over the Cramer-Rao bound went from [1.88 0.99
    1.29 7.27 1.09 1.60] to [1.46 1.44 1.22 0.60 0.95 0.90] per axis [rx ry rz tx ty tz] for the
    box and from [0.93 1.34 1.32 1.61 1.07 1.50] to about [0.8 0.9 1.0 1.1 0.9 0.9] for the duck;
    ``ray_min_cos`` 0.25 is a little more efficient and 0.4 a little less, but the higher it is
    the less a few grazing pixels (some of them taken from a neighbour) count. 0 = off (the
    schedule's answer).
    """

    max_corr_dist_m: tuple[float, ...] = (0.03, 0.012, 0.005)
    max_iterations: tuple[int, ...] = (25, 25, 30)
    kernel: str = "tukey"
    kernel_k_m: tuple[float, ...] = (0.03, 0.012, 0.005)
    relative_fitness: float = 1e-6
    relative_rmse: float = 1e-6
    model_samples: int = 2000
    model_seed: int = 0
    max_source_points: int = 3000
    ray_iterations: int = 10
    ray_min_cos: float = 0.3
    ray_tukey_c: float = 4.685
    ray_max_gap_m: float = 0.02
    ray_min_hit_cos: float = 0.1
    ray_max_pair_loss: float = 0.04
    ray_min_eig_ratio: float = 1e-6

    def __post_init__(self) -> None:
        n = len(self.max_corr_dist_m)
        if n == 0 or len(self.max_iterations) != n or len(self.kernel_k_m) != n:
            raise ValueError(
                "icp.max_corr_dist_m, max_iterations and kernel_k_m must be non-empty and of "
                f"equal length, got {n}, {len(self.max_iterations)}, {len(self.kernel_k_m)}"
            )
        for d in self.max_corr_dist_m + self.kernel_k_m:
            _positive("icp distances", d)
        if min(self.max_iterations) < 1:
            raise ValueError(f"icp.max_iterations must be >= 1, got {self.max_iterations}")
        if self.kernel not in ("tukey", "huber", "cauchy", "none"):
            raise ValueError(f"icp.kernel must be tukey|huber|cauchy|none, got {self.kernel!r}")
        if self.model_samples < 100 or self.max_source_points < 10:
            raise ValueError("icp.model_samples must be >= 100 and max_source_points >= 10")
        if self.ray_iterations < 0 or not 0 < self.ray_min_eig_ratio < 1 or not 0 < self.ray_min_cos <= 1:
            raise ValueError(
                "icp.ray_iterations must be >= 0, ray_min_eig_ratio in (0, 1) and ray_min_cos in (0, 1], "
                f"got {self.ray_iterations}, {self.ray_min_eig_ratio}, {self.ray_min_cos}"
            )
        if not 0 <= self.ray_min_hit_cos < 1 or not 0 < self.ray_max_pair_loss < 1:
            raise ValueError(
                "icp.ray_min_hit_cos must be in [0, 1) and ray_max_pair_loss in (0, 1), got "
                f"{self.ray_min_hit_cos}, {self.ray_max_pair_loss}"
            )
        if not self.ray_tukey_c > 0 or not self.ray_max_gap_m > 0:
            raise ValueError(
                f"icp.ray_tukey_c and ray_max_gap_m must be > 0, got {self.ray_tukey_c}, {self.ray_max_gap_m}"
            )


@dataclass(frozen=True)
class GateConfig:
    """Acceptance gates for an observation; each failure yields a reason string.

    ``max_rmse_m`` bounds the point-to-plane RMSE (below the depth noise for a good fit;
    Open3D's point-to-point RMSE also holds the model sample spacing, so it is not gated).
    Residuals are truncated at the last ICP distance d, so the bound must be below
    d / sqrt(3) (the RMSE of uniform residuals in +-d) or it could never fire.
    ``max_weak_directions``: an observation with more weak directions than this (see
    ``CovarianceConfig.weak_eig_ratio``) is rejected as degenerate; up to it they are flagged
    in the observation and carry only the weak prior. Measured on box_a (information
    eigenvalue ratio min/max): one visible face ~1e-3 (its in-plane slide and spin rest on the
    silhouette alone: 3 weak directions), two faces 6e-3..1.5e-2, three 3e-2..0.1.
    ``min_view_support`` is the least fraction of the model's camera-facing samples whose
    pixel depth agrees within ``view_support_tol_m``, counting those the camera sees
    through (free space) against it: it rejects a wrong object or size that ICP fits
    well because the visible faces happen to be coplanar with the model's. Samples seen
    at a grazing angle (incidence cosine below ``view_support_min_cos``) are not counted.
    """

    min_points: int = 200
    min_correspondences: int = 150
    min_fitness: float = 0.7
    max_rmse_m: float = 0.002
    max_weak_directions: int = 3
    min_view_support: float = 0.85
    view_support_tol_m: float = 0.01
    view_support_min_cos: float = 0.3
    # The registered model may not sink into the table further than this (m): a pose half
    # below the support plane is physically impossible, however well its visible part fits.
    max_table_penetration_m: float = 0.01
    # Tracking (a prior estimate seeds the registration): a partly occluded object (the hand
    # approaching it) still gives an observation from fewer points; its covariance, from the
    # points it has, says how much less it knows. Without a prior, min_points / _correspondences.
    tracking_min_points: int = 60
    tracking_min_correspondences: int = 50
    # A first detection of a small or sparse object: min_points (and min_correspondences in
    # proportion) fall to this fraction of the pixels the model covers on average at the
    # cluster's depth (its convex hull's area / 4, Cauchy's mean projection), never below the
    # tracking minimums. Measured: random_urdfs 400 at 0.01 (63 x 68 x 55 mm, 30 cm^3, spindly)
    # 0.81 m from the fixed camera showed 191 points above the table, 0.57 of its mean 337; a
    # first detection at 200 never came ("too_few_points" for 90 s). box_a keeps 200 (mean 1095).
    # 0 = off (min_points for every object).
    min_points_view_fraction: float = 0.35
    # The RMSE bound in a noisy frame: max_rmse_m rises to rmse_noise_factor times the depth
    # noise the table shows at the object's depth (segmentation.TablePlane.ray_noise_std_m), at
    # most max_rmse_noise_m. A good fit's point-to-plane RMSE is about that noise times the
    # incidence cosine: rnd_900 (random_urdfs 900 at 0.01) at 0.70 m under 1.7x the default
    # axial noise fitted to 2.0 mm (gate 2.0: rejected, the estimate went stale) with the table's
    # noise 2.73 mm there; the default noise at 0.8 m shows 1.5-1.7 mm (the bound stays 2 mm).
    # 0 = off.
    rmse_noise_factor: float = 1.0
    max_rmse_noise_m: float = 0.0027

    def for_tracking(self) -> GateConfig:
        """These gates with the point and correspondence minimums of tracking."""
        return replace(
            self, min_points=self.tracking_min_points, min_correspondences=self.tracking_min_correspondences
        )

    def for_view(self, mean_view_px: float) -> GateConfig:
        """These gates for a first detection of a model covering ``mean_view_px`` pixels on
        average: min_points at most ``min_points_view_fraction`` of them (not below tracking's),
        min_correspondences in proportion."""
        if not self.min_points_view_fraction > 0 or not np.isfinite(mean_view_px):
            return self  # 0: off
        want = int(np.ceil(self.min_points_view_fraction * mean_view_px))
        n = min(self.min_points, max(self.tracking_min_points, want))
        if n >= self.min_points:
            return self
        corr = max(
            self.tracking_min_correspondences, int(np.ceil(self.min_correspondences * n / self.min_points))
        )
        return replace(self, min_points=n, min_correspondences=min(corr, self.min_correspondences))

    def for_noise(self, depth_noise_m: float) -> GateConfig:
        """These gates with the RMSE bound of a frame whose depth noise is ``depth_noise_m``
        (m, NaN = unknown: unchanged)."""
        if not self.rmse_noise_factor > 0 or not np.isfinite(depth_noise_m):
            return self
        bound = min(self.max_rmse_noise_m, self.rmse_noise_factor * depth_noise_m)
        return self if bound <= self.max_rmse_m else replace(self, max_rmse_m=bound)

    def __post_init__(self) -> None:
        _positive("gate.max_table_penetration_m", self.max_table_penetration_m)
        _non_negative("gate.rmse_noise_factor", self.rmse_noise_factor)
        _positive("gate.max_rmse_noise_m", self.max_rmse_noise_m)
        _fraction("gate.min_points_view_fraction", self.min_points_view_fraction)
        if min(self.min_points, self.min_correspondences) < 7:
            raise ValueError("gate.min_points and min_correspondences must be >= 7")
        if min(self.tracking_min_points, self.tracking_min_correspondences) < 7:
            raise ValueError("gate.tracking_min_points and tracking_min_correspondences must be >= 7")
        _fraction("gate.min_fitness", self.min_fitness)
        _positive("gate.max_rmse_m", self.max_rmse_m)
        if not 0 <= self.max_weak_directions <= 6:
            raise ValueError(f"gate.max_weak_directions must be in 0..6, got {self.max_weak_directions}")
        _fraction("gate.min_view_support", self.min_view_support)
        _positive("gate.view_support_tol_m", self.view_support_tol_m)
        _fraction("gate.view_support_min_cos", self.view_support_min_cos)


@dataclass(frozen=True)
class CovarianceConfig:
    """Observation covariance (see ``registration.censi_covariance``).

    Correspondences fall in three noise classes, each with its own residual variance
    (``s2_k = sum r^2 / dof``, never below the interior class's): INTERIOR surface pairs (model
    normal facing the camera with an incidence cosine above ``facing_min_cos``, pixel not within
    ``edge_radius_px`` of a depth discontinuity of
    relative size ``edge_jump_rel``), EDGE surface pairs (near a discontinuity, where lateral
    sensor noise moves whole runs of pixels across the silhouette) and BACK pairs (scene points
    matched to model samples the camera cannot see or sees edge-on: the contour). The
    information of the edge and back classes is divided by ``edge_info_discount`` and
    ``back_info_discount`` (>= 1): their errors are correlated along the silhouette, so they
    carry fewer independent measurements than pixels. With the ray steps
    (``IcpConfig.ray_iterations``, ``ray_information``) the surface's information is the rays'
    (a pixel that took a neighbour's depth pairs with nothing there, so edge pixels need no
    discount: 1.0), and the nearest-sample pairs, silhouette included, count only along the
    directions the rays leave free. 10 for the silhouette is measured, not derived: over 8 poses
    x 12 noise draws per object the spread ratio per axis was within [0.82, 1.26] with 3 and
    [0.82, 1.18] with 10 (box seen on two faces: the shift along their common edge, which only
    the contour holds, was 2.6x overconfident on one pose with 3); seed 3 (another 8 poses) gave
    [0.83, 1.15] with either. Without the ray steps, 1.5 and 3 (the earlier measurement).

    Weak directions: eigen-directions of the information (rotation scaled by the model's
    half-diagonal, so both blocks are in metres) whose eigenvalue is below ``weak_eig_ratio``
    times the largest. They are reported, and their information is raised to at least that
    of a prior with std ``weak_prior_sigma_m`` (metres; rad x half-diagonal for rotation) so
    the covariance stays finite. ``inflation`` scales the whole covariance (1 = as computed);
    ``floor_sigma_*`` add a diagonal floor (0 = none): an allowance for model error (bias),
    which repeated noise draws do not show.

    Systematic part: a frame's error is not all noise that the next frame redraws. The same
    view gives much the same grazing-angle dropouts and silhouette, hence much the same bias:
    over 12 box poses x 15 noise draws (seeds 777000+, not the benchmark's) the per-pose mean
    error was 0.3-0.7 of the per-frame spread in rotation and 0.15-1.5 in translation (duck: up
    to 0.4), and it vanished with the sim's grazing dropouts off. ``systematic_fraction`` = b
    states it as ``b^2 cov_co`` of an error shared by the frames of one camera: the front end
    publishes it in camera_pose's covariance (camera frame), which the back end fuses as one
    offset per camera, so it does not average away. Not for frames with weak directions (their
    cov_co there is the weak-axis prior, not a measurement). 0 = none.
    """

    inflation: float = 1.0
    # with the ray steps (IcpConfig.ray_iterations), the surface's information is theirs: the
    # covariance is then that of the estimator that made the pose
    ray_information: bool = True
    floor_sigma_rot_rad: float = 0.0
    floor_sigma_t_m: float = 0.0
    edge_jump_rel: float = 0.03
    edge_radius_px: int = 2
    edge_info_discount: float = 1.0
    back_info_discount: float = 10.0
    facing_min_cos: float = 0.25
    weak_eig_ratio: float = 2e-3
    weak_prior_sigma_m: float = 0.1
    systematic_fraction: float = 0.5
    # the published covariance's largest / smallest eigenvalue at most this (the message
    # contract refuses above 1e9 after the conversion to the ROS convention; registration.py)
    max_condition: float = 1e7

    def __post_init__(self) -> None:
        _positive("covariance.inflation", self.inflation)
        _non_negative("covariance.systematic_fraction", self.systematic_fraction)
        if not 1.0 < self.max_condition <= 1e9:
            raise ValueError(f"covariance.max_condition must be in (1, 1e9], got {self.max_condition}")
        _non_negative("covariance.floor_sigma_rot_rad", self.floor_sigma_rot_rad)
        _non_negative("covariance.floor_sigma_t_m", self.floor_sigma_t_m)
        _positive("covariance.edge_jump_rel", self.edge_jump_rel)
        if self.edge_radius_px < 0:
            raise ValueError(f"covariance.edge_radius_px must be >= 0, got {self.edge_radius_px}")
        for name in ("edge_info_discount", "back_info_discount"):
            if not getattr(self, name) >= 1.0:
                raise ValueError(f"covariance.{name} must be >= 1, got {getattr(self, name)}")
        _fraction("covariance.weak_eig_ratio", self.weak_eig_ratio)
        _fraction("covariance.facing_min_cos", self.facing_min_cos)
        _positive("covariance.weak_prior_sigma_m", self.weak_prior_sigma_m)


@dataclass(frozen=True)
class GlobalRegConfig:
    """FPFH + RANSAC + ICP settings (distances in metres).

    ``voxel_m`` downsampling cube side for both clouds; ``normal_radius_m`` /
    ``normal_max_nn`` the scene normal neighbourhood; ``feature_radius_m`` /
    ``feature_max_nn`` the FPFH neighbourhood; RANSAC accepts a correspondence within
    ``ransac_max_corr_dist_m``, rejects samples whose edge lengths differ by more than
    ``edge_length_ratio`` (0..1, 1 = identical), samples ``ransac_n`` pairs, and stops after
    ``max_iterations`` or at ``confidence``. Up to ``n_trials`` RANSAC runs use seeds
    ``rng_seed + seed_offset + k``, stopping early once a refined fit reaches
    ``accept_fitness`` (inlier fraction at the last refinement distance). The refinement is
    point-to-plane ICP with the ``refine_*`` stage schedule (tuples of equal length) on at
    most ``max_source_points`` cluster points.
    """

    voxel_m: float = 0.005
    normal_radius_m: float = 0.012
    normal_max_nn: int = 30
    feature_radius_m: float = 0.025
    feature_max_nn: int = 100
    ransac_max_corr_dist_m: float = 0.0075
    edge_length_ratio: float = 0.9
    mutual_filter: bool = True
    ransac_n: int = 3
    max_iterations: int = 100000
    confidence: float = 0.999
    n_trials: int = 3
    accept_fitness: float = 0.9
    seed_offset: int = 0
    refine_max_corr_dist_m: tuple[float, ...] = (0.012, 0.005)
    refine_max_iterations: tuple[int, ...] = (25, 30)
    refine_kernel: str = "tukey"
    refine_kernel_k_m: tuple[float, ...] = (0.012, 0.005)
    max_source_points: int = 3000

    def __post_init__(self) -> None:
        for name in (
            "voxel_m",
            "normal_radius_m",
            "feature_radius_m",
            "ransac_max_corr_dist_m",
        ):
            _positive(name, getattr(self, name))
        if not 0.0 < self.edge_length_ratio <= 1.0:
            raise ValueError(
                f"global_registration.edge_length_ratio must be in (0, 1], got {self.edge_length_ratio}"
            )
        if not 0.0 <= self.accept_fitness <= 1.0:
            raise ValueError(
                f"global_registration.accept_fitness must be in [0, 1], got {self.accept_fitness}"
            )
        if not 0.0 < self.confidence <= 1.0:
            raise ValueError(f"global_registration.confidence must be in (0, 1], got {self.confidence}")
        if self.ransac_n < 3 or self.max_iterations < 1 or self.n_trials < 1:
            raise ValueError(
                "global_registration.ransac_n must be >= 3, max_iterations >= 1 and n_trials >= 1, "
                f"got {self.ransac_n}, {self.max_iterations}, {self.n_trials}"
            )
        if self.normal_max_nn < 3 or self.feature_max_nn < 3:
            raise ValueError(
                "global_registration.normal_max_nn and feature_max_nn must be >= 3, "
                f"got {self.normal_max_nn}, {self.feature_max_nn}"
            )
        # IcpConfig validates the refinement schedule (lengths, distances, kernel).
        self.refine_icp_config()

    def refine_icp_config(self) -> IcpConfig:
        """The refinement schedule as the :class:`IcpConfig` that ``refine_icp`` takes."""
        try:
            return IcpConfig(
                max_corr_dist_m=self.refine_max_corr_dist_m,
                max_iterations=self.refine_max_iterations,
                kernel=self.refine_kernel,
                kernel_k_m=self.refine_kernel_k_m,
                max_source_points=self.max_source_points,
                ray_iterations=0,  # the front end refines the chosen pose along the rays itself
            )
        except ValueError as e:
            raise ValueError(f"global_registration refinement: {e}") from None


@dataclass(frozen=True)
class TableCalibrationConfig:
    """The table plane as a calibration target (:mod:`estimator.frontend.table_calibration`):
    each observation's extrinsic is corrected in height, roll and pitch by the table fitted in
    the frame (its top is z = 0 of frame b, ``hardware.table``), the plane's own noise
    ``tilt_sigma_rad`` / ``offset_sigma_m``; a correction beyond ``gate_probability`` of the
    stated calibration is not applied."""

    enabled: bool = True
    tilt_sigma_rad: float = 0.001
    offset_sigma_m: float = 0.001
    gate_probability: float = 0.999

    def __post_init__(self) -> None:
        _positive("table_calibration.tilt_sigma_rad", self.tilt_sigma_rad)
        _positive("table_calibration.offset_sigma_m", self.offset_sigma_m)
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(
                f"table_calibration.gate_probability must be in (0, 1), got {self.gate_probability}"
            )


@dataclass(frozen=True)
class ObstacleConfig:
    """Unknown obstacles (:mod:`estimator.frontend.obstacles`): every ``every_s`` of sim time
    the whole frame's clusters that no registered model explains are published as boxes on
    ``estimator/obstacles`` (a whole-frame segmentation is run for it when every model tracked
    in its window that frame). A cluster point is explained within ``margin_m`` of a known
    object's model bounds; a cluster is an obstacle with at most ``max_explained_fraction`` of
    its points explained and at least ``min_points`` unexplained; at most ``max_obstacles`` (the
    largest) per report."""

    enabled: bool = True
    every_s: float = 1.0
    margin_m: float = 0.01
    max_explained_fraction: float = 0.5
    min_points: int = 30
    max_obstacles: int = 32

    def __post_init__(self) -> None:
        _positive("obstacles.every_s", self.every_s)
        _non_negative("obstacles.margin_m", self.margin_m)
        _fraction("obstacles.max_explained_fraction", self.max_explained_fraction)
        if self.min_points < 1 or not 1 <= self.max_obstacles <= 64:
            raise ValueError(
                f"obstacles.min_points must be >= 1 and max_obstacles in [1, 64], got "
                f"{self.min_points}, {self.max_obstacles}"
            )


@dataclass(frozen=True)
class FrontendConfig:
    """The front end's tuning (``[frontend.advanced]``). ``pixel_stride`` subsamples the depth
    image (1 = all). ``joint_state_max_skew_s``: the node pairs each depth frame with the joint
    state nearest its stamp for the self filter, none if further than this (s)."""

    pixel_stride: int = 1
    joint_state_max_skew_s: float = 0.05
    min_depth_m: float = 0.1
    max_depth_m: float = 3.0
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    self_filter: SelfFilterConfig = field(default_factory=SelfFilterConfig)
    plane: PlaneConfig = field(default_factory=PlaneConfig)
    cluster: ClusterConfig = field(default_factory=ClusterConfig)
    init: InitConfig = field(default_factory=InitConfig)
    icp: IcpConfig = field(default_factory=IcpConfig)
    gate: GateConfig = field(default_factory=GateConfig)
    covariance: CovarianceConfig = field(default_factory=CovarianceConfig)
    global_registration: GlobalRegConfig = field(default_factory=GlobalRegConfig)
    hypotheses: HypothesisConfig = field(default_factory=HypothesisConfig)
    table_calibration: TableCalibrationConfig = field(default_factory=TableCalibrationConfig)
    obstacles: ObstacleConfig = field(default_factory=ObstacleConfig)

    def __post_init__(self) -> None:
        d_last = self.icp.max_corr_dist_m[-1]
        if not self.gate.max_rmse_m < d_last / np.sqrt(3.0):
            raise ValueError(
                f"gate.max_rmse_m ({self.gate.max_rmse_m}) must be < icp.max_corr_dist_m[-1] "
                f"/ sqrt(3) = {d_last / np.sqrt(3.0):.4f} m, else it can never reject"
            )
        if self.gate.rmse_noise_factor > 0 and not self.gate.max_rmse_noise_m < d_last / np.sqrt(3.0):
            raise ValueError(
                f"gate.max_rmse_noise_m ({self.gate.max_rmse_noise_m}) must be < icp.max_corr_dist_m[-1] "
                f"/ sqrt(3) = {d_last / np.sqrt(3.0):.4f} m, else it can never reject"
            )
        _positive("joint_state_max_skew_s", self.joint_state_max_skew_s)
        if self.pixel_stride < 1:
            raise ValueError(f"pixel_stride must be >= 1, got {self.pixel_stride}")
        _positive("min_depth_m", self.min_depth_m)
        if not self.max_depth_m > self.min_depth_m:
            raise ValueError(f"max_depth_m ({self.max_depth_m}) must be > min_depth_m ({self.min_depth_m})")


@dataclass(frozen=True)
class FrontendNodeConfig:
    """One front-end node: the shared ``[hardware]`` and ``[scenario]``, ``[frontend]`` and
    ``[frontend.advanced]`` (:class:`FrontendConfig`).

    ``camera_id``: the scenario camera this front end serves (one front end per camera). It
    registers the scenario's target object, with ``scene_objects`` (the default) the model of
    every object the scenario names, and the models in ``object_ids``; each cluster by one model
    at most (:class:`estimator.frontend.multi.MultiFrontEnd`), the clusters none explains as
    unknown obstacles (``advanced.obstacles``). One estimate per model: two objects of the same
    model in a scene are not told apart. The robot self filter cuts out the arm and hand of
    ``hardware``.
    """

    hardware: HardwareConfig = field(default_factory=HardwareConfig)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    camera_id: str = "fixed"
    scene_objects: bool = True
    object_ids: tuple[str, ...] = ()
    advanced: FrontendConfig = field(default_factory=FrontendConfig)

    def __post_init__(self) -> None:
        if self.camera_id not in self.scenario.camera_ids:
            raise ValueError(
                f"frontend.camera_id {self.camera_id!r} is not a scenario camera: "
                f"known are {list(self.scenario.camera_ids)}"
            )

    @property
    def registered_ids(self) -> tuple[str, ...]:
        """The object models this front end registers: the target first, then (with
        ``scene_objects``) the scenario's other objects in their order, then ``object_ids``."""
        scene = tuple(o.object_id for o in self.scenario.objects) if self.scene_objects else ()
        return tuple(dict.fromkeys((self.scenario.target, *scene, *self.object_ids)))
