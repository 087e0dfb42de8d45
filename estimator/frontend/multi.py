"""Several object models per depth frame: shared segmentation, exclusive cluster association.

Pure computation, like :mod:`estimator.frontend.core`. Each model keeps its own
:class:`~estimator.frontend.core.FrontEnd` (its samples, global features, tracking state); a
frame is segmented once for all of them, and every cluster is explained by at most one model:

1. models with a prior (tracking) are processed first, most certain first (smallest prior
   position spread when a covariance is given, else in the given order): each registers in the
   window around its prior;
2. then models without a prior, on the whole frame, in the given order; clusters whose centroid
   lies within a model's half-diagonal of an already accepted observation's centre are
   excluded, so a second model cannot claim the same object;
3. two accepted observations whose centres are closer than the larger half-diagonal explain the
   same points: the one with the higher (view support, fitness) stays, the other becomes a
   rejection with reason ``association: ...``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from estimator.frontend.config import FrontendConfig
from estimator.frontend.core import FrameResult, FrontEnd
from messages.hardware import HandDescription
from messages.objects import ObjectModel

__all__ = ["REASON_ASSOCIATION", "MultiFrontEnd"]

REASON_ASSOCIATION = "association"


class MultiFrontEnd:
    """One :class:`FrontEnd` per model, sharing each frame's segmentation."""

    def __init__(
        self, cfg: FrontendConfig, models: Sequence[ObjectModel], hand: HandDescription | None = None
    ) -> None:
        ids = [m.object_id for m in models]
        if not ids:
            raise ValueError("MultiFrontEnd needs at least one object model")
        if len(set(ids)) != len(ids):
            raise ValueError(f"object models must be distinct, got {ids}")
        self.cfg = cfg
        self.fronts: dict[str, FrontEnd] = {m.object_id: FrontEnd(cfg, m, hand) for m in models}
        self._shared: dict = {}
        for fe in self.fronts.values():
            fe.shared_segmentation = self._shared

    @property
    def object_ids(self) -> tuple[str, ...]:
        return tuple(self.fronts)

    def process(
        self,
        depth_m: np.ndarray,
        K: np.ndarray,
        T_bc: np.ndarray,
        arm_q: np.ndarray | None = None,
        gripper_width_m: float | None = None,
        priors: Mapping[str, np.ndarray] | None = None,
        prior_covs: Mapping[str, np.ndarray | None] | None = None,
    ) -> dict[str, FrameResult]:
        """A :class:`FrameResult` per model (see the module docstring for the order and the
        association). ``priors``: T_bo per object id (4x4, frame b); ``prior_covs``: their
        6x6 covariances (GTSAM order), used only to order the tracked models."""
        priors = dict(priors or {})
        covs = dict(prior_covs or {})
        unknown = (set(priors) | set(covs)) - set(self.fronts)
        if unknown:
            raise ValueError(f"priors for unknown object models: {sorted(unknown)}")
        self._shared.clear()

        def spread(oid: str) -> float:
            c = covs.get(oid)
            return float(np.trace(np.asarray(c)[3:, 3:])) if c is not None else np.inf

        tracked = sorted((o for o in self.fronts if o in priors), key=spread)
        order = tracked + [o for o in self.fronts if o not in priors]
        results: dict[str, FrameResult] = {}
        centres: dict[str, np.ndarray] = {}
        for oid in order:
            fe = self.fronts[oid]
            r = fe.process(
                depth_m, K, T_bc, arm_q, gripper_width_m, priors.get(oid), exclude_b=tuple(centres.values())
            )
            results[oid] = r
            if r.ok:
                centres[oid] = self._centre(oid, r)
        self._resolve_conflicts(results, centres)
        self._shared.clear()
        return {oid: results[oid] for oid in self.fronts}

    def _centre(self, oid: str, r: FrameResult) -> np.ndarray:
        T = r.observation.T_bo
        return T[:3, :3] @ self.fronts[oid].target.shape.centroid + T[:3, 3]

    def _resolve_conflicts(self, results: dict[str, FrameResult], centres: dict[str, np.ndarray]) -> None:
        def key(oid: str) -> tuple:
            o = results[oid].observation
            return (o.view_support, o.fitness)

        ids = sorted(centres, key=key, reverse=True)
        kept: list[str] = []
        for oid in ids:
            clash = next(
                (
                    k
                    for k in kept
                    if np.linalg.norm(centres[k] - centres[oid])
                    < max(self.fronts[k].target.half_diag_m, self.fronts[oid].target.half_diag_m)
                ),
                None,
            )
            if clash is None:
                kept.append(oid)
                continue
            r = results[oid]
            o, w = r.observation, results[clash].observation
            reason = (
                f"{REASON_ASSOCIATION}: the same points are better explained by {clash} "
                f"(view support {w.view_support:.2f}, fitness {w.fitness:.2f} vs "
                f"{o.view_support:.2f}, {o.fitness:.2f})"
            )
            results[oid] = FrameResult(None, reason, r.timings_s, r.n_points, r.table_plane, r.used_roi, None)
            self.fronts[oid]._failures += 1
