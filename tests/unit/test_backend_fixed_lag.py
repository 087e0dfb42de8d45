"""FusionCore's fixed lag, covariance convention, indeterminant systems and determinism.

Streams come from ``estimator.backend.synthetic.make_stream`` (three cameras with their extrinsic
covariances, per-observation anisotropic cov_co, optional gross outliers; seeded) or are made
here directly as ``T_bo_true @ Exp(xi)``. GTSAM is real.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.stats import chi2

from estimator.backend.config import BackendConfig
from estimator.backend.core import FusionCore, ObservationInput
from estimator.backend.synthetic import make_stream
from messages.se3 import adjoint, exp_se3, inv, log_se3, make_T, rot_z

T_BO = make_T(rot_z(0.3), (0.5, 0.0, 0.055))
T_BC = make_T(np.diag([1.0, -1.0, -1.0]), (0.5, 0.0, 0.8))  # looking straight down from 0.745 m
COV_BC_TINY = np.diag(np.full(6, 1e-14))  # a perfect camera (the covariance must still be SPD)


def body_error(T_hat, T_true) -> np.ndarray:
    return log_se3(inv(T_hat) @ T_true)


def run(cfg: BackendConfig, obs: list[ObservationInput]) -> FusionCore:
    core = FusionCore(cfg)
    for o in obs:
        core.add_observation(o)
    return core


# ---------------------------------------------------------------- fixed lag
@pytest.mark.parametrize(
    ("kernel", "outliers", "tol_sigma", "tol_cov"),
    [
        ("tls", 0.0, 0.05, 5e-3),
        ("tls", 0.1, 0.05, 5e-3),
        ("none", 0.0, 0.05, 5e-3),
        ("cauchy", 0.1, 0.35, 0.02),
    ],
)
def test_fixed_lag_equals_the_full_graph(kernel, outliers, tol_sigma, tol_cov):
    """Condensing old factors into a Gaussian prior changes the estimate by a small fraction of
    its standard deviation and the covariance by well under a percent. Cauchy weights every
    inlier by its residual, and condensing freezes those weights at the estimate of the time
    (the full graph keeps re-weighting): a larger, still sub-sigma, difference."""
    cfg = BackendConfig(robust_kernel=kernel)
    for seed in range(3):
        s = make_stream(np.random.default_rng([seed, 7]), 150, outliers)
        lag = run(cfg, s.obs).estimate("obj")
        full = run(dataclasses.replace(cfg, window_factors=0), s.obs).estimate("obj")
        assert (lag.fused, lag.rejected, lag.epoch) == (full.fused, full.rejected, full.epoch)
        d = body_error(full.T_bo, lag.T_bo)
        assert float(d @ np.linalg.solve(full.cov_bo, d)) < tol_sigma**2, (seed, d)
        rel = np.abs(lag.cov_bo - full.cov_bo).max() / np.abs(full.cov_bo).max()
        assert rel < tol_cov, (seed, rel)


def test_memory_stays_bounded_however_many_observations():
    cfg = BackendConfig()
    core = FusionCore(cfg)
    s = make_stream(np.random.default_rng(3), 1500, 0.1)
    sizes = []
    for o in s.obs:
        core.add_observation(o)
        sizes.append(core.graph_size("obj"))
    assert max(sizes[50:]) <= cfg.window_factors + cfg.condense_batch + 1
    e = core.estimate("obj")
    assert e.fused + e.rejected == 1500 and e.epoch == 0
    assert np.linalg.norm(body_error(e.T_bo, s.T_bo)[3:]) < 2e-4  # 1,350 inliers: ~0.05 mm sigma


def test_same_observations_in_give_the_same_estimate_out():
    """The crash-safe log replays observations through add_observation: bit-identical results."""
    s = make_stream(np.random.default_rng(5), 120, 0.3)
    a, b = FusionCore(BackendConfig()), FusionCore(BackendConfig())
    for k, o in enumerate(s.obs):
        if k == 60:
            for c in (a, b):
                c.start_new_epoch("obj")
        ra, rb = a.add_observation(o), b.add_observation(o)
        assert (ra.accepted, ra.reason, ra.new_epoch) == (rb.accepted, rb.reason, rb.new_epoch)
        np.testing.assert_array_equal(ra.estimate.T_bo, rb.estimate.T_bo)
        np.testing.assert_array_equal(ra.estimate.cov_bo, rb.estimate.cov_bo)
    assert a.estimate("obj").epoch == 1


# ---------------------------------------------------------------- covariance convention
def test_body_frame_perturbation_is_recovered():
    """Observations T_bo_true @ Exp(xi), xi ~ N(0, C) (C anisotropic, correlated, GTSAM order
    [rot, trans]): the fused marginal is C / N and the errors Log(T_hat^-1 T_true) scatter with
    covariance C / N. The same C read in the base frame (left perturbation) does not fit."""
    rng = np.random.default_rng(11)
    B = rng.standard_normal((6, 6)) * np.r_[[0.01] * 3, [0.002] * 3][:, None]
    C = B @ B.T + np.diag([1e-5] * 3 + [1e-7] * 3)
    n, runs = 4, 300
    errs, nees = [], []
    for _ in range(runs):
        core = FusionCore(BackendConfig())
        for k in range(n):
            xi = np.linalg.cholesky(C) @ rng.standard_normal(6)
            T_co = inv(T_BC) @ T_BO @ exp_se3(xi)
            core.add_observation(ObservationInput("obj", 0.1 * k, T_BC, COV_BC_TINY, T_co, C))
        e = core.estimate("obj")
        assert e.fused == n and e.cov_bo is not None
        # exactly C / n up to the Jacobians at the estimate (I + O(residual ~ 1e-2))
        assert np.linalg.norm(e.cov_bo - C / n) < 0.03 * np.linalg.norm(C / n)
        err = body_error(e.T_bo, T_BO)
        errs.append(err)
        nees.append(err @ np.linalg.solve(e.cov_bo, err))
    S = np.cov(np.array(errs).T)
    rel = np.linalg.norm(S - C / n) / np.linalg.norm(C / n)
    assert rel < 0.2, rel
    A = adjoint(T_BO)
    left = A @ C @ A.T / n
    assert np.linalg.norm(S - left) / np.linalg.norm(left) > 0.5
    lo, hi = chi2.ppf([0.005, 0.995], 6 * runs) / runs
    assert lo < np.sum(nees) / runs < hi


# ---------------------------------------------------------------- indeterminant and bad input
def test_indeterminant_system_gives_an_estimate_without_covariance_and_recovers():
    """One observation whose covariance has a direction of variance 1e4 (rad^2 / m^2 mixed, a
    condition number ~1e9 that message validation still accepts): GTSAM raises an indeterminant-
    system RuntimeError internally; the estimate is published without covariance, with the reason.
    An ordinary observation later makes the system determinate again."""
    rng = np.random.default_rng(13)
    Q = np.linalg.qr(rng.standard_normal((6, 6)))[0]
    weak = Q @ np.diag([1e-4, 1e-4, 1e-4, 4e-6, 4e-6, 1e4]) @ Q.T
    weak = 0.5 * (weak + weak.T)
    core = FusionCore(BackendConfig())
    r = core.add_observation(ObservationInput("obj", 0.0, T_BC, COV_BC_TINY, inv(T_BC) @ T_BO, weak))
    assert r.accepted and r.estimate is not None
    e = r.estimate
    assert e.cov_bo is None and e.reason.startswith("covariance unavailable") and "ndetermina" in e.reason
    np.testing.assert_allclose(e.T_bo, T_BO, atol=1e-9)
    assert core.estimate("obj").cov_bo is None
    good = np.diag([1e-4] * 3 + [4e-6] * 3)
    r = core.add_observation(ObservationInput("obj", 0.1, T_BC, COV_BC_TINY, inv(T_BC) @ T_BO, good))
    assert r.accepted and r.estimate.cov_bo is not None and r.estimate.reason == ""
    assert r.estimate.fused == 2
    assert np.all(np.linalg.eigvalsh(r.estimate.cov_bo) < 1e-4 + 1e-9)


def test_malformed_observation_raises_value_error():
    core = FusionCore(BackendConfig())
    good = ObservationInput("obj", 0.0, T_BC, COV_BC_TINY, inv(T_BC) @ T_BO, np.eye(6) * 1e-6)
    bad_cov = np.eye(6) * 1e-6
    bad_cov[0, 0] = -1.0
    for o, what in (
        (dataclasses.replace(good, cov_co=bad_cov), "positive definite"),
        (dataclasses.replace(good, T_co=np.full((4, 4), np.nan)), "finite"),
        (dataclasses.replace(good, cov_bc=np.eye(3)), "finite"),
    ):
        with pytest.raises(ValueError, match=what):
            core.add_observation(o)
    assert core.objects() == []
    assert core.add_observation(good).accepted


@pytest.mark.parametrize(
    "bad",
    [
        {"robust_kernel": "tukey"},
        {"kernel_k": -1.0},
        {"window_factors": -1},
        {"condense_batch": 0},
        {"bootstrap_max": 2},
        {"gate_min_fused": 0},
        {"relinearize_skip": 0},
        {"epoch_walk_sigma_t_m": 0.0},
    ],
)
def test_bad_config_is_a_value_error_with_a_reason(bad):
    with pytest.raises(ValueError, match=next(iter(bad)).split("_")[0]):
        BackendConfig(**bad)
