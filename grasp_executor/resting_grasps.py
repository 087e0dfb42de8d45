"""Grasps against the table: from which resting poses of the object a grasp is usable (pure numpy).

A grasp ``T_og`` is *usable* from a resting pose (:class:`messages.resting.RestingPose`, the
object lying on the table at ``pose.T_bo``; yaw and position on the table change nothing) when
it passes the table-related cheap checks of the executor's selection
(``grasp_executor.selection._cheap_stage`` with ``SelectionConfig`` and ``CollisionConfig``):

1. not from below: ``z_g . z_b <= selection.max_approach_up_cos``;
2. the pre-grasp TCP (backed off ``pregrasp_m`` along -z_g) at least
   ``selection.min_pregrasp_height_m`` above the table top;
3. the open hand (the finger and palm boxes of ``messages.hardware.HandDescription`` at the open
   width), swept from the grasp back to the pre-grasp, at least ``collision.env_margin_m`` above
   the table top: the planning scene's collision margin.

The table top is the planning scene's (``ExecutorConfig.table_box_m``, padding included). The
first failing check is the reason (:data:`REASONS`). A box's lowest point under a linear
function is one of its corners, so the swept boxes are checked in closed form.

For generation, :func:`pose_approach_frames` proposes grasp frames for a closing line in a given
resting pose (from straight above, tilted, from the side) and :func:`table_pullback_m` the back-off
along -z_g that lifts the lowest point of the hand to ``collision.env_margin_m + clearance``
above the table (fingertips just above it, for a low object).

Frames: o object, g grasp (z_g approach, y_g closing, origin TCP), b base (table top z = 0 plus
padding). Units m, rad.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from grasp_executor.config import ExecutorConfig
from messages.resting import RestingPose

__all__ = [
    "REASONS",
    "hand_boxes_g",
    "lift_needed_m",
    "pose_approach_frames",
    "table_pullback_m",
    "table_reasons",
]

#: reason codes of :func:`table_reasons` (index = code)
REASONS = ("usable", "from_below", "pregrasp_low", "hand_hits_table")


def hand_boxes_g(cfg: ExecutorConfig, pregrasp_m: float) -> np.ndarray:
    """(3, 3, 2) [box, axis, lo/hi] in g: the open hand's two fingers and palm, each box swept
    back along -z_g by ``pregrasp_m`` (the approach from the pre-grasp)."""
    h = cfg.hardware.hand
    half_w = cfg.gripper_open_width_m / 2
    fx = (-h.finger_width_m / 2, h.finger_width_m / 2)
    fz = (h.finger_base_z_m - pregrasp_m, h.tcp_to_fingertip_m)
    boxes = [
        (fx, (half_w, half_w + h.finger_thickness_m), fz),
        (fx, (-half_w - h.finger_thickness_m, -half_w), fz),
        ((-h.palm_half_x_m, h.palm_half_x_m), (-h.palm_half_y_m, h.palm_half_y_m),
         (-h.tcp_to_palm_m - h.palm_depth_m - pregrasp_m, -h.tcp_to_palm_m)),
    ]  # fmt: skip
    return np.array(boxes, float)


def _stack(poses: Sequence[RestingPose]) -> tuple[np.ndarray, np.ndarray]:
    """Rows z_b of R_bo (P,3) and the heights (P,) of the resting poses."""
    if not poses:
        return np.zeros((0, 3)), np.zeros(0)
    return np.array([p.R_bo[2] for p in poses]), np.array([p.height_m for p in poses])


def _heights(T_og: np.ndarray, poses: Sequence[RestingPose]) -> tuple[np.ndarray, np.ndarray]:
    """(a, t_z): row z_b of R_bg (N,P,3) and the TCP height (N,P) of each grasp in each pose."""
    T = np.asarray(T_og, float).reshape(-1, 4, 4)
    rz, h = _stack(poses)
    a = np.einsum("pk,nkj->npj", rz, T[:, :3, :3])
    t_z = h[None, :] + np.einsum("pk,nk->np", rz, T[:, :3, 3])
    return a, t_z


def _lowest(a: np.ndarray, t_z: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Lowest z_b of the boxes (K,3,2 in g) for grasps with z-rows ``a`` (...,3), TCP height t_z."""
    lo = np.min(a[..., None, :, None] * boxes, axis=-1).sum(axis=-1)  # (..., K)
    return t_z + lo.min(axis=-1)


