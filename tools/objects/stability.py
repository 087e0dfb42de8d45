"""Resting poses of a rigid object on a table, and which stored grasps each one leaves usable.

A resting pose is a face of the convex hull of the mesh put down on the table (z = 0 of the
base frame b). It is *stable* (as ``robot_sim.scenario.rest_orientations`` judges a bounding-box
face) if the centre of mass (the origin of o) projects inside the support polygon (the hull
vertices within ``face_tol_m`` of that face) at least ``margin_m`` from its edge, and tipping it
over needs a tilt of at least ``min_tip_rad`` (``atan(margin / height)``). Poses are sorted by
that tip angle, most stable first.

A grasp of the database is *usable* from a resting pose (:func:`usable_grasps`) if it does not
approach from below (``z_g . z_b <= SelectionConfig.max_approach_up_cos``), its pre-grasp TCP is
at least ``SelectionConfig.min_pregrasp_height_m`` above the table and no part of the open hand
(the finger and palm boxes of :class:`~grasp_executor.config.HandBodyConfig`, from the grasp back
to the pre-grasp along -z_g) comes within ``CollisionConfig.env_margin_m`` of the table: the
executor's cheap, table-related checks. Yaw and position on the table do not change them.

Frames: o object (origin = centre of mass), b base (table top z = 0). Units m, rad. Pure numpy.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from grasp_executor.config import ExecutorConfig
from messages.se3 import exp_so3, make_T

__all__ = ["RestingPose", "UsableCount", "resting_poses", "support_faces", "usable_grasps"]

MARGIN_M = 0.002  # as robot_sim.scenario: the centre of mass this far inside the support polygon
MIN_TIP_RAD = 0.12  # ... and at least this tilt (6.9 deg) to tip it over
FACE_TOL_M = 1e-4  # hull vertices this close to a face's plane support it


@dataclass(frozen=True)
class RestingPose:
    """The object lying on the hull face with outward normal ``normal_o`` (unit, frame o)."""

    normal_o: np.ndarray
    height_m: float  # of the centre of mass above the table
    margin_m: float  # centre of mass inside the support polygon (negative: outside)
    tip_angle_rad: float  # tilt that tips it over (negative: it tips by itself)
    support_area_m2: float

    @property
    def R_bo(self) -> np.ndarray:
        """Rotation putting ``normal_o`` to -z_b (the smallest such rotation; any yaw rests too)."""
        return _rotation_onto(self.normal_o, np.array([0.0, 0.0, -1.0]))

    @property
    def T_bo(self) -> np.ndarray:
        """Pose resting on the table at x = y = 0 (4x4, base frame b)."""
        return make_T(self.R_bo, [0.0, 0.0, self.height_m])


@dataclass(frozen=True)
class UsableCount:
    """Grasps of a database from one resting pose: usable, and why the others are not."""

    usable: int
    from_below: int
    pregrasp_low: int
    hand_hits_table: int


def _rotation_onto(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation R with R a = b (unit vectors)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    w = np.cross(a, b)
    s, c = float(np.linalg.norm(w)), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        e = np.eye(3)[int(np.argmin(np.abs(a)))]
        u = np.cross(a, e)
        return exp_so3(math.pi * u / np.linalg.norm(u))
    return exp_so3(w / s * math.atan2(s, c))


def _polygon_margin(P: np.ndarray) -> tuple[float, float]:
    """(signed distance of the origin inside the convex hull of 2-D points P, hull area)."""
    if len(P) < 3:
        return -math.inf, 0.0
    try:
        h = ConvexHull(P)
    except Exception:  # collinear support points: a line contact
        return -math.inf, 0.0
    # equations: n . x + d <= 0 inside, n unit outward
    return float(np.min(-h.equations[:, 2])), float(h.volume)


def _projection_inside(T: np.ndarray, n: np.ndarray, tol: float) -> np.ndarray:
    """For triangles T (K,3,3) in planes with unit normals n (K,3): does the origin project
    inside (within ``tol``)? Either winding of the triangles."""
    side = []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        edge_n = np.cross(T[:, j] - T[:, i], n)
        edge_n /= np.maximum(np.linalg.norm(edge_n, axis=1, keepdims=True), 1e-300)
        side.append(np.einsum("kj,kj->k", -T[:, i], edge_n))
    S = np.stack(side, axis=1)
    return np.all(S <= tol, axis=1) | np.all(S >= -tol, axis=1)


def support_faces(V_o: np.ndarray, face_tol_m: float = FACE_TOL_M) -> list[RestingPose]:
    """The hull faces of ``V_o`` the centre of mass (the origin) projects onto, as poses on the
    table (stable or not), one per plane, sorted by tip angle (largest first; ties: the face
    facing -z_o first). A hull face the origin projects outside of tips over at once and is
    left out."""
    V = np.asarray(V_o, float)
    hull = ConvexHull(V)
    Vh = V[hull.vertices]
    eqs = hull.equations  # n . x + d <= 0 inside, n unit outward; the origin inside: d < 0
    T = V[hull.simplices]
    cand = _projection_inside(T, eqs[:, :3], face_tol_m)
    _, first = np.unique(np.round(eqs[cand], 7), axis=0, return_index=True)
    out = []
    for eq in eqs[cand][np.sort(first)]:
        n, off = eq[:3], -eq[3]
        S = Vh[Vh @ n >= off - face_tol_m]
        e1 = np.eye(3)[int(np.argmin(np.abs(n)))]
        e1 = e1 - (e1 @ n) * n
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        margin, area = _polygon_margin(np.stack([S @ e1, S @ e2], axis=1))
        tip = math.atan2(margin, off) if math.isfinite(margin) else -math.pi / 2
        out.append(RestingPose(n / np.linalg.norm(n), float(off), margin, tip, area))
    out.sort(key=lambda p: (-round(p.tip_angle_rad, 6), round(float(p.normal_o[2]), 6), -p.support_area_m2))
    return out


def resting_poses(
    V_o: np.ndarray,
    margin_m: float = MARGIN_M,
    min_tip_rad: float = MIN_TIP_RAD,
    face_tol_m: float = FACE_TOL_M,
) -> list[RestingPose]:
    """The stable resting poses (module docstring), most stable first; nearly coplanar hull
    facets (normals within 1 deg) that share a support polygon count once."""
    kept: list[RestingPose] = []
    for p in support_faces(V_o, face_tol_m):
        if p.margin_m < margin_m or p.tip_angle_rad < min_tip_rad:
            continue
        if not any(float(p.normal_o @ q.normal_o) > math.cos(math.radians(1.0)) for q in kept):
            kept.append(p)
    return kept


def _hand_corners_g(cfg: ExecutorConfig, pregrasp_m: float) -> np.ndarray:
    """Corners (K,3) in g of the open hand's finger and palm boxes at the grasp and pre-grasp."""
    gc = h = cfg.hardware.hand
    half_w = cfg.gripper_open_width_m / 2
    boxes = [
        ((-h.finger_width_m / 2, h.finger_width_m / 2), (half_w, half_w + h.finger_thickness_m),
         (h.finger_base_z_m, gc.tcp_to_fingertip_m)),
        ((-h.finger_width_m / 2, h.finger_width_m / 2), (-half_w - h.finger_thickness_m, -half_w),
         (h.finger_base_z_m, gc.tcp_to_fingertip_m)),
        ((-h.palm_half_x_m, h.palm_half_x_m), (-h.palm_half_y_m, h.palm_half_y_m),
         (-gc.tcp_to_palm_m - h.palm_depth_m, -gc.tcp_to_palm_m)),
    ]  # fmt: skip
    corners = np.array([c for b in boxes for c in itertools.product(*b)])
    return np.vstack([corners, corners - [0.0, 0.0, pregrasp_m]])


