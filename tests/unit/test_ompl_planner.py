"""OMPL joint-space planning in the executor's planning scene: obstacles, failures, limits, seeds.

Pick scene: box_a on the table at (0.5, -0.3), a 0.30 m tall 5 x 5 cm box ("tall") at
(0.5, -0.15) between it and the arm; start = the ready pose, goal = a top-down pre-grasp
0.10 m over box_a. The straight joint-space segment between them hits "tall".
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from grasp_executor.config import ExecutorConfig
from grasp_executor.motion import joint_path_collision_free
from grasp_executor.ompl_planner import (
    PLAN_STATUSES,
    PLANNERS,
    OmplPlannerConfig,
    path_length_rad,
    plan_and_time,
    plan_joint_path,
)
from grasp_executor.planning_scene import PlanningScene
from messages.hardware import PANDA_AMAX_RAD_S2, PANDA_VMAX_RAD_S
from messages.objects import load_object_model
from messages.se3 import make_T, rot_x

CFG = ExecutorConfig()
W_OPEN = CFG.gripper_open_width_m
FINE_RAD = 0.005  # max joint step of the tests' own dense path checks
HOME = np.asarray(CFG.home_q_rad)


@pytest.fixture(scope="module")
def model():
    return load_object_model("box_a")


@pytest.fixture(scope="module")
def pick(model):
    """(scene, q_pregrasp) for the pick scene described in the module docstring."""
    sc = PlanningScene(CFG)
    sc.set_object("box_a", model, make_T(t=(0.5, -0.3, 0.055)))
    sc.set_box("tall", (0.05, 0.05, 0.30), make_T(t=(0.5, -0.15, 0.15)))
    T_pre = make_T(rot_x(math.pi), (0.5, -0.3, 0.11 - 0.025 + CFG.pregrasp_offset_m))
    q_pre = sc.ik(T_pre, HOME, accept=lambda q: not sc.in_collision(q, W_OPEN))
    assert q_pre is not None
    yield sc, q_pre
    sc.close()


@pytest.fixture(scope="module")
def fenced():
    """A scene where the arm must squeeze past tall fences (a hard, slow problem)."""
    sc = PlanningScene(CFG)
    length = 1.5
    for name, x in (("fence_front", 0.15 + length / 2), ("fence_back", -0.2 - length / 2)):
        sc.set_box(name, (length, 0.02, 2.0), make_T(t=(x, 0.0, 1.0)))
    yield sc
    sc.close()


def _line_states(q_a, q_b, step_rad=FINE_RAD):
    n = max(1, math.ceil(float(np.max(np.abs(q_b - q_a))) / step_rad))
    return [q_a + s * (q_b - q_a) for s in np.linspace(0.0, 1.0, n + 1)]


def _assert_path_free(scene, W, width=W_OPEN, ignore=None):
    """Every state at FINE_RAD along every segment: within limits and collision-free."""
    assert W.ndim == 2 and W.shape[1] == 7 and len(W) >= 2
    for a, b in zip(W[:-1], W[1:], strict=True):
        for q in _line_states(a, b):
            assert scene.within_limits(q, tol_rad=1e-12)
            assert not scene.collisions(q, width, ignore), q


def _first_colliding_on_line(scene, q_a, q_b):
    for q in _line_states(q_a, q_b):
        if scene.in_collision(q, W_OPEN):
            return q
    raise AssertionError("straight line is collision-free")


# -- config ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("planner", "rrt_magic"),
        ("time_limit_s", 0.0),
        ("time_limit_s", float("nan")),
        ("max_attempts", 0),
        ("validity_resolution_rad", 0.0),
        ("validity_resolution_rad", 1.0),
        ("range_rad", -0.1),
        ("simplify_time_s", -1.0),
        ("simplify_max_rounds", 0),
        ("simplify_min_gain", 1.0),
        ("final_check_resolution_rad", 0.0),
        ("seed", -1),
    ],
)
def test_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        OmplPlannerConfig(**{field: value})


def test_config_defaults():
    cfg = OmplPlannerConfig()
    assert cfg.planner == "rrtconnect" and cfg.seed >= 1


# -- planning -------------------------------------------------------------------------------
def test_plans_around_obstacle(pick):
    sc, q_pre = pick
    assert not joint_path_collision_free(sc, HOME, q_pre, FINE_RAD, W_OPEN)
    hit = sc.collisions(_first_colliding_on_line(sc, HOME, q_pre), W_OPEN)
    assert any(other == "tall" for _, other, _ in hit)
    r = plan_joint_path(sc, HOME, q_pre, W_OPEN, OmplPlannerConfig())
    assert r.ok and r.status in PLAN_STATUSES, r.reason
    W = r.waypoints_q
    assert np.array_equal(W[0], HOME) and np.array_equal(W[-1], q_pre)
    assert len(W) >= 3  # the straight segment collides, so at least one via point
    _assert_path_free(sc, W)
    assert r.path_length_rad == pytest.approx(path_length_rad(W))
    assert r.path_length_rad > float(np.linalg.norm(q_pre - HOME))
    assert r.n_states_raw >= len(W) >= 3 and r.attempts >= 1 and r.n_validity_checks > 0
    assert r.planning_time_s >= r.solve_time_s + r.simplify_time_s > 0
    assert r.planner == "rrtconnect"


def test_straight_line_when_free(pick):
    sc, q_pre = pick
    q_goal = HOME + np.array([0.3, 0.1, -0.2, 0.2, 0.0, 0.1, -0.3])
    r = plan_joint_path(sc, HOME, q_goal, W_OPEN)
    assert r.ok and len(r.waypoints_q) == 2 and "straight" in r.reason
    assert r.n_validity_checks == 0 and r.attempts == 0  # OMPL never ran
    r2 = plan_joint_path(sc, HOME, q_goal, W_OPEN, OmplPlannerConfig(try_straight_line=False))
    assert r2.ok and r2.attempts >= 1
    _assert_path_free(sc, r2.waypoints_q)


@pytest.mark.parametrize("planner", sorted(PLANNERS))
def test_every_planner_is_wired(pick, planner):
    """Each planner solves a short free-space query (no straight-line shortcut).

    1 s: the anytime planners use all of it; the unidirectional ones (rrt, kpiece) need
    a goal-biased sample, ~0.3 s here, more when the machine is busy.
    """
    sc, _ = pick
    q_goal = HOME + np.array([0.25, -0.1, 0.1, 0.15, 0.0, -0.1, 0.2])
    cfg = OmplPlannerConfig(planner=planner, time_limit_s=1.0, try_straight_line=False)
    r = plan_joint_path(sc, HOME, q_goal, W_OPEN, cfg)
    assert r.ok, r.reason
    assert r.planner == planner
    _assert_path_free(sc, r.waypoints_q)


def test_ignore_object_allows_finger_contact(pick):
    """Goal with the fingers closed into box_a: invalid unless box_a is ignored."""
    sc, q_pre = pick
    T_grasp = make_T(rot_x(math.pi), (0.5, -0.3, 0.11 - 0.025))
    w = 0.06  # < box width 0.07 along the closing axis: the pads overlap the box
    q_g = sc.ik(T_grasp, q_pre, accept=lambda q: not sc.in_collision(q, w, "box_a"))
    assert q_g is not None
    r = plan_joint_path(sc, q_pre, q_g, w)
    assert r.status == "goal_invalid" and "finger" in r.reason and "box_a" in r.reason
    r = plan_joint_path(sc, q_pre, q_g, w, ignore_object="box_a")
    assert r.ok, r.reason
    _assert_path_free(sc, r.waypoints_q, w, "box_a")


# -- failures -------------------------------------------------------------------------------
def test_start_and_goal_in_collision_say_what_collides(pick):
    sc, q_pre = pick
    q_bad = _first_colliding_on_line(sc, HOME, q_pre)
    links = {a for a, other, _ in sc.collisions(q_bad, W_OPEN) if other == "tall"}
    r = plan_joint_path(sc, q_bad, q_pre, W_OPEN)
    assert r.status == "start_invalid" and not r.ok
    assert r.reason.startswith("start in collision") and "tall" in r.reason
    assert any(link in r.reason for link in links)
    assert r.waypoints_q.shape == (0, 7) and r.path_length_rad == 0.0
    r = plan_joint_path(sc, HOME, q_bad, W_OPEN)
    assert r.status == "goal_invalid" and r.reason.startswith("goal in collision") and "tall" in r.reason


def test_outside_joint_limits_is_reported(pick):
    sc, q_pre = pick
    q_out = q_pre.copy()
    q_out[3] = sc.joint_upper_rad[3] + 0.3  # joint 4's upper limit is 0 rad
    r = plan_joint_path(sc, HOME, q_out, W_OPEN)
    assert r.status == "goal_invalid"
    assert "outside joint limits" in r.reason and "joint 4" in r.reason
    r = plan_joint_path(sc, q_out, HOME, W_OPEN)
    assert r.status == "start_invalid" and "joint 4" in r.reason


def test_a_start_a_hair_past_a_limit_is_put_on_it(pick):
    """A measured joint at its limit may read 1e-5 rad past it: planned from the limit itself;
    0.01 rad past is still refused."""
    from grasp_executor.planning_scene import LIMIT_SLACK_RAD

    sc, _ = pick
    q = HOME.copy()
    q[6] = sc.joint_upper_rad[6] + 1e-5  # the flange turned to its limit
    r = plan_joint_path(sc, q, HOME, W_OPEN)
    assert r.ok, r.reason
    assert r.waypoints_q[0][6] == pytest.approx(sc.joint_upper_rad[6], abs=1e-12)
    q[6] = sc.joint_upper_rad[6] + 10 * LIMIT_SLACK_RAD
    assert plan_joint_path(sc, q, HOME, W_OPEN).status == "start_invalid"


def test_timeout_reported(fenced):
    """Squeezing past the fences takes RRT-Connect > 1.4 s here; 0.2 s is not enough."""
    q_s, q_g = HOME.copy(), HOME.copy()
    q_s[0], q_g[0] = -1.6, 1.6
    assert not fenced.collisions(q_s, W_OPEN) and not fenced.collisions(q_g, W_OPEN)
    assert not joint_path_collision_free(fenced, q_s, q_g, FINE_RAD, W_OPEN)
    cfg = OmplPlannerConfig(time_limit_s=0.2, max_attempts=2)
    r = plan_joint_path(fenced, q_s, q_g, W_OPEN, cfg)
    assert r.status == "timeout" and not r.ok
    assert "rrtconnect" in r.reason and "limit 0.2 s" in r.reason and "2 attempts" in r.reason
    assert r.attempts == 2 and r.solve_time_s >= 0.4
    assert r.waypoints_q.shape == (0, 7)


def test_bad_arguments_raise(pick):
    sc, q_pre = pick
    with pytest.raises(ValueError, match="q_start"):
        plan_joint_path(sc, HOME[:6], q_pre, W_OPEN)
    with pytest.raises(ValueError, match="q_goal"):
        plan_joint_path(sc, HOME, np.full(7, np.nan), W_OPEN)
    with pytest.raises(ValueError, match="finger_width_m"):
        plan_joint_path(sc, HOME, q_pre, 0.2)
    with pytest.raises(ValueError, match="ignore_object"):
        plan_joint_path(sc, HOME, q_pre, W_OPEN, ignore_object="nope")


# -- determinism ----------------------------------------------------------------------------
def test_same_seed_same_path(pick):
    sc, q_pre = pick
    # generous time limits: determinism holds only while neither limit is hit
    cfgs = [OmplPlannerConfig(seed=s, time_limit_s=30.0, simplify_time_s=30.0) for s in (7, 8, 7)]
    runs = [plan_joint_path(sc, HOME, q_pre, W_OPEN, c) for c in cfgs]
    assert all(r.ok for r in runs)
    a, b, c = (r.waypoints_q for r in runs)
    assert np.array_equal(a, c)  # same seed, with another plan in between
    assert runs[0].n_validity_checks == runs[2].n_validity_checks
    assert not np.array_equal(a, b)  # the seed matters


# -- time parameterisation ------------------------------------------------------------------
def test_plan_and_time_respects_limits(pick):
    sc, q_pre = pick
    tp = plan_and_time(sc, HOME, q_pre, W_OPEN, OmplPlannerConfig(seed=3))
    assert tp.ok, tp.plan.reason
    pos, t = tp.positions_q, tp.times_s
    W = tp.plan.waypoints_q
    vmax, amax = CFG.vmax_rad_s(), CFG.amax_rad_s2()
    assert np.allclose(vmax, CFG.velocity_fraction * np.asarray(PANDA_VMAX_RAD_S))
    assert np.allclose(amax, CFG.acceleration_fraction * np.asarray(PANDA_AMAX_RAD_S2))
    assert t[0] == 0.0 and np.all(np.diff(t) > 0) and tp.duration_s == t[-1]
    assert np.max(np.diff(t)) <= 1.0 / CFG.advanced.trajectory_rate_hz + 1e-12
    assert np.array_equal(pos[0], HOME) and np.array_equal(pos[-1], q_pre)
    v = np.diff(pos, axis=0) / np.diff(t)[:, None]
    a = 2.0 * (v[1:] - v[:-1]) / (t[2:] - t[:-2])[:, None]  # 2 f[t0,t1,t2] <= max |f''|
    assert np.all(np.abs(v) <= vmax * (1 + 1e-9))
    assert np.all(np.abs(a) <= amax * (1 + 1e-6))
    assert np.max(np.abs(v) / vmax) > 0.5  # and not needlessly slow
    for w in W:  # passes through every waypoint, so it stays on the checked path
        assert np.min(np.max(np.abs(pos - w), axis=1)) == 0.0
    assert all(not sc.in_collision(q, W_OPEN) for q in pos[:: max(1, len(pos) // 50)])
    # explicit (tighter) limits are honoured too
    tp2 = plan_and_time(sc, HOME, q_pre, W_OPEN, OmplPlannerConfig(seed=3), vmax_rad_s=vmax / 2)
    v2 = np.diff(tp2.positions_q, axis=0) / np.diff(tp2.times_s)[:, None]
    assert np.all(np.abs(v2) <= vmax / 2 * (1 + 1e-9)) and tp2.duration_s > tp.duration_s


def test_plan_and_time_failure_is_empty(pick):
    sc, q_pre = pick
    q_out = q_pre.copy()
    q_out[5] = sc.joint_lower_rad[5] - 0.1
    tp = plan_and_time(sc, HOME, q_out, W_OPEN)
    assert not tp.ok and tp.plan.status == "goal_invalid" and "joint 6" in tp.plan.reason
    assert tp.positions_q.shape == (0, 7) and tp.times_s.shape == (0,) and tp.duration_s == 0.0
