"""Factor-graph fusion of pose observations (GTSAM iSAM2). GTSAM itself is wrapped by
:mod:`estimator.backend.graph` (one epoch's graph: its iSAM2, fixed-lag window and
condensation, noise models, and the few Pose3 operations this module needs); this module
never imports it.

Each object has one Pose3 variable per *epoch* (a period during which it is assumed
static). An observation taken by camera c with extrinsic T_bc and registration T_co gives
a unary factor on T_bo:

    measured T_bo = T_bc @ T_co,   J = Ad(T_co^-1),
    Sigma = Sigma_co + J Sigma_bc J^T        (body frame of o)

because T_bc Exp(eta) T_co = T_bc T_co Exp(J eta). Covariances are in GTSAM's
convention ([rotation, translation], right perturbation T = T_hat Exp(xi)).

*Calibration* (``calibration_model = "common"``, the default, for observations that name their
camera): a camera's calibration error eta_c is one offset shared by all its frames, not noise
drawn anew per frame. The factors keep Sigma (so robust weights, the gate and GNC see each
observation's full spread, and cameras with different offsets fuse), but the marginal P of that
fusion would shrink the calibration as 1/N. The estimate's covariance is therefore the
first-order error covariance of the same weighted fusion with eta_c a Schmidt "consider"
parameter: the fused error is ``P sum_k L_k (n_k + J_k eta_c(k))`` (L_k = Sigma_k^-1), so

    cov(T_bo) = P M P + sum_c S_c Sigma_bc,c S_c^T,   M = sum_k L_k Sigma_co,k L_k,
    S_c = P B_c,   B_c = sum_{k in c} L_k J_k,

which for N frames of one static camera is Sigma_co / N + J Sigma_bc J^T (the plain marginal:
(Sigma_co + J Sigma_bc J^T) / N). ``Estimate.cov_calib`` is the second term. Each factor
enters M and B_c with the robust weight w_k the solve gives it at the estimate (w_k^2 in M;
TLS: 0 or 1, so a factor the kernel ignores adds nothing to either); the terms survive
condensation and, through the epoch prior (its noise part in M, L_p S_c in B_c), a new
epoch. Epochs whose observations name no camera (or "independent") publish P unchanged.

Per epoch (:class:`~estimator.backend.graph.EpochGraph`, its own iSAM2):

1. *Prior*: the previous epoch marginalised (its estimate and marginal composed with the
   random-walk noise: what eliminating the old variable from prior + between factor gives).
2. *Bootstrap* (GNC, TLS loss): until ``gate_min_fused`` observations agree, GTSAM's GNC runs
   over the epoch's observations (two that agree re-seed the linearisation point); at consensus
   the ones it calls outliers are removed and counted.
3. *Gate*: afterwards each observation's innovation d^2 = xi^T (P + Sigma)^-1 xi is tested
   against chi2_6; rejected ones are counted and a run of mutually consistent rejections
   opens a new epoch (the object moved) seeded with that run.
4. *Fixed lag*: the last ``window_factors`` raw factors are kept with their robust kernel; the
   older ones are condensed in batches into one Gaussian prior at the current estimate (their
   information and gradient there, robust weights included), so memory and time per update
   stay flat.

Symmetric objects are fused modulo their declared symmetry (the representative nearest the
current estimate; a continuous axis by the closed-form spin). The spin about a continuous axis
is a gauge: the estimate keeps the canonical spin of its first observation, and its covariance
along the axis is only what the front end stated. Marginal covariances GTSAM cannot compute
(it raises a plain RuntimeError for indeterminant systems, in the update or the marginal) give
an estimate with ``cov_bo=None`` and the reason; the iSAM2 is rebuilt from the kept factors on
the next observation. Noise models are built from information matrices (``Gaussian.Covariance``
silently loses the weak directions of a badly conditioned covariance).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from estimator.backend.config import BackendConfig
from estimator.backend.graph import (
    EpochGraph,
    Factor,
    compose_measurement,
    epoch_key,
    gnc,
    gnc_fuse,
    information,
    log_map,
    mahalanobis_d2,
    map_factor,
)
from estimator.backend.hypotheses import Hypotheses
from messages.se3 import adjoint, exp_so3, inv, make_T, nearest_symmetric, spin_angle
from messages.types import Symmetry

__all__ = ["FusionCore", "Estimate", "AddResult", "ObservationInput", "gnc_fuse", "log_map"]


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
    # The camera (PoseObservation.camera_id): its calibration is one offset shared by all its
    # observations (calibration_model "common"); "" = folded in as independent per frame.
    camera_id: str = ""
    # Near-symmetric alternatives (PoseObservation.alternatives): (T_co 4x4, score nats) each, and
    # the score of T_co; score differences are log-likelihood ratios (estimator.backend.hypotheses)
    score: float = 0.0
    alternatives: tuple[tuple[np.ndarray, float], ...] = ()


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
    symmetry: Symmetry = field(default_factory=Symmetry)  # the last one seen for the object
    # The calibration part of cov_bo (a camera's shared offset, calibration model "common");
    # None when the epoch has no such term or cov_bo is None
    cov_calib: np.ndarray | None = None
    # The probability of T_bo and the live near-symmetric alternatives: (T_bo, probability) each
    probability: float = 1.0
    hypotheses: tuple[tuple[np.ndarray, float], ...] = ()


@dataclass(frozen=True)
class AddResult:
    accepted: bool
    reason: str  # why it was rejected ("" if accepted)
    mahalanobis2: float  # innovation d^2 (nan when untested: first of an epoch, no marginal)
    new_epoch: bool
    estimate: Estimate | None  # None only when the object has no estimate yet
    # the estimate switched to a near-symmetric alternative (the epoch was incremented with it)
    switched: bool = False


# ---------------------------------------------------------------------- numerics


def _check_input(obs: ObservationInput) -> None:
    for name, shape in (("T_bc", (4, 4)), ("T_co", (4, 4)), ("cov_bc", (6, 6)), ("cov_co", (6, 6))):
        a = getattr(obs, name)
        if not isinstance(a, np.ndarray) or a.shape != shape or not math.isfinite(a.sum()):
            raise ValueError(f"observation of {obs.object_id!r}: {name} must be a finite {shape} array")
    scores = [obs.score, *(s for _, s in obs.alternatives)]
    if not all(math.isfinite(float(x)) for x in scores):
        raise ValueError(f"observation of {obs.object_id!r}: scores must be finite, got {scores}")
    for k, (T, _) in enumerate(obs.alternatives):
        if not isinstance(T, np.ndarray) or T.shape != (4, 4) or not math.isfinite(T.sum()):
            raise ValueError(f"observation of {obs.object_id!r}: alternative {k} must be a finite 4x4 pose")


def _mapped(obs: ObservationInput, N: np.ndarray, sym: Symmetry, R_ref: np.ndarray) -> ObservationInput:
    """The observation as a measurement of the estimate: its primary is alternative N's pose
    (nearest ``R_ref`` = the rotation of T_hat @ N modulo the declared symmetry G), so it is
    ``T_co G N^-1``, its covariance moved by Ad(N G^-1) (T_co Exp(xi) G N^-1 = T_co' Exp(Ad(N G^-1) xi))."""
    G = _representative((obs.T_bc @ obs.T_co)[:3, :3], sym, R_ref)
    M = N @ (np.eye(4) if G is None else inv(G))
    A = adjoint(M)
    return dataclasses.replace(obs, T_co=obs.T_co @ inv(M), cov_co=A @ obs.cov_co @ A.T)


def _representative(R_m: np.ndarray, sym: Symmetry, R_ref: np.ndarray | None) -> np.ndarray | None:
    """Object-frame G (from the symmetry group) with R_m G nearest R_ref; None = identity.

    Discrete: the nearest of {I, S...}. Continuous about unit axis a (object frame): for each S
    the spin Rot(a, theta) of S closest to R_ref, then the nearest pair. With no reference
    (first observation) a continuous symmetry is canonicalised: the spin that turns the object's
    x axis (y if x is the axis) nearest base +x (+y if that is the axis) in the plane normal to it.
    """
    if not sym.is_symmetric:
        return None
    continuous = sym.kind == "continuous" and sym.axis is not None
    if R_ref is None:
        if not continuous:
            return None
        a = np.asarray(sym.axis, dtype=float)
        a = a / np.linalg.norm(a)
        p = np.eye(3)[0 if abs(a[0]) < 0.9 else 1]
        a_b = R_m @ a
        q = np.eye(3)[0 if abs(a_b[0]) < 0.9 else 1]
        v = R_m.T @ (q - (q @ a_b) * a_b)
        return make_T(exp_so3(spin_angle(np.outer(p, v), a) * a))
    return nearest_symmetric(R_m, sym.transforms, sym.axis if continuous else None, R_ref)


def _measurement(obs: ObservationInput, sym: Symmetry, T_ref: np.ndarray | None, common: bool) -> Factor:
    """The factor of T_bo measured, with the symmetric representative nearest T_ref; with
    ``common`` and a camera id, with its consider terms (the calibration is the camera's offset)."""
    T_co, cov_co = obs.T_co, obs.cov_co
    if sym.is_symmetric:
        G = _representative((obs.T_bc @ T_co)[:3, :3], sym, None if T_ref is None else T_ref[:3, :3])
        if G is not None:
            A = adjoint(inv(G))
            T_co, cov_co = T_co @ G, A @ cov_co @ A.T
    T_bo, J = compose_measurement(obs.T_bc, T_co)
    cov = cov_co + J @ obs.cov_bc @ J.T
    cov = 0.5 * (cov + cov.T)
    f = Factor(T_bo, cov, information(cov))
    if common and obs.camera_id:
        f.meat = f.info @ (0.5 * (cov_co + cov_co.T)) @ f.info
        f.camera_id, f.info_J = obs.camera_id, f.info @ J
    return f


# ---------------------------------------------------------------------- objects
@dataclass
class _Track:
    epoch: int = 0
    fused: int = 0  # in this epoch (in the graph or condensed)
    rejected: int = 0  # total
    stamp_s: float = 0.0
    graph: EpochGraph | None = None  # None until the first accepted observation
    bootstrapped: bool = False  # the epoch has a consensus: the gate is open
    pending_epoch: bool = False  # next accepted observation opens a new epoch
    moving: bool = False  # the object is being moved (observations are not fused)
    min_stamp_s: float = -1.0  # observations stamped before this are stale for this epoch
    reject_run: list = field(default_factory=list)  # consecutive consistent gated measurements
    symmetry: Symmetry = field(default_factory=Symmetry)
    next_prior: Factor | None = None  # prior of the epoch opened but not yet observed
    next_prior_terms: tuple | None = None  # its consider terms (meat, {camera: info_J})
    cal_cov: dict = field(default_factory=dict)  # camera id -> its latest Sigma_bc (6x6)
    hyps: Hypotheses | None = None  # near-symmetric alternatives of this epoch (None: none seen)

    @property
    def started(self) -> bool:
        return self.graph is not None and self.graph.T_hat is not None


class FusionCore:
    """One iSAM2 per object epoch; pure: numpy in, dataclasses out, deterministic (the same calls
    in the same order give bit-identical estimates). Not thread safe: the node serialises calls.

    ``symmetries``: object id -> a :class:`Symmetry` or a tuple of discrete 4x4 transforms, used
    when an observation declares none. ``timer`` (e.g. ``time.perf_counter``), if given, times
    every iSAM2 update and marginal into ``self.timing`` (benchmarks); it changes nothing else.
    """

    def __init__(
        self,
        cfg: BackendConfig,
        symmetries: dict | None = None,
        timer: Callable[[], float] | None = None,
    ):
        self.cfg = cfg
        self.symmetries = symmetries or {}
        self.timer = timer
        self.timing: dict[str, float] = {}
        self._tracks: dict[str, _Track] = {}
        self._gate = float(chi2.ppf(cfg.gate_probability, 6))
        sig = np.array([cfg.epoch_walk_sigma_r_rad] * 3 + [cfg.epoch_walk_sigma_t_m] * 3)
        self._walk_cov = np.diag(sig**2)

    def _track(self, object_id: str) -> _Track:
        tr = self._tracks.get(object_id)
        return tr if tr is not None else self._tracks.setdefault(object_id, _Track())

    def objects(self) -> list[str]:
        return [k for k, t in self._tracks.items() if t.started]

    def graph_size(self, object_id: str) -> int:
        """Factors held for the object's current epoch (bounded by the fixed lag)."""
        tr = self._tracks.get(object_id)
        return tr.graph.n_factors() if tr is not None and tr.graph is not None else 0

    def _symmetry_of(self, obs: ObservationInput) -> Symmetry:
        if obs.symmetry.is_symmetric:
            return obs.symmetry
        s = self.symmetries.get(obs.object_id)
        if isinstance(s, Symmetry) or s is None:
            return s or Symmetry()
        return Symmetry("discrete", tuple(np.asarray(S, dtype=float) for S in s)) if len(s) else Symmetry()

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

    def estimate(self, object_id: str) -> Estimate:
        tr = self._tracks.get(object_id)
        if tr is None or not tr.started:
            raise KeyError(f"no estimate for {object_id!r}")
        g = tr.graph
        cov, cal, _ = self._covariance(tr)
        T_hat = g.T_hat.matrix()
        p0, hyps = tr.hyps.live(T_hat) if tr.hyps else (1.0, ())
        return Estimate(
            object_id=object_id,
            stamp_s=tr.stamp_s,
            T_bo=T_hat,
            cov_bo=cov,
            cov_calib=cal,
            reason=g.reason,
            epoch=tr.epoch,
            fused=tr.fused,
            rejected=tr.rejected,
            symmetry=tr.symmetry,
            probability=p0,
            hypotheses=hyps,
        )

    @staticmethod
    def _covariance(tr: _Track) -> tuple[np.ndarray | None, np.ndarray | None, dict]:
        """(cov_bo, its calibration part, {camera: S_c}) of the track's epoch (module docstring,
        *Calibration*); the part is None and the dict empty without camera terms."""
        g = tr.graph
        terms = g.consider_terms() if g.P is not None else None
        if terms is None:
            return g.P, None, {}
        M, B = terms
        P = g.P
        noise = P @ M @ P
        S = {c: P @ Bc for c, Bc in B.items()}
        cal = np.zeros((6, 6))
        for c, Sc in S.items():
            cal += Sc @ tr.cal_cov[c] @ Sc.T
        noise, cal = 0.5 * (noise + noise.T), 0.5 * (cal + cal.T)
        return noise + cal, cal, S

    def add_observation(self, obs: ObservationInput) -> AddResult:
        """Gate, fuse and re-estimate one observation; weigh its near-symmetric alternatives
        (:mod:`estimator.backend.hypotheses`). Raises ValueError for malformed input (shapes,
        non-finite numbers, a covariance that is not positive definite)."""
        _check_input(obs)
        self.timing = {}
        tr = self._track(obs.object_id)
        tr.symmetry = self._symmetry_of(obs)
        r = self._add(tr, obs)
        if not (r.accepted and obs.alternatives and self.cfg.hypotheses.enabled):
            return r
        T_hat = tr.graph.T_hat.matrix()
        if tr.hyps is None:
            tr.hyps = Hypotheses(self.cfg.hypotheses)
        poses = [obs.T_bc @ T for T in (obs.T_co, *(T for T, _ in obs.alternatives))]
        scores = [obs.score, *(s for _, s in obs.alternatives)]

        def representative(R_m, R_ref):
            return _representative(R_m, tr.symmetry, R_ref)

        tr.hyps.observe(T_hat, obs.camera_id, obs.T_bc, poses, scores, tr.symmetry, representative)
        h = tr.hyps.winner()
        if h is not None:
            self._switch(tr, h)
        return dataclasses.replace(r, estimate=self.estimate(obs.object_id), switched=h is not None)

    def _switch(self, tr: _Track, h: int) -> None:
        """Alternative ``h`` becomes the estimate: the epoch's graph moved by its N (the same
        information about T_hat @ N, covariance Ad(N^-1) P Ad(N^-1)^T) in a new epoch."""
        N = tr.hyps.rebase(h)
        tr.epoch += 1
        tr.graph = tr.graph.mapped(N, epoch_key(tr.epoch))
        tr.reject_run = [map_factor(f, N) for f in tr.reject_run]

    def _add(self, tr: _Track, obs: ObservationInput) -> AddResult:
        """Gate, fuse and re-estimate one observation (mapped by a near-symmetry when its primary
        is an alternative of the estimate)."""
        if tr.moving:
            return self._reject(tr, obs, "object is being moved", float("nan"))
        if obs.stamp_s < tr.min_stamp_s:
            why = f"stamped {obs.stamp_s:.3f} s, before the current epoch ({tr.min_stamp_s:.3f} s)"
            return self._reject(tr, obs, why, float("nan"))
        T_ref = tr.graph.T_hat.matrix() if tr.started else None  # also across a pending epoch
        if tr.pending_epoch:
            tr.hyps = None  # the object may have been turned over too
        N = (
            tr.hyps.mapping(T_ref, obs.T_bc @ obs.T_co, tr.symmetry)
            if tr.hyps and T_ref is not None
            else None
        )
        if N is not None:
            obs = _mapped(obs, N, tr.symmetry, (T_ref @ N)[:3, :3])
        f = _measurement(obs, tr.symmetry, T_ref, self.cfg.calibration_model == "common")
        if f.camera_id:
            tr.cal_cov[f.camera_id] = 0.5 * (obs.cov_bc + obs.cov_bc.T)
        if tr.pending_epoch:
            self._open_epoch(tr, [])
        d2 = float("nan")
        g = tr.graph
        if tr.started and g.P is not None and tr.fused > 0:
            d2 = mahalanobis_d2(g.T_hat, f.T, g.P + f.cov)
            if self.cfg.gate_enabled and tr.bootstrapped and d2 > self._gate:
                return self._gated(tr, obs, f, d2)
        new_epoch = tr.graph is None and tr.epoch > 0
        tr.reject_run = []
        self._fuse(tr, [f])
        tr.stamp_s = obs.stamp_s
        kept = self._bootstrap(tr)
        if not any(k is f for k in kept):
            # GNC called the new observation itself the outlier (it was counted as rejected)
            reason = "inconsistent with the epoch's other observations (GNC bootstrap)"
            return AddResult(False, reason, d2, new_epoch, self.estimate(obs.object_id))
        return AddResult(True, "", d2, new_epoch, self.estimate(obs.object_id))

    # ------------------------------------------------------------------ steps
    def _reject(self, tr: _Track, obs: ObservationInput, why: str, d2: float) -> AddResult:
        tr.rejected += 1
        est = self.estimate(obs.object_id) if tr.started else None
        return AddResult(False, why, d2, False, est)

    def _gated(self, tr: _Track, obs: ObservationInput, f: Factor, d2: float) -> AddResult:
        """A gated observation: counted; a run of consistent ones re-seeds a new epoch."""
        if (
            tr.reject_run
            and mahalanobis_d2(tr.reject_run[0].T, f.T, tr.reject_run[0].cov + f.cov) > self._gate
        ):
            tr.reject_run = []
        tr.reject_run.append(f)
        if len(tr.reject_run) < self.cfg.epoch_after_consistent_rejects:
            return self._reject(tr, obs, f"innovation chi2 {d2:.1f} > gate {self._gate:.1f}", d2)
        run, tr.reject_run = tr.reject_run, []
        tr.rejected -= len(run) - 1  # the run becomes the new epoch's data
        self._open_epoch(tr, run)
        tr.stamp_s = obs.stamp_s
        self._bootstrap(tr)
        return AddResult(True, "", d2, True, self.estimate(obs.object_id))

    def _open_epoch(self, tr: _Track, run: list[Factor]) -> None:
        """A new epoch whose prior is the previous one marginalised through the random walk."""
        old = tr.graph
        prior, terms = None, None
        if old is not None and old.T_hat is not None:
            total, cal, S = self._covariance(tr)
            cov = (total if total is not None else 0.0) + self._walk_cov
            prior = Factor(old.T_hat, cov, information(cov), robust=False)
            if cal is not None:  # the old estimate's calibration error enters through the prior
                L = prior.info
                noise = cov - cal
                terms = (L @ (0.5 * (noise + noise.T)) @ L, {c: L @ Sc for c, Sc in S.items()})
        tr.epoch += 1
        tr.fused = 0
        tr.hyps = None  # a new epoch starts without near-symmetric hypotheses
        tr.pending_epoch = False
        tr.bootstrapped = False
        tr.reject_run = []
        tr.graph, tr.next_prior, tr.next_prior_terms = None, prior, terms
        if run:
            self._fuse(tr, [])
            tr.graph.reset(run, run[0].T)
            tr.fused = len(run)

    def _fuse(self, tr: _Track, factors: list[Factor]) -> None:
        if tr.graph is None:
            key = epoch_key(tr.epoch)
            tr.graph = EpochGraph(self.cfg, key, tr.next_prior, self.timer, tr.next_prior_terms)
            tr.next_prior, tr.next_prior_terms = None, None
        for f in factors:
            tr.graph.add(f, condense=tr.bootstrapped)  # GNC bootstraps over raw factors
            tr.fused += 1
        if self.timer:
            self.timing = dict(tr.graph.timing)

    def _bootstrap(self, tr: _Track) -> list[Factor]:
        """GNC over the epoch's raw factors until gate_min_fused agree; returns the kept factors."""
        g, c = tr.graph, self.cfg
        if tr.bootstrapped:
            return g.raw
        if not c.bootstrap_gnc:
            tr.bootstrapped = tr.fused >= c.gate_min_fused
            return g.raw
        if len(g.raw) < max(c.gate_min_fused, 2):
            return g.raw
        t0 = self.timer() if self.timer else 0.0
        T_gnc, w = gnc(g.raw, g.T_hat, c.gate_probability)
        if self.timer:
            self.timing["gnc_s"] = self.timer() - t0
        inliers = [f for f, wi in zip(g.raw, w, strict=False) if wi > 0.5]
        if len(inliers) >= c.gate_min_fused:
            tr.bootstrapped = True
            n_out = len(g.raw) - len(inliers)
            tr.fused -= n_out
            tr.rejected += n_out
            # relinearised at the consensus, also when every observation is in it: the iSAM2's
            # robust kernel may hold the estimate at the first observation, a loose one whose
            # error is within its own covariance, and give every later, tighter one weight 0
            # (assets duck at 5645782: a first registration 3.7 deg off at 22 mrad std, then
            # 199 observations at 4 mrad, every one ignored by the TLS kernel)
            g.reset(inliers, T_gnc)
        elif len(g.raw) >= c.bootstrap_max:
            tr.bootstrapped = True  # no consensus: open the gate around the robust estimate
        elif len(inliers) >= 2:
            g.reset(g.raw, T_gnc)  # agreement, not yet a consensus: relinearise there, keep all
        return g.raw
