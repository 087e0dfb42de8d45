"""ICP front-end core: one depth frame in, one gated pose observation (or a reason) out.

Pure computation (numpy + dataclasses; Open3D only through :mod:`estimator.frontend.o3d_engine`),
no I/O. Stage timings use ``time.perf_counter`` as instrumentation only; nothing depends
on them. Frames: b base, c camera optical frame, o object. Covariances are 6x6 over
GTSAM's Pose3 tangent ``[omega (rad), v (m)]`` with ``T_co = T_co_hat @ exp_se3(xi)``.

Pipeline per frame: back-project -> base frame -> workspace crop -> robot self filter
-> table plane removal -> DBSCAN -> choose the cluster that fits the model -> coarse
initial poses from PCA -> point-to-plane ICP -> gates -> Censi covariance -> near-symmetric
alternatives refined and scored (the best becomes the primary) -> symmetry.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from estimator.frontend import hypotheses as hyp
from estimator.frontend import registration as reg
from estimator.frontend import segmentation as seg
from estimator.frontend.config import FrontendConfig, GateConfig
from estimator.frontend.self_filter import self_filter_mask
from messages.boxes import inside_boxes
from messages.hardware import HandDescription
from messages.near_symmetry import near_symmetries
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
    "WholeFrame",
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
    information eigenvalue ratio (see :func:`estimator.frontend.registration.censi_covariance`)
    and the fraction of the model's visible samples the depth image supports
    (see :func:`estimator.frontend.registration.view_support`).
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
    # covariance of the error this view shares with the next frames of the same camera
    # (covariance.systematic_fraction), as a right perturbation of T_bc (GTSAM order, camera
    # frame): what the node adds to the extrinsic covariance it publishes
    cov_systematic_c: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))
    # near-symmetric hypotheses (estimator.frontend.hypotheses): this pose's score (nats; 0 when
    # the model has no near-symmetry) and the alternatives with theirs
    score: float = 0.0
    alternatives: tuple[hyp.Alternative, ...] = ()

    @property
    def close_alternatives(self) -> tuple[hyp.Alternative, ...]:
        """The alternatives whose score is within the noise of this pose's (hypotheses.close_margin_nats)."""
        return tuple(a for a in self.alternatives if a.close)


@dataclass(frozen=True)
class WholeFrame:
    """A whole frame segmented (:meth:`FrontEnd.whole_frame`): the points above the table with
    the robot cut out, in the camera (``pts_c``) and base (``pts_b``) frames, their DBSCAN
    ``labels`` (-1 noise), the table plane; or ``reason`` (non-empty) and no points."""

    pts_c: np.ndarray | None
    pts_b: np.ndarray | None
    plane: seg.TablePlane | None
    labels: np.ndarray | None
    reason: str = ""


