"""The order in which grasp selection spends IK (pure numpy): approach bins and the round robin.

Each candidate that passed the free checks has a prior score (quality x P(success), or its cheap
upper bound) and an approach direction z_g in frame b. :func:`approach_bin` puts the direction
into a bin: polar bands of ``bin_rad`` measured from straight down (-z_b), band 0 a single cap
(from above), every other band split into azimuth sectors of ``bin_rad`` (about z_b, from
-pi). :class:`RoundRobinSearch` runs the expensive stage best first within each bin and takes
the bins in turn, so one side of the object cannot use the whole IK budget, and a direction
that keeps failing gives its turns to the others. Ties break on the grasp id, so the order
depends only on the inputs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from typing import Generic, TypeVar

import numpy as np

__all__ = ["RoundRobinSearch", "approach_bin", "best_per_reason"]

T = TypeVar("T")
R = TypeVar("R")


def approach_bin(z_g_b: np.ndarray, bin_rad: float) -> tuple[int, int]:
    """(polar band, azimuth sector) of the approach direction ``z_g_b`` (unit 3-vector in b)."""
    if not bin_rad > 0.0:
        raise ValueError(f"approach_bin: bin_rad must be > 0, got {bin_rad}")
    z = np.asarray(z_g_b, dtype=float).reshape(3)
    polar = math.acos(float(np.clip(-z[2], -1.0, 1.0)))  # 0: straight down, from above
    band = int(polar // bin_rad)
    if band == 0:
        return (0, 0)
    n_sectors = max(1, math.ceil(2.0 * math.pi / bin_rad - 1e-9))
    azimuth = math.atan2(float(z[1]), float(z[0])) + math.pi  # [0, 2 pi]
    return (band, min(int(azimuth // bin_rad), n_sectors - 1))


def best_per_reason(
    rejections: Sequence[T], n: int, reason: Callable[[T], str], score: Callable[[T], float]
) -> dict[str, list[T]]:
    """The ``n`` best-scored rejections of each reason (reasons by count, most first)."""
    if n < 1:
        raise ValueError(f"best_per_reason: n must be >= 1, got {n}")
    groups: dict[str, list[T]] = {}
    for r in rejections:
        groups.setdefault(reason(r), []).append(r)
    order = sorted(groups, key=lambda k: (-len(groups[k]), k))
    return {k: sorted(groups[k], key=lambda r: -score(r))[:n] for k in order}


class RoundRobinSearch(Generic[T, R]):
    """``stage(item) -> (result, calls spent)`` over ``items``, lazily (:meth:`run`), round robin
    across their bins, best ``prior`` first (ties: ``key``).

    Round k takes the best untried item of every active bin, those ordered by their prior; within
    a bin, with ``group`` (e.g. the grasps' equivalence class: copies under the object's symmetry
    that tend to fail alike), the best of every group comes before the second of any, the
    members of a group ordered by ``within`` (smallest first) if given. A bin
    whose last ``demote_after`` results all failed (``ok(result)`` false; 0: never) leaves the
    rotation, as a direction the arm cannot take; when no active bin is left the demoted ones
    come back (their failure counts reset). The search runs while fewer than ``max_calls`` calls
    are spent and, if ``max_wall_s > 0`` and a ``clock`` (s) is given, less than ``max_wall_s``
    has passed since construction; an item once started is finished. ``stopped``: "" while
    running, then "exhausted", "calls" or "wall_time". Deterministic for deterministic stages.
    """

    def __init__(
        self,
        items: Sequence[T],
        prior: Callable[[T], float],
        key: Callable[[T], str],
        bin_of: Callable[[T], tuple[int, int]],
        stage: Callable[[T], tuple[R, int]],
        ok: Callable[[R], bool],
        max_calls: int,
        demote_after: int = 0,
        max_wall_s: float = 0.0,
        clock: Callable[[], float] | None = None,
        group: Callable[[T], int] | None = None,
        within: Callable[[T], float] | None = None,
    ) -> None:
        if max_calls < 1 or demote_after < 0 or max_wall_s < 0.0:
            raise ValueError(
                "RoundRobinSearch: need max_calls >= 1, demote_after >= 0 and max_wall_s >= 0, got "
                f"{max_calls}, {demote_after}, {max_wall_s}"
            )
        bins: dict[tuple[int, int], list[T]] = {}
        for it in items:
            bins.setdefault(bin_of(it), []).append(it)
        self._rank = lambda it: (-prior(it), key(it))
        # per bin, untried items worst first (pop() takes the best)
        self._queues = {b: self._spread(v, group, within)[::-1] for b, v in sorted(bins.items())}
        self._fails = dict.fromkeys(self._queues, 0)
        self._demoted: list[tuple[int, int]] = []
        self.stage, self.ok, self.max_calls, self.demote_after = stage, ok, int(max_calls), int(demote_after)
        self.max_wall_s, self.clock = float(max_wall_s), clock
        self.t0 = clock() if clock is not None else 0.0
        self.calls, self.stopped = 0, ""

    def _spread(self, items: list[T], group, within) -> list[T]:
        """Best first; with ``group``, round k takes the k-th member of every group (groups in the
        order of their best member, members by ``within`` if given, else by prior)."""
        ranked = sorted(items, key=self._rank)
        if group is None:
            return ranked
        members: dict[int, list[tuple[int, T]]] = {}
        for i, it in enumerate(ranked):
            members.setdefault(group(it), []).append((i, it))
        order = []  # (round, rank of the group's best member, item)
        for m in members.values():
            first = m[0][0]
            if within is not None:
                m = sorted(m, key=lambda x: (within(x[1]), x[0]))
            order += [(k, first, it) for k, (_, it) in enumerate(m)]
        return [it for _, _, it in sorted(order, key=lambda x: x[:2])]

    def _spent(self) -> str:
        if self.calls >= self.max_calls:
            return "calls"
        if self.clock is not None and self.max_wall_s > 0.0 and self.clock() - self.t0 >= self.max_wall_s:
            return "wall_time"
        return ""

    def _round(self) -> list[tuple[int, int]]:
        """The active bins with items left, ordered by their best untried item."""
        live = [b for b, q in self._queues.items() if q and b not in self._demoted]
        if not live and self._demoted:  # only demoted directions are left: give them another go
            live, self._demoted = [b for b in self._demoted if self._queues[b]], []
            self._fails.update(dict.fromkeys(live, 0))
        return sorted(live, key=lambda b: self._rank(self._queues[b][-1]))

    def run(self) -> Iterator[R]:
        """The results, one item at a time, until the items or the budget run out."""
        while bins := self._round():
            for b in bins:
                self.stopped = self._spent()
                if self.stopped:
                    return
                result, n = self.stage(self._queues[b].pop())
                self.calls += int(n)
                self._fails[b] = 0 if self.ok(result) else self._fails[b] + 1
                if self.demote_after and self._fails[b] >= self.demote_after:
                    self._demoted.append(b)
                yield result
        self.stopped = "exhausted"

    def remaining(self) -> list[T]:
        """The items not started, best prior first."""
        return sorted((it for q in self._queues.values() for it in q), key=self._rank)
