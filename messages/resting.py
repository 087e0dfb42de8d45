"""Stable resting poses of a rigid object on a table (part of the object model; pure numpy + scipy).

A resting pose is a face of the convex hull of the object's vertices put down on the table
(the plane z = 0 of the base frame b). It is *stable* if the centre of mass (the origin of o)
projects inside the support polygon (the hull vertices within ``face_tol_m`` of that face's
plane) at least ``margin_m`` from its edge, and tipping it over needs a tilt of at least
``min_tip_rad`` (the tip angle is ``atan(margin / height)``, height = centre of mass above the
face). Nearly coplanar hull facets (normals within 1 deg) that share a support polygon count once.
Poses are sorted by tip angle, most stable first (ties: the face facing -z_o first).

:meth:`messages.objects.ObjectModel.resting_poses` applies this to the model's collision mesh
(what the simulator's physics rests on); the simulator's ``random_face`` draws among those poses,
the grasp-database generator labels every grasp with the poses it is usable from, and
``posegrasp objects add`` chooses the object frame from them (on the repaired mesh).

Frames: o object (origin = centre of mass), b base (table top z = 0). Units m, rad.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from messages.se3 import exp_so3, make_T

__all__ = [
    "FACE_TOL_M",
    "MARGIN_M",
    "MIN_TIP_RAD",
    "RestingPose",
    "resting_poses",
    "rotation_onto",
    "support_faces",
]

MARGIN_M = 0.002  # the centre of mass at least this far inside the support polygon
MIN_TIP_RAD = 0.12  # ... and at least this tilt (6.9 deg) to tip it over
FACE_TOL_M = 1e-4  # hull vertices this close to a face's plane support it
_SAME_FACE_COS = math.cos(math.radians(1.0))


@dataclass(frozen=True, eq=False)
class RestingPose:
    """The object lying on the hull face with outward normal ``normal_o`` (unit, frame o)."""

    normal_o: np.ndarray
    height_m: float  # of the centre of mass above the table
    margin_m: float  # centre of mass inside the support polygon (negative: outside)
    tip_angle_rad: float  # tilt that tips it over (negative: it tips by itself)
    support_area_m2: float

    @functools.cached_property
    def R_bo(self) -> np.ndarray:
        """Rotation putting ``normal_o`` to -z_b (the smallest such rotation; any yaw rests too).

        For the six axis faces of o this is the rotation the simulator has always used
        (identity for -z_o down, a half turn about x_o for +z_o down)."""
        return rotation_onto(self.normal_o, np.array([0.0, 0.0, -1.0]))

    @property
    def T_bo(self) -> np.ndarray:
        """Pose resting on the table at x = y = 0 (4x4, base frame b)."""
        return make_T(self.R_bo, [0.0, 0.0, self.height_m])

    def height_of(self, p_o: np.ndarray) -> np.ndarray:
        """Height above the table (m) of points ``p_o`` (..., 3) in o, in this pose."""
        return self.height_m - np.asarray(p_o, float) @ self.normal_o


def rotation_onto(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation R with R a = b (unit vectors); for a = -b the half turn about the axis
    of o least aligned with a, made perpendicular to it."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    w = np.cross(a, b)
    s, c = float(np.linalg.norm(w)), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        e = np.eye(3)[int(np.argmin(np.abs(a)))]
        u = e - (e @ a) * a
        return exp_so3(math.pi * u / np.linalg.norm(u))
    return exp_so3(w / s * math.atan2(s, c))


def _snap(n: np.ndarray) -> np.ndarray:
    """A unit normal within 1e-9 of an axis of o becomes that axis exactly."""
    n = n / np.linalg.norm(n)
    k = int(np.argmax(np.abs(n)))
    if abs(abs(n[k]) - 1.0) < 1e-9:
        out = np.zeros(3)
        out[k] = math.copysign(1.0, n[k])
        return out
    return n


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
    """The hull faces of ``V_o`` (N,3, frame o) the centre of mass (the origin) projects onto, as
    poses on the table (stable or not), one per plane, sorted by tip angle (largest first; ties:
    the face facing -z_o first). A hull face the origin projects outside of tips over at once and
    is left out. Raises ValueError for vertices that span no volume."""
    V = np.asarray(V_o, float)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) < 4 or not np.all(np.isfinite(V)):
        raise ValueError(f"support_faces needs at least 4 finite vertices (N,3), got shape {V.shape}")
    try:
        hull = ConvexHull(V)
    except Exception as e:  # scipy's QhullError: flat or degenerate
        raise ValueError(f"support_faces: the vertices span no volume ({type(e).__name__})") from None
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
        out.append(RestingPose(_snap(n), float(off), margin, tip, area))
    out.sort(key=lambda p: (-round(p.tip_angle_rad, 6), round(float(p.normal_o[2]), 6), -p.support_area_m2))
    return out


def resting_poses(
    V_o: np.ndarray,
    margin_m: float = MARGIN_M,
    min_tip_rad: float = MIN_TIP_RAD,
    face_tol_m: float = FACE_TOL_M,
) -> list[RestingPose]:
    """The stable resting poses of vertices ``V_o`` (module docstring), most stable first."""
    kept: list[RestingPose] = []
    for p in support_faces(V_o, face_tol_m):
        if p.margin_m < margin_m or p.tip_angle_rad < min_tip_rad:
            continue
        if not any(float(p.normal_o @ q.normal_o) > _SAME_FACE_COS for q in kept):
            kept.append(p)
    return kept