@dataclass(frozen=True)
class FrameResult:
    """Outcome of one frame: an observation, or None and ``reason`` = ``"<code>: <detail>"``.

    ``timings_s`` (s) and ``n_points`` are per stage (stages reached only; a failed window
    around the prior and the whole-frame retry are summed); ``table_plane`` is
    ``(a, b, c, d)`` of the table in frame b, or None if not found.
    """

    observation: Observation | None
    reason: str
    timings_s: dict[str, float]
    n_points: dict[str, int]
    table_plane: tuple[float, float, float, float] | None = None
    used_roi: bool = False  # the observation came from the pixel window around the prior
    cluster_points_c: np.ndarray | None = None  # the registered cluster (camera frame, m)
    # RANSAC seed of the global registration run on that cluster (None: seeded by a prior);
    # FrontEnd.global_registration(cluster_points_c, global_seed) repeats it exactly
    global_seed: int | None = None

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

    def __init__(self, cfg: FrontendConfig, model: ObjectModel, hand: HandDescription | None = None) -> None:
        self.cfg = cfg
        self.model = model
        self.hand = hand or HandDescription()  # the robot self filter's hand (finger travel)
        self.target = reg.prepare_model_target(model, cfg.icp)
        self._mean_view_m2 = model.mean_silhouette_area_m2()  # the first detection's point minimum
        # the model's near-symmetries N (frame o, messages.near_symmetry; cached per model)
        self.near_symmetries: tuple[np.ndarray, ...] = ()
        if cfg.hypotheses.enabled:
            self.near_symmetries = tuple(n.N for n in near_symmetries(model, cfg.hypotheses.near_symmetry))
        self._global_model = None  # FPFH features of the model, on first global registration
        self._n_global = 0
        # R_bo of the most stable resting poses (initial guesses of an object lying on the table)
        rests = model.resting_poses()[: cfg.init.rest_max_poses] if cfg.init.rest_yaw_steps else ()
        self._rest_R = tuple(r.R_bo for r in rests)
        self._obs_seed: int | None = None  # RANSAC seed behind this frame's observation (if any)
        self._failures = 0  # frames in a row without an observation
        self._table_plane: seg.TablePlane | None = None  # last whole-frame fit (frame b)
        self._ray_cache: tuple | None = None  # (K, shape, stride), x/z and y/z of the pixel rays
        # Set by MultiFrontEnd: one frame's whole-frame segmentation, shared between models.
        self.shared_segmentation: dict | None = None

    def global_registration(self, cluster_c: np.ndarray, seed_offset: int):
        """FPFH + RANSAC + ICP of the model onto ``cluster_c`` (camera frame) with the RANSAC
        seed offset ``seed_offset`` (:func:`estimator.frontend.global_registration.global_register`;
        the model's features are built on first use). Raises ValueError with too few points."""
        from estimator.frontend import global_registration as glob  # FPFH features: built on first use

        cfg = self.cfg.global_registration
        if self._global_model is None:
            self._global_model = glob.prepare_global_model(self.target, cfg)
        return glob.global_register(cluster_c, self.target, cfg, seed_offset, model=self._global_model)

    def _global_seed(self, cluster_c) -> np.ndarray | None:
        """T_co from global registration (a new RANSAC seed each call), or None (too few points)."""
        self._n_global += 1
        try:
            return self.global_registration(cluster_c, self._n_global).T_co
        except ValueError:
            return None

    def _seed(self, cluster_c, T_bc, T_bo_ref) -> np.ndarray | None:
        """The one initial T_co tried first: the prior near this cluster, or (no prior at all)
        the global registration; None if neither applies."""
        cfg = self.cfg
        if T_bo_ref is not None and cfg.init.use_prior:
            return self._prior_near(cluster_c, T_bc, T_bo_ref)
        if cfg.init.global_when_no_prior:
            return self._global_seed(cluster_c)
        return None

    def _register_cluster(self, cluster_c, depth_m, K, T_bc, plane, lap, T_bo_ref=None, fast_only=False):
        """(registration, fit, view support) of one cluster, or the reason it fails a gate.

        Fast path: ICP runs from the seed alone first (the prior near this cluster, or with no
        prior the global registration); if that passes every gate with fitness >=
        ``cluster.accept_fitness`` it is the answer. Otherwise every initial pose (the seed,
        then the PCA candidates) is tried and the best after ICP kept.
        """
        cfg = self.cfg
        gate = self._gate(T_bo_ref, cluster_c, K)
        if len(cluster_c) < gate.min_points:
            n = len(cluster_c)
            return f"{REASON_TOO_FEW_POINTS}: object cluster has {n} < {gate.min_points} points"
        depth_np, K_np = np.asarray(depth_m), np.asarray(K, dtype=float)
        supports: dict[int, tuple[int, int]] = {}  # view support of each refined result

        def support_of(r: reg.Registration) -> tuple[int, int]:
            if id(r) not in supports:
                supports[id(r)] = self._support(r, depth_np, K_np)
            return supports[id(r)]

        def above_table(T_co: np.ndarray) -> bool:
            if plane is None:
                return True
            below = reg.table_penetration_m(T_bc @ T_co, self.target, plane.coefficients)
            return below <= gate.max_table_penetration_m

        def rank(r: reg.Registration) -> tuple:  # free-space consistent first, then the fit
            good, bad = support_of(r)
            consistent = good / max(good + bad, 1) >= cfg.gate.min_view_support
            return (consistent and above_table(r.T_co), r.fitness, -r.inlier_rmse_m)

        def judged(result: reg.Registration):
            return self._judge(result, depth_np, K_np, T_bc, plane, gate, support_of(result))

        seed = self._seed(cluster_c, T_bc, T_bo_ref)
        lap("init", 1)
        if seed is not None and cfg.init.fast_path:
            result = reg.refine_icp(cluster_c, self.target, seed, cfg.icp)
            lap("icp", result.n_correspondences)
            reason, fit, support, result = judged(result)
            lap("covariance")
            if not reason and result.fitness >= cfg.cluster.accept_fitness:
                return result, fit, support
            if fast_only:
                return reason or f"{reg.REASON_LOW_FITNESS}: fitness {result.fitness:.3f} from the seed alone"
        elif fast_only:
            return "no seed near these points"

        def register(cands: list[np.ndarray], stage: str):
            lap(f"init{stage}", len(cands))
            r = reg.register_candidates(
                cluster_c, self.target, cands, cfg.init, cfg.icp, rank=rank, feasible=above_table
            )
            lap(f"icp{stage}", r.n_correspondences)
            out = judged(r)
            lap("covariance")
            return out

        cands = reg.initial_candidates(cluster_c, self.target, cfg.init)
        if seed is not None:
            cands.insert(0, seed)
        reason, fit, support, result = register(cands, "")
        if reason and plane is not None and self._rest_R and not self._tracking(T_bo_ref):
            # a first detection whose seed and PCA guesses failed a gate: the object lying on the
            # table in one of its resting poses (a cluster's PCA says little about an irregular
            # shape). Not while tracking: a prior's frame fails for occlusion or motion, which the
            # guesses do not mend (they cost up to 110 ms a frame on average in the approach)
            rest = reg.resting_candidates(
                cluster_c,
                T_bc,
                plane.coefficients,
                self.target,
                self._rest_R,
                cfg.init.rest_yaw_steps,
                cfg.init.view_push_fractions,
            )
            reason2, fit2, support2, r2 = register(rest, "_resting")
            if not reason2:  # the guess's premise: it still lies on the table
                gap = reg.lowest_height_m(T_bc @ r2.T_co, self.target, plane.coefficients)
                if gap <= cfg.init.rest_max_gap_m:
                    return r2, fit2, support2
                reason2 = (
                    f"{reg.REASON_NOT_RESTING}: registered from a resting-pose guess, its lowest point "
                    f"is {1e3 * gap:.1f} mm above the table (max {1e3 * cfg.init.rest_max_gap_m:.0f} mm)"
                )
        return reason or (result, fit, support)

    def _gate(self, T_bo_ref, points_c: np.ndarray | None = None, K: np.ndarray | None = None) -> GateConfig:
        """The gates of this registration: tracking's point minimums when a prior seeds it; for
        a first detection of ``points_c`` (camera frame) seen with intrinsics ``K``, the minimums
        of the model's size at their depth (:meth:`GateConfig.for_view`)."""
        if self._tracking(T_bo_ref):
            return self.cfg.gate.for_tracking()
        if points_c is None or K is None or len(points_c) == 0:
            return self.cfg.gate
        return self.cfg.gate.for_view(self._expected_pixels(float(np.median(points_c[:, 2])), K))

    def _tracking(self, T_bo_ref) -> bool:
        """A prior estimate seeds this registration."""
        return T_bo_ref is not None and self.cfg.init.use_prior

    def _expected_pixels(self, z_m: float, K: np.ndarray) -> float:
        """Pixels (at this pixel stride) the model covers on average at depth ``z_m``."""
        if not z_m > 0:
            return float("nan")
        f2 = float(K[0, 0]) * float(K[1, 1])
        return self._mean_view_m2 * f2 / (z_m * z_m) / self.cfg.pixel_stride**2

    def _support(self, r: reg.Registration, depth_np: np.ndarray, K_np: np.ndarray) -> tuple[int, int]:
        g = self.cfg.gate
        return reg.view_support(
            r.T_co, self.target, depth_np, K_np, g.view_support_tol_m, g.view_support_min_cos
        )

    def _judge(self, result, depth_np, K_np, T_bc, plane, gate: GateConfig, support=None):
        """(gate reason or "", fit, view support, result) of one refined registration."""
        edges = self._edge_mask(depth_np, K_np, result.source_points_c)
        fit = reg.censi_covariance(result, self.target, self.cfg.covariance, *edges)
        support = support if support is not None else self._support(result, depth_np, K_np)
        below = None
        if plane is not None:
            below = reg.table_penetration_m(T_bc @ result.T_co, self.target, plane.coefficients)
            pts = result.source_points_c
            if len(pts):  # the RMSE bound of this frame's depth noise at the object's depth
                gate = gate.for_noise(plane.ray_noise_std_m(float(np.median(pts[:, 2]))))
        return reg.gate_registration(result, fit, gate, support, below), fit, support, result

    def _prior_near(self, cluster_c, T_bc, T_bo_ref) -> np.ndarray | None:
        """T_co seed from the prior, if there is one and it lies near this cluster (another
        cluster is another object)."""
        if T_bo_ref is None or not self.cfg.init.use_prior:
            return None
        T_co_prior = inv(T_bc) @ T_bo_ref
        near = np.linalg.norm(cluster_c.mean(axis=0) - T_co_prior[:3, 3]) < 2.0 * self.target.half_diag_m
        return T_co_prior if near else None

    def _window_points(self, depth_m, roi, xz, yz, T_bc, plane: seg.TablePlane | None) -> np.ndarray:
        """Camera-frame points of the tracking window ``roi`` (:meth:`_roi_window`) that lie in the
        prior's sphere and, with a table ``plane`` (frame b), above it as
        :func:`estimator.frontend.segmentation.table_keep_mask` keeps them. Computed on the window's pixel
        grid in frame c (the sphere and the plane moved there), so only the kept pixels become
        points."""
        cfg = self.cfg
        st = cfg.pixel_stride
        v0, v1, u0, u1, _, radius, c_c = roi
        rows, cols = slice(v0 // st, -(-v1 // st)), slice(u0 // st, -(-u1 // st))
        z = depth_m[v0:v1:st, u0:u1:st].astype(np.float64)
        x, y = xz[rows, cols] * z, yz[rows, cols] * z
        with np.errstate(invalid="ignore"):  # NaN depth compares False
            keep = (z >= cfg.min_depth_m) & (z <= cfg.max_depth_m)
            keep &= (x - c_c[0]) ** 2 + (y - c_c[1]) ** 2 + (z - c_c[2]) ** 2 <= radius * radius
            if plane is not None:  # n_b . (R_bc p + t_bc) + d = (R_bc^T n_b) . p + (n_b . t_bc + d)
                n_c = T_bc[:3, :3].T @ plane.normal_b
                off = float(plane.normal_b @ T_bc[:3, 3]) + plane.offset_m - cfg.plane.keep_above_m
                keep &= n_c[0] * x + n_c[1] * y + n_c[2] * z + off > 0.0
        return np.column_stack([x[keep], y[keep], z[keep]])

    def _rays(self, K: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """The pixel rays of this camera (:func:`estimator.frontend.segmentation.ray_grid`), kept while K
        and the image size stay the same."""
        key = (K.tobytes(), tuple(shape), self.cfg.pixel_stride)
        if self._ray_cache is None or self._ray_cache[0] != key:
            self._ray_cache = (key, *seg.ray_grid(K, shape, self.cfg.pixel_stride))
        return self._ray_cache[1], self._ray_cache[2]

    def _edge_mask(
        self, depth_np: np.ndarray, K_np: np.ndarray, p_c: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(depth-edge mask, its K) over the pixels of the camera-frame points ``p_c`` only: their
        bounding box, padded by ``edge_radius_px + 1`` so that every jump within reach of a point's
        pixel is inside (K shifted to the box)."""
        c = self.cfg.covariance
        h, w = depth_np.shape
        u, v = seg.pixel_coords(p_c, K_np)
        pad = c.edge_radius_px + 1
        u0, u1 = max(0, int(np.floor(u.min())) - pad), min(w, int(np.ceil(u.max())) + pad + 1)
        v0, v1 = max(0, int(np.floor(v.min())) - pad), min(h, int(np.ceil(v.max())) + pad + 1)
        if u1 <= u0 or v1 <= v0:  # no point projects into the image
            u0, u1, v0, v1 = 0, w, 0, h
        K_w = K_np.copy()
        K_w[0, 2] -= u0
        K_w[1, 2] -= v0
        return seg.depth_edge_mask(depth_np[v0:v1, u0:u1], c.edge_jump_rel, c.edge_radius_px), K_w

    def _roi_window(self, shape, K, T_bc, T_bo_ref) -> tuple | None:
        """Pixel window (v0, v1, u0, u1) around the prior's bounding sphere, its centre in b,
        radius (m) and centre in c; None if the sphere is not wholly in front of the camera."""
        ic = self.cfg.init
        radius = ic.roi_radius_factor * self.target.half_diag_m + ic.roi_margin_m
        centre_b = T_bo_ref[:3, :3] @ self.target.shape.centroid + T_bo_ref[:3, 3]
        c_c = inv(T_bc)[:3, :3] @ centre_b + inv(T_bc)[:3, 3]
        corners = c_c + radius * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        if corners[:, 2].min() <= self.cfg.min_depth_m:
            return None
        u, v = seg.pixel_coords(corners, K)
        h, w = shape
        st = self.cfg.pixel_stride
        u0, v0 = int(max(0, np.floor(u.min()))) // st * st, int(max(0, np.floor(v.min()))) // st * st
        u1, v1 = int(min(w, np.ceil(u.max()) + 1)), int(min(h, np.ceil(v.max()) + 1))
        if u1 <= u0 or v1 <= v0:
            return None
        return v0, v1, u0, u1, centre_b, radius, c_c

    def process(
        self,
        depth_m: np.ndarray,
        K: np.ndarray,
        T_bc: np.ndarray,
        arm_q: np.ndarray | None = None,
        gripper_width_m: float | None = None,
        T_bo_ref: np.ndarray | None = None,
        exclude_b: tuple[np.ndarray, ...] = (),
        exclude_boxes: tuple = (),
    ) -> FrameResult:
        """Estimate the object pose from one depth frame.

        ``depth_m`` HxW float32 z-depth (m, NaN = no return), ``K`` 3x3 intrinsics,
        ``T_bc`` base <- camera optical frame. ``arm_q`` (7 rad) and ``gripper_width_m``
        enable the robot self filter (width None = gap between fingers also removed).
        ``T_bo_ref`` (a prior estimate) seeds ICP, resolves the symmetry and breaks cluster
        ties; while tracking (``init.roi_enabled``) only the pixels around it are processed
        first, and the whole frame only if that gives no observation. ``exclude_b``: object
        centres (frame b) of other models' observations; clusters there are not considered.
        ``exclude_boxes``: boxes ((T_b, half extents), frame b) where other objects are: their
        points are left out of the window around the prior (a neighbour set down next to the
        object must not enter its tracking ICP).
        Raises ValueError on malformed inputs; a frame without a usable observation is
        a FrameResult with ``observation=None`` and the reason.
        """
        cfg = self.cfg
        T_bc = check_transform("T_bc", T_bc)
        if T_bo_ref is not None:
            T_bo_ref = check_transform("T_bo_ref", T_bo_ref)
        depth_np, K_np = np.asarray(depth_m), np.asarray(K, dtype=float)
        if depth_np.ndim != 2 or depth_np.size == 0:
            raise ValueError(f"depth_m must be a non-empty HxW array, got shape {depth_np.shape}")
        times: dict[str, float] = {}
        counts: dict[str, int] = {}
        clock = [time.perf_counter()]

        def lap(stage: str, n: int | None = None) -> None:
            now = time.perf_counter()
            times[stage] = times.get(stage, 0.0) + now - clock[0]  # summed over cluster candidates
            clock[0] = now
            if n is not None:
                counts[stage] = int(n)

        # Tracking: seed from the prior; after reinit_after_failures frames in a row without an
        # observation the prior is not trusted for initialisation (global registration again).
        T_init_ref = T_bo_ref if self._failures < cfg.init.reinit_after_failures else None
        result, self._obs_seed = None, None
        if T_init_ref is not None and cfg.init.use_prior and cfg.init.roi_enabled and self._table_plane:
            roi = self._roi_window(depth_np.shape, K_np, T_bc, T_init_ref)
            if roi is not None:
                result = self._process_view(
                    depth_np, K_np, T_bc, arm_q, gripper_width_m, T_bo_ref, T_init_ref, lap, roi, exclude_b,
                    exclude_boxes,
                )  # fmt: skip
        if result is None or not result[0]:
            result = self._process_view(
                depth_np, K_np, T_bc, arm_q, gripper_width_m, T_bo_ref, T_init_ref, lap, None, exclude_b
            )
        obs, reason, plane, used_roi, cluster_c = result
        coeffs = None if plane is None else plane.coefficients
        self._failures = 0 if obs is not None else self._failures + 1
        seed = self._obs_seed if obs is not None else None
        return FrameResult(obs, reason, times, counts, coeffs, used_roi, cluster_c, seed)

    def whole_frame(self, depth_m, K, T_bc, arm_q=None, width=None, lap=None) -> WholeFrame:
        """Steps 1-5 on the whole frame (back-projection, workspace crop, table plane, robot self
        filter, clustering): the segmented points with their cluster labels, or the reason there
        are none. Computed once per frame for all the models sharing ``shared_segmentation``
        (:class:`~estimator.frontend.multi.MultiFrontEnd`; the scene's unknown obstacles come
        from it too). ``lap``: the stage timer of :meth:`process` (None: not timed)."""
        lap = lap or (lambda stage, n=None: None)
        shared = self.shared_segmentation
        key = (
            "frame",
            id(depth_m),
            np.asarray(T_bc).tobytes(),
            None if arm_q is None else np.asarray(arm_q).tobytes(),
            width,
        )
        if shared is not None and key in shared:  # another model segmented it
            wf = shared[key]
            lap("shared_segmentation", 0 if wf.pts_b is None else len(wf.pts_b))
            if wf.plane is not None:
                self._table_plane = wf.plane
            return wf
        r = self._segment(depth_m, K, T_bc, arm_q, width, lap, None)
        if isinstance(r[0], str):
            wf = WholeFrame(None, None, r[1], None, r[0])
        else:
            pts_c, pts_b, plane = r
            wf = WholeFrame(pts_c, pts_b, plane, seg.cluster_points(pts_b, self.cfg.cluster), "")
        if shared is not None:
            shared[key] = wf
        return wf

    def _segment(self, depth_m, K, T_bc, arm_q, width, lap, roi):
        """Steps 1-4 of the whole frame (``roi`` None) or of the pixel window ``roi`` from
        :meth:`_roi_window`: (points c, points b, plane), or (reason, plane) when none are left."""
        cfg = self.cfg
        # 1. back-projection to the camera and base frames
        st = cfg.pixel_stride
        xz, yz = self._rays(K, depth_m.shape)
        plane = self._table_plane if roi is not None else None
        if roi is None:
            pts_c = seg.backproject_rays(depth_m[::st, ::st], xz, yz, cfg.min_depth_m, cfg.max_depth_m)
        else:  # the window's pixels in the prior's sphere and (if known) above the table
            pts_c = self._window_points(depth_m, roi, xz, yz, T_bc, plane)
        pts_b = seg.transform_points(T_bc, pts_c)
        lap("back_projection", len(pts_c))
        if len(pts_c) == 0:
            if roi is not None:
                return f"{REASON_NO_POINTS}: no valid depth above the table near the prior", plane
            return f"{REASON_NO_POINTS}: no valid depth in the image", plane
        # 2. workspace crop
        keep = seg.crop_mask(pts_b, cfg.workspace)
        pts_c, pts_b = pts_c[keep], pts_b[keep]
        lap("crop", len(pts_b))
        if len(pts_b) == 0:
            return f"{REASON_EMPTY_WORKSPACE}: no points left after the workspace crop", plane
        # 3-4. table plane removal, then the robot self filter on what stands above the table (a
        # window reuses the last whole frame's plane, removed with the sphere above; a whole frame
        # fits it first: the robot's points are RANSAC outliers, and the filter then tests the few
        # points above the table instead of the whole workspace)
        if roi is None:
            plane = seg.fit_table_plane(pts_b, cfg.plane)
            if plane is not None:
                plane = seg.with_depth_noise(plane, pts_c, pts_b, T_bc)
                self._table_plane = plane
                keep = seg.table_keep_mask(pts_b, plane, cfg.plane)
                pts_c, pts_b = pts_c[keep], pts_b[keep]
        lap("plane", len(pts_b))
        if arm_q is not None and len(pts_b):
            keep = self_filter_mask(pts_b, arm_q, width, cfg.self_filter, self.hand.finger_travel_m)
            pts_c, pts_b = pts_c[keep], pts_b[keep]
        lap("self_filter", len(pts_b))
        if len(pts_b) == 0 and plane is None:  # nothing but the robot (a bare table: no cluster)
            return f"{REASON_EMPTY_WORKSPACE}: no points left after crop and self filter", plane
        if plane is None and cfg.plane.require_plane:
            return f"{REASON_NO_TABLE}: no near-horizontal table plane found", plane
        return pts_c, pts_b, plane

    def _process_view(
        self, depth_m, K, T_bc, arm_q, width, T_bo_ref, T_init_ref, lap, roi, exclude_b, exclude_boxes=()
    ):
        """(observation or None, reason, plane, used roi, cluster points c) of the whole frame
        (``roi`` None) or of the pixel window ``roi`` from :meth:`_roi_window`."""
        cfg = self.cfg

        def fail(reason: str, plane: seg.TablePlane | None = None):
            return None, reason, plane, roi is not None, None

        if roi is None:
            wf = self.whole_frame(depth_m, K, T_bc, arm_q, width, lap)
            if wf.reason:
                return fail(wf.reason, wf.plane)
            return self._register_view(
                depth_m,
                K,
                T_bc,
                T_bo_ref,
                T_init_ref,
                lap,
                roi,
                exclude_b,
                wf.pts_c,
                wf.pts_b,
                wf.plane,
                wf.labels.copy(),
            )
        r = self._segment(depth_m, K, T_bc, arm_q, width, lap, roi)
        if isinstance(r[0], str):
            return fail(*r)
        pts_c, pts_b, plane = r
        if exclude_boxes:  # the points of the neighbours in the window are theirs
            keep = ~inside_boxes(pts_b, exclude_boxes)
            pts_c, pts_b = pts_c[keep], pts_b[keep]
        if cfg.init.track_direct:
            # tracking: the points near the prior registered from it directly; clustering only
            # when that fails a gate or the fitness (foreign points lower it)
            r_near = self.target.half_diag_m + cfg.init.track_direct_margin_m
            if r_near >= roi[5]:  # the window's sphere is no larger: every point is near
                near = np.ones(len(pts_b), dtype=bool)
            else:
                d = pts_b - roi[4]
                near = np.einsum("ij,ij->i", d, d) <= r_near * r_near
            if np.count_nonzero(near) >= self._gate(T_init_ref).min_points:
                r = self._register_cluster(
                    pts_c[near], depth_m, K, T_bc, plane, lap, T_init_ref, fast_only=True
                )
                if not isinstance(r, str):
                    view = (pts_c[near], depth_m, K, plane, T_init_ref)
                    return self._observation(r, T_bc, T_bo_ref, lap, view), "", plane, True, pts_c[near]
        # 5. clustering and the object's cluster
        labels = seg.cluster_points(pts_b, cfg.cluster)
        return self._register_view(
            depth_m, K, T_bc, T_bo_ref, T_init_ref, lap, roi, exclude_b, pts_c, pts_b, plane, labels
        )

    def _register_view(
        self, depth_m, K, T_bc, T_bo_ref, T_init_ref, lap, roi, exclude_b, pts_c, pts_b, plane, labels
    ):
        """Steps 5-10 of :meth:`_process_view` on segmented points (``labels`` may be modified)."""
        cfg = self.cfg

        def fail(reason: str, plane: seg.TablePlane | None = None):
            return None, reason, plane, roi is not None, None

        self._exclude_explained(pts_b, labels, exclude_b)
        ref_pos = None if T_bo_ref is None else T_bo_ref[:3, 3]

        def select(labels):
            return seg.select_cluster(
                pts_b,
                labels,
                self.target.shape.extents_m,
                cfg.cluster,
                ref_pos,
                cfg.init.extent_trim_fraction,
            )

        def too_few(choice) -> bool:
            idx = choice.indices
            return len(idx) < self._gate(T_init_ref, pts_c[idx], K).min_points

        choice = select(labels)
        if cfg.cluster.coarse_eps_factors and (choice.indices is None or too_few(choice)):
            # pieces too small for the model (none fits, or the one that fits has too few points
            # for the gate: a spindly object seen in parts): the same points at coarser radii, the
            # first scale at which a cluster fits with enough points, else the largest that fits
            # (clusters other models explain still excluded)
            for f in cfg.cluster.coarse_eps_factors:
                coarse = seg.cluster_points(pts_b, replace(cfg.cluster, eps_m=cfg.cluster.eps_m * f))
                self._exclude_explained(pts_b, coarse, exclude_b)
                c_choice = select(coarse)
                if c_choice.indices is None:
                    continue
                if choice.indices is None or len(c_choice.indices) > len(choice.indices):
                    choice = c_choice
                if not too_few(choice):
                    break
        n_cluster = 0 if choice.indices is None else len(choice.indices)
        lap("cluster", n_cluster)
        if choice.indices is None:
            coarser = ""
            if cfg.cluster.coarse_eps_factors:
                radii = ", ".join(
                    f"{cfg.cluster.eps_m * f * 1e3:.0f}" for f in cfg.cluster.coarse_eps_factors
                )
                coarser = f" (none at radii {radii} mm either)"
            return fail(f"{REASON_NO_CLUSTER}: {choice.reason}{coarser}", plane)
        # 6-9. per candidate cluster: initial poses, ICP, covariance and gates; keep the best
        best, best_idx, first_reason = None, None, ""

        def agreement(r) -> float:  # how well the model explains the cluster and the view
            good, bad = r[2]
            return r[0].fitness * (good / (good + bad) if good + bad else 0.0)

        for idx in (choice.ranked or (choice.indices,))[: cfg.cluster.max_candidates]:
            n_global = self._n_global
            r = self._register_cluster(pts_c[idx], depth_m, K, T_bc, plane, lap, T_init_ref)
            if isinstance(r, str):
                first_reason = first_reason or r
                continue
            if best is None or agreement(r) > agreement(best):
                # the seed of this cluster's global registration, if it ran one (_global_seed)
                best, best_idx = r, idx
                self._obs_seed = self._n_global if self._n_global > n_global else None
            # near a prior the nearest good fit is the object; without one every candidate is
            # judged: in clutter5 box_a's model fitted the neighbouring cylinder with fitness 0.92
            # and view support 0.86 (every gate passed), the box itself 0.98 and 0.98
            if T_init_ref is not None and r[0].fitness >= cfg.cluster.accept_fitness:
                break
        if best is None:
            return fail(first_reason, plane)
        view = (pts_c[best_idx], depth_m, K, plane, T_init_ref)
        obs = self._observation(best, T_bc, T_bo_ref, lap, view)
        return obs, "", plane, roi is not None, pts_c[best_idx]

    def _exclude_explained(self, pts_b, labels, exclude_b) -> None:
        """Clusters other models' observations explain (centroid within this model's half
        diagonal of one's centre) become noise in ``labels``."""
        for centre in exclude_b:
            for k in np.unique(labels[labels >= 0]):
                members = labels == k
                if np.linalg.norm(pts_b[members].mean(axis=0) - centre) < self.target.half_diag_m:
                    labels[members] = -1

    def _hypotheses(self, best, T_bc, lap, view) -> tuple[tuple, list[tuple[np.ndarray, float]], float]:
        """((registration, fit, support) of the primary, [(T_co, score) of each alternative], the
        primary's score): the accepted registration and its near-symmetric alternatives, refined and
        scored (:mod:`estimator.frontend.hypotheses`); an alternative that scores better and passes
        the gates becomes the primary. No near-symmetries: ``(best, [], 0.0)`` at no cost."""
        hc = self.cfg.hypotheses
        if not self.near_symmetries or not hc.enabled or hc.max_alternatives == 0:
            return best, [], 0.0
        cluster_c, depth_m, K, plane, T_init_ref = view
        depth_np, K_np = np.asarray(depth_m), np.asarray(K, dtype=float)
        regs = [
            best[0],
            *hyp.refined_alternatives(best[0], self.near_symmetries, self.target, self.cfg.icp, hc),
        ]
        lap("hypotheses_icp", len(regs) - 1)
        scores = hyp.score_poses(
            regs, cluster_c, self.target, depth_np, K_np, T_bc, plane, hc, self.cfg.pixel_stride
        )
        primary = 0
        for k in np.argsort(-scores, kind="stable"):
            if k == 0 or scores[k] <= scores[0]:
                break
            reason, fit, support, r = self._judge(
                regs[k], depth_np, K_np, T_bc, plane, self._gate(T_init_ref)
            )
            if not reason:  # the better-scoring alternative passes every gate: it is the primary
                best, primary = (r, fit, support), int(k)
                break
        lap("hypotheses_score")
        alts = [(r.T_co, float(scores[k])) for k, r in enumerate(regs) if k != primary]
        return best, alts, float(scores[primary])

    def _observation(self, best, T_bc, T_bo_ref, lap, view) -> Observation:
        """Step 10: the accepted (registration, fit, support), its near-symmetric alternatives, at
        its symmetry representative (the alternatives at the representative nearest it)."""
        best, alts, score = self._hypotheses(best, T_bc, lap, view)
        result, fit, support = best
        T_co, cov, S = reg.resolve_symmetry(
            result.T_co, fit.cov, T_bc, self.target.symmetries, T_bo_ref, self.target.symmetry_axis
        )
        alternatives = []
        for T_alt, s in alts:
            T_rep = reg.resolve_symmetry(
                T_alt, cov, T_bc, self.target.symmetries, T_bc @ T_co, self.target.symmetry_axis
            )[0]
            alternatives.append(
                hyp.Alternative(T_rep, s, abs(s - score) < self.cfg.hypotheses.close_margin_nats)
            )
        lap("symmetry")
        weak = _moved_directions(fit.weak_directions, S)
        b = self.cfg.covariance.systematic_fraction
        sys_c = np.zeros((6, 6))
        if b > 0 and len(weak) == 0:  # T_co Exp(xi) = Exp(Ad(T_co) xi) T_co
            A = adjoint(T_co)
            sys_c = b * b * (A @ cov @ A.T)
            sys_c = 0.5 * (sys_c + sys_c.T)
        return Observation(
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
            weak_directions=weak,
            cov_systematic_c=sys_c,
            score=score,
            alternatives=tuple(alternatives),
        )
