"""The only module of the front end that imports Open3D (numpy in, numpy out).

Swapping the registration engine (e.g. for small_gicp) touches this file only. Frames and
units are the caller's: these functions do not know about b/c/o; distances are metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

__all__ = [
    "IcpOutcome",
    "MeshRaycaster",
    "ModelCloud",
    "RansacOutcome",
    "cluster_dbscan",
    "estimate_normals",
    "evaluate_alignment",
    "fpfh_features",
    "icp_point_to_plane",
    "ransac_feature_matching",
    "segment_plane",
    "voxel_downsample",
]

_reg = o3d.pipelines.registration


def _cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))


def segment_plane(
    points: np.ndarray,
    distance_threshold_m: float,
    ransac_n: int,
    num_iterations: int,
    seed: int,
) -> tuple[np.ndarray, np.ndarray]:
    """RANSAC plane ``[a, b, c, d]`` (a x + b y + c z + d = 0, unit normal) and inlier indices.

    ``seed`` seeds Open3D's global RNG so the result is reproducible for the same input.
    """
    if len(points) < ransac_n:
        raise ValueError(f"segment_plane needs >= {ransac_n} points, got {len(points)}")
    o3d.utility.random.seed(int(seed))
    plane, inliers = _cloud(points).segment_plane(
        distance_threshold=float(distance_threshold_m),
        ransac_n=int(ransac_n),
        num_iterations=int(num_iterations),
    )
    plane = np.asarray(plane, dtype=float).reshape(4)
    plane /= np.linalg.norm(plane[:3])
    return plane, np.asarray(inliers, dtype=np.int64)


def cluster_dbscan(points: np.ndarray, eps_m: float, min_points: int) -> np.ndarray:
    """DBSCAN labels (int, -1 = noise) of an Nx3 cloud."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    labels = _cloud(points).cluster_dbscan(eps=float(eps_m), min_points=int(min_points), print_progress=False)
    return np.asarray(labels, dtype=np.int64)


class ModelCloud:
    """A fixed ICP target: points with exact normals (built once, reused every frame)."""

    def __init__(self, points: np.ndarray, normals: np.ndarray) -> None:
        if points.shape != normals.shape or points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points {points.shape} and normals {normals.shape} must be Nx3")
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.normals = np.ascontiguousarray(normals, dtype=np.float64)
        self._pcd = _cloud(self.points)
        self._pcd.normals = o3d.utility.Vector3dVector(self.normals)


@dataclass(frozen=True)
class IcpOutcome:
    """Result of one ICP call: ``T_ts`` maps source coordinates to target coordinates.

    ``correspondences`` is Mx2 (source index, target index) at the final transform;
    ``fitness`` = M / N_source and ``inlier_rmse_m`` is Open3D's RMSE over them (0 if M=0).
    """

    T_ts: np.ndarray
    fitness: float
    inlier_rmse_m: float
    correspondences: np.ndarray


def _kernel(name: str, k_m: float) -> object | None:
    if name == "tukey":
        return _reg.TukeyLoss(k=float(k_m))
    if name == "huber":
        return _reg.HuberLoss(k=float(k_m))
    if name == "cauchy":
        return _reg.CauchyLoss(k=float(k_m))
    if name == "none":
        return None
    raise ValueError(f"unknown robust kernel {name!r}")


def icp_point_to_plane(
    source_points: np.ndarray,
    target: ModelCloud,
    T_ts_init: np.ndarray,
    max_corr_dist_m: float,
    max_iterations: int,
    kernel: str,
    kernel_k_m: float,
    relative_fitness: float = 1e-6,
    relative_rmse: float = 1e-6,
) -> IcpOutcome:
    """Open3D point-to-plane ICP (target normals) with an optional robust kernel."""
    loss = _kernel(kernel, kernel_k_m)
    est = (
        _reg.TransformationEstimationPointToPlane(loss)
        if loss is not None
        else _reg.TransformationEstimationPointToPlane()
    )
    crit = _reg.ICPConvergenceCriteria(
        relative_fitness=float(relative_fitness),
        relative_rmse=float(relative_rmse),
        max_iteration=int(max_iterations),
    )
    res = _reg.registration_icp(
        _cloud(source_points),
        target._pcd,
        float(max_corr_dist_m),
        np.ascontiguousarray(T_ts_init, dtype=np.float64),
        est,
        crit,
    )
    corr = np.asarray(res.correspondence_set, dtype=np.int64).reshape(-1, 2)
    return IcpOutcome(
        T_ts=np.array(res.transformation, dtype=float),
        fitness=float(res.fitness),
        inlier_rmse_m=float(res.inlier_rmse),
        correspondences=corr,
    )


