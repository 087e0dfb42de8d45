"""Model registration: coarse init, point-to-plane ICP, gates, covariance, symmetry.

ICP aligns SOURCE = scene cluster points in the camera frame c onto TARGET = model surface
samples in the object frame o (exact mesh normals), i.e. it estimates ``T_oc``; the
observation is ``T_co = inv(T_oc)``. Tangent vectors follow GTSAM's Pose3,
``xi = [omega (rad), v (m)]`` with ``T_co = T_co_hat @ exp_se3(xi)`` (object body frame).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from estimator.frontend import o3d_engine
from estimator.frontend.config import CovarianceConfig, GateConfig, IcpConfig, InitConfig
from estimator.frontend.segmentation import (
    PcaShape,
    mesh_surface_shape,
    pca_shape,
    pixel_coords,
    transform_points,
)
from messages.objects import ObjectModel, sample_surface
from messages.resting import rotation_onto
from messages.se3 import (
    adjoint,
    exp_se3,
    exp_so3,
    inv,
    make_T,
    nearest_symmetric,
    point_to_plane_jacobian,
    rotation_angle_rad,
    spin_towards,
)

__all__ = [
    "REASON_DEGENERATE",
    "resting_candidates",
    "REASON_FEW_CORRESPONDENCES",
    "REASON_FREE_SPACE",
    "REASON_NOT_RESTING",
    "REASON_TABLE_PENETRATION",
    "table_penetration_m",
    "REASON_HIGH_RMSE",
    "REASON_LOW_FITNESS",
    "FitQuality",
    "ModelTarget",
    "RayFit",
    "Registration",
    "censi_covariance",
    "gate_registration",
    "view_support",
    "initial_candidates",
    "point_to_plane_jacobian",
    "point_to_plane_residuals",
    "prepare_model_target",
    "refine_along_rays",
    "refine_icp",
    "register_candidates",
    "resolve_symmetry",
    "tangent_scale",
]

REASON_FEW_CORRESPONDENCES = "few_correspondences"
REASON_LOW_FITNESS = "low_fitness"
REASON_HIGH_RMSE = "high_rmse"
REASON_DEGENERATE = "degenerate"
REASON_FREE_SPACE = "free_space_violation"
REASON_TABLE_PENETRATION = "penetrates_table"
REASON_NOT_RESTING = "not_resting"  # a pose found from a resting-pose guess floats above the table

# Proper sign flips of the principal axes (det = +1).
_SIGN_FLIPS = tuple(np.array(s, dtype=float) for s in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)))


@dataclass(frozen=True)
class ModelTarget:
    """The ICP target built once per model: object-frame samples with exact normals."""

    points_o: np.ndarray
    normals_o: np.ndarray
    vertices_o: np.ndarray
    shape: PcaShape
    flips: tuple[np.ndarray, ...]
    half_diag_m: float
    symmetries: tuple[np.ndarray, ...]
    cloud: o3d_engine.ModelCloud
    symmetry_axis: np.ndarray | None = None  # unit, frame o: any spin about it is a symmetry
    raycaster: o3d_engine.MeshRaycaster | None = None  # the mesh, for refine_along_rays
    # per sample, for view_support's facing test without moving every sample: n . p and |p|^2
    # (derived from points_o and normals_o, also by dataclasses.replace)
    n_dot_p_o: np.ndarray = field(init=False, repr=False)
    p_sq_o: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_dot_p_o", np.einsum("ij,ij->i", self.normals_o, self.points_o))
        object.__setattr__(self, "p_sq_o", np.einsum("ij,ij->i", self.points_o, self.points_o))


def tangent_scale(half_diag_m: float) -> np.ndarray:
    """``s`` with ``xi = s * y``: y has the rotation block times the half-diagonal, so both
    blocks are in metres and eigenvalues of information over y compare across them."""
    return np.r_[np.full(3, 1.0 / half_diag_m), np.ones(3)]


def prepare_model_target(model: ObjectModel, cfg: IcpConfig) -> ModelTarget:
    """Sample ``cfg.model_samples`` surface points (seeded) and their face normals."""
    V, F = model.mesh()
    pts, nrm = sample_surface(V, F, cfg.model_samples, np.random.default_rng(cfg.model_seed))
    shape = mesh_surface_shape(V, F)
    syms = tuple(np.asarray(S, dtype=float) for S in model.symmetries)
    return ModelTarget(
        points_o=pts,
        normals_o=nrm,
        vertices_o=V,
        shape=shape,
        flips=_distinct_flips(shape, syms),
        half_diag_m=model.half_diagonal_m,
        symmetries=syms,
        cloud=o3d_engine.ModelCloud(pts, nrm),
        raycaster=o3d_engine.MeshRaycaster(V, F),
        symmetry_axis=(
            np.asarray(model.symmetry_axis, dtype=float)
            if model.symmetry == "continuous" and model.symmetry_axis is not None
            else None
        ),
    )


def _distinct_flips(shape: PcaShape, syms: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    """Proper sign flips of the model's principal axes that differ up to its symmetries.

    Flip s turns the object by ``D_s = A diag(s) A^T`` about its centroid; flips whose
    relative turn is a symmetry (that fixes the centroid) give the same physical pose.
    """
    A, c = shape.axes, shape.centroid
    fixes_c = [S for S in syms if np.linalg.norm(S[:3, :3] @ c + S[:3, 3] - c) < 1e-6]
    group = [np.eye(3)] + [S[:3, :3] for S in fixes_c]
    kept: list[np.ndarray] = []
    for s in _SIGN_FLIPS:
        D = A @ np.diag(s) @ A.T
        dup = any(rotation_angle_rad((A @ np.diag(k) @ A.T).T @ D @ G.T) < 1e-6 for k in kept for G in group)
        if not dup:
            kept.append(s)
    return tuple(kept)


def initial_candidates(points_c: np.ndarray, target: ModelTarget, cfg: InitConfig) -> list[np.ndarray]:
    """Coarse ``T_co`` guesses (4x4) from the cluster's PCA alone.

    Principal axes are matched to the model's by extent order, for every proper sign flip
    and spin about the first axis; the centroid is pushed away from the camera along the
    viewing ray, because visible points lie on the near side of the object. Guesses equal
    up to the model's symmetries are kept once (``ModelTarget.flips``).
    """
    scene = pca_shape(points_c, cfg.extent_trim_fraction)
    ray = scene.centroid / max(float(np.linalg.norm(scene.centroid)), 1e-9)
    A_m = target.shape.axes
    c_m = target.shape.centroid
    out: list[np.ndarray] = []
    for spin in cfg.spin_angles_deg:
        R_spin = exp_so3(np.deg2rad(spin) * scene.axes[:, 0])
        for signs in target.flips:
            R_co = R_spin @ (scene.axes * signs) @ A_m.T
            proj = target.vertices_o @ (R_co.T @ ray)
            half_width = 0.5 * float(proj.max() - proj.min())
            for frac in cfg.view_push_fractions:
                centre_c = scene.centroid + frac * half_width * ray
                out.append(make_T(R_co, centre_c - R_co @ c_m))
    return out


def resting_candidates(
    points_c: np.ndarray,
    T_bc: np.ndarray,
    plane_b: tuple[float, ...],
    target: ModelTarget,
    rest_R_o: Sequence[np.ndarray],
    yaw_steps: int,
    push_fractions: Sequence[float],
) -> list[np.ndarray]:
    """Coarse ``T_co`` guesses of an object lying on the table plane ``plane_b`` (a x + b y + c z
    + d = 0, frame b, normal up): per resting rotation in ``rest_R_o`` (``R_bo`` of each stable
    resting pose, face down on a level table) and each of ``yaw_steps`` yaws about the plane's
    normal, the model stands on the plane with its footprint centred on the cluster's centroid
    pushed away from the camera along the table by each of ``push_fractions`` times the
    footprint's half-width along that direction (the visible points are its near side).

    A cluster's PCA says little about an irregular object seen from one side; the table says
    which way is down, and an object lying on it is one of a few resting poses turned and
    shifted in the plane: three degrees of freedom instead of six."""
    a, b, c, d = (float(v) for v in plane_b)
    n = np.array([a, b, c])
    scale = float(np.linalg.norm(n))
    if not (np.isfinite(scale) and scale > 1e-12 and np.isfinite(d)):
        raise ValueError(f"resting_candidates needs a plane with a finite normal, got {plane_b}")
    n, d = n / scale, d / scale
    pts_b = np.asarray(points_c, dtype=float) @ T_bc[:3, :3].T + T_bc[:3, 3]
    centroid = pts_b.mean(axis=0)
    foot = centroid - (centroid @ n + d) * n  # below the centroid, on the plane
    ray = foot - T_bc[:3, 3]
    ray -= (ray @ n) * n
    if float(np.linalg.norm(ray)) < 1e-9:  # looking straight down: any horizontal direction
        ray = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    ray /= float(np.linalg.norm(ray))
    side = np.cross(n, ray)
    R_tilt = rotation_onto(np.array([0.0, 0.0, 1.0]), n)
    T_cb = inv(T_bc)
    out: list[np.ndarray] = []
    for R_rest in rest_R_o:
        for k in range(yaw_steps):
            R_bo = R_tilt @ exp_so3(np.array([0.0, 0.0, 2.0 * np.pi * k / yaw_steps])) @ R_rest
            V = target.vertices_o @ R_bo.T
            along, across, up = V @ ray, V @ side, V @ n
            half = 0.5 * float(along.max() - along.min())
            mid_along = 0.5 * float(along.max() + along.min())
            mid_across = 0.5 * float(across.max() + across.min())
            for frac in push_fractions:
                origin = foot + (frac * half - mid_along) * ray - mid_across * side - float(up.min()) * n
                out.append(T_cb @ make_T(R_bo, origin))
    return out


@dataclass(frozen=True)
class RayFit:
    """The last step of :func:`refine_along_rays`: per paired point its camera-frame position
    ``points_c`` (Mx3), the Jacobian ``J`` (Mx6 over xi) of its residual, its weight ``weights``
    (Tukey over the squared std in units of sigma_z) and the estimated ``sigma2`` (sigma_z^2, m^2):
    the information of the pose from the surface is ``J^T diag(weights) J / sigma2``."""

    points_c: np.ndarray
    J: np.ndarray
    weights: np.ndarray
    sigma2: float


@dataclass(frozen=True)
class Registration:
    """ICP result: ``T_co`` (after the ray steps, if any) and Open3D's figures and pairs of the
    schedule's last stage, at its distance; ``ray_fit`` the last ray step (None without one).

    ``correspondences`` is Mx2 (row of ``source_points_c``, row of the model samples).
    """

    T_co: np.ndarray
    fitness: float
    inlier_rmse_m: float
    correspondences: np.ndarray
    source_points_c: np.ndarray
    ray_fit: RayFit | None = None

    @property
    def n_correspondences(self) -> int:
        return len(self.correspondences)


def _subsample(points: np.ndarray, max_points: int) -> np.ndarray:
    if len(points) <= max_points:
        return points
    return points[:: int(np.ceil(len(points) / max_points))]


def refine_icp(
    points_c: np.ndarray,
    target: ModelTarget,
    T_co_init: np.ndarray,
    cfg: IcpConfig,
    stages: range | None = None,
) -> Registration:
    """Run the coarse-to-fine point-to-plane ICP schedule (or the given stage indices)."""
    src = _subsample(points_c, cfg.max_source_points)
    T_oc = inv(T_co_init)
    out = None
    for k in stages if stages is not None else range(len(cfg.max_corr_dist_m)):
        out = o3d_engine.icp_point_to_plane(
            src,
            target.cloud,
            T_oc,
            cfg.max_corr_dist_m[k],
            cfg.max_iterations[k],
            cfg.kernel,
            cfg.kernel_k_m[k],
            cfg.relative_fitness,
            cfg.relative_rmse,
        )
        T_oc = out.T_ts
    if out is None:
        raise ValueError("refine_icp needs at least one stage")
    T_co, fit = inv(T_oc), None
    if stages is None and cfg.ray_iterations > 0 and target.raycaster is not None:
        # the figures and pairs stay the schedule's: the ray steps move the pose by a fraction of
        # the sample spacing, and the covariance wants the nearest-sample pairs (they include the
        # silhouette's, which no ray gives)
        T_co, fit = refine_along_rays(src, target, T_co, cfg)
    return Registration(T_co, out.fitness, out.inlier_rmse_m, out.correspondences, src, fit)


def refine_along_rays(
    points_c: np.ndarray, target: ModelTarget, T_co: np.ndarray, cfg: IcpConfig
) -> tuple[np.ndarray, RayFit | None]:
    """(``T_co``, :class:`RayFit` of the last step or None if no step was made) after at most
    ``cfg.ray_iterations`` Gauss-Newton steps of the depth camera's own error model (see
    :class:`IcpConfig`): each point is paired with the model surface its pixel
    ray hits at the current pose, its residual ``r = n . (x - s)`` has std ``sigma_z cos |p| / z``
    (the noise is along the ray; cos = the incidence, at least ``cfg.ray_min_cos``), sigma_z is
    estimated each step (MAD of the depth errors ``|x - s| z / |p|``) and Tukey's kernel on the
    depth error at ``cfg.ray_tukey_c`` sigma drops outliers. Directions with information below
    ``cfg.ray_min_eig_ratio`` of the largest (rotation scaled by the half-diagonal) do not move.
    Stops early when a step moves < 1 um / 1 urad, and goes back one step when the points paired
    (non-zero weight) fall more than ``cfg.ray_max_pair_loss`` below the first step's."""
    rho = np.linalg.norm(points_c, axis=1)
    ok = rho > 1e-9
    pts, rho = points_c[ok], rho[ok]
    dirs_c = pts / rho[:, None]
    rho_over_z = rho / np.maximum(pts[:, 2], 1e-9)
    scale = tangent_scale(target.half_diag_m)  # xi = scale * y
    fit, n_first, T_prev = None, None, T_co
    for _ in range(cfg.ray_iterations):
        T_oc = inv(T_co)
        d_o = dirs_c @ T_oc[:3, :3].T  # the rays in frame o, from the camera centre T_oc[:3, 3]
        t_hit, n = target.raycaster.cast(T_oc[:3, 3], d_o)
        n_dot_d = np.einsum("ij,ij->i", n, d_o)
        with np.errstate(invalid="ignore"):
            gap = rho - t_hit  # along the ray; inf where the ray misses the model
        # a return from a surface seen more edge-on than ray_min_hit_cos is no camera's: a pixel
        # beside the silhouette that took its neighbour's depth, paired with the rim of a wrong pose
        hit = np.isfinite(gap) & (np.abs(gap) < cfg.ray_max_gap_m) & (np.abs(n_dot_d) >= cfg.ray_min_hit_cos)
        if np.count_nonzero(hit) < 7:
            break
        r = gap[hit] * n_dot_d[hit]  # n . (x - s), x the point and s the hit on the same ray
        rel = np.maximum(np.abs(n_dot_d[hit]), cfg.ray_min_cos) * rho_over_z[hit]  # std / sigma_z
        # the kernel judges the depth error itself (std sigma_z at any incidence): on a grazing
        # face n . (x - s) hides it, and a pixel that took its neighbour's depth across a
        # discontinuity is off by more than the jump there
        u = gap[hit] / rho_over_z[hit]
        sigma = 1.4826 * float(np.median(np.abs(u)))
        if not sigma > 0:
            break
        un = u / (cfg.ray_tukey_c * sigma)
        w = np.where(np.abs(un) < 1.0, (1.0 - un**2) ** 2, 0.0) / rel**2
        n_used = int(np.count_nonzero(w))
        if n_first is None:
            n_first = n_used
        elif n_used < (1.0 - cfg.ray_max_pair_loss) * n_first:
            # the steps are buying a lower cost by turning points out of the model's outline, which
            # pairs them with nothing (a cluster that is part of the object invites it): undo that
            return T_prev, fit  # the pose before the last step, and the fit made there
        x = rho[hit, None] * d_o[hit] + T_oc[:3, 3]
        J = point_to_plane_jacobian(x, n[hit]) * scale  # over y
        H = (J * w[:, None]).T @ J
        g = (J * w[:, None]).T @ r
        lam, V = np.linalg.eigh(0.5 * (H + H.T))
        if not lam[-1] > 0:
            break
        strong = lam >= cfg.ray_min_eig_ratio * lam[-1]
        Vs = V[:, strong]
        dxi = -(Vs @ ((Vs.T @ g) / lam[strong])) * scale
        T_prev = T_co
        T_co = T_co @ exp_se3(dxi)
        fit = RayFit(pts[hit], J / scale, w, sigma * sigma)
        if np.abs(dxi[:3]).max() < 1e-6 and np.abs(dxi[3:]).max() < 1e-6:
            break
    return T_co, fit


