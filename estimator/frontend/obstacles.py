"""Unknown obstacles: the clusters of a whole frame that no object model explains.

Pure computation (numpy). A point of a cluster is *explained* when it lies in the box of an
object the front end knows where it is (observed in this frame, else estimated): the
axis-aligned bounds of its model in the object frame o, at its pose T_bo, grown by
``margin_m`` on every side. A cluster of which at most ``max_explained_fraction`` of the points
are explained, with at least ``min_points`` unexplained ones, is an obstacle: a box standing on
the table around its unexplained points (yaw about z_b from their principal axes in the table
plane, the footprint's extent along those axes; from the table under its centre, or its lowest
point without a table plane, up to its highest point). What the camera cannot see below an
overhang is taken as filled: the box is what a planner must not enter, not the object's shape.
Units: m; frames: b base (z up), x the box (z_x = z_b).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from messages.boxes import inside_boxes
from messages.se3 import make_T, rot_z

__all__ = ["Obstacle", "unknown_obstacles"]


@dataclass(frozen=True)
class Obstacle:
    """A box no object model explains: centre and axes ``T_bx`` (z_x = z_b), edge lengths
    ``size_m`` along x_x, y_x, z_x, and the number of depth points behind it."""

    T_bx: np.ndarray
    size_m: np.ndarray
    n_points: int


def _table_height(plane, xy: np.ndarray) -> float | None:
    """z_b of the table plane (``normal_b . p + offset_m = 0``) at ``xy``; None without one."""
    if plane is None:
        return None
    n = np.asarray(plane.normal_b, dtype=float)
    if abs(n[2]) < 1e-6:
        return None
    return float(-(n[0] * xy[0] + n[1] * xy[1] + plane.offset_m) / n[2])


def _box(pts_b: np.ndarray, plane) -> Obstacle:
    xy = pts_b[:, :2]
    c = xy.mean(axis=0)
    d = xy - c
    if len(pts_b) >= 3:
        w, v = np.linalg.eigh(d.T @ d)
        major = v[:, int(np.argmax(w))]
        yaw = float(np.arctan2(major[1], major[0]))
    else:
        yaw = 0.0
    R2 = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    u = d @ R2  # footprint in the box axes
    lo, hi = u.min(axis=0), u.max(axis=0)
    centre_xy = c + R2 @ (0.5 * (lo + hi))
    top = float(pts_b[:, 2].max())
    floor = _table_height(plane, centre_xy)
    bottom = float(pts_b[:, 2].min()) if floor is None else min(floor, float(pts_b[:, 2].min()))
    size = np.array([hi[0] - lo[0], hi[1] - lo[1], top - bottom])
    T = make_T(rot_z(yaw), [centre_xy[0], centre_xy[1], 0.5 * (top + bottom)])
    return Obstacle(T, size, len(pts_b))


def unknown_obstacles(
    pts_b: np.ndarray,
    labels: np.ndarray,
    plane,
    known: Sequence[tuple[np.ndarray, np.ndarray]],
    *,
    max_explained_fraction: float,
    min_points: int,
    max_obstacles: int,
) -> list[Obstacle]:
    """The obstacles among the clusters ``labels`` (-1 noise) of the points ``pts_b`` (N x 3,
    frame b) given the boxes ((T, half extents), :func:`messages.boxes.model_box`, already grown
    by the margin) of the ``known`` objects (see the module docstring); the largest
    first, at most ``max_obstacles``. ``plane``: the table plane (``normal_b``, ``offset_m``) or
    None."""
    pts_b = np.asarray(pts_b, dtype=float)
    labels = np.asarray(labels)
    if pts_b.ndim != 2 or pts_b.shape[1] != 3 or len(labels) != len(pts_b):
        raise ValueError(f"need N x 3 points and N labels, got {pts_b.shape} and {labels.shape}")
    out: list[Obstacle] = []
    for k in np.unique(labels[labels >= 0]):
        members = pts_b[labels == k]
        explained = inside_boxes(members, known)
        n_free = int(np.count_nonzero(~explained))
        if n_free < min_points or np.count_nonzero(explained) > max_explained_fraction * len(members):
            continue
        out.append(_box(members[~explained], plane))
    out.sort(key=lambda o: -o.n_points)
    return out[:max_obstacles]
