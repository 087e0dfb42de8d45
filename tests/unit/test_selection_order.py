"""The order of the IK search (pure): approach bins, round robin, demotion, groups, budgets."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from grasp_executor.selection_order import RoundRobinSearch, approach_bin, best_per_reason

BIN_RAD = math.radians(45.0)


@dataclass(frozen=True)
class Item:
    name: str
    prior: float
    bin: tuple[int, int]
    group: int = 0
    turn: float = 0.0


def _search(items, ok=lambda r: True, cost=1, **kw) -> tuple[RoundRobinSearch, list[str]]:
    tried: list[str] = []

    def stage(it: Item):
        tried.append(it.name)
        return it.name, cost

    s = RoundRobinSearch(
        items,
        lambda it: it.prior,
        lambda it: it.name,
        lambda it: it.bin,
        stage,
        lambda name: ok(name),
        kw.pop("max_calls", 1000),
        **kw,
    )
    return s, tried


def test_approach_bins_cap_bands_and_sectors():
    assert approach_bin(np.array([0.0, 0.0, -1.0]), BIN_RAD) == (0, 0)  # from above: the cap
    tilted = np.array([math.sin(0.5), 0.0, -math.cos(0.5)])  # 29 deg off vertical
    assert approach_bin(tilted, BIN_RAD) == (0, 0)
    side_x, side_y = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    assert approach_bin(side_x, BIN_RAD)[0] == approach_bin(side_y, BIN_RAD)[0] == 2  # horizontal
    assert approach_bin(side_x, BIN_RAD) != approach_bin(side_y, BIN_RAD)  # other azimuth
    angled = np.array([math.sin(1.0), 0.0, -math.cos(1.0)])  # 57 deg off vertical
    assert approach_bin(angled, BIN_RAD) == (1, approach_bin(side_x, BIN_RAD)[1])
    with pytest.raises(ValueError, match="bin_rad"):
        approach_bin(side_x, 0.0)


def test_round_robin_takes_the_bins_in_turn_best_first():
    items = [Item("a1", 0.9, (0, 0)), Item("a2", 0.8, (0, 0)), Item("a3", 0.7, (0, 0))]
    items += [Item("b1", 0.5, (2, 1)), Item("b2", 0.4, (2, 1)), Item("c1", 0.6, (2, 5))]
    s, tried = _search(items[::-1])  # input order does not matter
    assert list(s.run()) == tried == ["a1", "c1", "b1", "a2", "b2", "a3"]
    assert s.stopped == "exhausted" and s.remaining() == [] and s.calls == 6


def test_a_failing_bin_waits_until_only_failing_bins_are_left():
    items = [Item(f"a{k}", 0.9 - 0.01 * k, (0, 0)) for k in range(4)]
    items += [Item("b1", 0.5, (2, 1)), Item("b2", 0.4, (2, 1)), Item("b3", 0.3, (2, 1))]
    s, tried = _search(items, ok=lambda name: name.startswith("b"), demote_after=2)
    list(s.run())
    # a0, a1 fail (demoted after 2 in a row); b alone until it runs out; then a again
    assert tried == ["a0", "b1", "a1", "b2", "b3", "a2", "a3"]
    s, tried = _search(items, ok=lambda name: name.startswith("b"), demote_after=0)
    list(s.run())
    assert tried == ["a0", "b1", "a1", "b2", "a2", "b3", "a3"]  # never demoted: plain round robin


def test_groups_spread_within_a_bin_and_members_by_turn():
    items = [
        Item("g1a", 0.9, (0, 0), group=1, turn=2.0),
        Item("g1b", 0.9, (0, 0), group=1, turn=0.5),
        Item("g1c", 0.89, (0, 0), group=1, turn=1.0),
        Item("g2a", 0.8, (0, 0), group=2, turn=0.0),
    ]
    s, tried = _search(items)
    list(s.run())
    assert tried == ["g1a", "g1b", "g1c", "g2a"]  # no groups: by prior, then name
    tried = []
    s = RoundRobinSearch(
        items,
        lambda it: it.prior,
        lambda it: it.name,
        lambda it: it.bin,
        lambda it: (tried.append(it.name), 1),
        lambda r: True,
        100,
        group=lambda it: it.group,
        within=lambda it: it.turn,
    )
    list(s.run())
    assert tried == ["g1b", "g2a", "g1c", "g1a"]  # one per group first; in a group least turn first


def test_call_budget_is_respected_and_the_rest_is_reported():
    items = [Item(f"a{k}", 1.0 - 0.1 * k, (0, k % 2)) for k in range(6)]
    s, tried = _search(items, cost=2, max_calls=5)
    assert len(list(s.run())) == 3  # 0, 2, 4 calls before each start: the third is the last
    assert s.stopped == "calls" and s.calls == 6
    assert [it.name for it in s.remaining()] == ["a3", "a4", "a5"]  # best first


def test_wall_time_budget_uses_the_injected_clock():
    t = [0.0]

    def clock() -> float:
        t[0] += 1.0  # every reading is 1 s later
        return t[0]

    items = [Item(f"a{k}", 1.0 - 0.1 * k, (0, 0)) for k in range(6)]
    s, tried = _search(items, max_wall_s=3.0, clock=clock)
    list(s.run())
    assert s.stopped == "wall_time" and tried == ["a0", "a1"]
    s, tried = _search(items, max_wall_s=0.0, clock=clock)  # 0: no wall-time budget
    list(s.run())
    assert s.stopped == "exhausted" and len(tried) == 6


def test_bad_budgets_are_refused():
    with pytest.raises(ValueError, match="max_calls"):
        _search([], max_calls=0)
    with pytest.raises(ValueError, match="demote_after"):
        _search([], demote_after=-1)


def test_best_per_reason_orders_reasons_by_count_and_rejections_by_score():
    rej = [("ik", 0.2), ("ik", 0.9), ("ik", 0.5), ("col", 0.95), ("ik", 0.7)]
    best = best_per_reason(rej, 2, lambda r: r[0], lambda r: r[1])
    assert list(best) == ["ik", "col"]
    assert best["ik"] == [("ik", 0.9), ("ik", 0.7)] and best["col"] == [("col", 0.95)]
    with pytest.raises(ValueError, match="n must be"):
        best_per_reason(rej, 0, lambda r: r[0], lambda r: r[1])
