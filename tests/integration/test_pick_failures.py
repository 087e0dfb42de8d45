"""Each failure class of the executor, produced by a constructed case through `posegrasp up`
(the real processes) and retried until the attempt budget (2) runs out:

* ``blocked``: the width band the closure must fall in is 1 um, so the fingers stopping on
  the real box (whose faces the pads squeeze by a millimetre or two) count as stopped on
  something wider than planned;
* ``too_uncertain``: the fixed camera publishes a 10 cm calibration std, so the fused estimate
  is far too uncertain for any grasp's tolerance (and stays so after 5 more observations);
* ``unreachable``: the executor's planning scene believes the table top is 25 cm higher, so
  every grasp collides with it;
* ``missed``: the fixed camera's true pose is 25 cm (along its x axis) from the one it
  publishes, so the estimate is 25 cm beside the box (its covariance does not know) and the
  fingers close on nothing;
* ``dropped``: the fingers' friction coefficient is 0.005: the closure holds the box at the
  right width, and it slides out of the pads during the lift. Two 40 N pads then carry at most
  2 * 0.005 * 40 = 0.4 N of the box's 1.5 N weight. (At 0.02 they carry 1.6 N: the box held
  through the lift on one CI run and slid out during the transit to the place, which the
  executor now reports as ``dropped`` too, see tests/unit/test_pick_held.py);
* ``no_plan``: OMPL gets 0.1 ms and one attempt (and no straight-line shortcut) for every
  transit, so grasps that pass every other check have no path.

``slipped`` (still between the pads but not risen) is produced by unit cases only: with low
friction the box leaves the pads during the 15 cm lift (``dropped``).
"""

from __future__ import annotations

import pytest

from tests.support.run_up import run_up

pytestmark = pytest.mark.integration

BOX = """
[sim.advanced]
%s
[[scenario.objects]]
object_id = "box_a"
xyz_m = [0.5, 0.0, 0.055]
rpy_rad = [0.0, 0.0, 0.4]
[[scenario.cameras]]
camera_id = "fixed"
%s
[executor]
max_attempts = 2
"""  # the executor table is open: a case may add keys, then sub-tables


NO_PLAN = "[executor.planner]\ntime_limit_s = 0.0001\ntry_straight_line = false\nmax_attempts = 1\n"


@pytest.mark.parametrize(
    ("failure", "sim", "camera", "executor"),
    [
        ("blocked", "", "", "success_width_band_m = 0.000001\n"),
        ("too_uncertain", "", "extrinsic_sigma_t_m = 0.1", ""),
        ("unreachable", "", "", "[executor.scene]\ntable_max_xyz_m = [1.0, 0.7, 0.25]\n"),
        ("missed", "", "calib_error_xyz_m = [0.25, 0.0, 0.0]", ""),
        ("dropped", "finger_lateral_friction = 0.005", "", ""),
        ("no_plan", "", "", NO_PLAN),
    ],
)
def test_failure_class_is_reported_and_retried(tmp_path, failure, sim, camera, executor):
    s = run_up(tmp_path, (BOX % (sim, camera)) + executor, base=None)
    assert s["result"] == "failed", s["_log"]
    first = s["attempt_failures"][0]
    assert first["class"] == failure, (s["attempt_failures"], s["_log"])
    assert s["attempts"] == 2 and s["states"].count("attempt_failed") == 2, s["states"]
    # the retry meets the same constructed cause (a dropped box may lie differently after it)
    if failure != "dropped":
        assert s["reason"] == failure, (s["reason"], s["executor_detail"])