def register_candidates(
    points_c: np.ndarray,
    target: ModelTarget,
    candidates: list[np.ndarray],
    init_cfg: InitConfig,
    icp_cfg: IcpConfig,
    rank: Callable[[Registration], tuple] | None = None,
    feasible: Callable[[np.ndarray], bool] | None = None,
) -> Registration:
    """Run the first ICP stage from every candidate ``T_co`` on a subset of the points,
    score each by (fitness, -RMSE) at the last stage's distance, and run the whole
    schedule from the ``init_cfg.refine_top_k`` best; the final result with the highest
    ``rank(reg)`` (default ``(fitness, -RMSE)``) is returned. A caller ranks by more than
    the fit, e.g. free-space consistency first: a 90-degree turn of a box that fits its
    two visible faces has a high fitness but sees through the table. ``feasible(T_co)`` (e.g.
    not sunk into the table) ranks the coarse results it accepts before those it refuses.
    """
    if rank is None:

        def rank(r: Registration) -> tuple:
            return (r.fitness, -r.inlier_rmse_m)

    if not candidates:
        raise ValueError("register_candidates needs at least one initial T_co")
    few = _subsample(points_c, init_cfg.candidate_source_points)
    fine = icp_cfg.max_corr_dist_m[-1]
    scored = []
    for T_co0 in candidates:
        coarse = refine_icp(few, target, T_co0, icp_cfg, stages=range(1))
        fit, rmse = o3d_engine.evaluate_alignment(few, target.cloud, inv(coarse.T_co), fine)
        bad = feasible is not None and not feasible(coarse.T_co)
        scored.append((bad, -fit, rmse, len(scored), coarse.T_co))
    scored.sort(key=lambda s: s[:4])
    best: Registration | None = None
    best_rank: tuple = ()
    for *_, T_co in scored[: init_cfg.refine_top_k]:
        reg = refine_icp(points_c, target, T_co, icp_cfg)
        r = rank(reg)
        if best is None or r > best_rank:
            best, best_rank = reg, r
    assert best is not None
    return best


