"""Next-best view for the wrist camera: where to look to shrink a grasp's critical uncertainty.

Pure numpy + a :class:`PlanningScene` (FK/IK/collisions). Frames: ``b`` base, ``o`` object,
``g`` grasp/TCP, ``c`` camera optical frame (ROS: x right, y down, z forward), ``h`` the hand
link the camera is mounted on. Covariances: GTSAM Pose3 tangent [rot rad, trans m], right
perturbation ``T_bo = T_bo_hat @ exp_se3(xi)`` (body frame of o).

1. **Candidates**: camera centres on a sphere cap around the estimated object centre
   (``distances_m`` x ``elevations_deg`` x ``n_azimuths``), optical axis through the centre,
   roll about it nearest the camera's current orientation (+ ``roll_offsets_rad``). Views whose
   nearest object point is inside the sensor's minimum range are refused.
2. **Predicted information** of one depth frame, as the front end would compute it (Censi
   point-to-plane, ``estimator.frontend.registration``): model surface samples (``sample_surface``, each
   standing for ``area / N``) facing the camera (incidence cosine >= ``min_incidence_cos``),
   inside the image and the depth range, not self-occluded (a per-cell z-buffer, only for
   non-convex meshes); each stands for ``pixels_i = a |n.d| fx fy / (z^2 d_z)`` pixels
   (d the unit ray, d_z its optical-axis component) and contributes
   ``J_i^T J_i / s2`` with ``J_i = [(n_i x x_i)^T, -n_i^T]`` (object frame) and the residual
   variance along the normal of the axial depth noise, ``sigma_z(z)^2 (n.d)^2 / d_z^2``
   (pooled over the frame like the front end's single interior class, or per sample).
3. **Posterior** ``inv(inv(Sigma_o) + H_view)``, moved to the grasp frame with the adjoint
   (``grasp_frame_covariance``); **score** = weighted reduction of the grasp-frame variance
   along the critical axes (default: translation along the closing axis y_g and the approach
   axis z_g, rotation about z_g with a 5 cm lever), in m^2.
4. **Reachability** in score order: a grasp-frame target ``T_bg = T_bc @ inv(T_gc)``, IK
   verified by FK, collision-free with the fingers open (no contact with the object allowed).

The camera is the scenario's wrist camera (:class:`messages.camera_model.CameraConfig`: mount,
intrinsics, depth range and noise model), the one model the simulator renders with
(:class:`ViewCamera`); the depth std is ``depth_sigma_total_m`` of its noise model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import ConvexHull

from grasp_executor.config import ViewPlanningConfig
from grasp_executor.uncertainty import grasp_frame_covariance
from messages.camera_model import (
    CameraConfig,
    DepthNoiseConfig,
    T_from_xyz_rpy,
    depth_sigma_total_m,
    intrinsics,
)
from messages.objects import ObjectModel, sample_surface
from messages.se3 import exp_so3, inv, make_T, point_to_plane_jacobian, spin_towards
from messages.validate import check_transform

if TYPE_CHECKING:  # PlanningScene imports pybullet: only the caller's instance is used
    from grasp_executor.planning_scene import PlanningScene

__all__ = [
    "AXES",
    "View",
    "ViewPlan",
    "ViewPlanner",
    "ViewPlanningConfig",
    "DEFAULT_WRIST_CAMERA",
    "ViewCamera",
    "candidate_camera_poses",
    "information_matrix",
    "mesh_is_convex",
    "point_to_plane_jacobian",
    "visible_samples",
]

AXES = ("rx", "ry", "rz", "tx", "ty", "tz")


def information_matrix(x_o: np.ndarray, n_o: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``sum_i w_i J_i^T J_i`` (6x6, PSD for w >= 0) of points/normals in the object frame."""
    J = point_to_plane_jacobian(np.asarray(x_o, float), np.asarray(n_o, float))
    w = np.asarray(weights, dtype=float)
    if w.shape != (len(J),) or np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError("information_matrix: weights must be finite, >= 0, one per point")
    H = (J * w[:, None]).T @ J
    return 0.5 * (H + H.T)


