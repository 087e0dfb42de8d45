"""The real pick sequence (grasp_executor.attempts / pick) on a scripted fake robot.

Each failure class is constructed in the fake world (tests/support/fake_robot.py) and run
through the real selection, planning scene, OMPL, closed-loop approach and place planning;
only the robot, the estimator and the clock are scripted. The end-to-end counterparts through
the real processes are tests/integration/test_pick_failures.py (one per family).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from messages.camera_model import CameraConfig
from messages.scenario import ScenarioConfig
from messages.se3 import inv, make_T, rotation_angle_rad
from tests.support.configs import with_advanced, with_scenario
from tests.support.fake_robot import Close, Script
from tests.support.pick_rig import BOX_T_BO, FAST, big_cov, fast_cfg, planning_scene, run_pick

PICK_STATES = [
    "waiting_for_estimate",
    "planning",
    "pregrasp",
    "approach",
    "closing",
    "lifting",
    "checking",
    "placing",
    "checking_in_hand",  # at the pre-place: the held object seen
    "placing",
    "verifying_place",
]


#: the default scene seen by the fixed camera and a wrist camera (for the new-view cases)
WRIST_SCENARIO = ScenarioConfig(cameras=(CameraConfig(), CameraConfig(camera_id="wrist", mount="panda_hand")))


def _script(**kw) -> Script:
    return Script(T_bo=BOX_T_BO, **kw)


def test_success_publishes_every_state_in_order_and_places_the_box():
    run = run_pick()
    assert run.rc == 0, run.final
    assert run.states == ["starting", *PICK_STATES, "succeeded"]
    info = json.loads(run.final.detail)
    assert info["grasp_id"] == run.final.grasp_id and info["rise_mm"] == pytest.approx(150.0)
    assert info["place_error_mm"] == 0.0 and info["left_fingers_before_release"] == ""
    assert info["approach"]["closed_loop"] and info["approach"]["approach_steps"] >= 10
    assert set(info["stage_sim_s"]) == {"starting", *PICK_STATES}
    assert info["sim_time_to_success_s"] > 0 and "views" not in info
    assert all(s.attempt == 1 and s.object_id == "box_a" for s in run.robot.statuses[1:])
    # the committed grasp's P(success) in the pregrasp status, as the launcher reads it
    from tools.evaluation import committed_grasp

    pre = next(s for s in run.robot.statuses if s.state == "pregrasp")
    assert committed_grasp(pre)["p_success"] == pytest.approx(info["factors"]["p_success"], abs=1e-4)
    # open before the transit, close at the grasp, open at the place; the arm ends at home
    assert [w for _, w in run.robot.grips] == [0.08, 0.0, 0.08]
    assert [s for s, _ in run.robot.grips] == ["pregrasp", "closing", "placing"]
    np.testing.assert_allclose(run.robot.q, run.robot.cfg.home_q_rad, atol=1e-9)
    assert run.robot.halts == []


def _failed_once(run, failure: str) -> str:
    assert run.rc == 1, run.final
    assert run.failures()[0][0] == failure, run.failures()
    assert run.final.state == "failed" and run.final.last_error == failure
    return run.failures()[0][1]


@pytest.mark.parametrize(
    ("failure", "close", "in_reason"),
    [
        ("blocked", Close(width_m=0.07), "stopped at 70.0 mm"),
        ("missed", Close(width_m=0.0, contact=False), "closed to 0.0 mm"),
        ("missed", Close(contact=False), "no finger contact after closing"),
        ("slipped", Close(rises=False), "object rose 0.0 mm"),
        ("dropped", Close(lost_in="lifting"), "width fell to 0.0 mm during the lift"),
    ],
)
def test_grasp_failure_class(failure, close, in_reason):
    run = run_pick(_script(closes=(close,)), fast_cfg(max_attempts=1))
    assert in_reason in _failed_once(run, failure)
    assert "placing" not in run.states and run.robot.halts == []


def test_unverified_when_not_seen_after_the_lift_and_an_estimate_is_required():
    cfg = fast_cfg(max_attempts=1, lift_check_needs_estimate=True)
    run = run_pick(_script(silent_states=("checking",)), cfg)
    assert "not observed after the lift" in _failed_once(run, "unverified")


def test_not_seen_after_the_lift_is_held_by_the_gripper_and_placed():
    """A small object hidden by the hand after the lift: the width and contact say it is held;
    the place check re-perceives it on the table."""
    run = run_pick(_script(silent_states=("checking",)), fast_cfg(max_attempts=1))
    assert run.rc == 0, run.failures()
    assert "verifying_place" in run.states


def test_approach_refused_when_the_estimate_jumps():
    """The estimate moves 5 cm once the approach began: beyond max_error_translation_m (3 cm)."""
    run = run_pick(
        _script(estimate_offset=make_T(t=(0.05, 0.0, 0.0)), offset_from_state="approach"),
        fast_cfg(max_attempts=1),
    )
    assert "error_too_large" in _failed_once(run, "approach_refused")
    assert "closing" not in run.states


def test_an_estimate_that_moved_during_the_transit_is_corrected_from_the_plans_pregrasp():
    """The estimate moves 4 mm while the arm goes to the pre-grasp: the approach starts where the
    arm is (the plan's pre-grasp) and its first step corrects towards the newest estimate."""
    run = run_pick(
        _script(estimate_offset=make_T(t=(0.004, 0.0, 0.0)), offset_from_state="pregrasp"),
        fast_cfg(max_attempts=1),
    )
    assert run.rc == 0, run.failures()
    approach = json.loads(run.final.detail)["approach"]
    assert approach["closed_loop"] and approach["blind_steps"] == 0


def test_unreachable_object():
    run = run_pick(Script(T_bo=make_T(t=(1.3, 0.0, 0.055))), fast_cfg(max_attempts=1))
    assert "out_of_reach" in _failed_once(run, "unreachable")
    assert run.robot.trajectories == [] and run.robot.grips == [("attempt_failed", 0.08)]  # recovery opens


def test_too_uncertain_estimate():
    run = run_pick(_script(cov_bo=lambda n: big_cov(0.05)), fast_cfg(max_attempts=1))
    assert "estimate_too_uncertain" in _failed_once(run, "too_uncertain")
    assert "pregrasp" not in run.states


def test_no_plan_when_ompl_finds_no_transit():
    from grasp_executor.config import OmplPlannerConfig

    planner = OmplPlannerConfig(time_limit_s=0.0001, try_straight_line=False, max_attempts=1)
    cfg = fast_cfg(max_attempts=1)  # every transit fails: the search resumes until its IK budget
    sel = dataclasses.replace(cfg.advanced.selection, max_ik_calls=40)
    run = run_pick(_script(), with_advanced(cfg, planner=planner, selection=sel))
    assert "transit_no_plan" in _failed_once(run, "no_plan")


def test_too_uncertain_waits_for_five_more_observations_then_succeeds():
    """Refused at 3 fused observations; the retry selects only once 5 more are fused (the
    covariance is small from 8 on)."""
    cov = lambda n: big_cov(0.05) if n < 8 else big_cov(0.001, 0.003)  # noqa: E731
    run = run_pick(_script(cov_bo=cov), fast_cfg(max_attempts=2))
    assert run.rc == 0, run.failures()
    assert [c for c, _ in run.failures()] == ["too_uncertain"]
    planning = [s.detail for s in run.robot.statuses if s.state == "planning"]
    assert planning[0].startswith("estimate: 3 fused") and planning[1].startswith("estimate: 8 fused")
    assert json.loads(run.final.detail)["observations_fused_before_grasp"] == 8


def test_the_last_attempt_after_too_uncertain_ones_takes_the_best_grasp_above_the_last_resort():
    """The covariance stays at 10 mm (the best box grasp at P 0.73) however many observations are
    fused: refused twice at 0.9, the third and last attempt takes a grasp down to 0.5."""
    run = run_pick(_script(cov_bo=lambda n: big_cov(0.010, 0.02)), fast_cfg(max_attempts=3))
    assert run.rc == 0, run.failures()
    assert [c for c, _ in run.failures()] == ["too_uncertain", "too_uncertain"]
    planning = [s.detail for s in run.robot.statuses if s.state == "planning"]
    assert ["last attempt" in d for d in planning] == [False, False, True]
    info = json.loads(run.final.detail)
    assert info["min_p_success"] == 0.5 and 0.5 <= info["factors"]["p_success"] < 0.9


def test_no_last_resort_when_it_is_turned_off_or_the_last_failure_was_another():
    cfg = fast_cfg(max_attempts=2)
    off = with_advanced(
        cfg, uncertainty=dataclasses.replace(cfg.advanced.uncertainty, last_resort_min_p_success=0.9)
    )
    run = run_pick(_script(cov_bo=lambda n: big_cov(0.010, 0.02)), off)
    assert [c for c, _ in run.failures()] == ["too_uncertain", "too_uncertain"]
    # a grasp that failed when executed (blocked), then a too-uncertain estimate: strict
    run = run_pick(
        _script(
            closes=(Close(width_m=0.07),),
            cov_bo=lambda n: big_cov(0.001, 0.003) if n < 8 else big_cov(0.010, 0.02),
        ),
        fast_cfg(max_attempts=2),
    )
    assert [c for c, _ in run.failures()] == ["blocked", "too_uncertain"]


def test_the_last_resort_threshold_is_checked():
    from grasp_executor.config import UncertaintyConfig

    with pytest.raises(ValueError, match="last_resort_min_p_success"):
        UncertaintyConfig(min_p_success=0.8, last_resort_min_p_success=0.85)
    with pytest.raises(ValueError, match="last_resort_min_p_success"):
        UncertaintyConfig(last_resort_min_p_success=-0.1)


def test_a_failed_grasp_is_retried_after_recovering():
    run = run_pick(_script(closes=(Close(width_m=0.0, contact=False), Close())), fast_cfg(max_attempts=3))
    assert run.rc == 0, run.failures()
    assert [c for c, _ in run.failures()] == ["missed"]
    i = run.states.index("attempt_failed")
    assert run.states[i + 1 :] == [*PICK_STATES, "succeeded"]
    assert run.final.attempt == 2
    # recovery: open the hand, then home, both while "attempt_failed"
    recovery = [w for s, w in run.robot.grips if s == "attempt_failed"]
    assert recovery == [0.08]
    home = [P[-1] for s, P, _ in run.robot.trajectories if s == "attempt_failed"]
    np.testing.assert_allclose(home[-1], run.robot.cfg.home_q_rad, atol=1e-9)


@pytest.mark.parametrize(
    ("close", "failure"),
    [(Close(width_m=0.07), "blocked"), (Close(width_m=0.0, contact=False), "missed")],
)
def test_a_failed_grasp_opens_and_backs_out_along_the_approach_before_going_home(close, failure):
    """Closed on something wider, or on nothing: the hand opens where it is, then backs out
    straight along -z_g by the pre-grasp offset (the approach reversed), then goes home; no
    joint-space move leaves the grasp pose with the fingers at the object."""
    run = run_pick(_script(closes=(close,)), fast_cfg(max_attempts=1))
    assert _failed_once(run, failure)
    after = [k for s, k in run.robot.commands if s == "attempt_failed"]
    assert after == ["gripper", "trajectory", "trajectory"]  # open, retreat, home
    assert [w for s, w in run.robot.grips if s == "attempt_failed"] == [0.08]
    retreat, home = (P for s, P, _ in run.robot.trajectories if s == "attempt_failed")
    scene = planning_scene()
    T0, T1 = scene.fk(retreat[0]), scene.fk(retreat[-1])
    back = inv(T0) @ T1  # in the grasp frame at the start: straight back along -z_g
    np.testing.assert_allclose(back[:3, 3], [0.0, 0.0, -run.robot.cfg.pregrasp_offset_m], atol=1e-3)
    assert rotation_angle_rad(back[:3, :3]) < 1e-2
    for q in retreat:  # every waypoint on the line
        d = (inv(T0) @ scene.fk(q))[:3, 3]
        assert np.hypot(d[0], d[1]) < 2e-3
    np.testing.assert_allclose(home[-1], run.robot.cfg.home_q_rad, atol=1e-9)


def test_a_failure_away_from_the_object_goes_home_without_a_retreat():
    run = run_pick(_script(cov_bo=lambda n: big_cov(0.05)), fast_cfg(max_attempts=1))
    assert run.failures()[0][0] == "too_uncertain"
    # the hand opens; the arm, at home for the planning, has nowhere to back out to (or go)
    assert [k for s, k in run.robot.commands if s == "attempt_failed"] == ["gripper"]


def test_the_budget_runs_out_with_the_same_cause():
    run = run_pick(_script(closes=(Close(width_m=0.07),)), fast_cfg(max_attempts=2))
    assert [c for c, _ in run.failures()] == ["blocked", "blocked"]
    assert run.final.detail.startswith("2 attempt(s): stopped at 70.0 mm")


def test_dropped_in_transit_to_the_place_is_retried():
    run = run_pick(_script(closes=(Close(lost_in="placing"), Close())), fast_cfg(max_attempts=2))
    assert run.rc == 0, run.failures()
    ((cls, reason),) = run.failures()
    assert cls == "dropped" and "the transit to the place" in reason and "contact False" in reason


def test_a_place_interrupted_with_the_object_in_the_hand_is_planned_again_from_where_it_stopped():
    """Joint states that stop arriving on the way to the place halt the arm with the object held;
    with fresh states again the place is planned from where the arm stopped and completed (no new
    attempt: the object never left the hand). A rejected descent likewise, and a halt on the way
    home after the release: the move home is sent again from where the arm stopped."""
    script = {
        ("placing", 0): "stale_joints",
        ("placing", 2): "rejected",
        ("verifying_place", 0): "stale_joints",
    }
    run = run_pick(_script(trajectories=script))
    assert run.rc == 0, run.failures()
    assert run.failures() == [] and run.states.count("attempt_failed") == 0
    info = json.loads(run.final.detail)
    assert info["place_resumed_after"] == ["stale_joint_state", "trajectory_rejected", "stale_joint_state"]
    assert len(run.robot.halts) == 2 and info["place_error_mm"] == 0.0
    # transit (halted), transit again, descent (rejected), the descent again from there (no
    # transit left), retreat; home (halted), home again
    moves = [st for st, _, _ in run.robot.trajectories]
    assert moves.count("placing") == 5 and moves.count("verifying_place") == 2, moves
    np.testing.assert_allclose(run.robot.q, run.robot.cfg.home_q_rad, atol=1e-9)


def test_a_descent_halted_with_the_object_at_the_table_goes_on():
    """A halt for late joint states in the descent (box_a at 5b0bf8b: the held box at the table,
    every fresh place plan refused as starting in collision): the rest of the descent is planned
    from where the arm stopped and the place completes, no new attempt."""
    run = run_pick(_script(trajectories={("placing", 1): "stale_joints"}))
    assert run.rc == 0, run.failures()
    assert run.failures() == [] and run.states.count("attempt_failed") == 0
    info = json.loads(run.final.detail)
    assert info["place_resumed_after"] == ["stale_joint_state"] and info["place_error_mm"] == 0.0
    # transit, descent (halted), the rest of the descent from where it stopped (no transit left:
    # nothing is sent for it), retreat
    placing = [P for st, P, _ in run.robot.trajectories if st == "placing"]
    assert len(placing) == 4, [len(P) for P in placing]
    assert not np.allclose(placing[2][0], placing[1][0], atol=1e-4)  # it had moved on when halted
    np.testing.assert_allclose(placing[2][-1], placing[1][-1], atol=1e-3)  # down to the same place


def test_a_lift_interrupted_with_the_object_in_the_hand_resumes():
    """A halt for late joint states mid-lift holds the object in the air: with fresh states the
    lift goes on from where the arm stopped, with no failed attempt (whose recovery would open
    the hand over the table)."""
    run = run_pick(_script(trajectories={("lifting", 0): "stale_joints"}))
    assert run.rc == 0, run.failures()
    assert run.failures() == [] and run.states.count("attempt_failed") == 0
    assert len(run.robot.halts) == 1
    assert [st for st, _, _ in run.robot.trajectories].count("lifting") == 2
    assert run.states.count("lifting") == 2  # published again after the halt


def test_a_place_interrupted_again_and_again_fails_without_a_new_attempt():
    """PLACE_RESUMES (3) resumes, then the failure stands; the object in the hand: no new attempt."""
    from grasp_executor.pick import PLACE_RESUMES

    rejected = {("placing", n): "rejected" for n in range(PLACE_RESUMES + 1)}
    run = run_pick(_script(trajectories=rejected), fast_cfg(max_attempts=3))
    assert _failed_once(run, "trajectory_rejected") == "scripted rejection"
    assert [st for st, _, _ in run.robot.trajectories].count("placing") == PLACE_RESUMES + 1


def test_a_status_that_overtakes_the_joint_states_is_waited_out():
    """Joint states 0.1 s late, command statuses on time: after each trajectory the executor waits
    for a joint state of the arm at rest before it reads where the arm is (the approach once began
    from a state 42 mm short of the pre-grasp and the executor died on the ValueError)."""
    run = run_pick(_script(joint_lag_s=0.1))
    assert run.rc == 0, run.failures()
    assert run.failures() == [] and run.robot.halts == []


def test_a_command_refused_as_stale_is_sent_again():
    """The driver refuses a command that arrived too late (nothing was done): the release at the
    place and a transit are sent again, the pick goes on (once in 56 bench trials the release
    was refused so and the place failed)."""
    run = run_pick(_script(grippers={("placing", 0): "stale"}, trajectories={("pregrasp", 0): "stale"}))
    assert run.rc == 0, run.failures()
    assert run.failures() == []
    assert [s for s, _ in run.robot.grips].count("placing") == 2
    assert [s for s, _, _ in run.robot.trajectories].count("pregrasp") == 2


def test_misplaced_is_picked_again_from_where_it_lies():
    """Set down 5 cm from the place position: the object lies on the table, released, so the next
    attempt picks it from there and places it again; every attempt misplacing it uses up the budget."""
    run = run_pick(_script(place_offset_m=(0.05, 0.0), offset_places=1), fast_cfg(max_attempts=3))
    assert run.rc == 0, run.failures()
    ((cls, reason),) = run.failures()
    assert cls == "misplaced" and reason.startswith("object 50.0 mm from the place position > 20 mm")
    assert run.states.count("verifying_place") == 2 and run.states[-1] == "succeeded"
    assert json.loads(run.final.detail)["place_error_mm"] == 0.0
    run = run_pick(_script(place_offset_m=(0.05, 0.0)), fast_cfg(max_attempts=2))
    assert run.rc == 1 and [c for c, _ in run.failures()] == ["misplaced"] * 2
    assert run.final.detail.startswith("2 attempt(s)")
    assert run.states[-3:] == ["verifying_place", "attempt_failed", "failed"]


def test_no_place_plan_is_not_retried():
    run = run_pick(_script(), with_scenario(fast_cfg(max_attempts=3), place_xyz_m=(1.5, 0.0, 0.055)))
    assert "place pose out of reach" in _failed_once(run, "no_place_plan")
    assert run.states.count("attempt_failed") == 1


def test_too_uncertain_then_a_wrist_view_then_success():
    """With a wrist camera the retry first moves to the next-best view and waits for its
    observations to be fused (new_view before any other motion of the second attempt)."""
    cov = lambda n: big_cov(0.05) if n < 8 else big_cov(0.001, 0.003)  # noqa: E731
    run = run_pick(
        _script(cov_bo=cov, wrist_camera=True),
        fast_cfg(max_attempts=2, scenario=WRIST_SCENARIO, wrist_camera_id="wrist"),
    )
    assert run.rc == 0, run.failures()
    s = run.states
    assert s.index("attempt_failed") < s.index("new_view") < s.index("pregrasp"), s
    view = json.loads(run.final.detail)["views"][0]
    assert view["view_absorbed"] and len(view["std_g_after"]) == 6, view
    # to the view, then (recovering) home, before the second attempt's transit
    moves = [st for st, _, _ in run.robot.trajectories]
    assert moves[: moves.index("pregrasp")] == ["new_view", "new_view"], moves


def test_a_trajectory_whose_start_the_driver_rejected_is_sent_again_from_the_resting_arm():
    """The driver rejects a start off its current state (the arm was still moving when it was
    read): the executor waits for the arm to rest and sends it again, twice at most."""
    run = run_pick(
        _script(trajectories={("pregrasp", 0): "start_rejected", ("lifting", 0): "start_rejected"})
    )
    assert run.rc == 0, run.final
    sent = [s for s, _, _ in run.robot.trajectories]
    assert sent.count("pregrasp") == 2 and sent.count("lifting") == 2
    rejected = {(k, n): "start_rejected" for k in ("pregrasp",) for n in range(3)}
    run = run_pick(_script(trajectories=rejected))  # three in a row: the attempt fails, the next one picks
    failed = [s for s in run.robot.statuses if s.state == "attempt_failed"]
    assert [s.last_error for s in failed] == ["trajectory_rejected"] and run.rc == 0
    assert [s for s, _, _ in run.robot.trajectories].count("pregrasp") == 4


def test_a_grasp_that_failed_is_not_chosen_again_nor_its_neighbours():
    """Each attempt that closes on something wider leaves its grasp (and the grasps within 6 mm
    and 20 deg of it, under the box's symmetries) out of the next selection."""
    from grasp_executor.planner import FAILED_NEIGHBOUR_M, FAILED_NEIGHBOUR_RAD, ScenePlanner

    run = run_pick(_script(closes=(Close(width_m=0.07),)), fast_cfg(max_attempts=3))
    assert [c for c, _ in run.failures()] == ["blocked"] * 3
    chosen = [s.grasp_id for s in run.robot.statuses if s.state == "pregrasp"]
    assert len(chosen) == 3 and len(set(chosen)) == 3, chosen
    planner = ScenePlanner(FAST)
    by_id = {g.grasp_id: g for g in planner.grasps}
    syms = [np.eye(4), *planner.model.symmetries]
    for i, a in enumerate(chosen):
        for b in chosen[i + 1 :]:
            Ta = by_id[a].T_og
            for S in syms:
                Tb = S @ by_id[b].T_og
                near_t = np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]) <= FAILED_NEIGHBOUR_M
                ang = np.arccos(np.clip(0.5 * (np.trace(Ta[:3, :3].T @ Tb[:3, :3]) - 1.0), -1, 1))
                assert not (near_t and ang <= FAILED_NEIGHBOUR_RAD), (a, b)


