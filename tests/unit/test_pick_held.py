"""pick.check_held: the executor notices an object that left the fingers while it was carried
to the place (width below the held width by more than the band, or no contact) and clears
``picked`` so that the attempt is retried rather than reported as misplaced (the whole case
through the pick sequence: tests/unit/test_pick_sequence.py)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from grasp_executor.config import ExecutorConfig
from grasp_executor.errors import ExecutionError
from grasp_executor.pick import check_held, lost_reason
from messages.types import GripperState

BAND_M = ExecutorConfig().success_width_band_m


def _gripper(width_m: float, contact: bool) -> GripperState:
    return GripperState(1.0, width_m, 30.0 if contact else 0.0, contact, contact, False)


def _ex(g: GripperState | None) -> SimpleNamespace:
    """The part of a PickContext that check_held reads."""
    return SimpleNamespace(cfg=ExecutorConfig(), gripper=lambda: g, picked=True)


def test_still_held_passes():
    ex = _ex(_gripper(0.0495, True))
    check_held(ex, 0.0500, "the transit")
    assert ex.picked


@pytest.mark.parametrize(("width_m", "contact"), [(0.001, False), (0.001, True), (0.0495, False)])
def test_lost_object_is_dropped_and_retryable(width_m, contact):
    ex = _ex(_gripper(width_m, contact))
    with pytest.raises(ExecutionError) as e:
        check_held(ex, 0.0500, "the transit to the place")
    assert e.value.failure_class == "dropped"
    assert "the transit to the place" in e.value.reason
    assert not ex.picked


def test_no_gripper_state_is_not_judged():
    ex = _ex(None)
    check_held(ex, 0.05, "the transit")
    assert ex.picked


def test_lost_says_why_and_is_empty_while_held():
    assert lost_reason(_gripper(0.0495, True), 0.05, BAND_M) == ""
    why = lost_reason(_gripper(0.0, False), 0.05, BAND_M)
    assert "width 0.0 mm" in why and "held at 50.0 mm" in why and "contact False" in why
