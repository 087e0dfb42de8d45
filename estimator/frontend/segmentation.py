"""Depth image to the object's point cluster: back-projection, crop, table, clustering.

Pure numpy plus :mod:`estimator.frontend.o3d_engine` for RANSAC and DBSCAN. Frames: ``c`` camera
optical frame (x right, y down, z forward), ``b`` robot base; metres throughout.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from estimator.frontend import o3d_engine
from estimator.frontend.config import ClusterConfig, PlaneConfig, WorkspaceConfig

__all__ = [
    "ClusterChoice",
    "PcaShape",
    "TablePlane",
    "backproject",
    "backproject_rays",
    "cluster_points",
    "crop_mask",
    "depth_edge_mask",
    "fit_table_plane",
    "mesh_surface_shape",
    "pca_shape",
    "pixel_coords",
    "ray_grid",
    "select_cluster",
    "table_keep_mask",
    "transform_points",
]


def _check_intrinsics(K: np.ndarray, stride: int) -> None:
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K must be a finite 3x3 intrinsic matrix with fx, fy > 0, got {K}")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")


def pixel_coords(points_c: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) pixel coordinates (float) of Nx3 camera-frame points, depth clamped to >= 1e-9 m
    (a point at or behind the camera lands far outside the image)."""
    z = np.maximum(points_c[:, 2], 1e-9)
    x, y = points_c[:, 0] / z, points_c[:, 1] / z
    return K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]


