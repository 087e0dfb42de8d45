"""One object's pose during one epoch: its own GTSAM iSAM2 over a Gaussian prior + the raw window.

Used by :class:`~estimator.backend.core.FusionCore` (whose docstring describes the method);
the only module importing gtsam: the Pose3 operations the fusion needs (composition of a
measurement, Logmap, the Mahalanobis distance between two poses, GNC) live here too.
Factors are unary PriorFactorPose3 on T_bo (covariances in GTSAM's convention: [rotation,
translation], right perturbation T = T_hat Exp(xi), body frame of o).
Observations carry the configured robust kernel; the epoch prior and the condensed priors are
Gaussian.

*Fixed lag*: the last ``window_factors`` raw factors are kept; the older ones are condensed in
batches (:meth:`EpochGraph._condensed`) into one Gaussian prior at the current estimate, in the
same iSAM2 update that adds the new factor, so memory and time per update stay flat. Noise
models are built from information matrices (``Gaussian.Covariance`` silently loses the weak
directions of a badly conditioned covariance). A GTSAM failure (a plain RuntimeError for
indeterminant systems, in the update or the marginal) leaves ``P = None`` and the reason; a
failed update also drops the iSAM2, rebuilt from the kept factors on the next observation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np
from scipy.linalg import lapack

from estimator.backend.config import BackendConfig

__all__ = [
    "EYE6",
    "GTSAM_ERRORS",
    "EpochGraph",
    "Factor",
    "compose_measurement",
    "epoch_key",
    "gnc",
    "gnc_fuse",
    "information",
    "log_map",
    "mahalanobis_d2",
    "map_factor",
    "map_terms",
    "one_line",
]

GTSAM_ERRORS = (RuntimeError, IndexError)  # indeterminant system; key missing after a failed update
EYE6 = np.eye(6)


def information(cov: np.ndarray) -> np.ndarray:
    """Inverse of a 6x6 SPD covariance (Cholesky solve; ValueError if not positive definite)."""
    _, x, info = lapack.dposv(cov, EYE6)
    if info != 0:
        raise ValueError("observation covariance is not positive definite")
    return 0.5 * (x + x.T)


@dataclass(eq=False)  # compared by identity
class Factor:
    T: gtsam.Pose3  # measured T_bo
    cov: np.ndarray  # 6x6, GTSAM tangent of T_bo (body frame)
    info: np.ndarray  # its inverse
    index: int = -1  # slot in the epoch's iSAM2 (-1: not in it)
    robust: bool = True  # observation (robust kernel) or condensed/epoch prior (Gaussian)
    cached: tuple | None = None  # (key, gtsam factor): built once per graph
    # Consider terms (calibration_model "common", see backend_core): ``meat`` = info @ Sigma_n @
    # info with Sigma_n the factor's own noise (info for a factor whose covariance is all its
    # own noise); ``camera_id`` and ``info_J`` = info @ J, J the sensitivity of the measurement to
    # the camera's calibration offset (None: no shared calibration).
    meat: np.ndarray | None = None
    camera_id: str = ""
    info_J: np.ndarray | None = None


class EpochGraph:
    """The pose of one object in one epoch: iSAM2 over a Gaussian prior and the raw window."""

    def __init__(
        self,
        cfg: BackendConfig,
        key: int,
        prior: Factor | None,
        timer=None,
        prior_terms: tuple[np.ndarray, dict] | None = None,
    ):
        self.cfg, self.key, self.prior, self.timer = cfg, key, prior, timer
        self.raw: list[Factor] = []
        # consider terms of every factor no longer raw (the epoch prior, condensed batches):
        # sum of meat, and camera id -> sum of info_J; None while no factor had a camera
        self.cond_meat: np.ndarray | None = None
        self.cond_B: dict[str, np.ndarray] = {}
        if prior_terms is not None:
            self.cond_meat, self.cond_B = prior_terms[0].copy(), dict(prior_terms[1])
        self.T_hat: gtsam.Pose3 | None = None
        self.P: np.ndarray | None = None
        self.reason = ""
        self.timing = {"update_s": 0.0, "marginal_s": 0.0}
        self._isam: gtsam.ISAM2 | None = None  # None: (re)build from prior + raw on next solve
        M, k = gtsam.noiseModel.mEstimator, cfg.kernel_threshold
        kernels = {"huber": M.Huber, "cauchy": M.Cauchy, "tls": M.TruncatedLeastSquares}
        self._kernel = kernels[cfg.robust_kernel].Create(k) if cfg.robust_kernel in kernels else None

    def _graph(self, factors) -> gtsam.NonlinearFactorGraph:
        """The GTSAM factors (built once per graph key and cached) of the non-None ``factors``."""
        graph = gtsam.NonlinearFactorGraph()
        for f in factors:
            if f is None:
                continue
            if f.cached is None or f.cached[0] != self.key:
                noise = gtsam.noiseModel.Gaussian.Information(f.info)
                if f.robust and self._kernel is not None:
                    noise = gtsam.noiseModel.Robust.Create(self._kernel, noise)
                f.cached = (self.key, gtsam.PriorFactorPose3(self.key, f.T, noise))
            graph.add(f.cached[1])
        return graph

    def _new_isam(self) -> gtsam.ISAM2:
        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(self.cfg.relinearize_threshold)
        p.relinearizeSkip = self.cfg.relinearize_skip
        p.findUnusedFactorSlots = True  # removed factors' slots are reused: memory stays flat
        return gtsam.ISAM2(p)

    def add(self, f: Factor, condense: bool = True) -> None:
        """Add one observation factor; if ``condense`` and the window is full, the oldest batch is
        condensed into the prior in the same iSAM2 update."""
        c, remove, new = self.cfg, [], []
        if condense and c.window_factors and len(self.raw) >= c.window_factors + c.condense_batch:
            cond = self._condensed(c.condense_batch)
            if cond is not None:
                prior, remove = cond
                terms = self._terms(self.raw[: c.condense_batch])  # they leave the raw window
                if terms is not None:
                    self.cond_meat, self.cond_B = terms
                self.prior, self.raw = prior, self.raw[c.condense_batch :]
                new.append(prior)
        self.raw.append(f)
        if self._isam is None:
            self._solve_rebuild(self.T_hat or f.T)
        else:
            self._solve(self._graph([*new, f]), gtsam.Values(), remove, [*new, f])

    def reset(self, raw: list[Factor], T_init: gtsam.Pose3) -> None:
        """Replace the raw factors (bootstrap, new epoch) and rebuild the iSAM2 at T_init."""
        self.raw = list(raw)
        self._solve_rebuild(T_init)

    def _solve_rebuild(self, T_init: gtsam.Pose3) -> None:
        self._isam = self._new_isam()
        values = gtsam.Values()
        values.insert(self.key, T_init)
        self.T_hat = T_init
        kept = [f for f in (self.prior, *self.raw) if f is not None]
        self._solve(self._graph(kept), values, [], kept)

    def _solve(self, graph, values, remove: list[int], new: list[Factor]) -> None:
        """One iSAM2 update, then estimate and marginal; a GTSAM failure leaves cov None + reason."""
        t0 = self.timer() if self.timer else 0.0
        try:
            res = self._isam.update(graph, values, remove)
        except GTSAM_ERRORS as e:
            self._isam, self.P = None, None  # state unknown: rebuild from the kept factors next time
            self.reason = f"covariance unavailable: {one_line(e)}"
            return
        t1 = self.timer() if self.timer else 0.0
        self.T_hat = self._isam.calculateEstimatePose3(self.key)
        try:
            P = self._isam.marginalCovariance(self.key)
        except GTSAM_ERRORS as e:
            P, self.reason = None, f"covariance unavailable: {one_line(e)}"
        if self.timer:
            self.timing = {"update_s": t1 - t0, "marginal_s": self.timer() - t1}
        for f, i in zip(new, res.getNewFactorsIndices(), strict=True):
            f.index = int(i)
        self.P = None
        if P is not None:
            P = 0.5 * (P + P.T)
            try:
                np.linalg.cholesky(P)
                self.P, self.reason = P, ""
            except np.linalg.LinAlgError:
                self.reason = "covariance unavailable: marginal covariance is not positive definite"

    def _condensed(self, n: int) -> tuple[Factor, list[int]] | None:
        """One Gaussian prior replacing the prior and the oldest n raw factors, and their slots.

        Linearised at the current estimate (robust weights included) those factors contribute
        1/2 d^T L d - eta^T d: the prior has information L and mean T_hat Exp(L^-1 eta) (to first
        order: its own Jacobian at T_hat is I + O(L^-1 eta)).
        """
        if self.T_hat is None:
            return None
        old = self.raw[:n]
        values = gtsam.Values()
        values.insert(self.key, self.T_hat)
        L, eta = self._graph([self.prior, *old]).linearize(values).hessian()
        L = 0.5 * (L + L.T)
        _, x, info = lapack.dposv(L, np.column_stack([EYE6, np.ravel(eta)]))  # [L^-1 | L^-1 eta]
        if info != 0:
            return None  # no information left (all weights zero): keep the raw factors
        T_p = self.T_hat.retract(x[:, 6])
        cov = 0.5 * (x[:, :6] + x[:, :6].T)
        remove = [f.index for f in (self.prior, *old) if f is not None and f.index >= 0]
        return Factor(T_p, cov, L, robust=False), remove

    def consider_terms(self) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
        """(M, {camera: B_c}) over the epoch's factors, M = sum of meat, B_c = sum of info_J; None
        if no factor of the epoch shares a camera calibration (the marginal is then exact)."""
        return self._terms(self.raw)

    def _terms(self, factors: list[Factor]) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
        """The terms no longer raw (cond_meat/cond_B; while none had a camera, the prior's
        information) plus those of ``factors``; None while no factor has a camera."""
        if self.cond_meat is None and all(f.info_J is None for f in factors):
            return None
        if self.cond_meat is not None:
            M = self.cond_meat.copy()
        else:
            M = self.prior.info.copy() if self.prior is not None else np.zeros((6, 6))
        B = dict(self.cond_B)
        for f in factors:
            w = self.robust_weight(f)  # what the solve counts of it (TLS: 0 or 1)
            if w == 0.0:
                continue
            M += w * w * (f.info if f.meat is None else f.meat)
            if f.info_J is not None:
                B[f.camera_id] = B.get(f.camera_id, 0.0) + w * f.info_J
        return M, B

    def robust_weight(self, f: Factor) -> float:
        """The robust kernel's weight of observation factor ``f`` at the current estimate (1 for a
        Gaussian factor, or before any estimate): the share of its information the solve uses
        there (GTSAM reweights the whitened residual norm ``r = |L^1/2 Log(T_f^-1 T_hat)|``).

        The consider terms weigh each factor alike: the fused error is ``P sum_k w_k L_k (n_k +
        J_k eta)``. Counted at unit weight, a factor the kernel ignores (an observation the gate
        passed while P was large, whose own covariance is far below its error) adds to M and B
        and nothing to P^-1, and the published covariance grows with every such frame (assets
        duck at 5645782: 12.7 mm translation std at 3 fused, 320 mm at 77, 556 mm at 136, its
        observations within 1 mm of each other; every grasp refused as too uncertain)."""
        if not f.robust or self._kernel is None or self.T_hat is None:
            return 1.0
        xi = np.asarray(gtsam.Pose3.Logmap(f.T.between(self.T_hat)))
        r = math.sqrt(max(float(xi @ f.info @ xi), 0.0))
        return float(self._kernel.weight(r))

    def n_factors(self) -> int:
        return len(self.raw) + (self.prior is not None)

    def mapped(self, N: np.ndarray, key: int) -> EpochGraph:
        """This epoch's factors (prior, raw window, consider terms) moved by the object-frame
        transform N (every measured T_bo -> T_bo @ N: the same information about the pose T_hat @ N),
        in a new iSAM2 on ``key``."""
        terms = None if self.cond_meat is None else (self.cond_meat, self.cond_B)
        prior = None if self.prior is None else map_factor(self.prior, N)
        out = EpochGraph(self.cfg, key, prior, self.timer, map_terms(terms, N) if terms else None)
        if self.T_hat is not None:
            out.reset([map_factor(f, N) for f in self.raw], self.T_hat.compose(gtsam.Pose3(N)))
        return out


def map_factor(f: Factor, N: np.ndarray) -> Factor:
    """Factor ``f`` on T_bo moved to T_bo @ N (N 4x4 in frame o). With A = Ad(N^-1) the error
    xi of T_bo becomes A xi: covariance A C A^T, information A^-T L A^-1, consider terms likewise."""
    A_inv = gtsam.Pose3(N).AdjointMap()  # Ad(N) = Ad(N^-1)^-1
    A = np.linalg.inv(A_inv)
    cov = A @ f.cov @ A.T
    out = Factor(f.T.compose(gtsam.Pose3(N)), 0.5 * (cov + cov.T), A_inv.T @ f.info @ A_inv, robust=f.robust)
    out.info = 0.5 * (out.info + out.info.T)
    out.camera_id = f.camera_id
    out.meat = None if f.meat is None else A_inv.T @ f.meat @ A_inv
    out.info_J = None if f.info_J is None else A_inv.T @ f.info_J
    return out


def map_terms(terms: tuple[np.ndarray, dict], N: np.ndarray) -> tuple[np.ndarray, dict]:
    """Consider terms (M, {camera: B_c}) moved like :func:`map_factor`'s."""
    A_inv = gtsam.Pose3(N).AdjointMap()
    M, B = terms
    return A_inv.T @ M @ A_inv, {c: A_inv.T @ Bc for c, Bc in B.items()}