def point_to_plane_residuals(
    T_co: np.ndarray, points_c: np.ndarray, q_o: np.ndarray, n_o: np.ndarray
) -> np.ndarray:
    """Residuals ``n_i . (T_oc p_i - q_i)`` (m) of matched pairs (rows aligned)."""
    x_o = transform_points(inv(T_co), points_c)
    return np.einsum("ij,ij->i", n_o, x_o - q_o)


@dataclass(frozen=True)
class FitQuality:
    """Covariance and fit figures at the ICP solution (see :func:`censi_covariance`).

    ``cov`` 6x6 over ``xi = [omega, v]`` (rad, m; NaN if fewer than 7 surface pairs),
    ``info_eig_ratio`` unit-free min/max eigenvalue of the scaled information (0 = an
    unconstrained direction), ``plane_rmse_m`` the point-to-plane RMSE of the surface pairs
    (interior and edge), ``weak_directions`` Kx6 unit vectors of xi along which the information is weak
    (their variance in ``cov`` is the weak prior's), ``class_counts`` pairs per noise class.
    """

    cov: np.ndarray
    info_eig_ratio: float
    plane_rmse_m: float
    weak_directions: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    class_counts: tuple[int, int, int] = (0, 0, 0)  # interior, edge, back

    @property
    def n_weak(self) -> int:
        return len(self.weak_directions)


