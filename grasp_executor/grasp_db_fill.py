"""Which candidate grasps the database keeps (step 4 of :mod:`grasp_executor.grasp_db`; pure numpy).

Every resting pose gets its best usable grasps: the pose with the fewest usable grasps kept so
far (symmetric copies counted, each copy with its own table labels) takes the next turn, and
within a pose the turns go round-robin over 26 approach-direction bins of the object frame.
A turn is a lazy greedy step on the bin's heap of candidates usable from that pose: the best
quality bound is evaluated (:func:`grasp_executor.mesh_grasps.evaluate_pose`, at most
``evals_per_turn`` per turn, each candidate once over all poses), evaluated grasps rank by their
quality (quantised to ``quality_resolution``), and the first acceptable one is kept with its
whole symmetry class. Acceptable: some member of its class passes the table checks from that
pose after the evaluation re-centred it, it is not within ``dedupe_dist_m`` and
``dedupe_angle_rad`` of a kept grasp *or any of its symmetric copies*, and it tolerates at least
``min_shift_room_m`` of shift along x_g and z_g (its margins). Filling stops at ``max_grasps``
stored poses (whole classes only) or when no pose has candidates left. Without resting poses
(an object that rolls) all candidates form one group: the round-robin over bins alone.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from grasp_executor.grasp_db_candidates import Candidates, GraspSymmetry
from grasp_executor.mesh_grasps import MeshContext, PoseEval, eval_margins, evaluate_pose
from grasp_executor.resting_grasps import table_reasons
from messages.resting import RestingPose

__all__ = ["KeptClass", "fill_database", "usable_counts"]

Progress = Callable[[float, str], None]
_BINS = np.array([d for d in itertools.product((-1, 0, 1), repeat=3) if any(d)], float)
_BINS /= np.linalg.norm(_BINS, axis=1, keepdims=True)


@dataclass
class KeptClass:
    """An evaluated grasp, its symmetry class ``(T', G, flipped)`` and each member's labels."""

    ev: PoseEval
    members: list[tuple[np.ndarray, np.ndarray, bool]]
    usable: np.ndarray  # (M, P) bool: member m is usable from resting pose p
    groups: np.ndarray = field(init=False)  # (G,) some member usable from group g

    def __post_init__(self) -> None:
        self.groups = self.usable.any(axis=0) if self.usable.shape[1] else np.ones(1, bool)


def _labels(ctx: MeshContext, poses: Sequence[RestingPose], members: list) -> np.ndarray:
    if not poses:
        return np.zeros((len(members), 0), bool)
    return table_reasons(np.array([m[0] for m in members]), poses, ctx.cfg, ctx.pregrasp) == 0


def usable_counts(kept: Sequence[KeptClass], n_groups: int) -> np.ndarray:
    """Usable grasps per resting pose of the classes ``kept`` (symmetric copies counted, each by
    its own labels); without resting poses one group, every stored pose."""
    counts = np.zeros(n_groups, int)
    for e in kept:
        counts += e.usable.sum(axis=0) if e.usable.shape[1] else len(e.members)
    return counts


def fill_database(
    ctx: MeshContext,
    sym: GraspSymmetry,
    cands: Candidates,
    poses: Sequence[RestingPose],
    report: Progress,
    *,
    prior: Sequence[KeptClass] = (),
    groups: np.ndarray | None = None,
    budget: int | None = None,
) -> list[KeptClass]:
    """The kept symmetry classes, in the order they were kept (module docstring).

    A second pass (the generator's fallback for poorly served resting poses) passes the classes
    already kept as ``prior`` (new grasps are deduplicated against them and the per-pose counts
    start from theirs), the resting-pose ``groups`` (bool per pose) it fills, and its own
    ``budget`` of stored poses (default ``max_grasps`` less the prior's)."""
    db = ctx.db
    counter = itertools.count()

    def key(q: float) -> int:  # heap order: quality quantised to quality_resolution, best first
        return -round(q / db.quality_resolution)

    n_groups = cands.pose_ok.shape[1]
    fill = np.ones(n_groups, bool) if groups is None else np.asarray(groups, bool)
    heaps: list[dict[int, list]] = [{} for _ in range(n_groups)]
    bins = np.argmax(cands.T_og[:, :3, 2] @ _BINS.T, axis=1) if len(cands.T_og) else np.zeros(0, int)
    for k, (bound, b) in enumerate(zip(cands.bounds, bins, strict=True)):
        entry_key = key(float(bound))
        for g in np.flatnonzero(cands.pose_ok[k] & fill):
            heaps[g].setdefault(int(b), []).append((entry_key, 1, next(counter), k))
    for hs in heaps:
        for h in hs.values():
            heapq.heapify(h)
    evaluated: dict[int, KeptClass | None] = {}
    room_ok: dict[int, bool] = {}
    kept: list[KeptClass] = []
    members = [m[0] for e in prior for m in e.members]
    orbit_R = np.array([T[:3, :3] for T in members]).reshape(-1, 3, 3)
    orbit_t = np.array([T[:3, 3] for T in members]).reshape(-1, 3)
    cos_max = math.cos(db.dedupe_angle_rad)
    total, n_pops = 0, 0
    max_total = db.max_grasps - len(members) if budget is None else budget
    n_all = max(1, sum(len(h) for hs in heaps for h in hs.values()))

    def near(T: np.ndarray) -> bool:
        if not len(orbit_t):
            return False
        close = np.linalg.norm(orbit_t - T[:3, 3], axis=1) <= db.dedupe_dist_m
        cos = (np.einsum("kij,ij->k", orbit_R[close], T[:3, :3]) - 1.0) / 2.0
        return bool(np.any(cos >= cos_max))

    def evaluate(k: int) -> KeptClass | None:
        ev = evaluate_pose(ctx, cands.T_og[k])
        if isinstance(ev, str):
            out = None
        else:
            members = sym.orbit(ev.T)
            out = KeptClass(ev, members, _labels(ctx, poses, members))
        evaluated[k] = out
        return out

    def acceptable(k: int) -> bool:
        e = evaluated[k]
        if e is None or near(e.ev.T):
            return False
        if k not in room_ok:
            e.ev.margins = eval_margins(ctx, e.ev)
            room = np.min(e.ev.margins.as_array()[:5] * [-1, 1, -1, 1, 1])  # NaN propagates
            room_ok[k] = bool(room >= db.min_shift_room_m)  # else no tolerance to any pose error
        return room_ok[k]

    def take_best_evaluated(h: list) -> int | bool:
        """Past ``exact_greedy_evals``: the best evaluated candidate of the heap, not waiting for
        the pending ones whose bounds are higher (False if none is acceptable)."""
        done = sorted(e for e in h if not e[1])
        best: int | bool = False
        for entry in done:
            h.remove(entry)
            if acceptable(entry[3]):
                best = entry[3]
                break
        heapq.heapify(h)
        return best

    def next_best(g: int, h: list) -> int | None | bool:
        """The bin's best acceptable candidate; None when empty; False when out of evaluations."""
        nonlocal n_pops
        budget = db.evals_per_turn
        while h:
            entry = heapq.heappop(h)
            _, pending, _, k = entry
            n_pops += 1
            if pending:
                if near(cands.T_og[k]):
                    continue
                if k not in evaluated:
                    if budget == 0:
                        heapq.heappush(h, entry)
                        return take_best_evaluated(h) if len(evaluated) >= db.exact_greedy_evals else False
                    budget -= 1
                    evaluate(k)
                e = evaluated[k]
                if e is not None and e.groups[g]:  # evaluated entries go before equal bounds
                    heapq.heappush(h, (key(e.ev.quality), 0, next(counter), k))
                continue
            if acceptable(k):
                return k
        return None

    active = {g: sorted(heaps[g]) for g in range(n_groups) if heaps[g]}
    cursor = dict.fromkeys(active, 0)
    counts = usable_counts(prior, n_groups)
    while active and total < max_total:
        g = min(active, key=lambda r: (counts[r], r))
        bins_g = active[g]
        i = cursor[g] % len(bins_g)
        res = next_best(g, heaps[g][bins_g[i]])
        if res is None:
            bins_g.pop(i)
            if not bins_g:
                del active[g]
            continue
        cursor[g] = i + 1
        if res is False:
            continue
        e = evaluated[res]
        assert e is not None
        if (kept or prior) and total + len(e.members) > max_total:
            break
        kept.append(e)
        total += len(e.members)
        counts += e.usable.sum(axis=0) if e.usable.shape[1] else len(e.members)
        orbit_R = np.concatenate([orbit_R, [m[0][:3, :3] for m in e.members]])
        orbit_t = np.concatenate([orbit_t, [m[0][:3, 3] for m in e.members]])
        report(0.3 + 0.6 * max(total / max(1, max_total), n_pops / n_all), "grasps")
    return kept
