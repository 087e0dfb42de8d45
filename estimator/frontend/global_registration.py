"""Global registration of a segmented cluster to the model when no pose prior exists.

FPFH features on voxel-downsampled clouds (scene normals estimated and turned to the camera,
model normals exact from the mesh), RANSAC over feature correspondences (mutual filter,
edge-length and distance checkers), then a short point-to-plane ICP refinement
(:func:`estimator.frontend.registration.refine_icp`). RANSAC is retried with derived seeds while the
refined fit stays below an acceptance fitness; the trial with the highest fitness (then
lowest RMSE) wins.

SOURCE = scene cluster in the camera frame c, TARGET = model samples in the object frame o,
so RANSAC and ICP estimate ``T_oc``; the result is ``T_co = inv(T_oc)`` (4x4, m). Pure
computation; Open3D only through :mod:`estimator.frontend.o3d_engine`; ``time_s`` is measured with
``time.perf_counter`` as instrumentation only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from estimator.frontend import o3d_engine
from estimator.frontend.config import GlobalRegConfig
from estimator.frontend.registration import ModelTarget, refine_icp
from messages.se3 import inv

__all__ = [
    "GlobalModelFeatures",
    "GlobalRegConfig",
    "GlobalResult",
    "global_register",
    "prepare_global_model",
    "voxel_representatives",
]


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
