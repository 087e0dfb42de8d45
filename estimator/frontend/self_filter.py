"""Robot self filter: drop depth points on the Panda arm, hand and fingers (pure numpy).

Forward kinematics uses the robot description of :mod:`messages.hardware` (Franka's published
modified DH parameters, which reproduce the link frames of pybullet_data's
``franka_panda/panda.urdf``: checked in the unit test). Each link carries an oriented box: the
axis-aligned bounds of that URDF's collision mesh in the link frame, padded by
``SelfFilterConfig.pad_m``. The faces that look into the gap
between the fingers (the fingers' gripping faces and the palm between them) are padded
only by ``finger_inner_pad_m`` and the gap itself is never filtered, so an object held in
the gripper survives.

Frames: b robot base (= world), link0 the Panda base placed in b by the config, hand the
Panda hand (URDF ``panda_hand``: flange rotated -pi/4 about z), tcp ``panda_grasptarget``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from estimator.frontend.config import SelfFilterConfig
from messages.hardware import (
    PANDA_DH,
    PANDA_FINGER_BOUNDS_M,
    PANDA_FINGER_Z_M,
    PANDA_FLANGE_D_M,
    PANDA_HAND_BOUNDS_M,
    PANDA_HAND_YAW_RAD,
    PANDA_LINK_BOUNDS_M,
    PANDA_READY_Q_RAD,
    PANDA_TCP_Z_M,
    HandDescription,
)
from messages.se3 import make_T, rot_x, rot_z

__all__ = [
    "FINGER_MAX_M",
    "PANDA_READY_Q",
    "RobotBox",
    "panda_fk",
    "robot_boxes",
    "self_filter_mask",
]

PANDA_READY_Q = PANDA_READY_Q_RAD
FINGER_MAX_M = HandDescription().finger_travel_m  # default travel of each finger (m)


def _mdh(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    T = make_T(rot_x(alpha))
    T_x = make_T(t=(a, 0.0, 0.0))
    T_z = make_T(rot_z(theta), (0.0, 0.0, d))
    return T @ T_x @ T_z


def _base_pose(cfg: SelfFilterConfig) -> np.ndarray:
    return make_T(rot_z(cfg.base_yaw_rad), cfg.base_xyz_m)


def panda_fk(
    q_arm: np.ndarray, finger_m: float = 0.0, T_b_link0: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Link frames ``T_b_<link>`` (4x4) of the Panda for 7 joint angles (rad).

    Keys: link0..link7, link8 (flange e), hand, leftfinger, rightfinger, tcp.
    ``finger_m`` is each finger's travel (0..0.04 m; gripper width / 2).
    """
    q = np.asarray(q_arm, dtype=float).reshape(-1)
    if q.shape != (7,) or not np.all(np.isfinite(q)):
        raise ValueError(f"panda_fk needs 7 finite joint angles, got {q_arm!r}")
    T = np.eye(4) if T_b_link0 is None else np.asarray(T_b_link0, dtype=float)
    frames = {"link0": T.copy()}
    for i, ((a, d, alpha), theta) in enumerate(zip(PANDA_DH, q, strict=True), start=1):
        T = T @ _mdh(a, d, alpha, theta)
        frames[f"link{i}"] = T
    T = T @ make_T(t=(0.0, 0.0, PANDA_FLANGE_D_M))
    frames["link8"] = T
    hand = T @ make_T(rot_z(PANDA_HAND_YAW_RAD))
    frames["hand"] = hand
    frames["leftfinger"] = hand @ make_T(t=(0.0, finger_m, PANDA_FINGER_Z_M))
    frames["rightfinger"] = hand @ make_T(t=(0.0, -finger_m, PANDA_FINGER_Z_M))
    frames["tcp"] = hand @ make_T(t=(0.0, 0.0, PANDA_TCP_Z_M))
    return frames


@dataclass(frozen=True)
class RobotBox:
    """Oriented box: ``lo <= R^T (p_b - t) <= hi`` with ``T_b_box = [R t]`` (m)."""

    name: str
    T_b_box: np.ndarray
    lo_m: np.ndarray
    hi_m: np.ndarray

    def contains(self, points_b: np.ndarray) -> np.ndarray:
        """Boolean mask of the Nx3 base-frame points inside the box."""
        R, t = self.T_b_box[:3, :3], self.T_b_box[:3, 3]
        p = (points_b - t) @ R
        return np.all((p >= self.lo_m) & (p <= self.hi_m), axis=1)


