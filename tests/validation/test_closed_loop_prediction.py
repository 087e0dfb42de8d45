"""The approach controller's error predictor against the real SE(3) loop (Monte Carlo, no robot)."""

from __future__ import annotations

import numpy as np
import pytest

from grasp_executor.closed_loop import ErrorPredictor
from grasp_executor.gain import gain_matrix
from messages.se3 import exp_se3, inv, log_se3, make_T, rot_z


def _spd(rng: np.random.Generator, scale: np.ndarray) -> np.ndarray:
    L = rng.normal(size=(6, 6)) * scale[:, None]
    return L @ L.T + np.diag(0.1 * scale**2)


@pytest.mark.parametrize("model", ["independent", "fused"])
def test_error_prediction_matches_an_se3_simulation(model: str) -> None:
    """The predictor vs the real SE(3) loop with noisy estimates of a fixed pose (no robot)."""
    rng = np.random.default_rng(7)
    K = gain_matrix([0.4, 0.4, 0.6, 0.5, 0.5, 0.7])
    S_obs = _spd(rng, np.r_[np.full(3, 0.01), np.full(3, 0.002)])
    T, R, N, k0 = make_T(rot_z(0.3), [0.5, 0.1, 0.2]), 300, 16, 3
    sq, pred = np.zeros(6), np.zeros(6)
    for _ in range(R):
        x = rng.multivariate_normal(np.zeros(6), S_obs, size=N + k0 + 1)
        if model == "fused":  # running mean: an efficient fusion of all observations so far
            m = [x[: j + k0].mean(axis=0) for j in range(1, N + 2)]
            Ss = [S_obs / (j + k0) for j in range(1, N + 2)]
        else:
            m, Ss = list(x[: N + 1]), [S_obs] * (N + 1)
        V, pr = T @ exp_se3(m[0]), ErrorPredictor(K, Ss[0], model)
        for k in range(N):
            e = log_se3(inv(V) @ T @ exp_se3(m[k + 1]))
            c = pr.observe(Ss[k + 1])
            pr.advance()
            V = V @ exp_se3(K @ e)
            if k >= 2:
                sq, pred = sq + e**2, pred + np.diag(c)
    ratio = np.sqrt(sq / pred)
    assert np.all(np.abs(ratio - 1.0) < 0.12), ratio