def mesh_is_convex(V: np.ndarray, F: np.ndarray, rel_tol: float = 1e-3) -> bool:
    """True if the closed mesh (V Nx3, F Mx3) encloses its convex hull's volume (to ``rel_tol``):
    then back-face culling alone is exact visibility and no z-buffer is needed."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    vol = abs(float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum())) / 6.0
    hull = float(ConvexHull(V).volume)
    return abs(hull - vol) <= rel_tol * hull


def _rays(T_co: np.ndarray, x_o: np.ndarray, n_o: np.ndarray) -> tuple[np.ndarray, ...]:
    """(points in c, unit rays, incidence cosines -n.d) of object-frame samples."""
    x_c = x_o @ T_co[:3, :3].T + T_co[:3, 3]
    d = x_c / np.maximum(np.linalg.norm(x_c, axis=1), 1e-12)[:, None]
    return x_c, d, -np.einsum("ij,ij->i", n_o @ T_co[:3, :3].T, d)


#: the wrist camera view planning assumes when none is given: the simulator's default mount
DEFAULT_WRIST_CAMERA = CameraConfig(camera_id="wrist", mount="panda_hand")
#: a depth std below this (m) is taken as this (a noiseless camera would give infinite information)
SIGMA_Z_FLOOR_M = 1e-4


@dataclass(frozen=True, eq=False)
class ViewCamera:
    """A :class:`~messages.camera_model.CameraConfig` as view planning uses it: its mount link, the
    optical frame in that link (4x4), K (px), the image size, the depth range it returns
    (``max(near, min_range)`` .. ``min(far, max_range)``, m) and its depth-noise model."""

    mount_link: str
    T_link_c: np.ndarray
    K: np.ndarray
    width_px: int
    height_px: int
    min_depth_m: float
    max_depth_m: float
    noise: DepthNoiseConfig

    @classmethod
    def of(cls, cam: CameraConfig) -> ViewCamera:
        if cam.mount == "world":
            raise ValueError(f"camera {cam.camera_id!r} is fixed in the world, not a wrist camera")
        n = cam.noise
        return cls(
            mount_link=cam.mount,
            T_link_c=T_from_xyz_rpy(cam.mount_xyz_m, cam.mount_rpy_rad),
            K=intrinsics(cam),
            width_px=cam.width_px,
            height_px=cam.height_px,
            min_depth_m=max(cam.near_m, n.min_range_m),
            max_depth_m=min(cam.far_m, n.max_range_m),
            noise=n,
        )

    def sigma_z_m(self, z: np.ndarray) -> np.ndarray:
        """Std (m) of a depth measurement at z depth ``z`` (m): axial noise and quantisation."""
        return np.maximum(depth_sigma_total_m(z, self.noise, float(self.K[0, 0])), SIGMA_Z_FLOOR_M)


def visible_samples(
    T_co: np.ndarray,
    x_o: np.ndarray,
    n_o: np.ndarray,
    area_per_sample_m2: float,
    cfg: ViewPlanningConfig,
    cam: ViewCamera,
    T_bo: np.ndarray | None = None,
    convex: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """(mask of the samples the camera at ``T_co`` measures, pixels each one stands for).

    Facing (incidence cosine >= ``cfg.min_incidence_cos``), inside the image and the depth
    range, above the table (with ``T_bo``), and for a non-convex mesh not behind another
    sample of the same cell of a coarse z-buffer (cell ~ 2 sample spacings).
    """
    K = cam.K
    x_c, d, cos = _rays(T_co, x_o, n_o)
    z = x_c[:, 2]
    ok = (z >= cam.min_depth_m) & (z <= cam.max_depth_m) & (cos >= max(cfg.min_incidence_cos, 1e-6))
    zs = np.where(ok, z, 1.0)
    u = K[0, 0] * x_c[:, 0] / zs + K[0, 2]
    v = K[1, 1] * x_c[:, 1] / zs + K[1, 2]
    ok &= (u >= -0.5) & (u < cam.width_px - 0.5) & (v >= -0.5) & (v < cam.height_px - 0.5)
    if T_bo is not None:
        ok &= x_o @ T_bo[2, :3] + T_bo[2, 3] > cfg.table_z_m + 1e-3
    if not convex and ok.any():
        cell = max(1.0, 2.0 * K[0, 0] * math.sqrt(area_per_sample_m2) / float(np.median(z[ok])))
        cu, cv = (u[ok] / cell).astype(np.int64), (v[ok] / cell).astype(np.int64)
        key = cv * (int(cam.width_px / cell) + 2) + cu
        zmin = np.full(int(key.max()) + 1, np.inf)
        np.minimum.at(zmin, key, z[ok])
        front = z[ok] <= zmin[key] + cfg.occlusion_depth_tol_m
        idx = np.flatnonzero(ok)
        ok[idx[~front]] = False
    pixels = np.where(
        ok, area_per_sample_m2 * cos * K[0, 0] * K[1, 1] / (zs**2 * np.maximum(d[:, 2], 1e-6)), 0.0
    )
    return ok, pixels


def candidate_camera_poses(
    center_b: np.ndarray, R_ref_bc: np.ndarray, cfg: ViewPlanningConfig
) -> list[tuple[np.ndarray, dict]]:
    """Camera poses T_bc on the sphere cap around ``center_b`` (m), looking at it, each with
    its parameters (distance m, elevation/azimuth/roll rad); roll nearest ``R_ref_bc``."""
    out = []
    c0 = np.asarray(center_b, dtype=float)
    for dist in cfg.distances_m:
        for el in np.radians(cfg.elevations_deg):
            for k in range(cfg.n_azimuths):
                az = 2.0 * math.pi * k / cfg.n_azimuths
                u = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
                z = -u
                x = np.cross(z, [0.0, 0.0, 1.0])
                x /= np.linalg.norm(x)  # elevation < 90 deg: never parallel to up
                R0 = np.column_stack([x, np.cross(z, x), z])
                phi = spin_towards(R0, np.array([0.0, 0.0, 1.0]), R_ref_bc)
                for roll in cfg.roll_offsets_rad:
                    R = R0 @ exp_so3([0.0, 0.0, phi + roll])
                    params = {"distance_m": dist, "elevation_rad": float(el), "azimuth_rad": az}
                    params["roll_rad"] = float(phi + roll)
                    out.append((make_T(R, c0 + dist * u), params))
    return out


@dataclass(frozen=True)
class View:
    """One candidate view. ``H`` the predicted information (6x6, body frame of o);
    ``cov_post`` (frame o) and ``std_*_g`` (6, order AXES, frame g) prior/posterior; ``score``
    the weighted variance reduction (m^2); ``q`` (7,) the IK solution (None if not reachable)."""

    T_bc: np.ndarray
    T_bg: np.ndarray
    params: dict
    n_visible: int
    n_pixels: float
    H: np.ndarray
    cov_post: np.ndarray
    std_prior_g: np.ndarray
    std_post_g: np.ndarray
    score: float
    separation_nats: float = float("nan")  # with hypotheses: the least expected LLR between them
    q: np.ndarray | None = None
    travel_rad: float = float("nan")  # max |q - q_current| over the joints
    reason: str = ""  # why it was rejected ("" when reachable)


@dataclass(frozen=True)
class ViewPlan:
    """Reachable views best first, and the rejected ones with their reasons."""

    ranked: list[View]
    rejected: list[View]

    @property
    def best(self) -> View | None:
        return self.ranked[0] if self.ranked else None


class ViewPlanner:
    """Ranks wrist-camera views by the predicted reduction of a grasp's critical uncertainty.

    ``camera``: the wrist camera (the scenario's; default :data:`DEFAULT_WRIST_CAMERA`)."""

    def __init__(
        self,
        scene: PlanningScene,
        cfg: ViewPlanningConfig | None = None,
        camera: CameraConfig | None = None,
    ) -> None:
        self.scene, self.cfg = scene, cfg or ViewPlanningConfig()
        self.camera = ViewCamera.of(camera or DEFAULT_WRIST_CAMERA)
        q = np.asarray(scene.cfg.home_q_rad, dtype=float)
        link = scene.link_poses(q, scene.cfg.gripper_open_width_m)
        if self.camera.mount_link not in link:
            raise ValueError(f"camera mount link {self.camera.mount_link!r} not in the robot model")
        T_g_link = inv(scene.fk(q)) @ link[self.camera.mount_link]  # rigid: same at any q
        self.T_gc = T_g_link @ self.camera.T_link_c
        self._samples: dict[str, tuple[np.ndarray, np.ndarray, float, bool]] = {}

    def camera_pose(self, q7: np.ndarray) -> np.ndarray:
        """T_bc of the wrist camera at arm joints ``q7`` (rad)."""
        return self.scene.fk(q7) @ self.T_gc

    def samples(self, model: ObjectModel) -> tuple[np.ndarray, np.ndarray, float, bool]:
        """(points Nx3, normals Nx3 in o, area per sample m^2, mesh convex) — seeded, cached."""
        if model.object_id not in self._samples:
            V, F = model.mesh()
            rng = np.random.default_rng(self.cfg.seed)
            x, n = sample_surface(V, F, self.cfg.n_surface_samples, rng)
            a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
            area = 0.5 * float(np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())
            self._samples[model.object_id] = (x, n, area / len(x), mesh_is_convex(V, F))
        return self._samples[model.object_id]

    def view_information(
        self, T_bc: np.ndarray, T_bo: np.ndarray, model: ObjectModel
    ) -> tuple[np.ndarray, int, float]:
        """(H 6x6 body frame of o, visible samples, predicted object pixels) of one frame."""
        cam, cfg = self.camera, self.cfg
        x, n, a, convex = self.samples(model)
        T_co = inv(T_bc) @ T_bo
        ok, pix = visible_samples(T_co, x, n, a, cfg, cam, T_bo=T_bo, convex=convex)
        if not ok.any():
            return np.zeros((6, 6)), 0, 0.0
        x_c, d, cos = _rays(T_co, x[ok], n[ok])
        s2 = cam.sigma_z_m(x_c[:, 2]) ** 2 * cos**2 / d[:, 2] ** 2  # along the normal
        p = pix[ok]
        w = p / (float(p @ s2) / float(p.sum())) if cfg.pooled_residual else p / s2
        H = cfg.info_scale * information_matrix(x[ok], n[ok], w)
        return H, int(ok.sum()), float(p.sum())

    def visible_points_c(self, T_bc: np.ndarray, T_bo: np.ndarray, model: ObjectModel) -> np.ndarray:
        """The model samples (Nx3, camera frame, m) the camera at ``T_bc`` measures of the object
        at ``T_bo`` (self-occlusion by the coarse z-buffer even for a convex mesh: cheap here)."""
        x, n, a, _ = self.samples(model)
        T_co = inv(T_bc) @ T_bo
        ok, _ = visible_samples(T_co, x, n, a, self.cfg, self.camera, T_bo=T_bo, convex=False)
        return x[ok] @ T_co[:3, :3].T + T_co[:3, 3]

    def plan(
        self,
        T_bo_hat: np.ndarray,
        cov_o: np.ndarray,
        model: ObjectModel,
        T_og: np.ndarray,
        q_current: np.ndarray,
        alternatives_bo: tuple[np.ndarray, ...] = (),
    ) -> ViewPlan:
        """Rank the candidate views for the estimate ``T_bo_hat`` (4x4) with covariance
        ``cov_o`` (6x6, body frame of o) and the chosen grasp ``T_og``; IK seeded at ``q_current``.

        With ``alternatives_bo`` (the estimate's near-symmetric hypotheses, frame b) views rank
        first by how well they separate the estimate from its nearest-looking hypothesis
        (:func:`~grasp_executor.view_separation.separation_nats`, capped at
        ``separation_target_nats``: beyond it every view decides), then by the score."""
        from grasp_executor.view_separation import separation_nats

        cfg = self.cfg
        T_bo_hat = check_transform("plan: T_bo_hat", T_bo_hat)
        Sg0 = grasp_frame_covariance(T_og, cov_o)  # validates cov_o and T_og
        info0 = np.linalg.inv(cov_o)
        w = np.asarray(cfg.axis_weights, dtype=float)
        V, _ = model.mesh()
        lo, hi = V.min(axis=0), V.max(axis=0)
        center_b = T_bo_hat[:3, :3] @ (0.5 * (lo + hi)) + T_bo_hat[:3, 3]
        radius = 0.5 * float(np.linalg.norm(hi - lo))
        R_ref = self.camera_pose(q_current)[:3, :3]
        views, rejected = [], []
        for T_bc, prm in candidate_camera_poses(center_b, R_ref, cfg):
            T_bg = T_bc @ inv(self.T_gc)
            H, n_vis, n_pix = self.view_information(T_bc, T_bo_hat, model)
            cov_post = np.linalg.inv(info0 + H)
            cov_post = 0.5 * (cov_post + cov_post.T)
            Sg = grasp_frame_covariance(T_og, cov_post)
            score = float(w @ (np.diag(Sg0) - np.diag(Sg)))
            sep = float("nan")
            if alternatives_bo and n_vis:
                x_hat = self.visible_points_c(T_bc, T_bo_hat, model)
                a = self.samples(model)[2]
                sep = min(
                    separation_nats(x_hat, self.visible_points_c(T_bc, T, model), a, self.camera)
                    for T in alternatives_bo
                )
            sd0, sd = np.sqrt(np.diag(Sg0)), np.sqrt(np.diag(Sg))
            v = View(T_bc, T_bg, prm, n_vis, n_pix, H, cov_post, sd0, sd, score, sep)
            reason = self._geometric_reason(v, radius)
            if reason:
                rejected.append(replace(v, reason=reason))
            else:
                views.append(v)
        if alternatives_bo:
            cap = cfg.separation_target_nats
            views.sort(key=lambda v: (-min(np.nan_to_num(v.separation_nats), cap), -v.score))
        else:
            views.sort(key=lambda v: -v.score)  # stable: ties keep the candidate order
        ranked = []
        for v in views:
            if cfg.max_reachable and len(ranked) >= cfg.max_reachable:
                rejected.append(replace(v, reason=f"not checked: {cfg.max_reachable} better reachable views"))
                continue
            q, reason = self._reach(v.T_bg, q_current)
            if q is None:
                rejected.append(replace(v, reason=reason))
            else:
                ranked.append(replace(v, q=q, travel_rad=float(np.max(np.abs(q - q_current)))))
        # Views scoring within near_best_fraction of the best are equally good: least travel first.
        if ranked and not alternatives_bo:  # in score order, so the near-best views are a prefix
            n_near = sum(v.score >= (1.0 - cfg.near_best_fraction) * ranked[0].score for v in ranked)
            ranked = sorted(ranked[:n_near], key=lambda v: v.travel_rad) + ranked[n_near:]
        return ViewPlan(ranked, rejected)

    def _geometric_reason(self, v: View, radius_m: float) -> str:
        """Why a view is refused before any IK ("" if it is not): range, height, visibility, reach."""
        cfg, cam, sc = self.cfg, self.camera, self.scene
        near = v.params["distance_m"] - radius_m
        if near < cam.min_depth_m:
            return (
                f"too close: the object reaches {near:.3f} m from the camera, "
                f"inside its minimum range {cam.min_depth_m:.2f} m"
            )
        if v.T_bc[2, 3] < cfg.table_z_m + cfg.min_camera_height_m:
            return f"camera {v.T_bc[2, 3]:.3f} m high: below the minimum height above the table"
        if v.n_pixels < cfg.min_visible_pixels:
            return f"sees too little of the object ({v.n_pixels:.0f} px < {cfg.min_visible_pixels:.0f})"
        if not sc.reach_ok(v.T_bg[:3, 3]):
            return (
                f"out of reach: TCP {np.linalg.norm(v.T_bg[:3, 3] - sc.shoulder_b):.2f} m from the shoulder"
            )
        return ""

    def _reach(self, T_bg: np.ndarray, q_seed: np.ndarray) -> tuple[np.ndarray | None, str]:
        sc, w = self.scene, self.scene.cfg.gripper_open_width_m

        def free(q: np.ndarray) -> bool:
            return not sc.in_collision(q, w)

        q = sc.ik(T_bg, q_seed, accept=free)
        if q is not None:
            return q, ""
        q_any = sc.ik(T_bg, q_seed)
        if q_any is None:
            return None, "no IK solution within the joint limits (verified by FK)"
        hits = ", ".join(f"{a}-{b}" for a, b, _ in sc.collisions(q_any, w)[:3])
        return None, f"in collision at every IK solution found: {hits}"
