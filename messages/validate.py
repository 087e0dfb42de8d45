"""Validators for decoded messages. Each ``check_*`` raises MessageError saying what is wrong."""

from __future__ import annotations

import re

import numpy as np

__all__ = [
    "MessageError",
    "check_finite",
    "check_unit_quaternion",
    "check_spd",
    "check_frame_id",
    "FRAME_BASE",
    "camera_frame_id",
]

FRAME_BASE = "base"
_CAMERA_FRAME = re.compile(r"^camera_[a-z][a-z0-9_]*_optical$")
QUAT_NORM_TOL = 1e-3


class MessageError(ValueError):
    """A message that fails validation; the text is the reason it was rejected."""


def camera_frame_id(camera_id: str) -> str:
    return f"camera_{camera_id}_optical"


def check_finite(name: str, x) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(a)):
        raise MessageError(f"{name}: non-finite value")
    return a


def check_unit_quaternion(name: str, q_xyzw) -> np.ndarray:
    q = check_finite(name, q_xyzw)
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > QUAT_NORM_TOL:
        raise MessageError(f"{name}: quaternion norm {n:.6f} is not 1")
    return q / n


def check_spd(name: str, C, rel_tol: float = 1e-9) -> np.ndarray:
    C = check_finite(name, C)
    if C.shape != (6, 6):
        raise MessageError(f"{name}: covariance must be 6x6, got {C.shape}")
    scale = max(float(np.max(np.abs(C))), 1e-300)
    if np.max(np.abs(C - C.T)) > 1e-9 * scale + 1e-15:
        raise MessageError(f"{name}: covariance is not symmetric")
    w = np.linalg.eigvalsh(0.5 * (C + C.T))
    if w[0] <= rel_tol * max(w[-1], 0.0) or w[0] <= 0.0:
        raise MessageError(f"{name}: covariance is not positive definite (min eigenvalue {w[0]:.3g})")
    return 0.5 * (C + C.T)


def check_frame_id(name: str, frame_id: str, allowed: str = "any") -> str:
    """allowed: "base", "camera" or "any" (base or a camera optical frame)."""
    ok_base = frame_id == FRAME_BASE
    ok_cam = bool(_CAMERA_FRAME.match(frame_id))
    ok = {"base": ok_base, "camera": ok_cam, "any": ok_base or ok_cam}[allowed]
    if not ok:
        raise MessageError(f"{name}: unknown frame id {frame_id!r} (expected {allowed} frame)")
    return frame_id