def _pixels_on(mask: np.ndarray, p_c: np.ndarray, K: np.ndarray) -> np.ndarray:
    """mask[v, u] at the pixels of camera-frame points (False outside the image)."""
    u, v = (np.rint(c).astype(np.int64) for c in pixel_coords(p_c, K))
    h, w = mask.shape
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.zeros(len(p_c), dtype=bool)
    out[inside] = mask[v[inside], u[inside]]
    return out


def _classified_pairs(reg: Registration, target: ModelTarget, cfg: CovarianceConfig, edge_mask, K):
    """(J Mx6, residuals M, information weights M, facing mask, class counts) of the final
    correspondences (see :func:`censi_covariance`); J is None with <= 6 interior pairs."""
    src_idx, tgt_idx = reg.correspondences[:, 0], reg.correspondences[:, 1]
    q, n = target.points_o[tgt_idx], target.normals_o[tgt_idx]
    p_c = reg.source_points_c[src_idx]
    T_oc = inv(reg.T_co)
    x = transform_points(T_oc, p_c)  # the scene points in frame o
    dist = np.sqrt(np.maximum(np.einsum("ij,ij->i", p_c, p_c), 1e-18))
    # n_c . p_c = n . (R^T p_c) = n . (x - t_oc): the incidence without rotating the normals
    cos_inc = (n @ T_oc[:3, 3] - np.einsum("ij,ij->i", n, x)) / dist
    facing = cos_inc > cfg.facing_min_cos  # an edge-on face's pairs are silhouette pairs
    on_edge = np.zeros(len(p_c), dtype=bool)
    if edge_mask is not None and K is not None and len(p_c):
        on_edge = _pixels_on(np.asarray(edge_mask, dtype=bool), p_c, np.asarray(K, dtype=float))
    interior, edge, back = facing & ~on_edge, facing & on_edge, ~facing
    counts = (int(interior.sum()), int(edge.sum()), int(back.sum()))
    if counts[0] <= 6:
        return None, None, None, facing, counts
    r = np.einsum("ij,ij->i", n, x - q)
    J = point_to_plane_jacobian(x, n)
    s2 = max(float(r[interior] @ r[interior]) / (counts[0] - 6), 1e-12)
    w = np.full(len(r), 1.0 / s2)
    for cls, discount in ((edge, cfg.edge_info_discount), (back, cfg.back_info_discount)):
        if cls.any():
            s2_k = max(float(r[cls] @ r[cls]) / int(cls.sum()), s2)
            w[cls] = 1.0 / (s2_k * discount)
    return J, r, w, facing, counts


