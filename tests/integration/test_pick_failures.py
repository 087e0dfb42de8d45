"""One failure class per family through `posegrasp up` (the real processes); every class is
run through the real pick sequence on a scripted robot in tests/unit/test_pick_sequence.py.

* a grasp failure, retried until the attempt budget (2) runs out: ``blocked``: the width band
  the closure must fall in is 1 um, so the fingers stopping on the real box (whose faces the
  pads squeeze by a millimetre or two) count as stopped on something wider than planned;
* a planning failure: ``unreachable``: the executor's planning scene believes the table top is
  25 cm higher (its table box padded by 0.25 m), so every grasp collides with it (no motion);
* a place failure, picked again from where it lies until the budget runs out: ``misplaced``: the
  place tolerance is 1 um, so the box, carried to the place, set down, released and re-perceived,
  is never close enough.
"""

from __future__ import annotations

import pytest

from tests.support.run_up import run_up

pytestmark = pytest.mark.integration

BOX = """
[[scenario.objects]]
object_id = "box_a"
xyz_m = [0.5, 0.0, 0.055]
rpy_rad = [0.0, 0.0, 0.4]
[[scenario.cameras]]
camera_id = "fixed"
[executor]
max_attempts = 2
"""  # the executor table is open: a case may add keys, then sub-tables


@pytest.mark.parametrize(
    ("failure", "executor", "attempts"),
    [
        ("blocked", "success_width_band_m = 0.000001\n", 2),
        ("unreachable", "[executor.advanced]\ntable_padding_m = 0.25\n", 2),
        ("misplaced", "place_tolerance_m = 0.000001\n", 2),
    ],
)
def test_failure_class_is_reported_and_retried_or_not(tmp_path, failure, executor, attempts):
    s = run_up(tmp_path, BOX + executor, base=None)
    assert s["result"] == "failed", s["_log"]
    assert [f["class"] for f in s["attempt_failures"]] == [failure] * attempts, (
        s["attempt_failures"],
        s["_log"],
    )
    assert s["attempts"] == attempts and s["states"].count("attempt_failed") == attempts, s["states"]
    assert s["reason"] == failure, (s["reason"], s["executor_detail"])
    if failure == "misplaced":  # the whole place ran: carried, set down, released, re-perceived
        assert "verifying_place" in s["states"], s["states"]
