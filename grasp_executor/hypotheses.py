"""P(success) of a grasp over an estimate's near-symmetric hypotheses (pure numpy).

An :class:`~messages.types.ObjectEstimate` of a near-symmetric object (a lego brick that may be
upside down, a mug whose handle was not seen) carries, beside its pose ``T_hat`` (probability
``est.probability``), the other live hypotheses ``T_k`` (probability ``p_k``;
:mod:`estimator.backend.hypotheses`). The executor commands ``T_bg = T_hat @ T_og`` whichever is
true; if the object is at ``T_k = T_hat @ N_k`` (``N_k = T_hat^-1 T_k``, frame o), the commanded
gripper sits at

    T_og_k = N_k^-1 @ T_og

relative to the true object. Under hypothesis k the grasp is evaluated on the mesh as the
generator evaluates any pose (:func:`grasp_executor.mesh_grasps.evaluate_pose`): it may miss the
object, collide with it, lose its contact or friction (P = 0, with the reason), or be a grasp
whose pads touch the object off the commanded centre along the closing line. Then its tolerance
region (:func:`grasp_executor.uncertainty.tolerance_region` of the re-centred grasp ``T_c``) is
shifted by the commanded pose's fixed offset ``d = [rotation vector, translation]`` of
``T_c^-1 @ T_og_k`` (the error is ``d + e``), and the estimate's error ``xi ~ N(0, Sigma)`` seen
from T_k is ``Ad(N_k^-1) Sigma Ad(N_k^-1)^T``. The grasp's probability is the mixture

    P = p_hat * P(success | T_hat) + sum_k p_k * P(success | T_k)

which is at most the sum of the published probabilities (hypotheses below the back end's floor
are not published: their mass counts as failure, a conservative choice). A grasp that works
under every live hypothesis passes; one that would work only if the primary is right is refused
for its P(success) like any too-uncertain grasp (reason ``estimate_too_uncertain``, naming the
hypothesis), so the pick takes a new view (:mod:`grasp_executor.attempts`) — ranked by how well
it separates the hypotheses (:func:`separation_nats`) — instead of committing to a 180 deg flip.
An estimate without hypotheses takes the plain single-pose path, unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from grasp_executor.config import ExecutorConfig, UncertaintyConfig
from grasp_executor.mesh_grasps import (
    MeshContext,
    db_config,
    eval_margins,
    evaluate_pose,
    finger_blocked,
    mesh_context,
)
from grasp_executor.uncertainty import REFUSAL_REASON, ToleranceRegion, p_success, tolerance_region
from messages.objects import ObjectModel
from messages.se3 import adjoint, inv, log_so3
from messages.types import ObjectEstimate

__all__ = ["HypothesisGrasps", "MixtureTerm", "relative_symmetries"]

_KEY_T_M, _KEY_RAD = 5e-4, 5e-3  # a hypothesis' N is cached on this grid (m, rad)


@dataclass(frozen=True)
class MixtureTerm:
    """One hypothesis of an estimate: ``N`` (4x4, frame o of the estimate: T_k = T_hat @ N) and
    its probability."""

    N: np.ndarray
    probability: float


def relative_symmetries(est: ObjectEstimate) -> list[MixtureTerm]:
    """The estimate's hypotheses relative to its pose (empty without hypotheses)."""
    T_inv = inv(est.T_bo)
    return [MixtureTerm(T_inv @ h.T_bo, float(h.probability)) for h in est.hypotheses]


@dataclass(frozen=True)
class _Width:
    width_m: float  # what tolerance_region reads of a grasp


@dataclass(frozen=True)
class _Conditional:
    """A grasp under one hypothesis: the re-centred grasp and its shifted region, or why not."""

    T_c: np.ndarray | None
    region: ToleranceRegion | None
    reason: str = ""


