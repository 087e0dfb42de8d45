"""Validators for decoded messages. Each ``check_*`` raises MessageError saying what is wrong."""

from __future__ import annotations

import re

import numpy as np

__all__ = [
    "MessageError",
    "check_finite",
    "check_transform",
    "require",
    "check_unit_quaternion",
    "RIGID_TOL",
    "check_spd",
    "check_psd",
    "check_frame_id",
    "FRAME_BASE",
    "camera_frame_id",
    "check_camera_id",
]

FRAME_BASE = "base"
_CAMERA_FRAME = re.compile(r"camera_[a-z][a-z0-9_]*_optical")  # used with fullmatch
CAMERA_ID_RE = re.compile(r"[a-z][a-z0-9_]*")  # used with fullmatch
QUAT_NORM_TOL = 1e-3


class MessageError(ValueError):
    """A message that fails validation; the text is the reason it was rejected."""


def require(cond: bool, msg: str) -> None:
    """Raise ValueError(msg) unless ``cond`` (config and argument checks)."""
    if not cond:
        raise ValueError(msg)


def camera_frame_id(camera_id: str) -> str:
    return f"camera_{camera_id}_optical"


def check_camera_id(name: str, camera_id) -> str:
    """A camera id: lower-case letter, then lower-case letters, digits or '_'."""
    if not isinstance(camera_id, str) or not CAMERA_ID_RE.fullmatch(camera_id):
        raise MessageError(f"{name}: bad camera id {camera_id!r} (lower-case letters, digits, _)")
    return camera_id


def check_finite(name: str, x) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(a)):
        raise MessageError(f"{name}: non-finite value")
    return a


#: max |R^T R - I| (and |last row - [0 0 0 1]|) accepted for a rigid transform
RIGID_TOL = 1e-6


def check_transform(name: str, T, tol: float = RIGID_TOL) -> np.ndarray:
    """A finite 4x4 rigid transform (orthonormal rotation, det +1, last row [0 0 0 1]) as float64."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise MessageError(f"{name} must be 4x4, got shape {T.shape}")
    check_finite(name, T)
    R = T[:3, :3]
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    det = float(np.linalg.det(R))
    if err > tol or det < 0:
        raise MessageError(
            f"{name} is not rigid: max |R^T R - I| = {err:.3g} (tol {tol:g}), det R = {det:.6g}"
        )
    if np.max(np.abs(T[3] - [0.0, 0.0, 0.0, 1.0])) > tol:
        raise MessageError(f"{name} is not rigid: last row {T[3].tolist()} is not [0, 0, 0, 1]")
    return T


def check_unit_quaternion(name: str, q_xyzw) -> np.ndarray:
    q = check_finite(name, q_xyzw)
    amax = float(np.max(np.abs(q), initial=0.0))
    if amax > 2.0:  # reject before the norm so huge components cannot overflow it
        raise MessageError(f"{name}: quaternion norm >= {amax:.3g} is not 1")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > QUAT_NORM_TOL:
        raise MessageError(f"{name}: quaternion norm {n:.6f} is not 1")
    return q / n


def check_spd(name: str, C, rel_tol: float = 1e-9) -> np.ndarray:
    C = check_finite(name, C)
    if C.shape != (6, 6):
        raise MessageError(f"{name}: covariance must be 6x6, got {C.shape}")
    scale = max(float(np.max(np.abs(C))), 1e-300)
    Cn = C / scale  # |entries| <= 1: no overflow for huge finite input
    if np.max(np.abs(Cn - Cn.T)) > 1e-9 + 1e-15 / scale:
        raise MessageError(f"{name}: covariance is not symmetric")
    w = np.linalg.eigvalsh(0.5 * (Cn + Cn.T)) * scale
    if w[0] <= rel_tol * max(w[-1], 0.0) or w[0] <= 0.0:
        raise MessageError(f"{name}: covariance is not positive definite (min eigenvalue {w[0]:.3g})")
    return 0.5 * C + 0.5 * C.T  # == 0.5 * (C + C.T), without overflow


def check_psd(name: str, C, ref_scale: float | None = None) -> np.ndarray:
    """A finite, symmetric, positive semi-definite 6x6 (e.g. a part of a covariance), symmetrised;
    MessageError otherwise. Tolerances are 1e-9 of ``ref_scale`` (default: C's largest entry)."""
    C = check_finite(name, C)
    if C.shape != (6, 6):
        raise MessageError(f"{name}: covariance must be 6x6, got {C.shape}")
    scale = max(float(np.max(np.abs(C))) if ref_scale is None else float(ref_scale), 1e-300)
    if np.max(np.abs(C - C.T)) > 1e-9 * scale:
        raise MessageError(f"{name}: covariance is not symmetric")
    C = 0.5 * (C + C.T)
    w0 = float(np.linalg.eigvalsh(C)[0])
    if w0 < -1e-9 * scale:
        raise MessageError(f"{name}: covariance is not positive semi-definite (min eigenvalue {w0:.3g})")
    return C


def check_frame_id(name: str, frame_id: str, allowed: str = "any") -> str:
    """allowed: "base", "camera" or "any" (base or a camera optical frame)."""
    ok_base = frame_id == FRAME_BASE
    ok_cam = isinstance(frame_id, str) and bool(_CAMERA_FRAME.fullmatch(frame_id))
    ok = {"base": ok_base, "camera": ok_cam, "any": ok_base or ok_cam}[allowed]
    if not ok:
        raise MessageError(f"{name}: unknown frame id {frame_id!r} (expected {allowed} frame)")
    return frame_id