def test_an_approach_the_arm_could_not_finish_leaves_that_grasp_out():
    """An approach halted "overrun" (the hand stopped against something on the way in: assets mug
    at 5b0bf8b chose one grasp in all three attempts, each approach halted) leaves its grasp out
    of the next selection; an overrun on the way to the pre-grasp does not (nothing touched)."""
    run = run_pick(_script(trajectories={("approach", 0): "crawl"}), fast_cfg(max_attempts=2))
    assert run.rc == 0, run.failures()
    assert [c for c, _ in run.failures()] == ["overrun"]
    chosen = [s.grasp_id for s in run.robot.statuses if s.state == "pregrasp"]
    assert len(chosen) == 2 and chosen[0] != chosen[1], chosen
    run = run_pick(_script(trajectories={("pregrasp", 0): "overrun"}), fast_cfg(max_attempts=2))
    assert run.rc == 0 and [c for c, _ in run.failures()] == ["overrun"]
    chosen = [s.grasp_id for s in run.robot.statuses if s.state == "pregrasp"]
    assert len(chosen) == 2 and chosen[0] == chosen[1], chosen


def test_when_every_grasp_left_failed_they_are_tried_again():
    from grasp_executor.planner import ScenePlanner

    planner = ScenePlanner(FAST)
    for g in planner.grasps:
        planner.grasp_failed(g, "blocked")
    assert planner.grasps_for(BOX_T_BO) == planner._usable_at(BOX_T_BO)
