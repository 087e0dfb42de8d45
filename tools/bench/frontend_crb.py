"""Cramer-Rao bound of a single-frame object pose for ``bench frontend``.

The bound is for the simulator's depth model (:mod:`robot_sim.depth_noise`) at the TRUE pose.
A pixel measures the object when its noise-free ray hits the object's surface and its noisy
image still has a return there that was not swapped by lateral edge noise (a swapped pixel
carries the depth of a neighbour across a discontinuity, more than ``swap_sigmas`` axial std
away: it says nothing about the surface on its own ray). Axial noise moves a pixel's point along
its ray, so its point-to-plane residual has std ``sigma_z(z) cos(theta) |p| / z``, with theta the
incidence angle of the TRUE surface (the renderer's ``cos_incidence``) and sigma_z the configured
axial + quantisation std. The information is ``sum_i J_i^T J_i / sigma_i^2`` (``J_i`` the
point-to-plane Jacobian over ``xi``, right perturbation of ``T_co``, GTSAM order), each pixel's
surface normal taken from a dense sampling of the mesh (``DenseModel``): a pixel whose nearest
sample's normal disagrees with the renderer's incidence (within ``cos_tol``) lies on an edge
between faces and is left out rather than given the wrong face.

A pose direction no pixel's surface constrains (a box seen on two faces, the third grazing and
dropped, slides along their common edge) has no finite bound from the surface: only the
silhouette, which this bound does not model, holds it. Such axes are reported as ``inf``
(the information's eigenvalue below ``null_ratio`` of the largest, rotation scaled by the
model's half-diagonal, with a component over 0.1 on that axis) and left out of the efficiency
ratio, which counts them. The bench reads the ground truth; the front end never does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from estimator.frontend.registration import tangent_scale
from estimator.frontend.segmentation import ray_grid
from messages.camera_model import DepthNoiseConfig, depth_sigma_total_m
from messages.objects import ObjectModel, sample_surface
from messages.se3 import inv, point_to_plane_jacobian

__all__ = ["DenseModel", "crb_std", "dense_model"]


@dataclass(frozen=True)
class DenseModel:
    """Dense surface samples of an object model (frame o) with their face normals, and a KD-tree."""

    points_o: np.ndarray
    normals_o: np.ndarray
    tree: cKDTree
    half_diag_m: float


def dense_model(model: ObjectModel, n_samples: int = 100_000, seed: int = 1) -> DenseModel:
    """``n_samples`` area-uniform samples of the model's mesh (about 0.6 mm apart on a 5 x 7 x 11 cm box)."""
    V, F = model.mesh()
    pts, nrm = sample_surface(V, F, n_samples, np.random.default_rng(seed))
    return DenseModel(pts, nrm, cKDTree(pts), model.half_diagonal_m)


def crb_std(
    depth_clean_m: np.ndarray,
    depth_noisy_m: np.ndarray,
    cos_incidence: np.ndarray,
    K: np.ndarray,
    T_co_true: np.ndarray,
    model: DenseModel,
    noise: DepthNoiseConfig,
    pixel_stride: int = 1,
    on_surface_tol_m: float = 0.002,
    cos_tol: float = 0.05,
    swap_sigmas: float = 5.0,
    null_ratio: float = 1e-6,
) -> tuple[np.ndarray, int]:
    """(Cramer-Rao std per axis [rot rad x3, trans m x3] of ``T_co``, pixels used); see the module
    docstring. Zero noise gives zeros; fewer than 6 pixels gives NaNs; an axis the surface does not
    constrain gives ``inf``."""
    st = pixel_stride
    xz, yz = ray_grid(K, depth_clean_m.shape, st)
    z = depth_clean_m[::st, ::st].astype(float)
    zn = depth_noisy_m[::st, ::st].astype(float)
    ok = np.isfinite(z) & np.isfinite(zn) & (z > 0)
    z, zn = z[ok], zn[ok]
    cos = np.asarray(cos_incidence, dtype=float)[::st, ::st][ok]
    cos = np.clip(np.nan_to_num(cos, nan=0.0), 0.0, 1.0)
    p_c = np.stack([xz[ok] * z, yz[ok] * z, z], axis=1)
    T_oc = inv(T_co_true)
    x_o = p_c @ T_oc[:3, :3].T + T_oc[:3, 3]
    dist, idx = model.tree.query(x_o, distance_upper_bound=on_surface_tol_m)  # misses: inf, len
    near = np.isfinite(dist)
    x_o, idx, dist, z, zn, cos, p_c = (
        x_o[near],
        idx[near],
        dist[near],
        z[near],
        zn[near],
        cos[near],
        p_c[near],
    )
    n_o = model.normals_o[idx]
    rng_m = np.linalg.norm(p_c, axis=1)
    cos_model = np.abs(np.einsum("ij,ij->i", n_o @ T_co_true[:3, :3].T, p_c)) / rng_m
    on = (dist < on_surface_tol_m) & (np.abs(cos_model - cos) < cos_tol)
    if noise.enabled:
        sigma_z = depth_sigma_total_m(z, noise, float(K[0, 0]), np.arccos(cos))
        on &= np.abs(zn - z) <= swap_sigmas * sigma_z  # not swapped by lateral edge noise
    n_px = int(on.sum())
    if n_px < 6:
        return np.full(6, np.nan), n_px
    if not noise.enabled:
        return np.zeros(6), n_px
    sigma_r = np.maximum(sigma_z[on] * cos[on] * rng_m[on] / z[on], 1e-9)
    J = point_to_plane_jacobian(x_o[on], n_o[on]) / sigma_r[:, None]
    scale = tangent_scale(model.half_diag_m)  # xi = scale * y (metres both)
    H_y = (J.T @ J) * np.outer(scale, scale)
    lam, V = np.linalg.eigh(0.5 * (H_y + H_y.T))
    null = lam <= null_ratio * lam[-1]
    var = (V[:, ~null] ** 2 / lam[~null]).sum(axis=1) * scale**2
    std = np.sqrt(var)
    std[(V[:, null] ** 2).sum(axis=1) > 0.1] = np.inf
    return std, n_px