class HypothesisGrasps:
    """Grasps evaluated under the hypotheses of one object model (geometry cached per grasp and
    hypothesis ``N`` on a 0.5 mm / 5 mrad grid)."""

    def __init__(self, model: ObjectModel, cfg: ExecutorConfig) -> None:
        self.model, self.cfg = model, cfg
        self._ctx: MeshContext | None = None
        self._cache: dict[tuple, _Conditional] = {}

    def context(self) -> MeshContext:
        """The model's mesh context (the grasp generator's, built on first use)."""
        if self._ctx is None:
            self._ctx = mesh_context(self.model, self.cfg, db_config(self.cfg, None))
        return self._ctx

    def conditional(self, grasp, N: np.ndarray) -> _Conditional:
        """The grasp commanded for the estimate while the object is at ``T_hat @ N``."""
        w = log_so3(N[:3, :3])
        key = (
            grasp.grasp_id,
            tuple(np.round(w / _KEY_RAD).astype(int)),
            tuple(np.round(N[:3, 3] / _KEY_T_M).astype(int)),
        )
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        T_k = inv(N) @ np.asarray(grasp.T_og, dtype=float)
        ctx = self.context()
        ev = evaluate_pose(ctx, T_k)
        blocked = "" if isinstance(ev, str) else finger_blocked(ctx, ev.T, ev.width)
        if isinstance(ev, str) or blocked:
            out = _Conditional(None, None, ev if isinstance(ev, str) else blocked)
        else:
            margins = eval_margins(ctx, ev)
            region = tolerance_region(_Width(ev.width), margins, self.cfg, self.cfg.advanced.uncertainty)
            if region.empty:
                out = _Conditional(None, None, f"no pose tolerance ({region.reason})")
            else:
                D = inv(ev.T) @ T_k
                d = np.concatenate([log_so3(D[:3, :3]), D[:3, 3]])
                out = _Conditional(ev.T, region.shifted(d))
        self._cache[key] = out
        return out

    def p_success_fns(
        self,
        est: ObjectEstimate,
        primary: Callable[[object, np.ndarray], tuple[float, str | None]],
        primary_bound: Callable[[object, np.ndarray], float],
        ucfg: UncertaintyConfig | None = None,
    ):
        """(P(success) with refusal reason, its upper bound) of the mixture (module docstring),
        from the single-pose ``primary`` pair; ``est`` without hypotheses returns them unchanged.
        ``ucfg``: the P(success) settings and threshold (default ``cfg.advanced.uncertainty``)."""
        terms = relative_symmetries(est)
        if not terms:
            return primary, primary_bound
        ucfg = ucfg or self.cfg.advanced.uncertainty
        p_hat = float(est.probability)
        cov = np.asarray(est.cov_bo, dtype=float)
        covs = []
        for t in terms:
            A = adjoint(inv(t.N))
            covs.append(0.5 * (A @ cov @ A.T + (A @ cov @ A.T).T))

        def p_mix(grasp, T_bg):
            p0, _ = primary(grasp, T_bg)
            total, worst = p_hat * p0, None
            for t, cov_k in zip(terms, covs, strict=True):
                c = self.conditional(grasp, t.N)
                pk = 0.0 if c.T_c is None else p_success(c.T_c, cov_k, c.region, ucfg)
                total += t.probability * pk
                loss = t.probability * (1.0 - pk)
                if worst is None or loss > worst[0]:
                    worst = (loss, t, pk, c.reason)
            if total >= ucfg.min_p_success:
                return total, None
            _, t, pk, why = worst
            ang = math.degrees(float(np.linalg.norm(log_so3(t.N[:3, :3]))))
            return total, (
                f"{REFUSAL_REASON}: p_success {total:.3f} < {ucfg.min_p_success:.3f} over "
                f"{len(terms) + 1} near-symmetric hypotheses (estimate p {p_hat:.2f}: {p0:.3f}); "
                f"worst: the object turned {ang:.0f} deg (p {t.probability:.2f}): {pk:.3f}"
                + (f" ({why})" if why else "")
            )

        def p_mix_bound(grasp, T_bg):
            # every hypothesis counted as a success: evaluating each on the mesh for every grasp
            # before IK (an outer-box bound per hypothesis) cost 2-5x the selection's wall time
            # (lego 0.5 -> 2.3 s, an upright mug with 8 hypotheses 4 -> 10 s) and chose the same
            return p_hat * primary_bound(grasp, T_bg) + sum(t.probability for t in terms)

        return p_mix, p_mix_bound
