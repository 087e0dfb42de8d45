"""Pose hypotheses of near-symmetric objects: refine and score every near-symmetric alternative.

A model's near-symmetries N (:mod:`messages.near_symmetry`: a lego brick upside down, a mug spun
about its axis) are poses ``T_co @ N`` a registration may land on as easily as on ``T_co``. After
the accepted registration the front end refines ICP from each ``T_co @ N`` (the schedule's last
stage, then the ray steps, as the primary was) and scores the primary and every alternative the
same way (:func:`pose_log_likelihood`); the best becomes the primary, and every alternative is
reported with its score, so the back end can weigh them over many views.

**Score** (nats): the log-likelihood of the depth image in the pixel window of the pose, under the
camera's own error model along each pixel ray. For every pixel (at the front end's stride) in the
bounding box of the object's cluster and of the model projected at the pose, with measured depth
z (NaN: no return) and the model's depth z_hat along the same ray (inf: the ray misses it),
r = (z - z_hat) / sigma:

* the model is hit and ``|r| <= c``: ``-r^2 / 2`` (the depth agrees within the noise);
* the model is hit and ``r > c`` (the camera sees through it: free space) or its surface there
  lies below the table plane: ``-c^2 / 2``;
* the model is hit and ``r < -c``: ``-c^2 / 2`` for a cluster pixel (an object point in front
  of the model: unexplained), else 0 (an occluder);
* the model is missed: ``-c^2 / 2`` for a cluster pixel, else 0; no return: 0.

The sum is divided by ``pixels_per_sample`` (neighbouring pixels share the lateral edge noise
and the disparity quantisation, so they are not independent measurements). Pixels outside every
window score 0 for every pose, so scores of poses of one frame compare: their difference is a
log-likelihood ratio. sigma is the depth std the primary's ray steps estimated (floored at
``score_sigma_floor_m``: the model's own error), the same for every pose of the frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from estimator.frontend import registration as reg
from estimator.frontend.config import IcpConfig
from estimator.frontend.hypothesis_config import HypothesisConfig
from estimator.frontend.segmentation import TablePlane, pixel_coords
from messages.near_symmetry import group_distance_rad
from messages.se3 import inv

__all__ = [
    "Alternative",
    "HypothesisConfig",
    "cluster_mask",
    "distinct_from",
    "last_stage",
    "pose_log_likelihood",
    "refined_alternatives",
    "score_poses",
    "score_sigma_m",
]


@dataclass(frozen=True)
class Alternative:
    """A near-symmetric alternative of an observation: ``T_co`` (4x4, at the declared-symmetry
    representative nearest the primary), its ``score`` (nats, module docstring) and whether it is
    ``close`` to the primary's (within ``close_margin_nats``)."""

    T_co: np.ndarray
    score: float
    close: bool = False


def score_sigma_m(ray_fits: list[reg.RayFit | None], cfg: HypothesisConfig) -> float:
    """The depth std (m) of a frame's scores: the smallest of the poses' ray-step estimates (a
    wrong pose's residuals hold its misfit too), floored; the floor without any."""
    s = [math.sqrt(f.sigma2) for f in ray_fits if f is not None and f.sigma2 > 0]
    return max(min(s, default=0.0), cfg.score_sigma_floor_m)


def last_stage(cfg: IcpConfig, hc: HypothesisConfig) -> IcpConfig:
    """The refinement of a near-symmetric start (already close): the ICP schedule's last stage
    alone, with ``hc``'s iteration and point limits, then its ray steps."""
    return replace(
        cfg,
        max_corr_dist_m=cfg.max_corr_dist_m[-1:],
        max_iterations=(min(cfg.max_iterations[-1], hc.refine_icp_iterations),),
        kernel_k_m=cfg.kernel_k_m[-1:],
        max_source_points=min(cfg.max_source_points, hc.refine_source_points),
        ray_iterations=min(cfg.ray_iterations, hc.refine_ray_iterations),
    )


def score_poses(
    registrations: list[reg.Registration],
    cluster_c: np.ndarray,
    target: reg.ModelTarget,
    depth_m: np.ndarray,
    K: np.ndarray,
    T_bc: np.ndarray,
    plane: TablePlane | None,
    cfg: HypothesisConfig,
    stride: int = 1,
) -> np.ndarray:
    """The score (nats) of each registration's pose on this frame, all with one sigma
    (:func:`score_sigma_m` of their ray fits)."""
    sigma = score_sigma_m([r.ray_fit for r in registrations], cfg)
    mask = cluster_mask(cluster_c, K, depth_m.shape)
    return np.array(
        [
            pose_log_likelihood(r.T_co, target, depth_m, K, mask, cluster_c, T_bc, plane, sigma, cfg, stride)
            for r in registrations
        ]
    )


