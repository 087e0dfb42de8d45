"""The object frame o of a new model, and how wide the object is for the hand.

Frame o (:func:`choose_frame`): origin at the centre of mass (uniform density), because the
simulator puts a body's centre of mass at the origin of o; z_o is the upward normal of the most
stable resting pose (the largest tip angle, ties to the face closest to the file's own -z), so
the object spawned upright (the simulator's default) lies on that face; x_o and y_o are the
principal axes of inertia in the plane perpendicular to z_o, x_o the one with the smaller moment
(the long direction), signs towards the file's nearest axis. When the two in-plane moments are
equal within 0.1 % (a round or regular cross-section) x_o is the file axis most perpendicular to
z_o, projected into that plane.

Units m; ``c`` is the file's frame shifted to the centre of mass (axes of the file).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import ConvexHull

from tools.objects.stability import RestingPose

__all__ = ["choose_frame", "narrowest_width"]


def _toward_file_axes(v: np.ndarray) -> np.ndarray:
    return v if v[int(np.argmax(np.abs(v)))] >= 0.0 else -v


def choose_frame(inertia_c: np.ndarray, support: Sequence[RestingPose]) -> np.ndarray:
    """Rotation R_oc (3x3) from frame c to frame o (module docstring); ``support`` are the
    resting poses (normals in c), most stable first, and must not be empty."""
    if not support:
        raise ValueError("choose_frame needs at least one resting pose")
    best = support[0].tip_angle_rad
    ties = [p for p in support if p.tip_angle_rad >= best - 1e-6]
    down = max(ties, key=lambda p: -float(p.normal_o[2]) + 1e-3 * float(-p.normal_o[1] - p.normal_o[0]))
    z = -np.asarray(down.normal_o, float)
    z /= np.linalg.norm(z)
    e = np.eye(3)[int(np.argmin(np.abs(z)))]
    b1 = e - (e @ z) * z
    b1 /= np.linalg.norm(b1)
    b2 = np.cross(z, b1)
    B = np.stack([b1, b2], axis=1)  # 3x2 basis of the plane
    w, U = np.linalg.eigh(B.T @ np.asarray(inertia_c, float) @ B)
    if abs(w[1] - w[0]) <= 1e-3 * max(abs(w[1]), 1e-300):
        k = int(np.argmin(np.abs(z)))  # the file axis most perpendicular to z (x before y)
        x = np.eye(3)[k] - z[k] * z
    else:
        x = B @ U[:, 0]  # smaller moment: the long direction
    x = _toward_file_axes(x / np.linalg.norm(x))
    y = np.cross(z, x)
    return np.stack([x, y, z])  # rows: the axes of o in c


def narrowest_width(V: np.ndarray) -> tuple[float, np.ndarray]:
    """(smallest width in m, its direction) over the face normals of the convex hull of V: the
    narrowest opening the object could be taken across (an upper bound of its minimal width)."""
    h = ConvexHull(np.asarray(V, float))
    P = h.points[h.vertices]
    N = h.equations[:, :3]
    proj = P @ N.T
    widths = proj.max(axis=0) - proj.min(axis=0)
    k = int(np.argmin(widths))
    return float(widths[k]), _toward_file_axes(N[k])