def evaluate_alignment(
    source_points: np.ndarray, target: ModelCloud, T_ts: np.ndarray, max_corr_dist_m: float
) -> tuple[float, float]:
    """(fitness, inlier RMSE m) of ``T_ts`` at ``max_corr_dist_m`` without iterating."""
    res = _reg.evaluate_registration(
        _cloud(source_points),
        target._pcd,
        float(max_corr_dist_m),
        np.ascontiguousarray(T_ts, dtype=np.float64),
    )
    return float(res.fitness), float(res.inlier_rmse)


class MeshRaycaster:
    """Rays against a fixed triangle mesh (Open3D's RaycastingScene, Embree), built once."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        V = np.ascontiguousarray(vertices, dtype=np.float32)
        F = np.ascontiguousarray(faces, dtype=np.uint32)
        if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
            raise ValueError(f"need Vx3 vertices and a non-empty Fx3 faces, got {V.shape}, {F.shape}")
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(F))

    def cast(self, origin: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance to the first hit along each unit direction from ``origin`` (inf = miss),
        that triangle's unit normal Nx3) in the mesh's frame."""
        d = np.asarray(directions, dtype=np.float32)
        rays = np.empty((len(d), 6), dtype=np.float32)
        rays[:, :3] = np.asarray(origin, dtype=np.float32)
        rays[:, 3:] = d
        ans = self._scene.cast_rays(o3d.core.Tensor(rays))
        return ans["t_hit"].numpy().astype(np.float64), ans["primitive_normals"].numpy().astype(np.float64)


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Centroid of the points in each occupied cube of side ``voxel_m`` (Mx3)."""
    if len(points) == 0:
        return np.zeros((0, 3))
    return np.asarray(_cloud(points).voxel_down_sample(float(voxel_m)).points, dtype=float)


def estimate_normals(
    points: np.ndarray, radius_m: float, max_nn: int, viewpoint: tuple[float, float, float]
) -> np.ndarray:
    """Unit normals (Nx3) from local PCA (hybrid radius / k-NN), each turned to face ``viewpoint``
    (same frame as the points, e.g. the camera origin for a camera-frame cloud)."""
    pcd = _cloud(points)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=float(radius_m), max_nn=int(max_nn)))
    pcd.orient_normals_towards_camera_location(np.asarray(viewpoint, dtype=float))
    return np.asarray(pcd.normals, dtype=float)


def fpfh_features(points: np.ndarray, normals: np.ndarray, radius_m: float, max_nn: int) -> np.ndarray:
    """Fast Point Feature Histograms (33xN, Rusu 2009) over a ``radius_m`` neighbourhood."""
    pcd = _cloud(points)
    pcd.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(normals, dtype=np.float64))
    feat = _reg.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=float(radius_m), max_nn=int(max_nn))
    )
    return np.array(feat.data, dtype=float)


@dataclass(frozen=True)
class RansacOutcome:
    """RANSAC feature-matching result: ``T_ts`` maps source to target coordinates;
    ``fitness`` and ``inlier_rmse_m`` at the RANSAC inlier distance, ``n_correspondences``
    the inlier count."""

    T_ts: np.ndarray
    fitness: float
    inlier_rmse_m: float
    n_correspondences: int


def _feature(data: np.ndarray) -> object:
    f = _reg.Feature()
    f.data = np.ascontiguousarray(data, dtype=np.float64)
    return f


def ransac_feature_matching(
    source_points: np.ndarray,
    target_points: np.ndarray,
    source_features: np.ndarray,
    target_features: np.ndarray,
    max_corr_dist_m: float,
    edge_length_ratio: float,
    mutual_filter: bool,
    ransac_n: int,
    max_iterations: int,
    confidence: float,
    seed: int,
) -> RansacOutcome:
    """Open3D RANSAC on FPFH correspondences with edge-length and distance checkers.

    Features are 33xN (from :func:`fpfh_features`). ``seed`` seeds Open3D's global RNG; the
    hypothesis loop runs in parallel threads, so the result is reproducible only up to thread
    scheduling (callers should judge results by their fit, not bitwise).
    """
    checkers = [
        _reg.CorrespondenceCheckerBasedOnEdgeLength(float(edge_length_ratio)),
        _reg.CorrespondenceCheckerBasedOnDistance(float(max_corr_dist_m)),
    ]
    o3d.utility.random.seed(int(seed))
    # Open3D warns (on stdout) when the mutual filter leaves too few pairs and falls back to all.
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        res = _reg.registration_ransac_based_on_feature_matching(
            _cloud(source_points),
            _cloud(target_points),
            _feature(source_features),
            _feature(target_features),
            bool(mutual_filter),
            float(max_corr_dist_m),
            _reg.TransformationEstimationPointToPoint(False),
            int(ransac_n),
            checkers,
            _reg.RANSACConvergenceCriteria(int(max_iterations), float(confidence)),
        )
    return RansacOutcome(
        T_ts=np.array(res.transformation, dtype=float),
        fitness=float(res.fitness),
        inlier_rmse_m=float(res.inlier_rmse),
        n_correspondences=len(res.correspondence_set),
    )
