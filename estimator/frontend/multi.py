"""Several object models per depth frame: shared segmentation, exclusive cluster association.

Pure computation, like :mod:`estimator.frontend.core`. Each model keeps its own
:class:`~estimator.frontend.core.FrontEnd` (its samples, global features, tracking state); a
frame is segmented once for all of them, and every cluster is explained by at most one model:

1. models with a prior (tracking) are processed first, most certain first (smallest prior
   position spread when a covariance is given, else in the given order): each registers in the
   window around its prior;
2. then models without a usable prior (none, or lost for ``init.reinit_after_failures`` frames),
   on the whole frame: the focus (the object the executor works on; the first model by default)
   in every frame, the others in turns, at most ``init.searches_per_frame`` searches per frame
   (a model not searched in a frame has no result for it); of the tracked models at most
   ``init.tracked_per_frame`` are processed per frame, the focus and those processed longest
   ago; clusters whose centroid lies within a model's half-diagonal of an already
   accepted observation's centre are excluded, so a second model cannot claim the same object;
3. two accepted observations whose model boxes, each shrunk by ``cluster.association_clearance_m``,
   overlap explain the same points: the one with the higher (view support, fitness) stays, the
   other becomes a rejection with reason ``association: ...``; so does an observation of a model
   searched for (no usable prior) whose box overlaps the prior (estimate) of an object tracked in
   this frame but not observed in it (objects do not interpenetrate, and a fused estimate
   outweighs one frame). Objects that touch are both kept: their shrunk boxes are apart.

:meth:`MultiFrontEnd.obstacles` then reports the clusters of the frame no model explains
(:mod:`estimator.frontend.obstacles`), from the same segmentation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from estimator.frontend.config import FrontendConfig
from estimator.frontend.core import FrameResult, FrontEnd
from estimator.frontend.obstacles import Obstacle, unknown_obstacles
from messages.boxes import boxes_overlap, mesh_bounds, model_box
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
        self.bounds_o = {m.object_id: mesh_bounds(m.mesh()[0]) for m in models}
        self._shared: dict = {}
        self._turn = 0  # the round-robin cursor over the models searched in turns
        self._frame = 0  # frames processed
        self._processed_at: dict[str, int] = {}  # object id -> the last frame it was processed in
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
        focus: str | None = None,
    ) -> dict[str, FrameResult]:
        """A :class:`FrameResult` per model processed in this frame (see the module docstring for
        the order, the budgets and the association). ``priors``: T_bo per object id (4x4, frame
        b); ``prior_covs``: their 6x6 covariances (GTSAM order), used only to order the tracked
        models; ``focus``: the object the executor works on (default: the first model), processed
        in every frame."""
        priors = dict(priors or {})
        covs = dict(prior_covs or {})
        unknown = (set(priors) | set(covs)) - set(self.fronts)
        if unknown:
            raise ValueError(f"priors for unknown object models: {sorted(unknown)}")
        self._shared.clear()

        def spread(oid: str) -> float:
            c = covs.get(oid)
            return float(np.trace(np.asarray(c)[3:, 3:])) if c is not None else np.inf

        reinit = self.cfg.init.reinit_after_failures

        def usable(oid: str) -> bool:
            return oid in priors and self.fronts[oid]._failures < reinit

        if focus is not None and focus not in self.fronts:
            raise ValueError(f"focus on an unknown object model: {focus!r}")
        focus = focus or next(iter(self.fronts))
        usable_ids = [o for o in self.fronts if usable(o)]
        self._frame += 1
        tracked = sorted(self._tracked_now(usable_ids, focus), key=spread)
        order = tracked + self._searches([o for o in self.fronts if not usable(o)], focus)
        for oid in order:
            self._processed_at[oid] = self._frame
        results: dict[str, FrameResult] = {}
        centres: dict[str, np.ndarray] = {}
        grow = self.cfg.cluster.neighbour_exclusion_m
        for oid in order:
            fe = self.fronts[oid]
            # where the others are: observed in this frame, else their priors (tracked ones whose
            # box does not overlap this one's prior: two priors in one place are a conflict for
            # the association to settle, not neighbours)
            near = {k: results[k].observation.T_bo for k in centres}
            mine = self._box(oid, priors[oid]) if oid in priors else None
            for k in usable_ids:
                if (
                    k not in near
                    and k != oid
                    and (mine is None or not boxes_overlap(*self._box(k, priors[k]), *mine))
                ):
                    near[k] = priors[k]
            boxes = tuple(model_box(T, *self.bounds_o[k], grow) for k, T in near.items() if k != oid)
            r = fe.process(
                depth_m, K, T_bc, arm_q, gripper_width_m, priors.get(oid),
                exclude_b=tuple(centres.values()), exclude_boxes=boxes,
            )  # fmt: skip
            results[oid] = r
            if r.ok:
                centres[oid] = self._centre(oid, r)
        fresh = {o: priors[o] for o in usable_ids}
        self._resolve_conflicts(results, centres, fresh, searched=set(order) - set(tracked))
        # the segmentation stays until the next frame: obstacles() of this frame reuses it
        return {oid: results[oid] for oid in self.fronts if oid in results}

    def _tracked_now(self, usable_ids: list[str], focus: str) -> list[str]:
        """The tracked models processed in this frame: all, or when more than
        ``init.tracked_per_frame``, the focus and those processed longest ago."""
        n = self.cfg.init.tracked_per_frame
        if len(usable_ids) <= n:
            return list(usable_ids)
        rest = sorted((o for o in usable_ids if o != focus), key=lambda o: self._processed_at.get(o, 0))
        keep = [focus] if focus in usable_ids else []
        return keep + rest[: n - len(keep)]

    def _searches(self, searching: list[str], first: str) -> list[str]:
        """The models searched for in this frame, of those without a usable prior (in model
        order): ``first`` (the focus) if among them, then the others in turns (a cursor that moves
        on by the number taken), ``init.searches_per_frame`` in all."""
        budget = self.cfg.init.searches_per_frame
        chosen = [first] if first in searching else []
        others = [o for o in searching if o != first]
        n = min(len(others), budget - len(chosen))
        if n > 0:
            k = self._turn % len(others)
            chosen += (others[k:] + others[:k])[:n]
            self._turn += n
        return chosen

    def obstacles(
        self,
        depth_m: np.ndarray,
        K: np.ndarray,
        T_bc: np.ndarray,
        known: Mapping[str, np.ndarray],
        arm_q: np.ndarray | None = None,
        gripper_width_m: float | None = None,
    ) -> tuple[list[Obstacle], str]:
        """(the unknown obstacles of the frame, "") or ([], the reason there is no whole-frame
        segmentation): the clusters the objects at ``known`` (T_bo per object id: this frame's
        observations, else the estimates) do not explain. After :meth:`process` of the same
        frame (the same ``depth_m`` array) its segmentation is reused, else the frame is
        segmented now."""
        unknown = set(known) - set(self.fronts)
        if unknown:
            raise ValueError(f"poses of unknown object models: {sorted(unknown)}")
        fe = next(iter(self.fronts.values()))
        wf = fe.whole_frame(depth_m, K, T_bc, arm_q, gripper_width_m)
        self._shared.clear()
        if wf.reason:
            return [], wf.reason
        c = self.cfg.obstacles
        boxes = [model_box(T, *self.bounds_o[oid], c.margin_m) for oid, T in known.items()]
        found = unknown_obstacles(
            wf.pts_b,
            wf.labels,
            wf.plane,
            boxes,
            max_explained_fraction=c.max_explained_fraction,
            min_points=c.min_points,
            max_obstacles=c.max_obstacles,
        )
        return found, ""

    def _centre(self, oid: str, r: FrameResult) -> np.ndarray:
        T = r.observation.T_bo
        return T[:3, :3] @ self.fronts[oid].target.shape.centroid + T[:3, 3]

    def _box(self, oid: str, T_bo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Object ``oid``'s model box at ``T_bo``, shrunk by ``cluster.association_clearance_m``."""
        return model_box(T_bo, *self.bounds_o[oid], -self.cfg.cluster.association_clearance_m)

    def _resolve_conflicts(
        self,
        results: dict[str, FrameResult],
        centres: dict[str, np.ndarray],
        fresh_priors: Mapping[str, np.ndarray],
        searched: set[str],
    ) -> None:
        """Two observations whose model boxes (shrunk by ``cluster.association_clearance_m``)
        overlap cannot both be right: the one with the higher (view support, fitness) stays.
        An observation of a model searched for on the whole frame (``searched``: no usable
        prior) that overlaps the prior of an object tracked in this frame but not observed in it
        (``fresh_priors``: its estimate, fused from many frames; say, the arm hides it) is
        rejected too: it was registered onto that object's points."""

        def key(oid: str) -> tuple:
            o = results[oid].observation
            return (o.view_support, o.fitness)

        boxes = {oid: self._box(oid, results[oid].observation.T_bo) for oid in centres}
        prior_boxes = {oid: self._box(oid, T) for oid, T in fresh_priors.items() if oid not in centres}
        kept: list[str] = []
        for oid in sorted(centres, key=key, reverse=True):
            clash = next((k for k in kept if boxes_overlap(*boxes[k], *boxes[oid])), None)
            r = results[oid]
            o = r.observation
            if clash is not None:
                w = results[clash].observation
                reason = (
                    f"{REASON_ASSOCIATION}: the same points are better explained by {clash} "
                    f"(view support {w.view_support:.2f}, fitness {w.fitness:.2f} vs "
                    f"{o.view_support:.2f}, {o.fitness:.2f})"
                )
            else:
                inside = None
                if oid in searched:
                    inside = next((k for k, b in prior_boxes.items() if boxes_overlap(*b, *boxes[oid])), None)
                if inside is None:
                    kept.append(oid)
                    continue
                reason = f"{REASON_ASSOCIATION}: the pose interpenetrates the estimate of {inside}"
            results[oid] = FrameResult(None, reason, r.timings_s, r.n_points, r.table_plane, r.used_roi, None)
            self.fronts[oid]._failures += 1
