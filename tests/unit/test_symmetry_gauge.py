"""P(success) of a continuously symmetric object ignores the spin about its axis (a gauge: the
front end cannot see it and the back end keeps what it was told)."""

from __future__ import annotations

import numpy as np
import pytest

from grasp_executor.config import ExecutorConfig
from grasp_executor.planner import ScenePlanner
from grasp_executor.uncertainty import gauge_free_covariance, grasp_frame_covariance
from messages.objects import load_object_model
from messages.se3 import exp_so3, make_T
from messages.types import ObjectEstimate
from tests.support.configs import with_scenario

CYL = load_object_model("cyl_a")
CFG = with_scenario(ExecutorConfig(), target_object_id="cyl_a")
T_BO = make_T(np.eye(3), [0.5, 0.05, CYL.extent_m[2] / 2])
SMALL = np.diag([1e-5] * 3 + [1e-6] * 3)  # 3 mrad, 1 mm


def _spun(sigma_spin_rad: float) -> np.ndarray:
    a = np.asarray(CYL.symmetry_axis, dtype=float)
    C = SMALL.copy()
    C[:3, :3] += sigma_spin_rad**2 * np.outer(a, a)
    return C


def test_the_spin_variance_goes_and_nothing_else_changes() -> None:
    a = np.asarray(CYL.symmetry_axis, dtype=float)
    G = gauge_free_covariance(_spun(0.5), a)
    assert np.all(np.linalg.eigvalsh(G) > 0.0)
    assert float(a @ G[:3, :3] @ a) < 1e-10  # no variance along the spin (1e-6 of the largest)
    np.testing.assert_allclose(G, SMALL - np.diag(np.r_[a, 0, 0, 0] ** 2) * 1e-5, atol=1e-10)
    np.testing.assert_array_equal(gauge_free_covariance(SMALL, None), SMALL)
    with pytest.raises(ValueError):
        gauge_free_covariance(-SMALL, a)


def test_a_grasp_frame_rotation_about_the_axis_no_longer_counts() -> None:
    """A top grasp approaches along -a: its rz_g is the spin, which moves nothing."""
    a = np.asarray(CYL.symmetry_axis, dtype=float)
    T_og = make_T(exp_so3(np.pi * np.array([1.0, 0.0, 0.0])), 0.02 * a)  # z_g = -a
    before = grasp_frame_covariance(T_og, _spun(0.5))
    after = grasp_frame_covariance(T_og, gauge_free_covariance(_spun(0.5), a))
    assert before[2, 2] == pytest.approx(0.25 + 1e-5, rel=1e-6) and after[2, 2] < 1e-10


def test_correlated_spin_keeps_a_well_conditioned_covariance() -> None:
    """The spin correlated with translation (a lever): the null direction is not the spin itself."""
    a = np.asarray(CYL.symmetry_axis, dtype=float)
    rng = np.random.default_rng(3)
    L = rng.normal(size=(6, 6)) * np.r_[[1e-3] * 3, [3e-3] * 3][:, None]
    C = L @ L.T + np.diag([1e-6] * 3 + [1e-6] * 3)
    C[:3, :3] += 2.3 * np.outer(a, a)
    G = gauge_free_covariance(C, a)
    w = np.linalg.eigvalsh(G)
    assert w[0] > 0 and w[-1] / w[0] < 1e8
    assert float(a @ G[:3, :3] @ a) < 1e-10  # the spin is gone also when it is correlated
    P = np.eye(6) - np.outer(np.r_[a, 0, 0, 0], np.r_[a, 0, 0, 0])
    np.testing.assert_allclose(P @ G @ P, P @ C @ P, atol=1e-15)


def test_p_success_integrates_the_gauge_free_covariance() -> None:
    """scipy's Gaussian CDF takes it (a singular one it refuses: the executor crashed on cyl_a)."""
    from grasp_executor.uncertainty import ToleranceRegion, p_success_closed_form

    a = np.asarray(CYL.symmetry_axis, dtype=float)
    T_og = make_T(exp_so3(np.pi * np.array([1.0, 0.0, 0.0])), 0.02 * a)
    S = grasp_frame_covariance(T_og, gauge_free_covariance(_spun(0.5), a))
    region = ToleranceRegion(
        np.array([-0.01, -0.01, -0.01, -0.002, -0.002, -0.002]), -np.array([-0.01] * 3 + [-0.002] * 3)
    )
    assert 0.0 < p_success_closed_form(S, region) <= 1.0


def test_selection_takes_a_cylinder_whose_spin_is_unknown() -> None:
    from grasp_executor.planning_scene import PlanningScene

    est = ObjectEstimate(stamp_s=1.0, object_id="cyl_a", T_bo=T_BO, cov_bo=_spun(0.6), observations_fused=5)
    with PlanningScene(CFG) as sc:
        sel = ScenePlanner(CFG, scene=sc).select(est, np.asarray(CFG.home_q_rad, dtype=float))
    assert dict(sel.chosen.factors)["p_success"] >= CFG.advanced.uncertainty.min_p_success
