"""ICP front-end core: one depth frame in, one gated pose observation (or a reason) out.

Pure computation (numpy + dataclasses; Open3D only through :mod:`estimator.o3d_engine`),
no I/O. Stage timings use ``time.perf_counter`` as instrumentation only; nothing depends
on them. Frames: b base, c camera optical frame, o object. Covariances are 6x6 over
GTSAM's Pose3 tangent ``[omega (rad), v (m)]`` with ``T_co = T_co_hat @ exp_se3(xi)``.

Pipeline per frame: back-project -> base frame -> workspace crop -> robot self filter
-> table plane removal -> DBSCAN -> choose the cluster that fits the model -> coarse
initial poses from PCA -> point-to-plane ICP -> gates -> Censi covariance -> symmetry.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from estimator import registration as reg
from estimator import segmentation as seg
from estimator.frontend_config import FrontendConfig
from estimator.self_filter import self_filter_mask
from messages.objects import ObjectModel
from messages.se3 import adjoint, inv
from messages.validate import check_transform

__all__ = [
    "REASONS",
    "REASON_EMPTY_WORKSPACE",
    "REASON_NO_CLUSTER",
    "REASON_NO_POINTS",
    "REASON_NO_TABLE",
    "REASON_TOO_FEW_POINTS",
    "FrameResult",
    "FrontEnd",
    "Observation",
]

REASON_NO_POINTS = "no_points"
REASON_EMPTY_WORKSPACE = "empty_workspace"
REASON_NO_TABLE = "no_table_plane"
REASON_NO_CLUSTER = "no_cluster"
REASON_TOO_FEW_POINTS = "too_few_points"
REASONS = (
    REASON_NO_POINTS,
    REASON_EMPTY_WORKSPACE,
    REASON_NO_TABLE,
    REASON_NO_CLUSTER,
    REASON_TOO_FEW_POINTS,
    reg.REASON_FEW_CORRESPONDENCES,
    reg.REASON_LOW_FITNESS,
    reg.REASON_HIGH_RMSE,
    reg.REASON_DEGENERATE,
    reg.REASON_FREE_SPACE,
    reg.REASON_TABLE_PENETRATION,
)


@dataclass(frozen=True)
class Observation:
    """One accepted pose observation of the object in the camera frame.

    ``T_co`` 4x4 (object -> camera), ``cov_co`` 6x6 [rad, m] in GTSAM order,
    ``T_bo = T_bc @ T_co``; ICP fitness (inlier fraction), Open3D's inlier RMSE (m,
    point-to-point to the nearest model sample, so it includes the ~2 mm sample spacing),
    the number of correspondences, the number of cluster points used by ICP, the
    point-to-plane RMSE (m, what the RMSE gate checks), the unit-free
    information eigenvalue ratio (see :func:`estimator.registration.censi_covariance`)
    and the fraction of the model's visible samples the depth image supports
    (see :func:`estimator.registration.view_support`).
    """

    T_co: np.ndarray
    cov_co: np.ndarray
    fitness: float
    inlier_rmse_m: float
    correspondences: int
    points_used: int
    T_bo: np.ndarray
    plane_rmse_m: float = float("nan")
    info_eig_ratio: float = float("nan")
    view_support: float = float("nan")
    # K x 6 unit directions of xi (GTSAM order, body frame) the frame barely constrains
    weak_directions: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))


@dataclass(frozen=True)
class FrameResult:
    """Outcome of one frame: an observation, or None and ``reason`` = ``"<code>: <detail>"``.

    ``timings_s`` (s) and ``n_points`` are per stage (stages reached only);
    ``table_plane`` is ``(a, b, c, d)`` of the table in frame b, or None if not found.
    """

    observation: Observation | None
    reason: str
    timings_s: dict[str, float]
    n_points: dict[str, int]
    table_plane: tuple[float, float, float, float] | None = None

    @property
    def ok(self) -> bool:
        return self.observation is not None

    @property
    def reason_code(self) -> str:
        return self.reason.split(":", 1)[0]


def _moved_directions(dirs: np.ndarray, S: np.ndarray) -> np.ndarray:
    """Tangent directions of ``T_co`` expressed at the representative ``T_co @ S`` (Ad(S^-1))."""
    if len(dirs) == 0:
        return dirs
    out = dirs @ adjoint(inv(S)).T
    return out / np.linalg.norm(out, axis=1, keepdims=True)


class FrontEnd:
    """Per-camera front end for one object model; model samples are built once."""

    def __init__(self, cfg: FrontendConfig, model: ObjectModel) -> None:
        self.cfg = cfg
        self.model = model
        self.target = reg.prepare_model_target(model, cfg.icp)
        self._global_model = None  # FPFH features of the model, on first global registration
        self._n_global = 0
        self._failures = 0  # frames in a row without an observation
        self._edges = None  # (depth image, its depth-edge mask), computed once per frame

    def _initial_poses(self, cluster_c, T_bc, T_bo_ref) -> list[np.ndarray]:
        """Initial T_co guesses: the prior estimate if any (else global registration), then PCA."""
        cfg = self.cfg
        cands = reg.initial_candidates(cluster_c, self.target, cfg.init)
        if T_bo_ref is not None and cfg.init.use_prior:
            T_co_prior = inv(T_bc) @ T_bo_ref
            # only where the prior lies near this cluster (another cluster is another object)
            near = np.linalg.norm(cluster_c.mean(axis=0) - T_co_prior[:3, 3]) < 2.0 * self.target.half_diag_m
            if near:
                cands.insert(0, T_co_prior)
        elif cfg.init.global_when_no_prior:
            from estimator import global_registration as glob  # FPFH features: built on first use

            if self._global_model is None:
                self._global_model = glob.prepare_global_model(self.target, cfg.global_registration)
            self._n_global += 1
            try:
                g = glob.global_register(
                    cluster_c, self.target, cfg.global_registration, self._n_global, model=self._global_model
                )
                cands.insert(0, g.T_co)
            except ValueError:  # too few points for features: the PCA candidates remain
                pass
        return cands

    def _register_cluster(self, cluster_c, depth_m, K, T_bc, plane, lap, T_bo_ref=None):
        """(registration, fit, view support) of one cluster, or the reason it fails a gate."""
        cfg = self.cfg
        if len(cluster_c) < cfg.gate.min_points:
            n = len(cluster_c)
            return f"{REASON_TOO_FEW_POINTS}: object cluster has {n} < {cfg.gate.min_points} points"
        cands = self._initial_poses(cluster_c, T_bc, T_bo_ref)
        lap("init", len(cands))
        depth_np, K_np = np.asarray(depth_m), np.asarray(K, dtype=float)
        supports: dict[int, tuple[int, int]] = {}  # view support of each refined result

        def support_of(r: reg.Registration) -> tuple[int, int]:
            if id(r) not in supports:
                supports[id(r)] = reg.view_support(
                    r.T_co,
                    self.target,
                    depth_np,
                    K_np,
                    cfg.gate.view_support_tol_m,
                    cfg.gate.view_support_min_cos,
                )
            return supports[id(r)]

        def rank(r: reg.Registration) -> tuple:  # free-space consistent first, then the fit
            good, bad = support_of(r)
            consistent = good / max(good + bad, 1) >= cfg.gate.min_view_support
            return (consistent, r.fitness, -r.inlier_rmse_m)

        result = reg.register_candidates(cluster_c, self.target, cands, cfg.init, cfg.icp, rank=rank)
        lap("icp", result.n_correspondences)
        if self._edges is None or self._edges[0] is not depth_m:
            c = cfg.covariance
            self._edges = (depth_m, seg.depth_edge_mask(depth_np, c.edge_jump_rel, c.edge_radius_px))
        fit = reg.censi_covariance(result, self.target, cfg.covariance, self._edges[1], K_np)
        support = support_of(result)
        below = None
        if plane is not None:
            below = reg.table_penetration_m(T_bc @ result.T_co, self.target, plane.coefficients)
        reason = reg.gate_registration(result, fit, cfg.gate, support, below)
        lap("covariance")
        return reason or (result, fit, support)

    def process(
        self,
        depth_m: np.ndarray,
        K: np.ndarray,
        T_bc: np.ndarray,
        arm_q: np.ndarray | None = None,
        gripper_width_m: float | None = None,
        T_bo_ref: np.ndarray | None = None,
    ) -> FrameResult:
        """Estimate the object pose from one depth frame.

        ``depth_m`` HxW float32 z-depth (m, NaN = no return), ``K`` 3x3 intrinsics,
        ``T_bc`` base <- camera optical frame. ``arm_q`` (7 rad) and ``gripper_width_m``
        enable the robot self filter (width None = gap between fingers also removed).
        ``T_bo_ref`` (a prior estimate) resolves the symmetry and breaks cluster ties.
        Raises ValueError on malformed inputs; a frame without a usable observation is
        a FrameResult with ``observation=None`` and the reason.
        """
        cfg = self.cfg
        T_bc = check_transform("T_bc", T_bc)
        if T_bo_ref is not None:
            T_bo_ref = check_transform("T_bo_ref", T_bo_ref)
        times: dict[str, float] = {}
        counts: dict[str, int] = {}
        clock = [time.perf_counter()]

        def lap(stage: str, n: int | None = None) -> None:
            now = time.perf_counter()
            times[stage] = times.get(stage, 0.0) + now - clock[0]  # summed over cluster candidates
            clock[0] = now
            if n is not None:
                counts[stage] = int(n)

        def fail(reason: str, plane: seg.TablePlane | None = None) -> FrameResult:
            coeffs = plane.coefficients if plane is not None else None
            self._failures += 1
            return FrameResult(None, reason, times, counts, coeffs)

        # Tracking: seed from the prior; after reinit_after_failures frames in a row without an
        # observation the prior is not trusted for initialisation (global registration again).
        T_init_ref = T_bo_ref if self._failures < cfg.init.reinit_after_failures else None

        # 1. back-projection to the camera and base frames
        pts_c = seg.backproject(depth_m, K, cfg.pixel_stride, cfg.min_depth_m, cfg.max_depth_m)
        pts_b = seg.transform_points(T_bc, pts_c)
        lap("back_projection", len(pts_c))
        if len(pts_c) == 0:
            return fail(f"{REASON_NO_POINTS}: no valid depth in the image")
        # 2. workspace crop
        keep = seg.crop_mask(pts_b, cfg.workspace)
        pts_c, pts_b = pts_c[keep], pts_b[keep]
        lap("crop", len(pts_b))
        # 3. robot self filter
        if arm_q is not None:
            keep = self_filter_mask(pts_b, arm_q, gripper_width_m, cfg.self_filter)
            pts_c, pts_b = pts_c[keep], pts_b[keep]
        lap("self_filter", len(pts_b))
        if len(pts_b) == 0:
            return fail(f"{REASON_EMPTY_WORKSPACE}: no points left after crop and self filter")
        # 4. table plane removal
        plane = seg.fit_table_plane(pts_b, cfg.plane)
        if plane is not None:
            keep = seg.table_keep_mask(pts_b, plane, cfg.plane)
            pts_c, pts_b = pts_c[keep], pts_b[keep]
        lap("plane", len(pts_b))
        if plane is None and cfg.plane.require_plane:
            return fail(f"{REASON_NO_TABLE}: no near-horizontal table plane found")
        # 5. clustering and choice of the object's cluster
        labels = seg.cluster_points(pts_b, cfg.cluster)
        ref_pos = None if T_bo_ref is None else T_bo_ref[:3, 3]
        choice = seg.select_cluster(
            pts_b,
            labels,
            self.target.shape.extents_m,
            cfg.cluster,
            ref_pos,
            cfg.init.extent_trim_fraction,
        )
        n_cluster = 0 if choice.indices is None else len(choice.indices)
        lap("cluster", n_cluster)
        if choice.indices is None:
            return fail(f"{REASON_NO_CLUSTER}: {choice.reason}", plane)
        # 6-9. per candidate cluster: initial poses, ICP, covariance and gates; keep the best
        best, first_reason = None, ""
        for idx in (choice.ranked or (choice.indices,))[: cfg.cluster.max_candidates]:
            r = self._register_cluster(pts_c[idx], depth_m, K, T_bc, plane, lap, T_init_ref)
            if isinstance(r, str):
                first_reason = first_reason or r
                continue
            if best is None or r[0].fitness > best[0].fitness:
                best = r
            if r[0].fitness >= cfg.cluster.accept_fitness:
                break
        if best is None:
            return fail(first_reason, plane)
        result, fit, support = best
        # 10. symmetry representative
        T_co, cov, S = reg.resolve_symmetry(
            result.T_co, fit.cov, T_bc, self.target.symmetries, T_bo_ref, self.target.symmetry_axis
        )
        lap("symmetry")
        obs = Observation(
            T_co=T_co,
            cov_co=cov,
            fitness=result.fitness,
            inlier_rmse_m=result.inlier_rmse_m,
            correspondences=result.n_correspondences,
            points_used=len(result.source_points_c),
            T_bo=T_bc @ T_co,
            plane_rmse_m=fit.plane_rmse_m,
            info_eig_ratio=fit.info_eig_ratio,
            view_support=support[0] / max(support[0] + support[1], 1),
            weak_directions=_moved_directions(fit.weak_directions, S),
        )
        self._failures = 0
        return FrameResult(obs, "", times, counts, None if plane is None else plane.coefficients)