def censi_covariance(
    reg: Registration,
    target: ModelTarget,
    cfg: CovarianceConfig,
    edge_mask: np.ndarray | None = None,
    K: np.ndarray | None = None,
) -> FitQuality:
    """Closed-form point-to-plane covariance (Censi) of ``T_co`` at the ICP solution.

    The final correspondences fall in three noise classes (``CovarianceConfig``): INTERIOR
    surface pairs (model normal facing the camera at an incidence cosine above
    ``facing_min_cos``, pixel off the depth edges of ``edge_mask``,
    HxW bool from :func:`estimator.frontend.segmentation.depth_edge_mask`, with intrinsics ``K``),
    EDGE surface pairs (on them) and BACK pairs (matched to a face the camera cannot see:
    the silhouette's information along directions the visible faces leave free). Class k gets
    ``s2_k = sum r^2 / dof`` (at least the interior's) and the information is
    ``H = sum_k J_k^T J_k / (s2_k c_k)`` with ``c = 1`` for the interior,
    ``edge_info_discount`` for edge and ``back_info_discount`` for back pairs. In the scaled
    coordinates ``y = [omega * h, v]`` (h the model's half-diagonal) eigen-directions with
    eigenvalue below ``weak_eig_ratio`` times the largest are weak: reported, and their
    information raised to the weak prior ``1 / weak_prior_sigma_m^2``; a continuous
    symmetry's spin (``target.symmetry_axis``) is projected out first, so it is always weak.
    The covariance is ``inflation * inv(H)`` plus the diagonal floor. ``info_eig_ratio`` is
    the smallest eigenvalue over the largest before the prior.
    Without an edge mask every surface pair is interior.
    """
    J, r, w, facing, counts = _classified_pairs(reg, target, cfg, edge_mask, K)
    if J is None:
        return FitQuality(np.full((6, 6), np.nan), 0.0, float("nan"), class_counts=counts)
    scale = tangent_scale(target.half_diag_m)  # xi = scale * y
    H_y = ((J * w[:, None]).T @ J) * np.outer(scale, scale)
    rf = reg.ray_fit
    if rf is not None and cfg.ray_information and len(rf.weights) > 6:
        # The surface's information as the ray steps weighed it (their error model: the pose is
        # theirs), edge pixels discounted as above. Where the rays barely constrain the pose (a
        # face's outline: its in-plane shifts and spin) the ray steps did not move it, so there it
        # is the nearest-sample fit's, silhouette included, and so is the information.
        w_s = rf.weights / rf.sigma2
        if edge_mask is not None and K is not None:
            on_edge = _pixels_on(np.asarray(edge_mask, dtype=bool), rf.points_c, np.asarray(K, dtype=float))
            w_s = np.where(on_edge, w_s / cfg.edge_info_discount, w_s)
        H_ray = ((rf.J * w_s[:, None]).T @ rf.J) * np.outer(scale, scale)
        lam_r, V_r = np.linalg.eigh(0.5 * (H_ray + H_ray.T))
        Q = V_r[:, lam_r < cfg.weak_eig_ratio * max(lam_r[-1], 0.0)]
        H_y = H_ray + Q @ (Q.T @ H_y @ Q) @ Q.T
    if target.symmetry_axis is not None:  # the declared free spin carries no information
        d = np.r_[target.symmetry_axis, np.zeros(3)]
        P = np.eye(6) - np.outer(d, d)
        H_y = P @ H_y @ P
    lam, V = np.linalg.eigh(0.5 * (H_y + H_y.T))
    ratio = float(max(lam[0], 0.0) / lam[-1]) if lam[-1] > 0 else 0.0
    rmse = float(np.sqrt(np.mean(r[facing] ** 2)))
    weak = lam < cfg.weak_eig_ratio * lam[-1]
    lam = np.maximum(lam, np.where(weak, 1.0 / cfg.weak_prior_sigma_m**2, 0.0))
    cov_y = (V / lam) @ V.T
    cov = cfg.inflation * (cov_y * np.outer(scale, scale))
    dirs = V[:, weak].T * scale  # directions in xi coordinates
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True) if len(dirs) else np.zeros((0, 6))
    floor = np.r_[np.full(3, cfg.floor_sigma_rot_rad**2), np.full(3, cfg.floor_sigma_t_m**2)]
    cov = _bounded_condition(0.5 * (cov + cov.T) + np.diag(floor), cfg)
    return FitQuality(cov, ratio, rmse, dirs, counts)