def usable_grasps(
    T_og: np.ndarray, pose: RestingPose, cfg: ExecutorConfig | None = None, pregrasp_m: float | None = None
) -> UsableCount:
    """How many of the grasps ``T_og`` (N,4,4, frame o) are usable from ``pose`` (module
    docstring); the first failing check counts each rejected grasp."""
    cfg = cfg or ExecutorConfig()
    pre = float(pregrasp_m if pregrasp_m is not None else cfg.pregrasp_offset_m)
    T_bg = np.einsum("ij,njk->nik", pose.T_bo, np.asarray(T_og, float).reshape(-1, 4, 4))
    table_z = float(cfg.table_box_m()[1][2])
    below = T_bg[:, 2, 2] > cfg.advanced.selection.max_approach_up_cos
    pre_z = T_bg[:, 2, 3] - pre * T_bg[:, 2, 2]
    low = ~below & (pre_z < table_z + cfg.advanced.selection.min_pregrasp_height_m)
    C = _hand_corners_g(cfg, pre)
    z = T_bg[:, 2, 3][:, None] + np.einsum("nk,ck->nc", T_bg[:, 2, :3], C)
    hits = ~below & ~low & (z.min(axis=1) < table_z + cfg.advanced.collision.env_margin_m)
    n = len(T_bg)
    return UsableCount(int(n - below.sum() - low.sum() - hits.sum()), int(below.sum()), int(low.sum()),
                       int(hits.sum()))  # fmt: skip
