"""The table as a calibration target: the camera's height, roll and pitch from the table plane.

The camera's extrinsic ``T_bc`` comes with a calibration error (``cov_bc``, right perturbation
``T_true = T_bc Exp(eta)``, GTSAM order [rotation, translation]) that every observation from it
shares. For an object standing on the table that error decides the grasp's depth: the estimate
can be no better in height than the camera's calibration. But the table's top is a known plane of
the robot's cell (``hardware.table``: z = ``table_z_m`` in the base frame b), and the front end
fits that plane in every whole frame through the same ``T_bc``. The measured plane is off by
exactly the part of the error that moves the table: in base-frame (left) terms
``T_true = Exp(delta) T_bc``, ``delta = [w, v]``, a point p measured on the plane lies truly at
``p + w x p + v``, whose height is ``table_z`` for every (p_x, p_y) of the measured plane
``n . p + d = 0`` iff

    w_x = n_y / n_z,   w_y = -n_x / n_z,   v_z = table_z + d / n_z     (first order)

a linear measurement of three of delta's six components. It is fused with the stated calibration
(a Kalman update of the left-perturbation covariance ``Ad(T_bc) cov_bc Ad(T_bc)^T``, plane noise
``tilt_sigma_rad`` / ``offset_sigma_m``), the extrinsic moved by the posterior mean and its
covariance reduced in those directions; the other three (yaw, the shift along the table) keep
what the calibration said. A plane whose implied correction is implausible under the stated
calibration (chi2 with 3 dof beyond ``gate_probability``: another horizontal surface, a bad fit)
corrects nothing. Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from messages.se3 import adjoint, exp_se3, inv

__all__ = ["TableCorrection", "correct_extrinsic"]

_ROWS = (0, 1, 5)  # w_x, w_y, v_z of delta = [w, v]


@dataclass(frozen=True)
class TableCorrection:
    """The corrected extrinsic and its covariance (right perturbation), the base-frame correction
    ``delta`` applied (``T_bc' = Exp(delta) T_bc``), its chi2 against the stated calibration, and
    whether it was applied (False: implausible, ``T_bc`` and ``cov_bc`` unchanged)."""

    T_bc: np.ndarray
    cov_bc: np.ndarray
    delta: np.ndarray
    chi2: float
    applied: bool


def correct_extrinsic(
    T_bc: np.ndarray,
    cov_bc: np.ndarray,
    plane_b: tuple[float, float, float, float],
    table_z_m: float = 0.0,
    tilt_sigma_rad: float = 0.001,
    offset_sigma_m: float = 0.001,
    gate_probability: float = 0.999,
) -> TableCorrection:
    """Fuse the table plane ``plane_b`` (a, b, c, d; measured in frame b through ``T_bc``, normal
    up) with the extrinsic ``T_bc`` and its calibration covariance ``cov_bc`` (module docstring)."""
    T_bc = np.asarray(T_bc, dtype=float)
    C_r = np.asarray(cov_bc, dtype=float)
    n = np.asarray(plane_b[:3], dtype=float)
    d = float(plane_b[3])
    if (
        T_bc.shape != (4, 4)
        or C_r.shape != (6, 6)
        or not (np.all(np.isfinite(T_bc)) and np.all(np.isfinite(C_r)))
    ):
        raise ValueError("correct_extrinsic needs a finite 4x4 T_bc and a finite 6x6 cov_bc")
    scale = float(np.linalg.norm(n))
    if not (np.isfinite(scale) and np.isfinite(d) and scale > 0 and n[2] / scale > 0.5):
        raise ValueError(f"the table plane must be finite with an upward normal, got {plane_b}")
    if not (tilt_sigma_rad > 0 and offset_sigma_m > 0):
        raise ValueError("tilt_sigma_rad and offset_sigma_m must be > 0")
    n, d = n / scale, d / scale
    y = np.array([n[1] / n[2], -n[0] / n[2], table_z_m + d / n[2]])
    A = adjoint(T_bc)
    C = A @ C_r @ A.T  # left (base-frame) perturbation
    H = np.zeros((3, 6))
    H[[0, 1, 2], list(_ROWS)] = 1.0
    R = np.diag([tilt_sigma_rad**2, tilt_sigma_rad**2, offset_sigma_m**2])
    S = H @ C @ H.T + R
    S_inv = np.linalg.inv(0.5 * (S + S.T))
    d2 = float(y @ S_inv @ y)
    if not d2 <= chi2.ppf(gate_probability, 3):
        return TableCorrection(T_bc, C_r, np.zeros(6), d2, False)
    K = C @ H.T @ S_inv
    delta = K @ y
    I_KH = np.eye(6) - K @ H
    C_post = I_KH @ C @ I_KH.T + K @ R @ K.T  # Joseph form: stays symmetric positive definite
    T_new = exp_se3(delta) @ T_bc
    A_inv = adjoint(inv(T_new))
    C_new = A_inv @ C_post @ A_inv.T
    return TableCorrection(T_new, 0.5 * (C_new + C_new.T), delta, d2, True)