def _bounded_condition(cov: np.ndarray, cfg: CovarianceConfig) -> np.ndarray:
    """``cov`` with its smallest eigenvalues raised to ``1 / cfg.max_condition`` of its largest.

    A weak direction's prior (std ``weak_prior_sigma_m``: a continuous symmetry's spin, 1.5 rad
    for cyl_a) beside a well-measured translation (0.04 mm on 900 points) is a condition number
    above 1e9, which the message contract refuses (``messages.validate.check_spd``): cyl_a's every
    observation was rejected by the back end's decoder. The raised directions keep a std of at
    least ``sqrt(largest / max_condition)`` (0.5 mm for cyl_a's spin prior at 1e7)."""
    w, U = np.linalg.eigh(cov)
    if w[-1] <= 0.0 or w[0] >= w[-1] / cfg.max_condition:
        return cov
    w = np.maximum(w, w[-1] / cfg.max_condition)
    out = (U * w) @ U.T
    return 0.5 * (out + out.T)


def view_support(
    T_co: np.ndarray,
    target: ModelTarget,
    depth_m: np.ndarray,
    K: np.ndarray,
    tol_m: float,
    min_cos_incidence: float = 0.3,
) -> tuple[int, int]:
    """(supported, violated) counts of model samples the camera should see at ``T_co``.

    Each model sample facing the camera at an incidence with cosine above
    ``min_cos_incidence`` (grazing faces project onto slivers where pixel rounding lands
    on the background) is projected into the depth image: a measured depth within
    ``tol_m`` of the predicted one supports the pose; a measurement more than ``tol_m``
    BEHIND it means the camera sees through where the model claims a surface (a
    free-space violation: wrong object, wrong size, or a wrong local minimum). Nearer
    measurements (occluders, e.g. fingers) and pixels without a return are not counted.
    """
    # facing test in frame o, so only the facing samples are moved: with s = R^T t,
    # n_c . p_c = n . p + n . s and |p_c|^2 = |p|^2 + 2 p . s + |t|^2
    R, t = T_co[:3, :3], T_co[:3, 3]
    s = R.T @ t
    n_dot_p = target.n_dot_p_o + target.normals_o @ s
    dist = np.sqrt(np.maximum(target.p_sq_o + 2.0 * (target.points_o @ s) + float(t @ t), 1e-18))
    facing = -n_dot_p > min_cos_incidence * dist
    p_c = target.points_o[facing] @ R.T + t
    p_c = p_c[p_c[:, 2] > 1e-6]
    u, v = (np.rint(c) for c in pixel_coords(p_c, K))
    h, w = depth_m.shape
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    z = p_c[inside, 2]
    d = depth_m[v[inside].astype(np.int64), u[inside].astype(np.int64)].astype(np.float64)
    with np.errstate(invalid="ignore"):
        supported = int(np.sum(np.abs(d - z) <= tol_m))
        violated = int(np.sum(d > z + tol_m))
    return supported, violated


