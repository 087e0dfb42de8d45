"""The approach's linear error recursion ``e_k+1 = (I - K) e_k + w_k`` (numpy + scipy only).

The gain K (6x6, GTSAM order [rot, trans], grasp frame g), its stability check
``rho(I - K) < 1`` and the stationary covariances from the discrete Lyapunov equation. The
configuration validates a gain with these, and :mod:`grasp_executor.closed_loop` predicts with
them; see that module for the error and correction law.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_lyapunov

from messages.validate import check_psd

__all__ = [
    "ESTIMATE_MODELS",
    "check_gain",
    "gain_matrix",
    "independent_noise_covariances",
    "stationary_error_covariance",
]

#: how the estimates' errors correlate (ApproachConfig.estimate_model; see closed_loop)
ESTIMATE_MODELS = ("independent", "fused")


def gain_matrix(K: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """The 6x6 gain from a 6-vector (diagonal) or a 6x6 matrix (GTSAM order); ValueError otherwise."""
    k = np.asarray(K, dtype=float)
    if k.shape == (6,):
        k = np.diag(k)
    elif k.shape == (36,):
        k = k.reshape(6, 6)
    if k.shape != (6, 6):
        raise ValueError(f"approach gain K must be a 6-vector (diagonal) or 6x6, got shape {k.shape}")
    if not np.all(np.isfinite(k)):
        raise ValueError("approach gain K has non-finite entries")
    return k


def check_gain(K: np.ndarray | tuple[float, ...]) -> float:
    """Spectral radius ``rho(I - K)``; ValueError unless it is < 1 (the error recursion converges)."""
    k = gain_matrix(K)
    rho = float(np.max(np.abs(np.linalg.eigvals(np.eye(6) - k))))
    if not rho < 1.0:
        raise ValueError(
            f"unstable approach gain: spectral radius of I - K = {rho:.2f} >= 1 "
            "(the pose error e_k+1 = (I - K) e_k would not converge; use 0 < k_i < 2 on a diagonal K)"
        )
    return rho


def stationary_error_covariance(K: np.ndarray, Sigma_w: np.ndarray) -> np.ndarray:
    """Stationary covariance of ``e_k+1 = (I-K) e_k + w_k``, ``w_k ~ N(0, Sigma_w)`` white.

    Solves ``Sigma_e = (I-K) Sigma_e (I-K)^T + Sigma_w`` with scipy's discrete Lyapunov solver
    (6x6, [rot rad^2, trans m^2], frame g). ValueError for an unstable K or a bad Sigma_w.
    """
    k = gain_matrix(K)
    check_gain(k)
    A = np.eye(6) - k
    S = solve_discrete_lyapunov(A, check_psd("Sigma_w", Sigma_w))
    return 0.5 * (S + S.T)


def independent_noise_covariances(K: np.ndarray, Sigma_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(true, measured) stationary error covariances for independent estimate errors ``Sigma_n``.

    True: ``eps = log(inv(V) T_bg_true)``, ``eps_k+1 = (I-K) eps_k - K m_k`` so
    ``Sigma_eps = dlyap(I-K, K Sigma_n K^T)``. Measured: ``e_k = eps_k + m_k`` with m_k independent
    of eps_k, ``Sigma_e = Sigma_eps + Sigma_n``. For K = k I: ``Sigma_eps = k / (2 - k) Sigma_n``.
    """
    k = gain_matrix(K)
    Sn = check_psd("Sigma_n", Sigma_n)
    S_eps = stationary_error_covariance(k, k @ Sn @ k.T)
    return S_eps, S_eps + Sn
