"""Assertions with explicit tolerances shared by the tests."""

from __future__ import annotations

import numpy as np

from messages.se3 import pose_error

__all__ = ["assert_pose_close", "POS_TOL_M", "ROT_TOL_RAD"]

#: default tolerances of a registered pose (m, rad)
POS_TOL_M, ROT_TOL_RAD = 0.003, np.deg2rad(1.5)


def assert_pose_close(T_est, T_true, symmetries, pos_tol_m=POS_TOL_M, rot_tol_rad=ROT_TOL_RAD):
    """``T_est`` within the tolerances of ``T_true`` modulo ``symmetries`` (4x4 transforms)."""
    e_t, e_r = pose_error(T_est, T_true, list(symmetries))
    assert e_t < pos_tol_m and e_r < rot_tol_rad, f"error {e_t * 1e3:.2f} mm {np.rad2deg(e_r):.2f}"
