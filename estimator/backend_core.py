"""Factor-graph fusion of pose observations (GTSAM iSAM2). The only module importing gtsam.

Each object has one Pose3 variable per *epoch* (a period during which it is
assumed static). An observation taken by camera c with extrinsic T_bc and
registration T_co gives a unary factor on T_bo:

    measured T_bo = T_bc @ T_co,
    Sigma = Sigma_co + Ad(T_co^-1) Sigma_bc Ad(T_co^-1)^T        (body frame of o)

because T_bc Exp(eta) T_co = T_bc T_co Exp(Ad(T_co^-1) eta). Covariances are in
GTSAM's convention ([rotation, translation], right perturbation).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np
from scipy.stats import chi2

from estimator.backend_config import BackendConfig
from messages.se3 import adjoint, inv, log_se3, rotation_angle_rad
from messages.types import Symmetry

__all__ = ["FusionCore", "Estimate", "AddResult", "ObservationInput"]


@dataclass(frozen=True)
class ObservationInput:
    object_id: str
    stamp_s: float
    T_bc: np.ndarray
    cov_bc: np.ndarray
    T_co: np.ndarray
    cov_co: np.ndarray
    # The model's declared symmetry, as the observation carries it; "none" falls back to the
    # symmetries the core was constructed with (if any).
    symmetry: Symmetry = field(default_factory=Symmetry)


@dataclass(frozen=True)
class Estimate:
    object_id: str
    stamp_s: float
    T_bo: np.ndarray
    cov_bo: np.ndarray | None  # None: covariance unavailable (see reason)
    reason: str
    epoch: int
    fused: int
    rejected: int


@dataclass(frozen=True)
class AddResult:
    accepted: bool
    reason: str  # why it was rejected ("" if accepted)
    mahalanobis2: float  # innovation d^2 (nan for the first of an epoch)
    new_epoch: bool
    estimate: Estimate | None  # None only when the object has no estimate yet


@dataclass
class _Track:
    index: int  # object index (symbol character)
    epoch: int = 0
    fused: int = 0  # in this epoch
    rejected: int = 0  # total
    stamp_s: float = 0.0
    started: bool = False  # the epoch variable exists in the graph
    pending_epoch: bool = False  # next accepted observation opens a new epoch
    moving: bool = False  # the object is being moved (observations are not fused)
    min_stamp_s: float = -1.0  # observations stamped before this are stale for this epoch
    reject_run: list = field(default_factory=list)  # consecutive consistent gated measurements


def _measurement(obs: ObservationInput, symmetries: tuple[np.ndarray, ...], T_ref: np.ndarray | None):
    """(T_bo measured, 6x6 covariance) with the symmetric representative nearest T_ref."""
    T_co, cov_co = obs.T_co, obs.cov_co
    if T_ref is not None and symmetries:
        best, best_S = np.inf, None
        for S in (np.eye(4), *symmetries):
            ang = rotation_angle_rad(T_ref[:3, :3].T @ (obs.T_bc @ T_co @ S)[:3, :3])
            if ang < best:
                best, best_S = ang, S
        if best_S is not None:
            A = adjoint(inv(best_S))
            T_co, cov_co = T_co @ best_S, A @ cov_co @ A.T
    A = adjoint(inv(T_co))
    cov = cov_co + A @ obs.cov_bc @ A.T
    return obs.T_bc @ T_co, 0.5 * (cov + cov.T)


class FusionCore:
    """iSAM2 over all objects; pure: numpy in, dataclasses out."""

    def __init__(self, cfg: BackendConfig, symmetries: dict[str, tuple[np.ndarray, ...]] | None = None):
        self.cfg = cfg
        self.symmetries = symmetries or {}
        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(cfg.relinearize_threshold)
        p.relinearizeSkip = cfg.relinearize_skip
        self._isam = gtsam.ISAM2(p)
        self._tracks: dict[str, _Track] = {}
        self._gate = float(chi2.ppf(cfg.gate_probability, 6))

    # ------------------------------------------------------------------ keys
    def _key(self, tr: _Track, epoch: int | None = None) -> int:
        if tr.index >= 52:
            raise ValueError("at most 52 objects are supported")
        ch = chr(ord("a") + tr.index) if tr.index < 26 else chr(ord("A") + tr.index - 26)
        return gtsam.symbol(ch, tr.epoch if epoch is None else epoch)

    def _track(self, object_id: str) -> _Track:
        if object_id not in self._tracks:
            self._tracks[object_id] = _Track(index=len(self._tracks))
        return self._tracks[object_id]

    def objects(self) -> list[str]:
        return [k for k, t in self._tracks.items() if t.started]

    # ------------------------------------------------------------------ factors
    def _noise(self, cov: np.ndarray):
        g = gtsam.noiseModel.Gaussian.Covariance(cov)
        k = self.cfg.kernel_k
        if self.cfg.robust_kernel == "huber":
            return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(k), g)
        if self.cfg.robust_kernel == "cauchy":
            return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(k), g)
        return g

    def _add_observation_factor(self, tr: _Track, T_bo: np.ndarray, cov: np.ndarray) -> None:
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        key = self._key(tr)
        graph.add(gtsam.PriorFactorPose3(key, gtsam.Pose3(T_bo), self._noise(cov)))
        if not tr.started:
            values.insert(key, gtsam.Pose3(T_bo))
            if tr.epoch > 0:
                self._add_motion_prior(graph, tr)
            tr.started = True
        self._isam.update(graph, values)

    def _add_motion_prior(self, graph, tr: _Track) -> None:
        c = self.cfg
        sig = np.array([c.epoch_walk_sigma_r_rad] * 3 + [c.epoch_walk_sigma_t_m] * 3)
        graph.add(
            gtsam.BetweenFactorPose3(
                self._key(tr, tr.epoch - 1),
                self._key(tr),
                gtsam.Pose3(),
                gtsam.noiseModel.Diagonal.Sigmas(sig),
            )
        )

    # ------------------------------------------------------------------ API
    def start_new_epoch(self, object_id: str, not_before_s: float = -1.0) -> None:
        """The object may have moved: the next accepted observation opens a new epoch.

        Observations stamped before ``not_before_s`` (sim s) are rejected as stale.
        """
        tr = self._track(object_id)
        tr.min_stamp_s = max(tr.min_stamp_s, not_before_s)
        if tr.started:
            tr.pending_epoch = True

    def set_moving(self, object_id: str, moving: bool, stamp_s: float) -> None:
        """Mark an object as being moved (e.g. carried by the robot) from ``stamp_s`` on.

        While moving, its observations are rejected (a static-pose factor would smear
        them); when it stops, a new epoch starts with observations from ``stamp_s`` on.
        """
        tr = self._track(object_id)
        if moving and not tr.moving:
            tr.moving = True
        elif not moving and tr.moving:
            tr.moving = False
            self.start_new_epoch(object_id, not_before_s=stamp_s)

    def _open_epoch(self, tr: _Track) -> None:
        tr.epoch += 1
        tr.fused = 0
        tr.started = False
        tr.pending_epoch = False
        tr.reject_run = []

    def add_observation(self, obs: ObservationInput) -> AddResult:
        tr = self._track(obs.object_id)
        if tr.moving or obs.stamp_s < tr.min_stamp_s:
            tr.rejected += 1
            why = (
                "object is being moved"
                if tr.moving
                else (f"stamped {obs.stamp_s:.3f} s, before the current epoch ({tr.min_stamp_s:.3f} s)")
            )
            est = self.estimate(obs.object_id) if tr.started else None
            return AddResult(False, why, float("nan"), False, est)
        if tr.pending_epoch:
            self._open_epoch(tr)
        T_ref = self._current_pose(tr) if tr.started else None
        syms = obs.symmetry.transforms if obs.symmetry.is_symmetric else self.symmetries.get(obs.object_id, ())
        T_meas, cov = _measurement(obs, syms, T_ref)
        d2 = float("nan")
        new_epoch = False
        if tr.started and tr.fused >= self.cfg.gate_min_fused:
            d2 = self._innovation_d2(tr, T_meas, cov)
            if d2 > self._gate:
                tr.rejected += 1
                self._note_reject(tr, T_meas, cov)
                if len(tr.reject_run) >= self.cfg.epoch_after_consistent_rejects:
                    run = tr.reject_run
                    self._open_epoch(tr)
                    for T_r, c_r in run:
                        self._add_observation_factor(tr, T_r, c_r)
                        tr.fused += 1
                    tr.rejected -= len(run)
                    tr.stamp_s = obs.stamp_s
                    return AddResult(True, "", d2, True, self.estimate(obs.object_id))
                reason = f"innovation chi2 {d2:.1f} > gate {self._gate:.1f}"
                return AddResult(False, reason, d2, False, self.estimate(obs.object_id))
        elif tr.started and tr.fused > 0:
            d2 = self._innovation_d2(tr, T_meas, cov)
        if not tr.started:
            new_epoch = tr.epoch > 0
        tr.reject_run = []
        self._add_observation_factor(tr, T_meas, cov)
        tr.fused += 1
        tr.stamp_s = obs.stamp_s
        return AddResult(True, "", d2, new_epoch, self.estimate(obs.object_id))

    def _note_reject(self, tr: _Track, T_meas: np.ndarray, cov: np.ndarray) -> None:
        if tr.reject_run:
            T0, c0 = tr.reject_run[0]
            xi = log_se3(inv(T0) @ T_meas)
            d2 = float(xi @ np.linalg.solve(c0 + cov, xi))
            if d2 > self._gate:
                tr.reject_run = []
        tr.reject_run.append((T_meas, cov))

    def _current_pose(self, tr: _Track) -> np.ndarray:
        return self._isam.calculateEstimatePose3(self._key(tr)).matrix()

    def _innovation_d2(self, tr: _Track, T_meas: np.ndarray, cov: np.ndarray) -> float:
        T_hat = self._current_pose(tr)
        try:
            P = self._isam.marginalCovariance(self._key(tr))
        except RuntimeError:
            return 0.0  # no marginal: accept, the robust kernel still protects the fusion
        xi = log_se3(inv(T_hat) @ T_meas)
        return float(xi @ np.linalg.solve(P + cov, xi))

    def estimate(self, object_id: str) -> Estimate:
        tr = self._tracks.get(object_id)
        if tr is None or not tr.started:
            raise KeyError(f"no estimate for {object_id!r}")
        key = self._key(tr)
        T = self._current_pose(tr)
        try:
            cov = np.asarray(self._isam.marginalCovariance(key), dtype=float)
            cov = 0.5 * (cov + cov.T)
            if not np.all(np.isfinite(cov)) or np.linalg.eigvalsh(cov)[0] <= 0:
                raise RuntimeError("marginal covariance is not positive definite")
            reason = ""
        except RuntimeError as e:  # GTSAM raises a plain RuntimeError for indeterminant systems
            cov, reason = None, f"covariance unavailable: {e}"
        return Estimate(
            object_id=object_id,
            stamp_s=tr.stamp_s,
            T_bo=T,
            cov_bo=cov,
            reason=reason,
            epoch=tr.epoch,
            fused=tr.fused,
            rejected=tr.rejected,
        )