def ray_grid(K: np.ndarray, shape: tuple[int, int], stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(x/z, y/z) of the pixel rays, each ``ceil(H/stride) x ceil(W/stride)``: the part of
    :func:`backproject` that depends only on the camera, to compute once and slice per window."""
    K = np.asarray(K, dtype=float)
    _check_intrinsics(K, stride)
    v, u = np.mgrid[0 : shape[0] : stride, 0 : shape[1] : stride].astype(np.float64)
    fx, fy, cx, cy, s = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    y = (v - cy) / fy
    return (u - cx - s * y) / fx, y


def backproject_rays(
    depth_m: np.ndarray, x_over_z: np.ndarray, y_over_z: np.ndarray, min_depth_m: float, max_depth_m: float
) -> np.ndarray:
    """Camera-frame points (Nx3, m) of the pixels of ``depth_m`` with a depth in
    ``[min_depth_m, max_depth_m]``, given their rays from :func:`ray_grid` (same shape)."""
    with np.errstate(invalid="ignore"):
        ok = (depth_m >= min_depth_m) & (depth_m <= max_depth_m)  # NaN compares False
    if not np.isfinite(max_depth_m):
        ok &= np.isfinite(depth_m)
    z = depth_m[ok].astype(np.float64)
    out = np.empty((len(z), 3))
    np.multiply(x_over_z[ok], z, out=out[:, 0])
    np.multiply(y_over_z[ok], z, out=out[:, 1])
    out[:, 2] = z
    return out


def backproject(
    depth_m: np.ndarray,
    K: np.ndarray,
    stride: int = 1,
    min_depth_m: float = 0.1,
    max_depth_m: float = 3.0,
) -> np.ndarray:
    """Camera-frame points (Nx3, m) of the valid pixels of a depth image.

    ``depth_m`` is HxW z-depth along the optical axis (NaN / inf / out-of-range = no
    return); ``K`` the 3x3 pinhole intrinsics (pixel centres at integer coordinates);
    every ``stride``-th row and column is used.
    """
    depth = np.asarray(depth_m)
    K = np.asarray(K, dtype=float)
    if depth.ndim != 2 or depth.size == 0:
        raise ValueError(f"depth_m must be a non-empty HxW array, got shape {depth.shape}")
    xz, yz = ray_grid(K, depth.shape, stride)
    return backproject_rays(depth[::stride, ::stride], xz, yz, min_depth_m, max_depth_m)


def depth_edge_mask(depth_m: np.ndarray, jump_rel: float, radius_px: int) -> np.ndarray:
    """HxW bool: pixels within ``radius_px`` (4-connected dilation) of a depth discontinuity.

    A discontinuity lies between 4-neighbours whose depths differ by more than ``jump_rel``
    times the nearer one, or where one of them has no return (NaN/inf). Silhouette pixels are
    where a sensor's lateral (edge) noise lives: their depth may belong to the other side.
    """
    z = np.asarray(depth_m, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f"depth_m must be HxW, got shape {z.shape}")
    if radius_px < 0 or not jump_rel > 0:
        raise ValueError(f"radius_px must be >= 0 and jump_rel > 0, got {radius_px}, {jump_rel}")
    z = np.where(np.isfinite(z), z, np.inf)
    edge = np.zeros(z.shape, dtype=bool)
    for a, b, ea, eb in (
        (z[:-1, :], z[1:, :], edge[:-1, :], edge[1:, :]),
        (z[:, :-1], z[:, 1:], edge[:, :-1], edge[:, 1:]),
    ):
        with np.errstate(invalid="ignore"):
            jump = ~(np.abs(a - b) <= jump_rel * np.minimum(a, b))  # inf - inf = nan: a jump too
        ea |= jump
        eb |= jump
    for _ in range(radius_px):
        grown = edge.copy()
        grown[1:, :] |= edge[:-1, :]
        grown[:-1, :] |= edge[1:, :]
        grown[:, 1:] |= edge[:, :-1]
        grown[:, :-1] |= edge[:, 1:]
        edge = grown
    return edge


def transform_points(T_ab: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to Nx3 points: returns ``points_a``."""
    return points_b @ T_ab[:3, :3].T + T_ab[:3, 3]


def crop_mask(points_b: np.ndarray, ws: WorkspaceConfig) -> np.ndarray:
    """Mask of the base-frame points inside the workspace box."""
    x, y, z = points_b[:, 0], points_b[:, 1], points_b[:, 2]
    return (
        (x >= ws.x_min_m)
        & (x <= ws.x_max_m)
        & (y >= ws.y_min_m)
        & (y <= ws.y_max_m)
        & (z >= ws.z_min_m)
        & (z <= ws.z_max_m)
    )


@dataclass(frozen=True)
class TablePlane:
    """Table plane in frame b: ``normal_b . p + offset_m = 0``, normal towards base +z.

    ``noise_depth_m`` / ``noise_ray_err_m`` (from :func:`with_depth_noise`, else empty): the
    camera depth of table points near the plane and their distance from it along the pixel ray
    (m): the sensor's depth error in this frame, measured on a surface known to be flat.
    """

    normal_b: np.ndarray
    offset_m: float
    n_inliers: int
    noise_depth_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    noise_ray_err_m: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def ray_noise_std_m(self, depth_m: float, window_m: float = 0.1, min_points: int = 100) -> float:
        """Robust std (1.4826 x the median absolute error, m) of the table's depth error along
        the ray at camera depths within ``window_m`` of ``depth_m``; NaN with fewer than
        ``min_points`` such points."""
        near = np.abs(self.noise_depth_m - depth_m) <= window_m
        if np.count_nonzero(near) < min_points:
            return float("nan")
        return 1.4826 * float(np.median(np.abs(self.noise_ray_err_m[near])))

    @property
    def coefficients(self) -> tuple[float, float, float, float]:
        n = self.normal_b
        return (float(n[0]), float(n[1]), float(n[2]), float(self.offset_m))

    def height_m(self, points_b: np.ndarray) -> np.ndarray:
        """Signed height (m) of points above the plane."""
        return points_b @ self.normal_b + self.offset_m


def _lsq_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    c = points.mean(axis=0)
    n = np.linalg.svd(points - c, full_matrices=False)[2][2]
    n = n if n[2] >= 0 else -n
    return n, float(-n @ c)


def fit_table_plane(points_b: np.ndarray, cfg: PlaneConfig) -> TablePlane | None:
    """RANSAC table plane with normal within ``max_normal_angle_deg`` of base +z, or None.

    RANSAC runs on a fixed-stride subset of at most ``cfg.max_points`` points and the plane
    is refit by least squares on the subset points within the threshold. A plane that is
    too steep (a wall, a box side) or too small (its inliers' second PCA extent below
    ``cfg.min_extent_m``: a box top) is discarded with its inliers and RANSAC retried.
    """
    step = max(1, int(np.ceil(len(points_b) / cfg.max_points)))
    cand = points_b[::step]
    cos_max = np.cos(np.deg2rad(cfg.max_normal_angle_deg))
    min_sub = max(cfg.ransac_n, cfg.min_inliers // step)
    for attempt in range(cfg.max_attempts):
        if len(cand) < min_sub:
            return None
        plane, inl = o3d_engine.segment_plane(
            cand, cfg.distance_threshold_m, cfg.ransac_n, cfg.num_iterations, cfg.seed + attempt
        )
        if len(inl) < min_sub:
            return None
        if abs(plane[2]) >= cos_max:
            n, d = _lsq_plane(cand[inl])
            for _ in range(2):  # refit on all subset points near the plane
                near = np.abs(cand @ n + d) <= cfg.distance_threshold_m
                if near.sum() < max(min_sub, 3):
                    return None
                n, d = _lsq_plane(cand[near])
            spread = pca_shape(cand[near], 0.02).extents_m[1]
            n_in = int((np.abs(points_b @ n + d) <= cfg.distance_threshold_m).sum())
            if n[2] >= cos_max and n_in >= cfg.min_inliers and spread >= cfg.min_extent_m:
                return TablePlane(normal_b=n, offset_m=d, n_inliers=n_in)
        cand = np.delete(cand, inl, axis=0)  # a wall, a box face or a small shelf
    return None


def with_depth_noise(
    plane: TablePlane,
    points_c: np.ndarray,
    points_b: np.ndarray,
    T_bc: np.ndarray,
    band_m: float = 0.012,
    max_points: int = 4000,
    min_cos: float = 0.2,
) -> TablePlane:
    """``plane`` with the depth error its points show (see :class:`TablePlane`): of the points
    (camera and base frame, same order) within ``band_m`` of the plane, at most ``max_points``
    (fixed stride), each one's height over the plane divided by the cosine between its pixel ray
    and the normal (at least ``min_cos``), the error along the ray."""
    h = plane.height_m(points_b)
    idx = np.flatnonzero(np.abs(h) <= band_m)
    if len(idx) > max_points:
        idx = idx[:: int(np.ceil(len(idx) / max_points))]
    p_c = points_c[idx]
    rho = np.linalg.norm(p_c, axis=1)
    ok = rho > 1e-9
    idx, p_c, rho = idx[ok], p_c[ok], rho[ok]
    cos = np.abs((p_c / rho[:, None]) @ (T_bc[:3, :3].T @ plane.normal_b))
    err = h[idx] / np.maximum(cos, min_cos)
    return replace(plane, noise_depth_m=p_c[:, 2].copy(), noise_ray_err_m=err)


def table_keep_mask(points_b: np.ndarray, plane: TablePlane, cfg: PlaneConfig) -> np.ndarray:
    """Mask of points above the table: not plane inliers and higher than the margin."""
    return plane.height_m(points_b) > cfg.keep_above_m


def cluster_points(points_b: np.ndarray, cfg: ClusterConfig) -> np.ndarray:
    """DBSCAN labels (-1 = noise) with neighbourhood radius ``cfg.eps_m``."""
    return o3d_engine.cluster_dbscan(points_b, cfg.eps_m, cfg.min_core_points)


@dataclass(frozen=True)
class PcaShape:
    """Centroid, principal axes (columns, descending variance, det +1) and extents (m)."""

    centroid: np.ndarray
    axes: np.ndarray
    extents_m: np.ndarray


def pca_shape(points: np.ndarray, trim_fraction: float = 0.0) -> PcaShape:
    """PCA of a cloud; extents are the ``trim``..``1-trim`` quantile spread per axis."""
    if len(points) < 3:
        raise ValueError(f"pca_shape needs >= 3 points, got {len(points)}")
    c = points.mean(axis=0)
    d = points - c
    w, V = np.linalg.eigh(d.T @ d / len(points))
    V = V[:, np.argsort(w)[::-1]]
    if np.linalg.det(V) < 0:
        V[:, 2] = -V[:, 2]
    proj = d @ V
    if trim_fraction > 0:
        lo, hi = np.quantile(proj, [trim_fraction, 1.0 - trim_fraction], axis=0)
    else:
        lo, hi = proj.min(axis=0), proj.max(axis=0)
    return PcaShape(centroid=c, axes=V, extents_m=hi - lo)


def mesh_surface_shape(V: np.ndarray, F: np.ndarray) -> PcaShape:
    """Exact area-weighted PCA of a triangle mesh surface (object frame, m).

    Uses the closed-form second moment of each triangle,
    ``int x x^T dA = A / 12 (sum v v^T + (sum v)(sum v)^T)``; extents are the spread of
    the vertices along the principal axes (descending variance, det +1).
    """
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    s = a + b + c
    centroid = (area[:, None] * s).sum(axis=0) / (3.0 * area.sum())
    second = sum(np.einsum("n,ni,nj->ij", area, v, v) for v in (a, b, c))
    second = (second + np.einsum("n,ni,nj->ij", area, s, s)) / (12.0 * area.sum())
    w, axes = np.linalg.eigh(second - np.outer(centroid, centroid))
    axes = axes[:, np.argsort(w)[::-1]]
    if np.linalg.det(axes) < 0:
        axes[:, 2] = -axes[:, 2]
    proj = (V - centroid) @ axes
    return PcaShape(centroid=centroid, axes=axes, extents_m=proj.max(axis=0) - proj.min(axis=0))


@dataclass(frozen=True)
class ClusterChoice:
    """The selected cluster (indices into the clustered points) or None with a reason."""

    indices: np.ndarray | None
    reason: str
    n_clusters: int
    ranked: tuple[np.ndarray, ...] = ()  # every size-compatible cluster, best first


def _size_problem(ext: np.ndarray, model_ext: np.ndarray, n: int, cfg: ClusterConfig) -> str | None:
    tol = 1.0 + cfg.extent_tolerance
    diag = float(np.linalg.norm(model_ext))
    if n < cfg.min_cluster_points:
        return f"{n} pts < {cfg.min_cluster_points}"
    if ext[0] > tol * diag:
        return f"too long ({ext[0]:.3f} m > {tol * diag:.3f})"
    if ext[2] > tol * model_ext[1]:
        return f"too thick ({ext[2]:.3f} m > {tol * model_ext[1]:.3f})"
    if ext[0] < cfg.min_extent_fraction * model_ext[1]:
        return f"too small ({ext[0]:.3f} m < {cfg.min_extent_fraction * model_ext[1]:.3f})"
    return None


def select_cluster(
    points_b: np.ndarray,
    labels: np.ndarray,
    model_extents_m: np.ndarray,
    cfg: ClusterConfig,
    ref_position_b: np.ndarray | None = None,
    trim_fraction: float = 0.02,
) -> ClusterChoice:
    """Pick the cluster whose size fits the model (extents sorted descending, m).

    Among size-compatible clusters the one nearest ``ref_position_b`` wins if given,
    otherwise the one with the most points. The reason lists why others were rejected.
    """
    model_ext = np.sort(np.asarray(model_extents_m, dtype=float))[::-1]
    ids = [int(k) for k in np.unique(labels) if k >= 0]
    if not ids:
        return ClusterChoice(None, f"no clusters among {len(points_b)} points", 0)
    good: list[tuple[float, np.ndarray]] = []
    rejected: list[str] = []
    for k in ids:
        idx = np.flatnonzero(labels == k)
        shape = pca_shape(points_b[idx], trim_fraction) if len(idx) >= 3 else None
        ext = shape.extents_m if shape is not None else np.zeros(3)
        problem = _size_problem(ext, model_ext, len(idx), cfg)
        if problem is not None:
            rejected.append(f"#{k} {problem}")
            continue
        if ref_position_b is not None:
            score = float(np.linalg.norm(shape.centroid - ref_position_b))
        else:
            score = -float(len(idx))
        good.append((score, idx))
    if not good:
        shown = "; ".join(rejected[:5]) + ("; ..." if len(rejected) > 5 else "")
        return ClusterChoice(None, f"{len(ids)} clusters, none fits the model: {shown}", len(ids))
    good.sort(key=lambda g: g[0])
    return ClusterChoice(good[0][1], "", len(ids), tuple(g[1] for g in good))
