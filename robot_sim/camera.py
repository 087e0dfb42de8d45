"""Pinhole depth-camera helpers of the renderer (pure numpy, no engine imports); the camera model
itself (intrinsics, mount, noise parameters) is :mod:`messages.camera_model`.

Conventions:

* Camera frame ``c`` is the ROS optical frame: x right, y down, z forward (m).
* Pixel coordinates ``(u, v)`` follow OpenCV: integer values are pixel centres,
  ``u`` is the column (right), ``v`` the row (down), origin at the top-left pixel.
* ``depth_m`` images hold the z coordinate in frame c (not the ray length), float32,
  NaN where the sensor has no return.
* OpenGL matrices (``gl_view_matrix``, ``gl_projection_matrix``) are ordinary 4x4 arrays;
  the renderer wrapper flattens them column-major.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "DepthFrame",
    "backproject",
    "gl_depth_to_metric",
    "gl_projection_matrix",
    "gl_view_matrix",
    "metric_to_gl_depth",
    "project",
]


@dataclass(frozen=True)
class DepthFrame:
    """One depth image: z depth (m, float32, H x W, NaN = no return), K (px), T_bc.

    ``T_bc`` is the *published* (calibrated) extrinsic at ``stamp_s`` (sim time, s).
    ``cos_incidence``: |cos| of the angle between each pixel's ray and the surface normal
    it hit (float32, H x W, NaN = no return), from the noise-free render; None when the
    renderer does not provide it (TinyRenderer).
    """

    camera_id: str
    stamp_s: float
    depth_m: np.ndarray
    K: np.ndarray
    T_bc: np.ndarray
    cos_incidence: np.ndarray | None = None


# OpenGL camera axes (x right, y up, z backward) expressed in the optical frame.
_GL_FROM_OPTICAL = np.diag([1.0, -1.0, -1.0, 1.0])


def gl_view_matrix(T_bc: np.ndarray) -> np.ndarray:
    """OpenGL view matrix (world -> GL eye coordinates) for the optical-frame pose T_bc."""
    R, t = T_bc[:3, :3], T_bc[:3, 3]
    T_cb = np.eye(4)
    T_cb[:3, :3] = R.T
    T_cb[:3, 3] = -R.T @ t
    return _GL_FROM_OPTICAL @ T_cb


def gl_projection_matrix(
    K: np.ndarray,
    width_px: int,
    height_px: int,
    near_m: float,
    far_m: float,
    sample_offset_px: float = 0.5,
) -> np.ndarray:
    """OpenGL projection matrix reproducing K (OpenCV pixel convention) for a W x H image.

    ``sample_offset_px`` is where the rasteriser samples pixel ``i`` in continuous window
    coordinates (``i + offset``, counted from the left / bottom edge): 0.5 for OpenGL,
    0.0 for PyBullet's TinyRenderer. With the right offset, pixel (u, v) of the rendered
    image shows the camera ray ``inv(K) @ [u, v, 1]``.
    """
    if not 0.0 < near_m < far_m:
        raise ValueError(f"need 0 < near < far, got near={near_m}, far={far_m}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    s = sample_offset_px
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * fx / width_px
    P[0, 2] = 1.0 - 2.0 * (cx + s) / width_px
    P[1, 1] = 2.0 * fy / height_px
    P[1, 2] = 2.0 * (cy + 1.0 - s) / height_px - 1.0
    P[2, 2] = -(far_m + near_m) / (far_m - near_m)
    P[2, 3] = -2.0 * far_m * near_m / (far_m - near_m)
    P[3, 2] = -1.0
    return P


def gl_depth_to_metric(buf: np.ndarray, near_m: float, far_m: float) -> np.ndarray:
    """Metric z depth (m, float32) from an OpenGL depth buffer in [0, 1].

    Pixels at (or beyond) the far plane are background and become NaN.
    """
    b = np.asarray(buf, dtype=np.float64)
    depth = far_m * near_m / (far_m - (far_m - near_m) * b)
    no_return = ~np.isfinite(b) | (b >= 1.0 - 1e-7) | (depth >= far_m * (1.0 - 1e-6))
    depth[no_return] = np.nan
    return depth.astype(np.float32)


def metric_to_gl_depth(depth_m: np.ndarray, near_m: float, far_m: float) -> np.ndarray:
    """Inverse of :func:`gl_depth_to_metric` (NaN -> 1.0, the far plane)."""
    z = np.asarray(depth_m, dtype=np.float64)
    buf = (far_m - far_m * near_m / z) / (far_m - near_m)
    return np.where(np.isfinite(buf), buf, 1.0)


def backproject(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Points (N x 3, camera frame c, m) of every pixel with a finite depth."""
    z = np.asarray(depth_m, dtype=np.float64)
    v, u = np.nonzero(np.isfinite(z))
    zz = z[v, u]
    x = (u - K[0, 2]) / K[0, 0] * zz
    y = (v - K[1, 2]) / K[1, 1] * zz
    return np.column_stack([x, y, zz])


def project(points_c: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates (N x 2, [u, v]) of camera-frame points (N x 3, z > 0)."""
    p = np.asarray(points_c, dtype=np.float64).reshape(-1, 3)
    uv = (K @ p.T).T
    return uv[:, :2] / uv[:, 2:3]
