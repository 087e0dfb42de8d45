"""Near-symmetric hypotheses of one object epoch, kept apart and weighed (pure numpy, no GTSAM).

The front end reports, with each observation of a near-symmetric object (a lego brick upside
down, a mug spun about its axis), the alternative poses that fit the frame nearly as well, each
with a score whose difference to the primary's is a log-likelihood ratio (nats,
:mod:`estimator.frontend.hypotheses`). The back end keeps one estimate T_hat (the primary, fused
by the factor graph as before) and, relative to it, the alternatives: ``T_hat @ N_k`` with N_k
(4x4, frame o of the estimate) the near-symmetry between them, learnt from the observations.

Per observation (poses in frame b, ``T_bc @ T_co``):

1. *Association*: each of the observation's poses (the primary and its alternatives) belongs to
   the hypothesis (the estimate or an alternative) nearest it in rotation modulo the declared
   symmetry, within ``match_rad``; one pose per hypothesis (nearest first). An alternative that
   matches none is a new hypothesis (at most ``max_hypotheses``).
2. *Mapping*: an observation whose primary is nearer an alternative k than the estimate is fused
   mapped by that near-symmetry, ``T_co @ N_k^-1`` (covariance moved with it), not averaged
   across (:meth:`Hypotheses.mapping`).
3. *Evidence* (once the observation is fused): for every alternative k matched by a pose of the
   observation, d_k = score(k) - score(estimate), the log-likelihood ratio of k against the
   estimate in this frame. Frames of one *view* (same camera, camera pose within
   ``view_t_m`` / ``view_rad``) repeat much of each other's error, so a view's evidence is the
   MEAN of its d_k (its frames reduce the noise, they are not independent evidence), clipped to
   ``+-view_max_llr``; the log-likelihood ratio of k is the sum over views, clipped to
   ``+-max_llr``. Repeated ambiguous frames of one view leave it near 0 (both stay alive); one
   clear view (|d| beyond the front end's noise margin of ~3 nats) decides; a wrong first frame
   is outvoted by the frames after it.
4. *Probabilities*: p_k proportional to exp(LLR_k), LLR of the estimate 0; hypotheses with p below
   ``floor`` are not published (they are kept: new evidence may revive them).
5. *Switch*: when an alternative's LLR exceeds ``switch_llr`` it becomes the estimate
   (:meth:`Hypotheses.rebase`: every N and every view's evidence re-expressed relative to it);
   the fusion core maps its factor graph by that N (the same information, moved: the covariance
   becomes Ad(N^-1) P Ad(N^-1)^T) and increments the epoch (the pose jumped).

A new epoch (the object may have moved, and may have been turned over) starts without hypotheses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from messages.near_symmetry import group_distance_rad
from messages.se3 import exp_se3, inv, log_se3, rotation_angle_rad
from messages.types import Symmetry

__all__ = ["HypothesisConfig", "Hypotheses"]


@dataclass(frozen=True)
class HypothesisConfig:
    """``[backend.advanced.hypotheses]`` (module docstring): probability ``floor`` of a published
    hypothesis; ``switch_llr`` (nats) for an alternative to become the estimate; evidence clipped
    per view at ``view_max_llr`` and in total at ``max_llr`` (nats); poses within ``match_rad``
    (modulo the declared symmetry) and ``match_t_m`` in position are one hypothesis, and a pose
    further than ``match_t_m`` from the estimate is no near-symmetric alternative of it (a moved
    object or an outlier: the gate's business); a camera pose within ``view_t_m`` and
    ``view_rad`` of a view's is that view; at most ``max_hypotheses`` and ``max_views`` (the
    oldest view's evidence is then frozen into a sum)."""

    enabled: bool = True
    floor: float = 0.01
    switch_llr: float = 1.0
    view_max_llr: float = 10.0
    max_llr: float = 30.0
    match_rad: float = math.radians(20.0)
    # A near-symmetry moves the object's origin (its centre of mass) by little: a lego brick turned
    # over by its stud height. Without a bound an observation 25 cm from the estimate (rnd_700 set
    # down, its first observation of the new epoch taken while it still hung on a finger) became an
    # "alternative" 25 cm away and every later observation was fused mapped back onto the estimate.
    match_t_m: float = 0.05
    view_t_m: float = 0.02
    view_rad: float = math.radians(5.0)
    max_hypotheses: int = 16
    max_views: int = 64

    def __post_init__(self) -> None:
        if not 0.0 < self.floor < 0.5:
            raise ValueError(f"hypotheses.floor must be in (0, 0.5), got {self.floor}")
        if not (0.0 <= self.switch_llr and 0.0 < self.view_max_llr <= self.max_llr):
            raise ValueError(
                "hypotheses.switch_llr must be >= 0 and 0 < view_max_llr <= max_llr, got "
                f"{self.switch_llr}, {self.view_max_llr}, {self.max_llr}"
            )
        if not (0.0 < self.match_rad < math.pi / 2 and self.view_t_m > 0 and self.view_rad > 0):
            raise ValueError("hypotheses.match_rad must be in (0, pi/2), view_t_m and view_rad > 0")
        if not self.match_t_m > 0:
            raise ValueError(f"hypotheses.match_t_m must be > 0, got {self.match_t_m}")
        if not (1 <= self.max_hypotheses <= 16 and self.max_views >= 1):
            raise ValueError("hypotheses.max_hypotheses must be in 1..16 and max_views >= 1")


@dataclass
class _Alt:
    N: np.ndarray  # 4x4, frame o of the estimate: the hypothesis is T_hat @ N
    n: int = 1  # observations that measured N (its running mean's count, capped)


@dataclass
class _View:
    camera_id: str
    T_bc: np.ndarray
    d: dict[int, tuple[float, int]] = field(default_factory=dict)  # hypothesis id -> (mean d, count)


def _near_rotation(R: np.ndarray, R_ref: np.ndarray, sym: Symmetry) -> float:
    """Rotation angle (rad) between R and R_ref modulo the declared symmetry (frame o of R)."""
    axis = None if sym.kind != "continuous" or sym.axis is None else np.asarray(sym.axis, dtype=float)
    return group_distance_rad(R_ref.T @ R, sym.transforms if sym.is_symmetric else (), axis)


class Hypotheses:
    """The alternatives of one object epoch relative to its estimate, and their evidence."""

    def __init__(self, cfg: HypothesisConfig) -> None:
        self.cfg = cfg
        self.alts: dict[int, _Alt] = {}  # id -> alternative (the estimate has no id)
        self.views: list[_View] = []
        self.frozen: dict[int, float] = {}  # id -> clipped evidence of views dropped for max_views
        self._next_id = 1

    def __bool__(self) -> bool:
        return bool(self.alts)

    # ------------------------------------------------------------ association
    def _match(self, T_hat: np.ndarray, poses_b: list[np.ndarray], sym: Symmetry) -> dict[int, int]:
        """{pose index: hypothesis id (0 = the estimate)} for the poses within match_rad of one."""
        hyps = {0: T_hat, **{i: T_hat @ a.N for i, a in self.alts.items()}}
        pairs = sorted(
            (_near_rotation(P[:3, :3], H[:3, :3], sym), j, h)
            for j, P in enumerate(poses_b)
            for h, H in hyps.items()
            if self._near_position(P, H)
        )
        out: dict[int, int] = {}
        used: set[int] = set()
        for dist, j, h in pairs:
            if dist > self.cfg.match_rad:
                break
            if j not in out and h not in used:
                out[j] = h
                used.add(h)
        return out

    def mapping(self, T_hat: np.ndarray, P0_b: np.ndarray, sym: Symmetry) -> np.ndarray | None:
        """N_k when the observation's primary ``P0_b`` (T_bo) is within match_rad of alternative k
        and nearer it than the estimate (it is then fused as ``P0 @ N_k^-1``), else None."""
        near = [(h, a) for h, a in self.alts.items() if self._near_position(P0_b, T_hat @ a.N)]
        if not near:
            return None
        d0 = _near_rotation(P0_b[:3, :3], T_hat[:3, :3], sym)
        dk, h = min((_near_rotation(P0_b[:3, :3], (T_hat @ a.N)[:3, :3], sym), h) for h, a in near)
        return self.alts[h].N.copy() if dk < min(d0, self.cfg.match_rad) else None

    def _near_position(self, P: np.ndarray, H: np.ndarray) -> bool:
        return float(np.linalg.norm(P[:3, 3] - H[:3, 3])) <= self.cfg.match_t_m

    # ------------------------------------------------------------ evidence
    def observe(
        self,
        T_hat: np.ndarray,
        camera_id: str,
        T_bc: np.ndarray,
        poses_b: list[np.ndarray],
        scores: list[float],
        sym: Symmetry,
        representative,
    ) -> None:
        """Add one fused observation's evidence: its poses (frame b; the primary first) and their
        scores (nats). ``representative(R_m, R_ref)`` gives the declared-symmetry G (4x4 or None)
        with R_m G nearest R_ref. Unmatched alternatives become new hypotheses."""
        match = self._match(T_hat, poses_b, sym)
        for j, P in enumerate(poses_b):
            if j in match or len(self.alts) >= self.cfg.max_hypotheses:
                continue
            if not self._near_position(P, T_hat):  # not a near-symmetric pose of the estimate at all
                continue
            if _near_rotation(P[:3, :3], T_hat[:3, :3], sym) > self.cfg.match_rad:  # not the estimate
                match[j] = self._next_id
                self.alts[self._next_id] = _Alt(inv(T_hat) @ P, 0)
                self._next_id += 1
        for j, h in match.items():  # the running mean of N (capped: it follows the estimate)
            if h == 0:
                continue
            a = self.alts[h]
            G = representative(poses_b[j][:3, :3], (T_hat @ a.N)[:3, :3])
            N_obs = inv(T_hat) @ (poses_b[j] if G is None else poses_b[j] @ G)
            a.n = min(a.n + 1, 10)
            a.N = a.N @ exp_se3(log_se3(inv(a.N) @ N_obs) / a.n)
        by_h = {h: scores[j] for j, h in match.items()}
        if 0 not in by_h:
            return  # no pose of this frame at the estimate: nothing to compare with
        view = self._view(camera_id, T_bc)
        for h, s in by_h.items():
            if h == 0:
                continue
            m, n = view.d.get(h, (0.0, 0))
            view.d[h] = ((m * n + (s - by_h[0])) / (n + 1), n + 1)

    def _view(self, camera_id: str, T_bc: np.ndarray) -> _View:
        for v in self.views:
            if (
                v.camera_id == camera_id
                and float(np.linalg.norm(v.T_bc[:3, 3] - T_bc[:3, 3])) <= self.cfg.view_t_m
                and rotation_angle_rad(v.T_bc[:3, :3].T @ T_bc[:3, :3]) <= self.cfg.view_rad
            ):
                return v
        if len(self.views) >= self.cfg.max_views:
            old = self.views.pop(0)
            for h, e in self._clipped(old).items():
                self.frozen[h] = self.frozen.get(h, 0.0) + e
        self.views.append(_View(camera_id, np.array(T_bc, dtype=float)))
        return self.views[-1]

    def _clipped(self, v: _View) -> dict[int, float]:
        c = self.cfg.view_max_llr
        return {h: float(np.clip(m, -c, c)) for h, (m, _) in v.d.items()}

    def llr(self) -> dict[int, float]:
        """{id: log-likelihood ratio (nats) of the alternative against the estimate}."""
        out = {h: self.frozen.get(h, 0.0) for h in self.alts}
        for v in self.views:
            for h, e in self._clipped(v).items():
                if h in out:
                    out[h] += e
        c = self.cfg.max_llr
        return {h: float(np.clip(e, -c, c)) for h, e in out.items()}

    def probabilities(self) -> tuple[float, dict[int, float]]:
        """(probability of the estimate, {id: probability of the alternative})."""
        llr = self.llr()
        top = max([0.0, *llr.values()])
        w0 = math.exp(-top)
        w = {h: math.exp(e - top) for h, e in llr.items()}
        total = w0 + sum(w.values())
        return w0 / total, {h: x / total for h, x in w.items()}

    def live(self, T_hat: np.ndarray) -> tuple[float, tuple[tuple[np.ndarray, float], ...]]:
        """(the estimate's probability, ((T_bo, probability) of each alternative above the floor,
        most probable first))."""
        p0, ps = self.probabilities()
        kept = sorted(((p, h) for h, p in ps.items() if p >= self.cfg.floor), reverse=True)
        return p0, tuple((T_hat @ self.alts[h].N, p) for p, h in kept)

    def winner(self) -> int | None:
        """The id of the alternative whose LLR exceeds switch_llr (the largest), else None."""
        llr = self.llr()
        h = max(llr, key=llr.get, default=None)
        return h if h is not None and llr[h] > self.cfg.switch_llr else None

    # ------------------------------------------------------------ switch
    def rebase(self, h: int) -> np.ndarray:
        """Make alternative ``h`` the estimate; returns its N (the estimate moves to T_hat @ N).
        The old estimate becomes an alternative (N^-1); every N and every view's evidence is
        re-expressed relative to the new one (d'_j = d_j - d_h; a view without d_h keeps none)."""
        N = self.alts.pop(h).N
        Ni = inv(N)
        old = self._next_id
        self._next_id += 1
        self.alts = {j: _Alt(Ni @ a.N, a.n) for j, a in self.alts.items()}
        self.alts[old] = _Alt(Ni, 10)
        for v in self.views:
            if h not in v.d:
                v.d = {}
                continue
            mh, nh = v.d.pop(h)
            d = {j: (m - mh, min(n, nh)) for j, (m, n) in v.d.items()}
            d[old] = (-mh, nh)
            v.d = d
        fh = self.frozen.pop(h, 0.0)
        self.frozen = {j: e - fh for j, e in self.frozen.items()}
        self.frozen[old] = -fh
        return N
