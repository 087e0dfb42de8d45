"""P(grasp success) under pose uncertainty: adjoint propagation against Monte-Carlo sampling,
closed form against Monte-Carlo, monotonicity, the tolerance region's geometry, refusals and
bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from grasp_executor import uncertainty as unc
from grasp_executor.config import ExecutorConfig
from grasp_executor.grasp_db import grasp_margins, load_database
from grasp_executor.grasps import box_grasps
from messages.hardware import HandDescription
from messages.objects import load_object_model
from messages.se3 import adjoint, exp_se3, exp_so3, inv, log_se3, make_T


def _random_T(rng, trans_m=0.05):
    return make_T(exp_so3(rng.normal(size=3)), rng.uniform(-trans_m, trans_m, size=3))


def _spd(rng, sigma_rot_rad, sigma_t_m):
    """A random correlated covariance with the given per-axis scales ([rot, trans])."""
    A = rng.normal(size=(6, 6))
    C = A @ A.T / 6.0 + 0.2 * np.eye(6)
    d = np.sqrt(np.diag(C))
    C = C / np.outer(d, d)  # correlation matrix
    s = np.array([sigma_rot_rad] * 3 + [sigma_t_m] * 3)
    return C * np.outer(s, s)


@pytest.fixture(scope="module")
def box_case():
    model = load_object_model("box_a")
    g = next(g for g in box_grasps(model) if g.grasp_id == "cx+_ay+_d25_o+0")
    return g, grasp_margins(model, g)


def test_batched_maps_match_se3():
    rng = np.random.default_rng(0)
    xi = np.vstack([rng.normal(size=(40, 6)) * 0.7, rng.normal(size=(10, 6)) * 1e-7])
    T = unc.exp_se3_batch(xi)
    for k in range(len(xi)):
        assert np.allclose(T[k], exp_se3(xi[k]), atol=1e-12)
        assert np.allclose(unc.log_se3_batch(T[k : k + 1])[0], log_se3(T[k]), atol=1e-10)


def test_adjoint_convention_is_rotation_first():
    rng = np.random.default_rng(1)
    for _ in range(10):
        T, xi = _random_T(rng), rng.normal(size=6) * 0.3
        assert np.allclose(log_se3(T @ exp_se3(xi) @ inv(T)), adjoint(T) @ xi, atol=1e-10)


def test_grasp_frame_covariance_matches_monte_carlo():
    rng = np.random.default_rng(2)
    n = 40000
    for sigma_rot, sigma_t in ((0.003, 0.002), (0.05, 0.01)):
        T_og, cov_o = _random_T(rng), _spd(rng, sigma_rot, sigma_t)
        cov_g = unc.grasp_frame_covariance(T_og, cov_o)
        xi = rng.standard_normal((n, 6)) @ np.linalg.cholesky(cov_o).T
        e = unc.log_se3_batch(inv(T_og)[None] @ unc.exp_se3_batch(xi) @ T_og[None])  # exact error
        S = np.cov(e.T)
        L = np.linalg.cholesky(cov_g)
        W = np.linalg.solve(L, np.linalg.solve(L, S).T)  # whitened sample covariance ~ I
        assert np.max(np.abs(W - np.eye(6))) < 5.0 * math.sqrt(2.0 / n)
        # the physical error (rotation vector, TCP displacement) is -xi_g to first order
        phys = unc.grasp_frame_errors(T_og, xi[:2000])
        assert np.max(np.abs(phys + e[:2000])) < 20 * max(sigma_rot, sigma_t) ** 2 + 1e-9


def test_closed_form_agrees_with_monte_carlo(box_case):
    g, margins = box_case
    region = unc.tolerance_region(g, margins)
    rng = np.random.default_rng(3)
    cases = [(0.004, 0.002), (0.01, 0.004), (0.02, 0.006), (0.006, 0.01)]
    db = load_database("duck")
    duck = [(db.grasps[i], db.margins_of(i)) for i in (0, len(db) // 2)]
    ps = []
    n = 20000
    for sr, st in cases:
        cov_o = _spd(rng, sr, st)
        for grasp, mg in [(g, margins), *duck]:
            reg = region if grasp is g else unc.tolerance_region(grasp, mg)
            assert not reg.empty
            p_cf = unc.p_success_closed_form(unc.grasp_frame_covariance(grasp.T_og, cov_o), reg)
            p_mc = unc.p_success_monte_carlo(grasp.T_og, cov_o, reg, n_samples=n, seed=7)
            assert abs(p_cf - p_mc) <= 4.0 * math.sqrt(max(p_cf * (1 - p_cf), 1e-4) / n) + 0.005
            ps.append(p_cf)
    assert min(ps) < 0.5 < max(ps)  # the cases span the interesting range


def test_p_success_decreases_with_covariance_scale(box_case):
    g, margins = box_case
    region = unc.tolerance_region(g, margins)
    cov_o = _spd(np.random.default_rng(4), 0.01, 0.004)
    scales = [1e-4, 0.1, 0.3, 1.0, 3.0, 10.0, 100.0]
    cf = [unc.p_success(g.T_og, k * cov_o, region) for k in scales]
    mc_cfg = unc.UncertaintyConfig(method="monte_carlo", mc_samples=5000)
    mc = [unc.p_success(g.T_og, k * cov_o, region, mc_cfg) for k in scales]
    for p in (cf, mc):
        assert all(b <= a + 1e-4 for a, b in zip(p, p[1:], strict=False)), p
    assert cf[0] > 0.999 and cf[-1] < 0.05


def test_region_lies_inside_the_first_order_constraints(box_case):
    """Every error in the box satisfies the constraints of the module docstring (first order)."""
    cfg = ExecutorConfig()
    gc, ucfg = cfg.hardware.hand, unc.UncertaintyConfig()
    db = load_database("mug")
    cases = [box_case, *((db.grasps[i], db.margins_of(i)) for i in range(0, len(db), 37))]
    rng = np.random.default_rng(5)
    for g, mg in cases:
        reg = unc.tolerance_region(g, mg, cfg, ucfg)
        if reg.empty:
            continue
        assert np.all(reg.lower < 0) and np.all(reg.upper > 0)
        e = rng.uniform(reg.lower, reg.upper, size=(4000, 6))
        wx, wy, wz, tx, ty, tz = np.abs(e.T)
        s = (cfg.gripper_open_width_m - g.width_m) / 2
        pad_z = max(
            abs(gc.pad_center_z_m - gc.pad_length_m / 2), abs(gc.pad_center_z_m + gc.pad_length_m / 2)
        )
        assert np.all(ty + wz * gc.pad_width_m / 2 + wx * mg.finger_lever_m <= s + 1e-12)
        rx = wy * pad_z + wz * g.width_m / 2
        assert np.all(e[:, 3] - rx >= mg.x_shift_lo_m - 1e-12) and np.all(
            e[:, 3] + rx <= mg.x_shift_hi_m + 1e-12
        )
        rz = wx * cfg.gripper_open_width_m / 2 + wy * max(gc.pad_width_m / 2, gc.palm_half_x_m)
        hi = min(mg.z_shift_hi_m, mg.deep_clearance_m)
        assert np.all(e[:, 5] - rz >= mg.z_shift_lo_m - 1e-12) and np.all(e[:, 5] + rz <= hi + 1e-12)
        assert np.all(np.hypot(wx, wz) <= math.atan(mg.mu) - mg.friction_angle_rad + 1e-12)
        assert np.all(np.maximum(wx, np.maximum(wy, wz)) <= ucfg.max_rotation_rad + 1e-12)


def test_wider_object_has_less_lateral_tolerance(box_case):
    g, margins = box_case
    wide = type(g)("wide", g.T_og, 0.07, g.quality, g.approach_axis_o)
    r50, r70 = unc.tolerance_region(g, margins), unc.tolerance_region(wide, margins)
    assert r70.upper[4] < r50.upper[4] and r70.lower[4] > r50.lower[4]
    cov_o = np.diag([1e-4] * 3 + [4e-6] * 3)
    assert unc.p_success(wide.T_og, cov_o, r70) < unc.p_success(g.T_og, cov_o, r50)


def test_check_refuses_uncertain_estimates_with_a_reason(box_case):
    g, margins = box_case
    region = unc.tolerance_region(g, margins)
    ucfg = unc.UncertaintyConfig(min_p_success=0.9)
    p, reason = unc.check_p_success(g.T_og, np.diag([1e-6] * 3 + [1e-8] * 3), region, ucfg)
    assert p > 0.99 and reason is None
    # a large error along the closing axis y_g of the grasp: the critical axis is ty
    A = adjoint(g.T_og)  # Sigma_o = Ad(T_og) Sigma_g Ad(T_og)^T
    cov_g = np.diag([1e-6] * 3 + [1e-8, (0.01) ** 2, 1e-8])
    cov_o = A @ cov_g @ A.T
    p, reason = unc.check_p_success(g.T_og, cov_o, region, ucfg)
    assert p < 0.9 and reason.startswith(unc.REFUSAL_REASON) and "weakest axis ty" in reason
    assert np.allclose(unc.grasp_frame_covariance(g.T_og, cov_o), cov_g, atol=1e-15)
    assert int(np.argmin(unc.axis_probabilities(cov_g, region))) == 4


def test_no_tolerance_gives_zero_probability(box_case):
    g, margins = box_case
    slippery = unc.GraspMargins(**{**margins.__dict__, "friction_angle_rad": math.atan(margins.mu)})
    region = unc.tolerance_region(g, slippery)
    assert region.empty and "friction" in region.reason
    cov_o = np.eye(6) * 1e-8
    assert unc.p_success(g.T_og, cov_o, region) == 0.0
    assert unc.p_success_monte_carlo(g.T_og, cov_o, region) == 0.0
    p, reason = unc.check_p_success(g.T_og, cov_o, region)
    assert p == 0.0 and "no pose tolerance" in reason
    unmeasured = unc.GraspMargins(**{**margins.__dict__, "x_shift_lo_m": math.nan})
    assert "tx has no room" in unc.tolerance_region(g, unmeasured).reason
    assert np.array_equal(unc.GraspMargins.from_array(margins.as_array()).as_array(), margins.as_array())


@pytest.mark.parametrize(
    "cov, match",
    [
        (np.eye(5), "6x6"),
        (np.eye(6)[None], "6x6"),
        (np.diag([1.0, 1, 1, 1, 1, np.nan]), "non-finite"),
        (np.eye(6) + np.triu(np.ones((6, 6)), 1) * 0.1, "not symmetric"),
        (np.diag([1.0, 1, 1, 1, 1, -1e-6]), "not positive definite"),
        (np.zeros((6, 6)), "not positive definite"),
    ],
)
def test_bad_covariance_raises(cov, match):
    with pytest.raises(ValueError, match=match):
        unc.grasp_frame_covariance(np.eye(4), cov)
    with pytest.raises(ValueError, match=match):
        unc.p_success_monte_carlo(np.eye(4), cov, unc.ToleranceRegion(-np.ones(6), np.ones(6)))


def test_bad_transform_and_config_raise():
    for T, match in (
        (np.eye(3), "4x4"),
        (np.diag([2.0, 1, 1, 1]), "not rigid"),
        (np.full((4, 4), np.nan), "finite"),
    ):
        with pytest.raises(ValueError, match=match):
            unc.grasp_frame_covariance(T, np.eye(6))
    for kwargs in ({"min_p_success": 1.5}, {"rotation_share": 1.0}, {"method": "guess"}, {"mc_samples": 10}):
        with pytest.raises(ValueError):
            unc.UncertaintyConfig(**kwargs)
    with pytest.raises(ValueError, match="hand"):
        HandDescription(palm_half_x_m=0.0)