def gate_registration(
    reg: Registration,
    fit: FitQuality,
    cfg: GateConfig,
    support: tuple[int, int] | None = None,
    table_penetration: float | None = None,
) -> str:
    """Reason string (``"<code>: <detail>"``) if the registration fails a gate, else "".

    Checked in order: correspondences (with none, Open3D reports fitness 0 AND RMSE 0),
    fitness, point-to-plane RMSE, degeneracy (more weak directions than allowed), and, if
    given, free-space consistency (``support`` from :func:`view_support`) and the depth (m)
    the posed model reaches below the table (``table_penetration`` from :func:`table_penetration_m`).
    """
    if reg.n_correspondences < cfg.min_correspondences:
        return (
            f"{REASON_FEW_CORRESPONDENCES}: {reg.n_correspondences} ICP correspondences "
            f"< {cfg.min_correspondences}"
        )
    if reg.fitness < cfg.min_fitness:
        return f"{REASON_LOW_FITNESS}: ICP fitness {reg.fitness:.3f} < {cfg.min_fitness}"
    if not fit.plane_rmse_m <= cfg.max_rmse_m:
        if not np.isfinite(fit.plane_rmse_m):  # no pair faces the camera: nothing to judge the fit by
            return f"{REASON_HIGH_RMSE}: no correspondence on a surface facing the camera (RMSE undefined)"
        return (
            f"{REASON_HIGH_RMSE}: point-to-plane RMSE {1e3 * fit.plane_rmse_m:.2f} mm "
            f"> {1e3 * cfg.max_rmse_m:.2f} mm"
        )
    if not np.all(np.isfinite(fit.cov)):
        return f"{REASON_DEGENERATE}: too few surface correspondences for a covariance"
    if fit.n_weak > cfg.max_weak_directions:
        return (
            f"{REASON_DEGENERATE}: {fit.n_weak} weak directions > {cfg.max_weak_directions} "
            f"(information eigenvalue ratio {fit.info_eig_ratio:.2e})"
        )
    if support is not None:
        good, bad = support
        frac = good / (good + bad) if good + bad > 0 else 0.0
        if frac < cfg.min_view_support:
            return (
                f"{REASON_FREE_SPACE}: only {frac:.2f} of the model's visible surface is "
                f"seen ({bad} samples see through it) < {cfg.min_view_support}"
            )
    if table_penetration is not None and table_penetration > cfg.max_table_penetration_m:
        return (
            f"{REASON_TABLE_PENETRATION}: the registered model reaches {1e3 * table_penetration:.1f} mm "
            f"below the table (max {1e3 * cfg.max_table_penetration_m:.0f} mm)"
        )
    return ""


