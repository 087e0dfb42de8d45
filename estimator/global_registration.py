"""Global registration of a segmented cluster to the model when no pose prior exists.

FPFH features on voxel-downsampled clouds (scene normals estimated and turned to the camera,
model normals exact from the mesh), RANSAC over feature correspondences (mutual filter,
edge-length and distance checkers), then a short point-to-plane ICP refinement
(:func:`estimator.registration.refine_icp`). RANSAC is retried with derived seeds while the
refined fit stays below an acceptance fitness; the trial with the highest fitness (then
lowest RMSE) wins.

SOURCE = scene cluster in the camera frame c, TARGET = model samples in the object frame o,
so RANSAC and ICP estimate ``T_oc``; the result is ``T_co = inv(T_oc)`` (4x4, m). Pure
computation; Open3D only through :mod:`estimator.o3d_engine`; ``time_s`` is measured with
``time.perf_counter`` as instrumentation only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from estimator import o3d_engine
from estimator.frontend_config import IcpConfig
from estimator.registration import ModelTarget, refine_icp
from messages.se3 import inv

__all__ = [
    "GlobalModelFeatures",
    "GlobalRegConfig",
    "GlobalResult",
    "global_register",
    "prepare_global_model",
    "voxel_representatives",
]


def _positive(name: str, value: float) -> None:
    if not value > 0.0:
        raise ValueError(f"global_registration.{name} must be > 0, got {value}")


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
            )
        except ValueError as e:
            raise ValueError(f"global_registration refinement: {e}") from None


@dataclass(frozen=True)
class GlobalModelFeatures:
    """Downsampled model (object frame o) with exact normals and FPFH (33xN), built once."""

    points_o: np.ndarray
    normals_o: np.ndarray
    features: np.ndarray


@dataclass(frozen=True)
class GlobalResult:
    """``T_co`` (4x4) after RANSAC + ICP; ``fitness`` (inlier fraction of the cluster) and
    ``rmse`` (m, Open3D's inlier RMSE) at the last refinement distance, ``n_correspondences``
    the final ICP correspondences, ``time_s`` the wall time of the call (instrumentation),
    ``ransac_fitness`` the winning trial's RANSAC inlier fraction of the downsampled scene."""

    T_co: np.ndarray
    fitness: float
    rmse: float
    n_correspondences: int
    time_s: float
    ransac_fitness: float = float("nan")


def voxel_representatives(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Indices (sorted) of one point per occupied cube of side ``voxel_m``: the one nearest
    the cube's centroid, so attributes such as exact normals stay valid."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    keys = np.floor(points / voxel_m).astype(np.int64)
    _, inv_idx = np.unique(keys, axis=0, return_inverse=True)
    inv_idx = inv_idx.reshape(-1)
    n = int(inv_idx.max()) + 1
    sums = np.zeros((n, 3))
    np.add.at(sums, inv_idx, points)
    counts = np.bincount(inv_idx, minlength=n)[:, None]
    d = np.linalg.norm(points - (sums / counts)[inv_idx], axis=1)
    order = np.lexsort((d, inv_idx))
    first = np.r_[True, inv_idx[order][1:] != inv_idx[order][:-1]]
    return np.sort(order[first])


def prepare_global_model(target: ModelTarget, cfg: GlobalRegConfig) -> GlobalModelFeatures:
    """Downsample the model samples (exact normals kept) and compute their FPFH."""
    idx = voxel_representatives(target.points_o, cfg.voxel_m)
    pts, nrm = target.points_o[idx], target.normals_o[idx]
    feat = o3d_engine.fpfh_features(pts, nrm, cfg.feature_radius_m, cfg.feature_max_nn)
    return GlobalModelFeatures(pts, nrm, feat)


def global_register(
    cluster_points_c: np.ndarray,
    target: ModelTarget,
    cfg: GlobalRegConfig,
    rng_seed: int,
    model: GlobalModelFeatures | None = None,
) -> GlobalResult:
    """Estimate ``T_co`` of the object whose (partial) surface is ``cluster_points_c`` (Nx3,
    camera frame c, m) without any prior.

    ``model`` is :func:`prepare_global_model` of ``target`` (computed here if None; pass it
    to reuse it across frames). ``rng_seed`` seeds RANSAC. Raises ValueError if the cluster
    is too small to register (fewer than ``ransac_n`` downsampled points).
    """
    t0 = time.perf_counter()
    pts = np.asarray(cluster_points_c, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise ValueError(f"cluster_points_c must be a finite Nx3 array, got shape {pts.shape}")
    if model is None:
        model = prepare_global_model(target, cfg)
    src = o3d_engine.voxel_downsample(pts, cfg.voxel_m)
    if len(src) < max(cfg.ransac_n, 10):
        raise ValueError(f"cluster has {len(src)} points after {cfg.voxel_m} m downsampling, need >= 10")
    src_n = o3d_engine.estimate_normals(src, cfg.normal_radius_m, cfg.normal_max_nn, (0.0, 0.0, 0.0))
    src_f = o3d_engine.fpfh_features(src, src_n, cfg.feature_radius_m, cfg.feature_max_nn)
    icp_cfg = cfg.refine_icp_config()
    best: tuple[tuple[float, float], GlobalResult] | None = None
    for k in range(cfg.n_trials):
        ran = o3d_engine.ransac_feature_matching(
            src,
            model.points_o,
            src_f,
            model.features,
            cfg.ransac_max_corr_dist_m,
            cfg.edge_length_ratio,
            cfg.mutual_filter,
            cfg.ransac_n,
            cfg.max_iterations,
            cfg.confidence,
            int(rng_seed) + cfg.seed_offset + k,
        )
        reg = refine_icp(pts, target, inv(ran.T_ts), icp_cfg)
        score = (reg.fitness, -reg.inlier_rmse_m)
        if best is None or score > best[0]:
            res = GlobalResult(
                reg.T_co, reg.fitness, reg.inlier_rmse_m, reg.n_correspondences, 0.0, ran.fitness
            )
            best = (score, res)
        if reg.fitness >= cfg.accept_fitness:
            break
    assert best is not None
    r = best[1]
    return GlobalResult(
        r.T_co, r.fitness, r.rmse, r.n_correspondences, time.perf_counter() - t0, r.ransac_fitness
    )
