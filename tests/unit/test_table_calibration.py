"""The table plane corrects the camera's height, roll and pitch (estimator/frontend/table_calibration.py)."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.frontend.table_calibration import correct_extrinsic
from messages.se3 import adjoint, exp_se3, inv, log_se3, make_T
from tests.support.synthetic_scene import camera

SIG_T, SIG_R = 0.002, 0.002
COV_BC = np.diag([SIG_R**2] * 3 + [SIG_T**2] * 3)


def measured_plane(T_true: np.ndarray, T_bc: np.ndarray, rng, noise_m=0.0) -> tuple[float, ...]:
    """The plane z = 0 seen by the camera at T_true, expressed through the published T_bc."""
    xy = rng.uniform([0.2, -0.4], [1.0, 0.4], size=(4000, 2))
    p_b = np.c_[xy, np.zeros(len(xy))]
    q_c = (p_b - T_true[:3, 3]) @ T_true[:3, :3]
    p_m = q_c @ T_bc[:3, :3].T + T_bc[:3, 3]
    p_m[:, 2] += rng.normal(0.0, noise_m, len(p_m)) if noise_m else 0.0
    c = p_m.mean(axis=0)
    nrm = np.linalg.svd(p_m - c, full_matrices=False)[2][2]
    nrm = nrm if nrm[2] > 0 else -nrm
    return (*nrm, float(-nrm @ c))


def left_error(T_true: np.ndarray, T_bc: np.ndarray) -> np.ndarray:
    """delta with T_true = Exp(delta) T_bc."""
    return log_se3(T_true @ inv(T_bc))


@pytest.mark.parametrize("seed", range(6))
def test_height_roll_and_pitch_of_the_calibration_error_are_removed(seed):
    rng = np.random.default_rng(seed)
    T_true, _ = camera()
    T_bc = T_true @ exp_se3(rng.normal(0.0, 1.0, 6) * np.r_[[SIG_R] * 3, [SIG_T] * 3])
    before = left_error(T_true, T_bc)
    res = correct_extrinsic(
        T_bc, COV_BC, measured_plane(T_true, T_bc, rng), tilt_sigma_rad=1e-4, offset_sigma_m=1e-4
    )
    assert res.applied
    after = left_error(T_true, res.T_bc)
    # the three directions the table sees: left with what second order and the plane noise leave
    assert np.all(np.abs(after[[0, 1, 5]]) < 3e-4), (before, after)
    # the other three are only moved by their correlation with those (the prior's, through Ad)
    assert np.linalg.norm(after) < np.linalg.norm(before) + 1e-4
    # the covariance shrinks in the observed directions (left frame) and nowhere grows
    C0 = adjoint(T_bc) @ COV_BC @ adjoint(T_bc).T
    C1 = adjoint(res.T_bc) @ res.cov_bc @ adjoint(res.T_bc).T
    assert np.all(np.diag(C1)[[0, 1, 5]] < 0.05 * np.diag(C0)[[0, 1, 5]])
    assert np.all(np.linalg.eigvalsh(C0 - C1) > -1e-12)
    np.testing.assert_allclose(res.cov_bc, res.cov_bc.T, atol=0)


def test_the_stated_covariance_is_consistent_over_many_cameras():
    """NEES of the corrected error in the observed directions ~ 3 (the plane noise stated)."""
    rng = np.random.default_rng(42)
    T_true, _ = camera()
    nees = []
    for _ in range(200):
        T_bc = T_true @ exp_se3(rng.normal(0.0, 1.0, 6) * np.r_[[SIG_R] * 3, [SIG_T] * 3])
        # plane noise of the order stated: a tilt of ~1 mrad and an offset of ~1 mm
        plane = np.array(measured_plane(T_true, T_bc, rng))
        plane[:2] += rng.normal(0.0, 0.001, 2)
        plane[3] += rng.normal(0.0, 0.001)
        res = correct_extrinsic(T_bc, COV_BC, tuple(plane))
        e = left_error(T_true, res.T_bc)
        C = adjoint(res.T_bc) @ res.cov_bc @ adjoint(res.T_bc).T
        nees.append(float(e @ np.linalg.solve(C, e)))
    assert 4.5 < np.mean(nees) < 7.5  # six dof, chi2_6 mean 6


def test_an_implausible_plane_corrects_nothing_and_bad_input_is_refused():
    T_bc, _ = camera()
    shelf = (0.0, 0.0, 1.0, -0.08)  # a horizontal surface 80 mm above the table
    res = correct_extrinsic(T_bc, COV_BC, shelf)
    assert not res.applied and res.chi2 > 100
    np.testing.assert_array_equal(res.T_bc, T_bc)
    np.testing.assert_array_equal(res.cov_bc, COV_BC)
    with pytest.raises(ValueError, match="upward normal"):
        correct_extrinsic(T_bc, COV_BC, (1.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="upward normal"):
        correct_extrinsic(T_bc, COV_BC, (0.0, 0.0, np.nan, 0.0))
    with pytest.raises(ValueError, match="finite 4x4"):
        correct_extrinsic(make_T(), np.full((6, 6), np.inf), (0.0, 0.0, 1.0, 0.0))
