"""Pure-numpy half of :mod:`robot_sim.raycast` (no engine import): compositing one frame's
nearest hits, the separable camera rays, and exact analytic ray / box intersection.

Camera frame ``c`` is the ROS optical frame; the ray of pixel ``(u, v)`` is
``[x_n[u], y_n[v], 1]`` (see :class:`CameraRays`), so a hit parameter is
the z depth (m).
"""

from __future__ import annotations

import math
import threading

import numpy as np

MIN_FRONT_Z_M = 1e-4  # geometry is clipped to z_c >= this before projecting
F32 = np.float32
BITS = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=float)
Rect = tuple[int, int, int, int]  # pixel rectangle [v0, v1) x [u0, u1)


def inv_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


class CameraRays:
    """Per-camera ray directions, computed once: ``dirs_c`` (H x W x 3, float32, camera
    frame, z = 1) for a pinhole ``K`` (px; fx, fy, cx, cy) and ``width_px`` x ``height_px``
    image; ``dirs_c[v, u] = [x_n[u], y_n[v], 1]`` (float64 ``x_n``, ``y_n``) and ``inv_norm``
    = 1 / |dirs_c| (float32, H x W).

    Hits closer than ``near_m`` (inside the sensor's minimum range) or farther than
    ``far_m`` give no return (NaN); a too-close surface still blocks what is behind it.
    """

    def __init__(self, K: np.ndarray, width_px: int, height_px: int, near_m: float, far_m: float):
        if not 0.0 < near_m < far_m:
            raise ValueError(f"need 0 < near < far, got near={near_m}, far={far_m}")
        if width_px <= 0 or height_px <= 0:
            raise ValueError(f"image size must be positive, got {width_px} x {height_px}")
        self.K = np.array(K, dtype=np.float64).reshape(3, 3)
        self.width_px, self.height_px = int(width_px), int(height_px)
        self.near_m, self.far_m = float(near_m), float(far_m)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        v, u = np.mgrid[0 : self.height_px, 0 : self.width_px].astype(np.float64)
        d = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)
        self.dirs_c = d.astype(np.float32)
        self.inv_norm = (1.0 / np.linalg.norm(d, axis=-1)).astype(np.float32)
        self.x_n = (np.arange(self.width_px) - cx) / fx
        self.y_n = (np.arange(self.height_px) - cy) / fy
        for a in (self.dirs_c, self.inv_norm, self.x_n, self.y_n):
            a.flags.writeable = False


