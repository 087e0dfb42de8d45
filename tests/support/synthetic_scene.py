"""Synthetic depth scenes for front-end tests: a pinhole camera looking at the table and
meshes ray-cast with Open3D, plus seeded Gaussian depth noise (m)."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from messages.se3 import look_at, make_T

W_PX, H_PX, FOV_Y_DEG = 320, 240, 45.0
NOISE_M = 0.001


def camera(eye=(1.05, 0.0, 0.55), target=(0.5, 0.0, 0.05)) -> tuple[np.ndarray, np.ndarray]:
    """(T_bc optical frame, K) of a pinhole camera looking at ``target`` with base +z up."""
    T = look_at(eye, target)
    fy = 0.5 * H_PX / np.tan(0.5 * np.deg2rad(FOV_Y_DEG))
    K = np.array([[fy, 0.0, 0.5 * W_PX - 0.5], [0.0, fy, 0.5 * H_PX - 0.5], [0.0, 0.0, 1.0]])
    return T, K


def box_mesh(extent_m, T_b) -> tuple[np.ndarray, np.ndarray]:
    h = 0.5 * np.asarray(extent_m, float)
    V = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h
    F = np.array(
        [[4, 6, 7], [4, 7, 5], [0, 1, 3], [0, 3, 2], [2, 3, 7], [2, 7, 6]]
        + [[0, 4, 5], [0, 5, 1], [1, 5, 7], [1, 7, 3], [0, 2, 6], [0, 6, 4]]
    )
    return V @ T_b[:3, :3].T + T_b[:3, 3], F


TABLE = box_mesh((1.4, 1.4, 0.05), make_T(t=(0.3, 0.0, -0.025)))


def render(meshes, T_bc, K, noise_m=NOISE_M, seed=0) -> np.ndarray:
    """float32 z-depth image (NaN = no hit) of triangle meshes given in frame b."""
    scene = o3d.t.geometry.RaycastingScene()
    for V, F in meshes:
        scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    v, u = np.mgrid[0:H_PX, 0:W_PX]
    d_c = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], -1)
    d_b = d_c.reshape(-1, 3) @ T_bc[:3, :3].T  # z_c = 1, so t_hit is the z-depth
    rays = np.hstack([np.broadcast_to(T_bc[:3, 3], d_b.shape), d_b]).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(H_PX, W_PX)
    depth = np.where(np.isfinite(t), t, np.nan).astype(np.float64)
    depth += np.random.default_rng(seed).normal(0.0, noise_m, depth.shape)
    return depth.astype(np.float32)