def table_reasons(
    T_og: np.ndarray, poses: Sequence[RestingPose], cfg: ExecutorConfig, pregrasp_m: float
) -> np.ndarray:
    """(N, P) int8 reason codes (:data:`REASONS`, 0 = usable) of grasps ``T_og`` (N,4,4, frame
    o) from each resting pose in ``poses`` (module docstring)."""
    a, t_z = _heights(T_og, poses)
    sc = cfg.advanced.selection
    table_z = float(cfg.table_box_m()[1][2])
    below = a[..., 2] > sc.max_approach_up_cos
    low = t_z - pregrasp_m * a[..., 2] < table_z + sc.min_pregrasp_height_m
    hits = _lowest(a, t_z, hand_boxes_g(cfg, pregrasp_m)) < table_z + cfg.advanced.collision.env_margin_m
    code = np.where(hits, 3, 0)
    code = np.where(low, 2, code)
    return np.where(below, 1, code).astype(np.int8)


def table_pullback_m(
    T_og: np.ndarray, pose: RestingPose, cfg: ExecutorConfig, pregrasp_m: float, clearance_m: float
) -> np.ndarray:
    """(N,) back-off (m, >= 0) along -z_g that puts the lowest point of the open hand (swept to
    the pre-grasp) ``collision.env_margin_m + clearance_m`` above the table in ``pose``; 0 where it
    is already that high, inf where the approach is not at least 17 deg downwards."""
    a, t_z = _heights(T_og, [pose])
    return _backoff(a[:, 0], t_z[:, 0], cfg, pregrasp_m, clearance_m)


def lift_needed_m(T_bg: np.ndarray, cfg: ExecutorConfig, pregrasp_m: float, clearance_m: float) -> np.ndarray:
    """:func:`table_pullback_m` of grasps at ``T_bg`` (N,4,4, frame b: e.g. at an estimated pose)."""
    T = np.asarray(T_bg, float).reshape(-1, 4, 4)
    return _backoff(T[:, 2, :3], T[:, 2, 3], cfg, pregrasp_m, clearance_m)


def _backoff(a: np.ndarray, t_z: np.ndarray, cfg: ExecutorConfig, pregrasp_m: float, clearance_m: float):
    table_z = float(cfg.table_box_m()[1][2])
    need = (
        table_z
        + cfg.advanced.collision.env_margin_m
        + clearance_m
        - _lowest(a, t_z, hand_boxes_g(cfg, pregrasp_m))
    )
    down = -a[:, 2]  # a back-off d along -z_g raises everything by d * down
    out = np.where(need <= 0.0, 0.0, np.inf)
    ok = (need > 0.0) & (down >= 0.3)
    out[ok] = need[ok] / down[ok]
    return out


def pose_approach_frames(
    U_o: np.ndarray, C_o: np.ndarray, pose: RestingPose, tilts_rad: Sequence[float], max_line_tilt_rad: float
) -> tuple[np.ndarray, np.ndarray]:
    """Grasp frames (K,4,4, frame o) for closing lines (direction ``U_o`` (L,3), centre ``C_o``)
    in ``pose``: z_g the downward vertical made perpendicular to the line, turned by each of
    ``tilts_rad`` about the line (0: from straight above, pi/2: from the side); lines steeper
    than ``max_line_tilt_rad`` from the table plane get none. Returns (frames, line index)."""
    U, C = np.asarray(U_o, float).reshape(-1, 3), np.asarray(C_o, float).reshape(-1, 3)
    n = np.asarray(pose.normal_o, float)  # points down into the table in this pose
    un = U @ n
    keep = np.flatnonzero(np.abs(un) <= np.sin(max_line_tilt_rad))
    if not len(keep) or not len(tilts_rad):
        return np.zeros((0, 4, 4)), np.zeros(0, int)
    U, C, un = U[keep], C[keep], un[keep]
    top = n[None, :] - un[:, None] * U
    top /= np.linalg.norm(top, axis=1, keepdims=True)
    side = np.cross(U, top)
    phi = np.asarray(tilts_rad, float)
    Z = np.cos(phi)[None, :, None] * top[:, None] + np.sin(phi)[None, :, None] * side[:, None]
    Uk = np.broadcast_to(U[:, None], Z.shape)
    T = np.tile(np.eye(4), (len(keep), len(phi), 1, 1))
    T[..., :3, 0], T[..., :3, 1], T[..., :3, 2] = np.cross(Uk, Z), Uk, Z
    T[..., :3, 3] = C[:, None]
    return T.reshape(-1, 4, 4), np.repeat(keep, len(phi))
