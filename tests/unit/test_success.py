"""Grasp outcome classes from constructed gripper widths and object heights."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from grasp_executor.config import ExecutorConfig
from grasp_executor.success import FAILURE_CLASSES, assess_closure, assess_grasp

CFG = ExecutorConfig()
W = 0.05  # expected width (box_a's narrow axis), m
BAND = CFG.success_width_band_m
Z0 = 0.055
LIFT = CFG.lift_height_m


def _grasp(width, z_after, **kw):
    return assess_grasp(width, W, BAND, Z0, z_after, LIFT, **kw)


def test_ok():
    ok, cls, reason = _grasp(0.049, Z0 + LIFT - 0.002, width_after_lift_m=0.049)
    assert ok and cls == "ok" and "rose" in reason


def test_missed_closed_on_nothing():
    out = _grasp(0.0005, Z0)  # fingers fully closed
    assert not out.success and out.failure_class == "missed"
    assert "closed to 0.5 mm" in out.reason


def test_blocked_wider_than_expected():
    out = _grasp(0.07, Z0 + LIFT)  # closed on the 70 mm side instead of the 50 mm side
    assert (out.success, out.failure_class) == (False, "blocked")


def test_slipped_width_ok_but_object_stayed():
    out = _grasp(0.05, Z0 + 0.01)
    assert (out.success, out.failure_class) == (False, "slipped")
    assert "rose 10.0 mm < 75.0 mm" in out.reason


def test_dropped_during_lift():
    out = _grasp(0.05, Z0, width_after_lift_m=0.001)
    assert (out.success, out.failure_class) == (False, "dropped")


def test_unverified_when_not_observed():
    for z in (None, math.nan):
        out = _grasp(0.05, z)
        assert (out.success, out.failure_class) == (False, "unverified")


def test_band_and_rise_boundaries():
    assert _grasp(W - BAND, Z0 + LIFT).success  # edges of the band count as inside
    assert _grasp(W + BAND, Z0 + LIFT).success
    assert _grasp(W - BAND - 1e-6, Z0 + LIFT).failure_class == "missed"
    assert _grasp(W, Z0 + 0.5 * LIFT).success  # exactly half the lift
    assert _grasp(W, Z0 + 0.5 * LIFT - 1e-6).failure_class == "slipped"
    assert _grasp(W, Z0 + 0.3 * LIFT, min_rise_fraction=0.25).success


def test_assess_closure_classes():
    assert assess_closure(0.05, W, BAND).failure_class == "ok"
    assert assess_closure(0.03, W, BAND).failure_class == "missed"
    assert assess_closure(0.08, W, BAND).failure_class == "blocked"


def test_invalid_inputs_raise():
    with pytest.raises(ValueError, match="finite"):
        _grasp(math.nan, Z0)
    with pytest.raises(ValueError, match="expected_width_m"):
        assess_grasp(0.05, 0.0, BAND, Z0, Z0, LIFT)
    with pytest.raises(ValueError, match="lift_height_m"):
        assess_grasp(0.05, W, BAND, Z0, Z0, -0.1)
    with pytest.raises(ValueError, match="finite"):
        assess_grasp(0.05, W, BAND, math.inf, Z0, LIFT)


@given(
    width=st.floats(0.0, 0.08),
    rise=st.floats(-0.05, 0.3),
    after=st.one_of(st.none(), st.floats(0.0, 0.08)),
)
def test_classes_are_exhaustive_and_consistent(width, rise, after):
    out = _grasp(width, Z0 + rise, width_after_lift_m=after)
    assert out.failure_class in FAILURE_CLASSES
    assert out.success == (out.failure_class == "ok")
    if out.success:
        assert abs(width - W) <= BAND and rise >= 0.5 * LIFT - 1e-12


def test_unobserved_after_the_lift_is_held_by_the_gripper_evidence_unless_observation_is_required():
    args = dict(width_after_lift_m=0.0498, min_rise_fraction=0.5)
    strict = assess_grasp(0.05, 0.05, 0.008, 0.05, None, 0.15, **args)
    assert (strict.success, strict.failure_class) == (False, "unverified")
    held = assess_grasp(0.05, 0.05, 0.008, 0.05, None, 0.15, require_observation=False, **args)
    assert held.success and "not re-perceived" in held.reason
    # the width still decides: fingers that closed further dropped it, observed or not
    gone = assess_grasp(
        0.05, 0.05, 0.008, 0.05, None, 0.15, require_observation=False, width_after_lift_m=0.01
    )
    assert (gone.success, gone.failure_class) == (False, "dropped")
    # without a width after the lift there is no evidence at all
    blind = assess_grasp(0.05, 0.05, 0.008, 0.05, None, 0.15, require_observation=False)
    assert blind.failure_class == "unverified"