def robot_boxes(
    q_arm: np.ndarray,
    gripper_width_m: float | None,
    cfg: SelfFilterConfig,
    finger_travel_m: float = FINGER_MAX_M,
) -> list[RobotBox]:
    """Padded robot boxes in the base frame for a joint configuration.

    ``gripper_width_m`` None means unknown: each finger box then covers its whole travel,
    so the gap between the fingers is treated as robot (pass the width when holding).
    ``finger_travel_m``: each finger's travel (the hand's half opening, ``HandDescription``).
    """
    pad = cfg.pad_m
    if gripper_width_m is None:
        finger_m, travel = 0.0, finger_travel_m
    else:
        if not np.isfinite(gripper_width_m) or gripper_width_m < 0:
            raise ValueError(f"gripper_width_m must be finite and >= 0, got {gripper_width_m}")
        finger_m, travel = min(0.5 * float(gripper_width_m), finger_travel_m), 0.0
    frames = panda_fk(q_arm, finger_m, _base_pose(cfg))
    inner = cfg.finger_inner_pad_m
    boxes = [
        RobotBox(name, frames[name], np.asarray(lo) - pad, np.asarray(hi) + pad)
        for name, (lo, hi) in PANDA_LINK_BOUNDS_M.items()
    ]
    lo, hi = np.asarray(PANDA_HAND_BOUNDS_M[0]), np.asarray(PANDA_HAND_BOUNDS_M[1])
    boxes.append(RobotBox("hand", frames["hand"], lo - pad, hi + [pad, pad, inner]))
    lo, hi = np.asarray(PANDA_FINGER_BOUNDS_M[0]), np.asarray(PANDA_FINGER_BOUNDS_M[1])
    left_lo = np.array([lo[0] - pad, lo[1] - inner, lo[2] - pad])
    left_hi = np.array([hi[0] + pad, hi[1] + travel + pad, hi[2] + pad])
    boxes.append(RobotBox("leftfinger", frames["leftfinger"], left_lo, left_hi))
    right_lo = np.array([-left_hi[0], -left_hi[1], left_lo[2]])
    right_hi = np.array([-left_lo[0], -left_lo[1], left_hi[2]])
    boxes.append(RobotBox("rightfinger", frames["rightfinger"], right_lo, right_hi))
    return boxes


_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)


@functools.lru_cache(maxsize=8)
def _boxes_with_bounds(
    q_bytes: bytes, gripper_width_m: float | None, cfg: SelfFilterConfig, finger_travel_m: float
) -> tuple:
    """(boxes, their axis-aligned bounds lo Bx3 and hi Bx3 in frame b), cached per configuration:
    a robot at rest (the fixed camera's usual case) costs the forward kinematics once, not every
    frame. ``q_bytes`` are the float64 bytes of the (rounded) 7 joint angles."""
    q = np.frombuffer(q_bytes, dtype=float)
    boxes = tuple(robot_boxes(q, gripper_width_m, cfg, finger_travel_m))
    lo, hi = np.zeros((len(boxes), 3)), np.zeros((len(boxes), 3))
    for k, box in enumerate(boxes):
        local = box.lo_m + _CORNERS * (box.hi_m - box.lo_m)
        world = local @ box.T_b_box[:3, :3].T + box.T_b_box[:3, 3]
        lo[k], hi[k] = world.min(axis=0), world.max(axis=0)
    return boxes, lo, hi


def self_filter_mask(
    points_b: np.ndarray,
    q_arm: np.ndarray,
    gripper_width_m: float | None,
    cfg: SelfFilterConfig,
    finger_travel_m: float = FINGER_MAX_M,
) -> np.ndarray:
    """Mask (True = keep) of the Nx3 base-frame points that are NOT on the robot.

    Each box is first tested against its axis-aligned bounds in frame b: a box whose bounds miss
    the cloud's bounds is skipped (a tracking window near the object usually misses every link),
    else cheap column comparisons pick the points inside them, and only those go through the
    exact oriented-box test.
    """
    keep = np.ones(len(points_b), dtype=bool)
    if not cfg.enabled or len(points_b) == 0:
        return keep
    # keyed to 1e-5 rad / 1e-5 m (microns at the hand, against a padding of millimetres): a
    # settled arm's joint states jitter in the last digits
    q = np.round(np.asarray(q_arm, dtype=float).reshape(-1), 5) + 0.0
    w = None if gripper_width_m is None else round(float(gripper_width_m), 5)
    boxes, lo, hi = _boxes_with_bounds(q.tobytes(), w, cfg, float(finger_travel_m))
    cloud_lo, cloud_hi = points_b.min(axis=0), points_b.max(axis=0)
    overlapping = np.flatnonzero(np.all(lo <= cloud_hi, axis=1) & np.all(hi >= cloud_lo, axis=1))
    cols = None
    for k in overlapping:
        if cols is None:
            cols = [np.ascontiguousarray(points_b[:, j]) for j in range(3)]
        near = (cols[0] >= lo[k, 0]) & (cols[0] <= hi[k, 0])
        for j in (1, 2):
            near &= (cols[j] >= lo[k, j]) & (cols[j] <= hi[k, j])
        idx = np.flatnonzero(near)
        if len(idx):
            keep[idx[boxes[k].contains(points_b[idx])]] = False
    return keep