def lowest_height_m(T_bo: np.ndarray, target: ModelTarget, plane_b: tuple[float, ...]) -> float:
    """Signed height (m) of the lowest point of the model posed at ``T_bo`` over the plane
    a x + b y + c z + d = 0 (normal towards the free side, frame b): < 0 below it."""
    n = np.asarray(plane_b[:3], dtype=float)
    scale = float(np.linalg.norm(n))
    V_b = target.vertices_o @ T_bo[:3, :3].T + T_bo[:3, 3]
    return float(((V_b @ n + float(plane_b[3])) / scale).min())


def table_penetration_m(T_bo: np.ndarray, target: ModelTarget, plane_b: tuple[float, ...]) -> float:
    """How deep (m, >= 0) the model posed at ``T_bo`` reaches below the plane (:func:`lowest_height_m`)."""
    return max(0.0, -lowest_height_m(T_bo, target, plane_b))


def resolve_symmetry(
    T_co: np.ndarray,
    cov_co: np.ndarray,
    T_bc: np.ndarray,
    symmetries: tuple[np.ndarray, ...],
    T_bo_ref: np.ndarray | None = None,
    axis: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T_co @ S, Ad(S^-1) cov Ad(S^-1)^T, S) for the chosen representative S.

    Candidates are {I} + ``symmetries``; with a continuous ``axis`` (unit, frame o) each is
    followed by the spin about it that brings ``T_bc @ T_co @ S`` nearest in rotation to the
    reference (or, without one, to the base frame's orientation), so the free spin of a
    rotationally symmetric object never wanders. With a reference the candidate nearest it in
    rotation wins; without one the candidate whose object z axis points most along base +z,
    then whose x axis points most along base +x (ties within 1e-6 go to the earlier S,
    identity first).
    """
    R_bo = (T_bc @ T_co)[:3, :3]
    if T_bo_ref is not None:
        S = nearest_symmetric(R_bo, symmetries, axis, T_bo_ref)
    else:
        cands = [np.eye(4), *symmetries]
        if axis is not None:
            a = np.asarray(axis, dtype=float)
            cands = [S @ make_T(exp_so3(spin_towards(R_bo @ S[:3, :3], a, np.eye(3)) * a)) for S in cands]
        z_up = np.array([(R_bo @ S[:3, :3])[2, 2] for S in cands])
        x_fwd = np.array([(R_bo @ S[:3, :3])[0, 0] for S in cands])
        top = np.flatnonzero(z_up >= z_up.max() - 1e-6)
        S = cands[int(top[np.argmax(x_fwd[top])])]
    A = adjoint(inv(S))
    return T_co @ S, A @ cov_co @ A.T, S
