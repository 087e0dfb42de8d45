"""Time parameterisation limits, Cartesian straight lines, joint-path collision checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grasp_executor.config import ExecutorAdvanced, ExecutorConfig
from grasp_executor.motion import (
    cartesian_path,
    interpolate_pose,
    joint_path_collision_free,
    time_parameterize,
    trapezoid_duration_s,
)
from grasp_executor.planning_scene import PlanningScene
from messages.hardware import ArmDescription
from messages.objects import load_object_model
from messages.se3 import make_T, rot_x, rot_z, rotation_angle_rad

CFG = ExecutorConfig()
VMAX = CFG.vmax_rad_s()
AMAX = CFG.amax_rad_s2()


@pytest.fixture(scope="module")
def scene():
    s = PlanningScene(CFG)
    yield s
    s.close()


def _check_profile(W, pos, t, vmax, amax, rate_hz):
    """Numerical limit checks on the sampled output (divided differences)."""
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    assert np.max(np.diff(t)) <= 1.0 / rate_hz + 1e-12
    assert np.array_equal(pos[0], W[0]) and np.array_equal(pos[-1], W[-1])
    v = np.diff(pos, axis=0) / np.diff(t)[:, None]
    assert np.all(np.abs(v) <= vmax * (1 + 1e-9) + 1e-12)
    # second divided difference 2 f[t0,t1,t2] is bounded by max |f''|
    a = 2.0 * (v[1:] - v[:-1]) / (t[2:] - t[:-2])[:, None]
    assert np.all(np.abs(a) <= amax * (1 + 1e-6) + 1e-9)
    # every waypoint is hit exactly (segments end on them)
    for w in W:
        assert np.min(np.max(np.abs(pos - w), axis=1)) == 0.0
    return v, a


def test_time_parameterize_limits_and_waypoints():
    rng = np.random.default_rng(3)
    W = np.asarray(CFG.home_q_rad) + np.cumsum(rng.uniform(-0.5, 0.5, (6, 7)), axis=0)
    pos, t = time_parameterize(W, VMAX, AMAX, rate_hz=100.0)
    v, a = _check_profile(W, pos, t, VMAX, AMAX, 100.0)
    # not needlessly slow: some joint reaches ~its velocity and acceleration limit
    assert np.max(np.abs(v) / VMAX) > 0.9
    assert np.max(np.abs(a) / AMAX) > 0.9
    # at rest on every waypoint: |v(t)| <= amax |t - t_w|, so the mean speed over the
    # sample interval next to a waypoint is at most amax dt / 2
    idx = [int(np.flatnonzero(np.all(pos == w, axis=1))[0]) for w in W]
    assert idx == sorted(idx)
    dt = np.diff(t)
    for i in idx[1:-1]:
        for k in (i - 1, i):
            assert np.all(np.abs(v[k]) <= AMAX * dt[k] / 2 * (1 + 1e-6))
    # duration = sum of the synchronised per-segment optimal trapezoids
    T = 0.0
    for d in np.diff(W, axis=0):
        T += trapezoid_duration_s(float(np.min(VMAX / np.abs(d))), float(np.min(AMAX / np.abs(d))))
    assert t[-1] == pytest.approx(T, rel=1e-12)


def test_time_parameterize_synchronised_straight_segments():
    W = np.array([np.zeros(7), np.linspace(0.1, 1.0, 7)])
    pos, t = time_parameterize(W, VMAX, AMAX, rate_hz=50.0)
    d = W[1] - W[0]
    s = (pos - W[0]) / d  # same path parameter for every joint: on the straight line
    assert np.allclose(s, s[:, :1], atol=1e-12)
    assert np.all(np.diff(s[:, 0]) >= 0)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 6),
    scale=st.floats(1e-3, 2.0),
    rate=st.sampled_from([20.0, 100.0, 500.0]),
)
def test_time_parameterize_property(seed, n, scale, rate):
    rng = np.random.default_rng(seed)
    W = rng.uniform(-scale, scale, (n, 7))
    W[rng.random((n, 7)) < 0.2] = 0.0  # some joints do not move on some segments
    vmax = rng.uniform(0.2, 2.0, 7)
    amax = rng.uniform(0.5, 10.0, 7)
    pos, t = time_parameterize(W, vmax, amax, rate_hz=rate)
    _check_profile(W, pos, t, vmax, amax, rate)


def test_time_parameterize_edge_cases():
    q = np.asarray(CFG.home_q_rad)
    pos, t = time_parameterize(q[None, :], VMAX, AMAX)
    assert pos.shape == (1, 7) and t.tolist() == [0.0]
    pos, t = time_parameterize(np.stack([q, q, q + 0.1, q + 0.1]), VMAX, AMAX)
    assert np.array_equal(pos[-1], q + 0.1) and np.all(np.diff(t) > 0)
    with pytest.raises(ValueError, match="vmax"):
        time_parameterize(np.stack([q, q + 1]), -VMAX, AMAX)
    with pytest.raises(ValueError, match="finite"):
        time_parameterize(np.full((2, 7), np.nan), VMAX, AMAX)


def _line_deviation_m(p, a, b):
    u = (b - a) / np.linalg.norm(b - a)
    r = p - a
    return float(np.linalg.norm(r - (r @ u) * u))


def test_cartesian_path_is_straight(scene):
    q0 = np.asarray(CFG.home_q_rad)
    T0 = scene.fk(q0)
    # down 25 cm and sideways 10 cm while turning 30 deg about the approach axis
    T1 = make_T(T0[:3, :3] @ rot_z(math.radians(30)), T0[:3, 3] + np.array([0.1, 0.08, -0.25]))
    path = cartesian_path(scene, T0, T1, q0, step_m=0.01)
    assert path is not None and np.array_equal(path[0], q0)
    assert len(path) - 1 == math.ceil(np.linalg.norm(T1[:3, 3] - T0[:3, 3]) / 0.01)
    e_t, e_r = scene.pose_error(T1, path[-1])
    assert e_t <= 1e-4 and e_r <= math.radians(0.1)
    a, b = T0[:3, 3], T1[:3, 3]
    worst = 0.0
    for k, (qa, qb) in enumerate(zip(path[:-1], path[1:], strict=True)):
        for s in np.linspace(0.0, 1.0, 6):  # between waypoints: joint-linear interpolation
            T = scene.fk(qa + s * (qb - qa))
            worst = max(worst, _line_deviation_m(T[:3, 3], a, b))
            # orientation follows the slerp schedule
            T_ref = interpolate_pose(T0, T1, (k + s) / (len(path) - 1))
            assert rotation_angle_rad(T[:3, :3].T @ T_ref[:3, :3]) < math.radians(0.5)
    assert worst < 1e-3
    # and the time-parameterised trajectory stays on it too
    pos, _ = time_parameterize(path, CFG.vmax_rad_s(CFG.cartesian_velocity_fraction), AMAX)
    assert max(_line_deviation_m(scene.fk(q)[:3, 3], a, b) for q in pos[::7]) < 1e-3


def test_cartesian_path_failures(scene):
    q0 = np.asarray(CFG.home_q_rad)
    T0 = scene.fk(q0)
    far = make_T(T0[:3, :3], (1.4, 0.0, 0.4))
    assert cartesian_path(scene, T0, far, q0) is None  # leaves the workspace
    into_table = make_T(T0[:3, :3], (0.3, 0.0, -0.05))
    assert cartesian_path(scene, T0, into_table, q0, finger_width_m=0.08) is None
    assert cartesian_path(scene, T0, into_table, q0) is not None  # kinematically fine
    with pytest.raises(ValueError, match="off T_start"):
        cartesian_path(scene, make_T(rot_x(0.3), (0.3, 0, 0.4)), T0, q0)


def test_joint_path_collision_free(scene):
    q0 = np.asarray(CFG.home_q_rad)
    res = CFG.advanced.collision.joint_path_resolution_rad
    q1 = q0 + np.array([0.8, 0.3, 0.0, 0.3, 0.0, -0.2, 0.5])
    assert joint_path_collision_free(scene, q0, q1, res)
    q_table = q0.copy()
    q_table[1] = 1.6
    assert not joint_path_collision_free(scene, q0, q_table, res)
    # an obstacle box sitting on the swept TCP line of a free motion
    q2 = q0.copy()
    q2[0] = 1.0
    mid = scene.fk(0.5 * (q0 + q2))
    box = load_object_model("box_a")
    scene.set_object("obstacle", box, make_T(t=mid[:3, 3]))
    try:
        assert not scene.in_collision(q0, 0.08) and not scene.in_collision(q2, 0.08)
        assert not joint_path_collision_free(scene, q0, q2, res)  # blocked in between
    finally:
        scene.remove_object("obstacle")
    assert joint_path_collision_free(scene, q0, q2, res)


def test_config_limits_and_validation():
    assert np.allclose(CFG.vmax_rad_s(), 0.5 * np.asarray(CFG.hardware.arm.joint_vmax_rad_s))
    assert np.allclose(CFG.vmax_rad_s(0.2), 0.2 * np.asarray(CFG.hardware.arm.joint_vmax_rad_s))
    assert np.allclose(CFG.amax_rad_s2(), 0.5 * np.asarray(CFG.hardware.arm.joint_amax_rad_s2))
    with pytest.raises(ValueError, match="velocity_fraction"):
        ExecutorConfig(velocity_fraction=1.5)
    with pytest.raises(ValueError, match="home_q_rad"):
        ArmDescription(home_q_rad=(0.0,) * 6)
    with pytest.raises(ValueError, match="trajectory_rate_hz"):
        ExecutorAdvanced(trajectory_rate_hz=5.0)


def test_merged_cartesian_path_stays_on_the_line_and_stops_less(scene):
    """The joint-space segments between the kept waypoints stay within the merge tolerance of
    the straight TCP line everywhere (checked densely, not only where the merge looked), the
    ends are exact, and the time-parameterised motion is shorter than stopping every 1 cm."""
    home = np.asarray(CFG.home_q_rad)
    T0 = scene.fk(home)
    T1 = make_T(T0[:3, :3], T0[:3, 3] + np.array([0.12, 0.05, -0.2]))
    full = cartesian_path(scene, T0, T1, home, 0.01)
    merged = cartesian_path(scene, T0, T1, home, 0.01, merge_tol_m=0.001)
    assert full is not None and merged is not None
    assert 2 <= len(merged) < len(full)
    assert np.array_equal(merged[0], full[0]) and np.array_equal(merged[-1], full[-1])
    u_kept = [int(np.flatnonzero(np.all(full == q, axis=1))[0]) / (len(full) - 1) for q in merged]
    for k in range(len(merged) - 1):
        (qa, ua), (qb, ub) = (merged[k], u_kept[k]), (merged[k + 1], u_kept[k + 1])
        for s in np.linspace(0.0, 1.0, 41):
            T = scene.fk(qa + s * (qb - qa))
            T_ref = interpolate_pose(T0, T1, ua + s * (ub - ua))
            assert np.linalg.norm(T[:3, 3] - T_ref[:3, 3]) < 0.0012  # 1 mm + what lies between samples
            assert rotation_angle_rad(T[:3, :3].T @ T_ref[:3, :3]) < math.radians(0.6)
    _, t_full = time_parameterize(full, VMAX, AMAX)
    _, t_merged = time_parameterize(merged, VMAX, AMAX)
    assert t_merged[-1] < 0.7 * t_full[-1]
    assert np.array_equal(cartesian_path(scene, T0, T1, home, 0.01, merge_tol_m=0.0), full)