def one_line(e: BaseException) -> str:
    return " ".join(str(e).split())[:200]


def compose_measurement(T_bc: np.ndarray, T_co: np.ndarray) -> tuple[gtsam.Pose3, np.ndarray]:
    """(T_bo = T_bc T_co as a Pose3, J = Ad(T_co^-1)): the sensitivity of T_bo (body frame of o)
    to a right perturbation of T_bc, since T_bc Exp(eta) T_co = T_bc T_co Exp(J eta)."""
    P_co = gtsam.Pose3(T_co)
    return gtsam.Pose3(T_bc).compose(P_co), P_co.inverse().AdjointMap()


def epoch_key(epoch: int) -> int:
    """The GTSAM key of an object's pose variable in ``epoch``."""
    return gtsam.symbol("o", epoch)


def log_map(T_ab: np.ndarray) -> np.ndarray:
    """xi = [omega, v] with T_ab = Exp(xi) (GTSAM Pose3 Logmap; ~30x faster than numpy)."""
    return np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(T_ab)))


def gnc(factors: list[Factor], T_init: gtsam.Pose3, probability: float) -> tuple[gtsam.Pose3, np.ndarray]:
    """GTSAM GNC (TLS loss, inlier threshold chi2_6 at ``probability``): (pose, 0/1 weights)."""
    key = gtsam.symbol("g", 0)
    graph = gtsam.NonlinearFactorGraph()
    for f in factors:
        graph.add(gtsam.PriorFactorPose3(key, f.T, gtsam.noiseModel.Gaussian.Information(f.info)))
    values = gtsam.Values()
    values.insert(key, T_init)
    params = gtsam.GncLMParams()
    params.setLossType(gtsam.GncLossType.TLS)
    try:
        opt = gtsam.GncLMOptimizer(graph, values, params)
        opt.setInlierCostThresholdsAtProbability(probability)
        return opt.optimize().atPose3(key), np.asarray(opt.getWeights(), dtype=float)
    except GTSAM_ERRORS:
        return T_init, np.zeros(len(factors))


def gnc_fuse(
    T_bo: list[np.ndarray], cov: list[np.ndarray], probability: float = 0.999
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Batch GNC over measurements T_bo (4x4) with covariances (6x6, GTSAM convention).

    Returns (pose, covariance of the Gaussian fusion of the inliers or None, weights 0/1).
    A batch reference for benchmarks; starts from the first measurement.
    """
    fs = [Factor(gtsam.Pose3(T), C, information(C)) for T, C in zip(T_bo, cov, strict=True)]
    T, w = gnc(fs, fs[0].T, probability)
    info = sum((f.info for f, wi in zip(fs, w, strict=True) if wi > 0.5), np.zeros((6, 6)))
    _, P, bad = lapack.dposv(info, EYE6)
    return T.matrix(), (None if bad else 0.5 * (P + P.T)), w


def mahalanobis_d2(T_a: gtsam.Pose3, T_b: gtsam.Pose3, S: np.ndarray) -> float:
    """Mahalanobis d^2 of Log(T_a^-1 T_b) under covariance S (inf if S is not SPD)."""
    xi = gtsam.Pose3.Logmap(T_a.between(T_b))
    _, x, info = lapack.dposv(S, xi)
    return float(xi @ x) if info == 0 else float("inf")