def refined_alternatives(
    primary: reg.Registration,
    near: tuple[np.ndarray, ...],
    target: reg.ModelTarget,
    icp_cfg: IcpConfig,
    cfg: HypothesisConfig,
) -> list[reg.Registration]:
    """The primary's near-symmetric alternatives ``T_co @ N`` (N 4x4, frame o), each refined by
    :func:`last_stage` ICP on the primary's points, that stay distinct (:func:`distinct_from`) from
    the primary and from each other; at most ``cfg.max_alternatives``."""
    out: list[reg.Registration] = []
    poses = [primary.T_co]
    stage = last_stage(icp_cfg, cfg)
    for N in near[: cfg.max_alternatives]:
        r = reg.refine_icp(primary.source_points_c, target, primary.T_co @ N, stage)
        if distinct_from(r.T_co, poses, target, cfg):
            out.append(r)
            poses.append(r.T_co)
    return out


def distinct_from(
    T_co: np.ndarray, others: list[np.ndarray], target: reg.ModelTarget, cfg: HypothesisConfig
) -> bool:
    """Whether ``T_co`` is farther than the distinct_* tolerances from each of ``others``
    (rotation modulo the model's declared symmetry; translation of the model's centroid)."""
    tol = math.radians(cfg.distinct_rot_deg)
    c = target.shape.centroid
    for T in others:
        R = T[:3, :3].T @ T_co[:3, :3]
        dt = float(np.linalg.norm((T_co[:3, :3] @ c + T_co[:3, 3]) - (T[:3, :3] @ c + T[:3, 3])))
        if dt < cfg.distinct_t_m and group_distance_rad(R, target.symmetries, target.symmetry_axis) < tol:
            return False
    return True


def cluster_mask(points_c: np.ndarray, K: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """HxW bool: the pixels of the cluster's camera-frame points."""
    u, v = (np.rint(c).astype(np.int64) for c in pixel_coords(points_c, K))
    h, w = shape
    ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    mask = np.zeros((h, w), dtype=bool)
    mask[v[ok], u[ok]] = True
    return mask


def _window(points_c: np.ndarray, K: np.ndarray, shape: tuple[int, int], stride: int) -> tuple[int, ...]:
    u, v = pixel_coords(points_c[points_c[:, 2] > 1e-6], K)
    h, w = shape
    u0, v0 = max(0, int(np.floor(u.min())) - 1), max(0, int(np.floor(v.min())) - 1)
    u0, v0 = u0 // stride * stride, v0 // stride * stride
    return v0, min(h, int(np.ceil(v.max())) + 2), u0, min(w, int(np.ceil(u.max())) + 2)


def pose_log_likelihood(
    T_co: np.ndarray,
    target: reg.ModelTarget,
    depth_m: np.ndarray,
    K: np.ndarray,
    in_cluster: np.ndarray,
    cluster_c: np.ndarray,
    T_bc: np.ndarray,
    plane: TablePlane | None,
    sigma_m: float,
    cfg: HypothesisConfig,
    stride: int = 1,
) -> float:
    """The score (nats, module docstring) of ``T_co`` on one depth frame: ``in_cluster`` HxW bool
    (:func:`cluster_mask` of ``cluster_c``, the object's camera-frame points), ``plane`` the table
    (frame b, None: no table term), ``sigma_m`` the depth std, ``stride`` the pixel stride."""
    V_c = target.vertices_o @ T_co[:3, :3].T + T_co[:3, 3]
    v0, v1, u0, u1 = _window(np.vstack([V_c, cluster_c]), K, depth_m.shape, stride)
    if v1 <= v0 or u1 <= u0:
        return 0.0
    v, u = np.mgrid[v0:v1:stride, u0:u1:stride].astype(np.float64)
    yz = (v - K[1, 2]) / K[1, 1]
    xz = (u - K[0, 2] - K[0, 1] * yz) / K[0, 0]
    d_c = np.stack([xz.ravel(), yz.ravel(), np.ones(xz.size)], axis=1)
    norm = np.linalg.norm(d_c, axis=1)
    T_oc = inv(T_co)
    t_hit, _ = target.raycaster.cast(T_oc[:3, 3], (d_c / norm[:, None]) @ T_oc[:3, :3].T)
    z_hat = t_hit / norm  # along z: the rays have z = 1
    z = depth_m[v0:v1:stride, u0:u1:stride].astype(np.float64).ravel()
    obj = in_cluster[v0:v1:stride, u0:u1:stride].ravel()
    c = cfg.truncation_sigma
    hit = np.isfinite(z_hat)
    with np.errstate(invalid="ignore"):
        r = (z - z_hat) / sigma_m
        ll = np.where(np.abs(r) <= c, -0.5 * r * r, 0.0)
        bad = hit & ((r > c) | (obj & (r < -c)))
        bad |= ~hit & obj
    if plane is not None and np.any(hit):
        p_b = (d_c[hit] * z_hat[hit, None]) @ T_bc[:3, :3].T + T_bc[:3, 3]
        below = np.zeros(len(z), dtype=bool)
        below[hit] = plane.height_m(p_b) < -cfg.table_tolerance_m
        bad |= below
    ll = np.where(bad, -0.5 * c * c, np.where(hit & np.isfinite(z), ll, 0.0))
    return float(ll.sum()) / cfg.pixels_per_sample
