"""P(success) over the first-order constraint polytope (the default method): membership against
the constraints written out independently, the inscribed box inside it, sampling agreement, the
outer box as an upper bound, the shift of a re-centred region, and the refusal's reason."""

from __future__ import annotations

import math

import numpy as np
import pytest

from grasp_executor import uncertainty as unc
from grasp_executor.config import ExecutorConfig
from grasp_executor.grasp_db import load_database
from messages.objects import ASSETS_DIR
from messages.se3 import adjoint

CFG = ExecutorConfig()


def _cov(rng, sr, st):
    A = rng.normal(size=(6, 6))
    C = A @ A.T / 6.0 + 0.2 * np.eye(6)
    d = np.sqrt(np.diag(C))
    s = np.array([sr] * 3 + [st] * 3)
    return C / np.outer(d, d) * np.outer(s, s)


@pytest.fixture(scope="module")
def cases():
    out = []
    for oid in ("mug", "box_a", "duck"):
        db = load_database(oid, assets_dir=ASSETS_DIR)
        for i in range(0, len(db), max(1, len(db) // 6)):
            reg = unc.tolerance_region(db.grasps[i], db.margins_of(i), CFG)
            if not reg.empty:
                out.append((db.grasps[i], db.margins_of(i), reg))
    assert len(out) >= 12
    return out


def _inside_by_hand(e, g, mg):
    """The module docstring's constraints, written out again (first order, worst-case levers)."""
    gc, ucfg = CFG.hardware.hand, CFG.advanced.uncertainty
    W, w = CFG.gripper_open_width_m, g.width_m
    wx, wy, wz = np.abs(e[:, 0]), np.abs(e[:, 1]), np.abs(e[:, 2])
    tx, ty, tz = e[:, 3], e[:, 4], e[:, 5]
    pad_z = max(abs(gc.pad_center_z_m - gc.pad_length_m / 2), abs(gc.pad_center_z_m + gc.pad_length_m / 2))
    s = (W - w) / 2 - ucfg.finger_clearance_m
    ry = mg.finger_lever_m * wx + gc.pad_width_m / 2 * wz
    rx = pad_z * wy + w / 2 * wz
    rz = W / 2 * wx + max(gc.pad_width_m / 2, gc.palm_half_x_m) * wy
    z_hi = min(mg.z_shift_hi_m, mg.deep_clearance_m)
    ok = (np.abs(ty) + ry <= s) & (tx - rx >= mg.x_shift_lo_m) & (tx + rx <= mg.x_shift_hi_m)
    ok &= (tz - rz >= mg.z_shift_lo_m) & (tz + rz <= z_hi)
    ok &= np.hypot(e[:, 0], e[:, 2]) <= math.atan(mg.mu) - mg.friction_angle_rad
    ok &= np.max(np.abs(e[:, :3]), axis=1) <= ucfg.max_rotation_rad
    return ok


def test_membership_is_the_first_order_constraints(cases):
    rng = np.random.default_rng(0)
    for g, mg, reg in cases:
        e = rng.uniform(1.6 * reg.lower, 1.6 * reg.upper, size=(5000, 6))  # the box, inflated
        by_hand = _inside_by_hand(e, g, mg)
        assert 0.02 < by_hand.mean() < 0.98
        assert np.array_equal(~reg.polytope.violations(e).any(axis=1), by_hand), g.grasp_id


def test_the_inscribed_box_lies_inside_and_the_outer_box_around(cases):
    rng = np.random.default_rng(1)
    for _g, _mg, reg in cases:
        inside_box = rng.uniform(reg.lower, reg.upper, size=(3000, 6))
        assert not reg.polytope.violations(inside_box).any()
        lo, hi = reg.outer_bounds()
        e = rng.uniform(2 * lo, 2 * hi, size=(3000, 6))
        outside = np.any((e < lo) | (e > hi), axis=1)
        assert reg.polytope.violations(e[outside]).any(axis=1).all()


def test_p_is_at_least_the_box_and_at_most_the_outer_bound(cases):
    rng = np.random.default_rng(2)
    for sr, st in ((0.002, 0.001), (0.004, 0.0025), (0.01, 0.005)):
        for g, _mg, reg in cases:
            cov_g = unc.grasp_frame_covariance(g.T_og, _cov(rng, sr, st))
            p_box = unc.p_success_closed_form(cov_g, reg)
            p = unc.p_success_polytope(cov_g, reg)
            assert p >= p_box - 4.0 * math.sqrt(max(p_box * (1 - p_box), 1e-6) / 20000) - 1e-3
            lo, hi = reg.outer_bounds()
            sd = np.sqrt(np.diag(cov_g))
            from scipy.stats import norm

            assert p <= float(np.min(norm.cdf(hi / sd) - norm.cdf(lo / sd))) + 1e-12


def test_p_agrees_with_independent_sampling(cases):
    rng = np.random.default_rng(3)
    ps = []
    for g, mg, reg in cases[:8]:
        cov_g = unc.grasp_frame_covariance(g.T_og, _cov(rng, 0.006, 0.004))
        p = unc.p_success_polytope(cov_g, reg, n_samples=20000, seed=0)
        e = rng.multivariate_normal(np.zeros(6), cov_g, size=40000)
        q = float(_inside_by_hand(e, g, mg).mean())
        se = math.sqrt(max(q * (1 - q), 1e-4) * (1 / 20000 + 1 / 40000))
        assert abs(p - q) <= 4.5 * se + 1e-3, (g.grasp_id, p, q)
        ps.append(p)
    assert min(ps) < 0.9  # the cases are not all trivially certain


def test_a_shifted_region_is_the_region_seen_from_an_offset(cases):
    g, mg, reg = cases[0]
    rng = np.random.default_rng(4)
    d = 0.3 * np.asarray(reg.outer_bounds()[1])
    sh = reg.shifted(d)
    e = rng.uniform(-0.02, 0.02, size=(4000, 6)) * np.array([0.1] * 3 + [1.0] * 3)
    assert np.array_equal(sh.polytope.violations(e), reg.polytope.violations(e + d))
    assert np.allclose(sh.lower, reg.lower - d) and np.allclose(sh.upper, reg.upper - d)
    lo, hi = sh.outer_bounds()
    assert np.allclose(lo, reg.outer_bounds()[0] - d) and np.allclose(hi, reg.outer_bounds()[1] - d)


def test_refusal_names_the_constraint_that_breaks(cases):
    g, _mg, reg = cases[0]
    ucfg = CFG.advanced.uncertainty
    assert ucfg.method == "polytope"
    A = adjoint(g.T_og)  # cov_o = Ad(T_og) cov_g Ad(T_og)^T
    cov_g = np.diag([1e-8] * 3 + [1e-10, 0.02**2, 1e-10])  # a large error along the closing axis
    p, why = unc.check_p_success(g.T_og, A @ cov_g @ A.T, reg, ucfg)
    assert p < ucfg.min_p_success and why.startswith(unc.REFUSAL_REASON) and "weakest axis ty" in why
    cov_g = np.diag([0.3**2, 1e-8, 0.3**2] + [1e-10] * 3)  # tilts beyond the friction cone
    p, why = unc.check_p_success(g.T_og, A @ cov_g @ A.T, reg, ucfg)
    assert p < ucfg.min_p_success and ("friction" in why or "rotation" in why or "weakest axis" in why)


def test_unknown_method_is_refused():
    with pytest.raises(ValueError, match="method must be one of"):
        unc.UncertaintyConfig(method="box")
