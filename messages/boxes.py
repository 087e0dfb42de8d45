"""Oriented boxes: whether two intersect (the executor's obstacle boxes against the target, the
front end's objects against each other). Frame b; a box is its centre and axes (4x4) and its
half edge lengths (3,), m."""

from __future__ import annotations

import numpy as np

__all__ = ["boxes_overlap", "inside_boxes", "mesh_bounds", "model_box"]


def mesh_bounds(V_o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The axis-aligned bounds (lo, hi) of a model's vertices ``V_o`` (N x 3) in its frame o."""
    V = np.asarray(V_o, dtype=float)
    return V.min(axis=0), V.max(axis=0)


def model_box(
    T_bo: np.ndarray, lo_o: np.ndarray, hi_o: np.ndarray, grow_m: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """The box (centre and axes in b, half edge lengths) of an object at ``T_bo`` whose model
    spans ``lo_o``..``hi_o`` in o, grown by ``grow_m`` on every side (shrunk when negative, at
    least to 0)."""
    lo, hi = np.asarray(lo_o, float), np.asarray(hi_o, float)
    T = np.asarray(T_bo, float).copy()
    T[:3, 3] = T[:3, :3] @ (0.5 * (lo + hi)) + T[:3, 3]
    return T, np.maximum(0.5 * (hi - lo) + grow_m, 0.0)


def boxes_overlap(T_ba: np.ndarray, half_a: np.ndarray, T_bb: np.ndarray, half_b: np.ndarray) -> bool:
    """Whether two oriented boxes intersect (separating-axis test over the 15 axes): box a has
    centre and axes ``T_ba`` (4x4, frame b) and half edge lengths ``half_a`` (3,), box b alike.
    Touching counts as overlapping."""
    A, B = np.asarray(T_ba, float)[:3, :3], np.asarray(T_bb, float)[:3, :3]
    ha, hb = np.asarray(half_a, float), np.asarray(half_b, float)
    d = np.asarray(T_bb, float)[:3, 3] - np.asarray(T_ba, float)[:3, 3]
    axes = [A[:, i] for i in range(3)] + [B[:, j] for j in range(3)]
    for i in range(3):
        for j in range(3):
            c = np.cross(A[:, i], B[:, j])
            n = float(np.linalg.norm(c))
            if n > 1e-9:  # parallel edges: covered by the face axes
                axes.append(c / n)
    for u in axes:
        ra = float(np.sum(ha * np.abs(A.T @ u)))
        rb = float(np.sum(hb * np.abs(B.T @ u)))
        if abs(float(d @ u)) > ra + rb:
            return False
    return True


def inside_boxes(pts_b: np.ndarray, boxes) -> np.ndarray:
    """Which of the points ``pts_b`` (N x 3, frame b) lie in any of ``boxes`` ((T, half) each)."""
    pts = np.asarray(pts_b, dtype=float)
    inside = np.zeros(len(pts), dtype=bool)
    for T, half in boxes:
        T = np.asarray(T, dtype=float)
        local = (pts - T[:3, 3]) @ T[:3, :3]
        inside |= np.all(np.abs(local) <= np.asarray(half, dtype=float), axis=1)
    return inside