class Frame:
    """The z (m; inf = nothing yet) / |cos| / slot images of one frame being composited,
    with per-thread scratch buffers reused across frames (contents undefined)."""

    def __init__(self, cam: CameraRays, scratch: threading.local):
        H, W = cam.height_px, cam.width_px
        self.cam = cam
        self.z = np.full((H, W), np.inf, dtype=F32)
        self.cos = np.full((H, W), np.nan, dtype=F32)
        self.slot = np.full((H, W), -1, dtype=np.int32)
        self._scratch = scratch

    def buf(self, name: str, shape: tuple[int, ...], dtype: type = F32) -> np.ndarray:
        n = math.prod(shape)
        b = getattr(self._scratch, name, None)
        if b is None or b.size < n:
            b = np.empty(max(n, 1), dtype=dtype)
            setattr(self._scratch, name, b)
        return b[:n].reshape(shape)

    def lin(self, R_row: np.ndarray, rect: Rect, out: np.ndarray) -> np.ndarray:
        """``R_row . [x_n, y_n, 1]`` over ``rect``: one component of the rays ``R @ dirs_c``,
        as an outer sum because x_n depends on u only and y_n on v only."""
        v0, v1, u0, u1 = rect
        a = (R_row[0] * self.cam.x_n[u0:u1]).astype(F32)
        b = (R_row[1] * self.cam.y_n[v0:v1] + R_row[2]).astype(F32)
        return np.add(b[:, None], a[None, :], out=out)

    def merge(self, rect: Rect, t: np.ndarray, cos: np.ndarray, slot: int, mask: np.ndarray | None = None):
        """Keep the hits ``t`` (inf = none; only where ``mask``) nearer than what ``rect`` holds
        (ties keep the earlier hit)."""
        v0, v1, u0, u1 = rect
        zs = self.z[v0:v1, u0:u1]
        closer = np.less(t, zs, out=self.buf("closer", t.shape, np.bool_))
        if mask is not None:
            closer &= mask
        np.copyto(zs, t, where=closer)
        np.copyto(self.cos[v0:v1, u0:u1], cos, where=closer)
        np.copyto(self.slot[v0:v1, u0:u1], slot, where=closer)

    def finish(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z, cos, slot) with no return (NaN, NaN, -1) outside [near, far] or where nothing
        was hit; a too-near hit still hides what is behind it."""
        z, cos, cam = self.z, self.cos, self.cam
        none = np.less(z, cam.near_m, out=self.buf("none", z.shape, np.bool_))
        none |= np.greater(z, cam.far_m, out=self.buf("far", z.shape, np.bool_))  # inf: no hit
        np.copyto(z, np.nan, where=none)
        np.copyto(cos, np.nan, where=none)
        np.copyto(self.slot, -1, where=none)
        np.minimum(cos, 1.0, out=cos)
        return z, cos, self.slot


def polygon_spans(P_c: np.ndarray, cam: CameraRays) -> tuple[Rect, np.ndarray] | None:
    """Pixels whose centre lies in the image of the convex polygon ``P_c`` (n x 3, camera
    frame, vertices in order): (rect, boolean mask over the rect), or None if there are none.

    The polygon is clipped to z >= MIN_FRONT_Z_M first (surfaces closer than that to the
    optical centre are not drawn; far below any sensor's minimum range).
    """
    z = P_c[:, 2]
    if z.max() <= MIN_FRONT_Z_M:
        return None
    if z.min() < MIN_FRONT_Z_M:  # Sutherland-Hodgman against the plane z = MIN_FRONT_Z_M
        keep = []
        for i in range(len(P_c)):
            a, b = P_c[i], P_c[(i + 1) % len(P_c)]
            if a[2] >= MIN_FRONT_Z_M:
                keep.append(a)
            if (a[2] - MIN_FRONT_Z_M) * (b[2] - MIN_FRONT_Z_M) < 0.0:
                keep.append(a + (MIN_FRONT_Z_M - a[2]) / (b[2] - a[2]) * (b - a))
        P_c = np.array(keep)
    K = cam.K  # the rays use fx, fy, cx, cy only (no skew)
    uv = P_c[:, :2] / P_c[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    v0 = max(math.ceil(uv[:, 1].min()), 0)
    v1 = min(math.floor(uv[:, 1].max()), cam.height_px - 1) + 1
    if v0 >= v1:
        return None
    # Each row's centre line v meets the polygon in [min, max] of the crossings of its edges.
    a, b = uv, np.roll(uv, -1, axis=0)
    v = np.arange(v0, v1, dtype=float)[None, :]
    va, vb = a[:, 1:2], b[:, 1:2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = a[:, :1] + (v - va) * ((b[:, :1] - a[:, :1]) / (vb - va))
    crosses = (np.minimum(va, vb) <= v) & (v <= np.maximum(va, vb)) & (va != vb)
    lo = np.maximum(np.ceil(np.where(crosses, u, np.inf).min(axis=0)), 0.0)
    hi = np.minimum(np.floor(np.where(crosses, u, -np.inf).max(axis=0)), cam.width_px - 1.0)
    rows = lo <= hi
    if not rows.any():
        return None
    u0, u1 = int(lo[rows].min()), int(hi[rows].max()) + 1
    cols = np.arange(u0, u1, dtype=float)[None, :]
    return (v0, v1, u0, u1), (cols >= lo[:, None]) & (cols <= hi[:, None])


def cast_box(f: Frame, T_cx: np.ndarray, half_m: np.ndarray, slot: int, cull: bool = True) -> None:
    """Merge an axis-aligned box (frame ``x`` at ``T_cx`` in the camera frame, half extents
    ``half_m``, m) into ``f``: each face is a convex polygon in the image, and the pixels whose
    centre it covers take the depth of that face's plane (float32, ~1e-7 relative).

    A camera outside the box can only hit its front faces first (at most 3); ``cull=False``
    draws the back faces too (same result; for tests). From inside, rays leave through the
    back faces, like a triangle mesh without back-face culling.
    """
    cam, e = f.cam, half_m
    T_xc = inv_T(T_cx)
    o, R = T_xc[:3, 3], T_xc[:3, :3]
    inside = bool(np.all(np.abs(o) <= e))
    for k in range(3):
        j1, j2 = (k + 1) % 3, (k + 2) % 3
        for sgn in (1.0, -1.0):
            if cull and not (inside or sgn * o[k] > e[k]):
                continue  # a back face: a ray reaching it entered through a front face
            quad = np.empty((4, 3))
            quad[:, k] = sgn * e[k]
            quad[:, j1] = e[j1] * np.array([-1.0, 1.0, 1.0, -1.0])
            quad[:, j2] = e[j2] * np.array([-1.0, -1.0, 1.0, 1.0])
            spans = polygon_spans(quad @ T_cx[:3, :3].T + T_cx[:3, 3], cam)
            if spans is None:
                continue
            rect, mask = spans
            v0, v1, u0, u1 = rect
            shape = (v1 - v0, u1 - u0)
            dk = f.lin(R[k], rect, f.buf("dk", shape))  # n . d for the face normal +-axis k
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.divide(F32(sgn * e[k] - o[k]), dk, out=f.buf("t", shape))
            mask &= np.greater(t, 0.0, out=f.buf("pos", shape, np.bool_))  # rounding, edge-on faces
            np.abs(dk, out=dk)
            dk *= cam.inv_norm[v0:v1, u0:u1]
            f.merge(rect, t, dk, slot, mask)
