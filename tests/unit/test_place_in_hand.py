"""The place with the held object seen in the hand at the pre-place, and a descent that stops
short (the real pick sequence on the fake robot, whose held object moves with the hand)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from grasp_executor.in_hand import in_hand_offset
from messages.se3 import inv, make_T, rot_x, rot_z
from tests.support.fake_robot import Script
from tests.support.pick_rig import BOX_T_BO, fast_cfg, planning_scene, run_pick

SLIP_25MM = make_T(t=(0.0, 0.025, 0.0))  # the box 25 mm off in the hand, along its y_o


def _info(run) -> dict:
    assert run.rc == 0, run.failures()
    return json.loads(run.final.detail)


def test_a_grasp_that_slipped_in_the_hand_is_set_down_where_it_was_seen():
    """Seen 25 mm off in the hand at the pre-place: the descent is planned from the grasp as
    seen, and the box lands at the place pose (the fake lets it go where the hand is)."""
    run = run_pick(Script(T_bo=BOX_T_BO, in_hand_slip=SLIP_25MM))
    info = _info(run)
    ih = info["in_hand"]
    assert ih["seen"] and ih["verdict"] == "slipped" and ih["applied"] == "pose"
    assert ih["offset_mm"] == pytest.approx(25.0, abs=0.1) and ih["offset_deg"] == pytest.approx(
        0.0, abs=0.01
    )
    assert info["place_error_mm"] < 1.0 and run.failures() == []
    x, y, _ = run.robot.cfg.place_xyz_m
    np.testing.assert_allclose(run.robot.T_bo[:2, 3], (x, y), atol=1e-3)
    # the descent ends with the hand where the box, held as seen, is at the place pose
    placing = [P for st, P, _ in run.robot.trajectories if st == "placing"]
    T_obj = planning_scene().fk(placing[1][-1]) @ inv(run.robot.grasp_poses[run.final.grasp_id]) @ SLIP_25MM
    np.testing.assert_allclose(T_obj[:2, 3], (x, y), atol=1e-3)


def test_without_the_check_the_slipped_grasp_is_misplaced():
    """The same slip, the check turned off: set down as grasped, 25 mm off, and "misplaced"."""
    run = run_pick(
        Script(T_bo=BOX_T_BO, in_hand_slip=SLIP_25MM), fast_cfg(in_hand_check_s=0.0, max_attempts=1)
    )
    assert run.rc == 1 and "checking_in_hand" not in run.states
    ((cls, reason),) = run.failures()
    assert cls == "misplaced" and "25.0 mm" in reason, reason


@pytest.mark.parametrize(
    ("slip", "verdict"),
    [
        (make_T(t=(0.0, 0.002, 0.0)), "within_noise"),  # 2 mm under a 1 mm std sighting: noise
        (make_T(t=(0.0, 0.06, 0.0)), "distrusted"),  # 60 mm: a registration gone wrong
    ],
)
def test_a_sighting_within_its_noise_or_beyond_a_slip_leaves_the_plan(slip, verdict):
    run = run_pick(Script(T_bo=BOX_T_BO, in_hand_slip=slip))
    ih = (info := _info(run))["in_hand"] if run.rc == 0 else None
    if verdict == "within_noise":
        assert ih["verdict"] == verdict and ih["applied"] == "none"
        assert info["place_error_mm"] == pytest.approx(2.0, abs=0.1)
    else:  # set down as grasped: 60 mm off, misplaced, then picked again from where it lies
        assert run.failures()[0][0] == "misplaced"


def test_the_held_object_not_seen_at_the_pre_place_is_set_down_as_grasped():
    run = run_pick(Script(T_bo=BOX_T_BO, silent_states=("checking_in_hand",)))
    info = _info(run)
    assert info["in_hand"] == {"checked": True, "seen": False} and info["place_error_mm"] == 0.0
    t_in = [s.stamp_s for s in run.robot.statuses if s.state == "checking_in_hand"]
    t_after = [s.stamp_s for s in run.robot.statuses if s.state == "placing" and s.stamp_s >= t_in[0]]
    assert t_after[0] - t_in[0] == pytest.approx(run.robot.cfg.in_hand_check_s, abs=0.2)


def test_a_descent_that_stops_short_sets_the_object_down_there():
    """The descent halted for running over its time (the held object met the table early: assets
    mug at 1489411 failed there with the mug in the hand): it is let go where the arm stopped, the
    hand backs out along its approach from there, and the place is checked."""
    run = run_pick(Script(T_bo=BOX_T_BO, trajectories={("placing", 1): "overrun"}))
    info = _info(run)
    assert "planned" in info["descent_stopped_short"] and run.robot.halts == ["overrun"]
    assert run.failures() == [] and info["place_error_mm"] == 0.0
    placing = [P for st, P, _ in run.robot.trajectories if st == "placing"]
    assert len(placing) == 3  # transit, descent (halted), the retreat from where it stopped
    fk = planning_scene().fk
    T_stop, T_out = fk(placing[2][0]), fk(placing[2][-1])
    back = inv(T_stop) @ T_out  # along -z_g by the pre-grasp offset
    np.testing.assert_allclose(back[:3, 3], (0.0, 0.0, -run.robot.cfg.pregrasp_offset_m), atol=2e-3)
    # opened before the retreat
    grips = [w for st, w in run.robot.grips if st == "placing"]
    assert grips == [run.robot.cfg.gripper_open_width_m]


def test_in_hand_offset_verdicts_and_inputs():
    T_og = make_T(rot_x(np.pi), (0.0, 0.0, 0.01))
    T_bg = make_T(t=(0.5, 0.0, 0.2))
    T_bo = T_bg @ inv(T_og)
    cov = np.diag([1e-4] * 3 + [1e-6] * 3)  # 10 mrad, 1 mm
    kw = {"max_t_m": 0.04, "max_r_rad": 0.6}
    assert in_hand_offset(T_og, T_bg, T_bo, cov, **kw).verdict == "within_noise"
    off = in_hand_offset(T_og, T_bg, T_bo @ make_T(t=(0.01, 0.0, 0.0)), cov, **kw)
    assert off.verdict == "slipped" and off.offset_m == pytest.approx(0.01)
    np.testing.assert_allclose(T_bg @ inv(off.T_og_seen), T_bo @ make_T(t=(0.01, 0.0, 0.0)), atol=1e-12)
    assert in_hand_offset(T_og, T_bg, T_bo @ make_T(rot_x(0.1)), cov, **kw).verdict == "slipped"
    assert in_hand_offset(T_og, T_bg, T_bo @ make_T(rot_x(0.7)), cov, **kw).verdict == "distrusted"
    assert in_hand_offset(T_og, T_bg, T_bo @ make_T(t=(0.05, 0, 0)), cov, **kw).verdict == "distrusted"
    # a turn that maps a symmetric object onto itself is no slip, about a continuous axis too
    half_turn = make_T(rot_z(np.pi))
    flipped = T_bo @ half_turn @ make_T(t=(0.01, 0.0, 0.0))
    assert in_hand_offset(T_og, T_bg, T_bo @ half_turn, cov, **kw).verdict == "distrusted"
    off = in_hand_offset(T_og, T_bg, flipped, cov, **kw, symmetries=(half_turn,))
    assert off.verdict == "slipped" and off.offset_m == pytest.approx(0.01) and off.angle_rad < 1e-9
    spun = in_hand_offset(T_og, T_bg, T_bo @ make_T(rot_z(0.3)), cov, **kw, axis=np.array([0.0, 0.0, 1.0]))
    assert spun.verdict == "within_noise" and spun.angle_rad < 1e-9
    with pytest.raises(ValueError, match="6x6"):
        in_hand_offset(T_og, T_bg, T_bo, np.eye(3), **kw)


@pytest.mark.parametrize(
    ("field", "value"),
    [("in_hand_check_s", -1.0), ("max_in_hand_correction_m", 0.0), ("max_in_hand_correction_rad", 4.0)],
)
def test_in_hand_config_is_checked(field, value):
    with pytest.raises(ValueError, match=field):
        fast_cfg(**{field: value})
