"""plan_place with the carried object attached to the hand in the planning scene."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from grasp_executor.config import ExecutorConfig
from grasp_executor.place import plan_place
from grasp_executor.planning_scene import PlanningScene
from messages.objects import load_object_model
from messages.se3 import inv, make_T, rot_z

BOX = load_object_model("box_a")  # extent (0.05, 0.07, 0.11) m
# held 3 cm below the grasp point (grasp z points down), its 50 mm side between the fingers
T_GO = make_T(rot_z(math.pi / 2), (0.0, 0.0, 0.03))
T_OG = inv(T_GO)


@pytest.fixture
def held():
    """(scene, cfg, T_bo_before, q_lift) with the box attached, lifted from (0.5, 0) on the table."""
    cfg = ExecutorConfig()
    scene = PlanningScene(cfg)
    T_bg = make_T(np.diag([1.0, -1.0, -1.0]), (0.5, 0.0, 0.0))  # z_g down
    T_bo = T_bg @ T_GO
    T_bo[2, 3] = BOX.extent_m[2] / 2  # resting on the table
    T_lift = make_T(t=(0.0, 0.0, cfg.lift_height_m)) @ T_bo @ T_OG
    q_lift = scene.ik(T_lift, np.asarray(cfg.home_q_rad))
    assert q_lift is not None
    scene.attach("box_a", BOX, T_GO)
    yield scene, cfg, T_bo, q_lift
    scene.close()


def test_place_plan_is_collision_free_with_the_carried_box(held):
    scene, cfg, T_bo, q_lift = held
    plan = plan_place(scene, cfg, T_OG, T_bo, q_lift, 0.05)
    assert plan.ok, plan.reason
    for q in plan.transit_q:
        assert not scene.in_collision(q, 0.05), scene.collisions(q, 0.05)
    # set down: the box ends on the table at the place position
    T_end = scene.fk(plan.descend_q[-1]) @ T_GO
    assert np.linalg.norm(T_end[:2, 3] - np.asarray(cfg.place_xyz_m[:2])) < 1e-3
    assert abs(T_end[2, 3] - BOX.extent_m[2] / 2) < 1e-3


def test_place_spot_occupied_only_the_carried_box_would_hit_fails(held):
    """A low block on the place spot: the hand would stop above it, the held box would not."""
    scene, cfg, T_bo, q_lift = held
    x, y, _ = cfg.place_xyz_m
    top = 0.02  # the block shows 2 cm above the table: far below the fingers, not the held box
    scene.set_object("block", BOX, make_T(rot_z(0.3), (x, y, top - BOX.extent_m[2] / 2)))
    try:
        plan = plan_place(scene, cfg, T_OG, T_bo, q_lift, 0.05)
        assert not plan.ok and "descent" in plan.reason, plan.reason
        scene.remove_object("box_a")  # unattached, the hand alone would set it down "fine"
        assert plan_place(scene, cfg, T_OG, T_bo, q_lift, 0.05).ok
    finally:
        scene.remove_object("block")


def test_place_yaws_nearest_first_within_the_tolerance():
    from grasp_executor.place import place_yaws

    q = math.pi / 4
    cfg = ExecutorConfig()
    y0 = cfg.place_yaw_rad
    assert np.allclose(
        place_yaws(cfg), [y0, y0 + q, y0 - q, y0 + 2 * q, y0 - 2 * q, y0 + 3 * q, y0 - 3 * q, y0 + 4 * q]
    )
    assert place_yaws(dataclasses.replace(cfg, place_yaw_tolerance_rad=0.0)) == [y0]
    assert np.allclose(place_yaws(dataclasses.replace(cfg, place_yaw_tolerance_rad=math.pi / 2)),
                       [y0, y0 + q, y0 - q, y0 + 2 * q, y0 - 2 * q])  # fmt: skip
    with pytest.raises(ValueError, match="place_yaw_tolerance_rad"):
        dataclasses.replace(cfg, place_yaw_tolerance_rad=4.0)


def test_another_yaw_is_tried_when_the_configured_one_has_no_plan(monkeypatch):
    """The loop of plan_place over the yaws (the motion planning itself stubbed: its own tests are
    above): the first feasible yaw wins; when none is, the configured yaw's reason is reported."""
    from grasp_executor import place as P

    cfg, tried = ExecutorConfig(), []

    def fake(scene, cfg_, T_og, T_bo, q_lift, width, ok_from):
        yaw = math.atan2(T_bo[1, 0], T_bo[0, 0])
        tried.append(yaw)
        reason = "" if len(tried) >= ok_from else f"no straight retreat from the place pose (yaw {yaw:.2f})"
        return P.PlacePlan(T_bo, T_bo @ T_og, None, None, None, reason)

    T_bo = make_T(t=(0.5, 0.0, 0.055))
    monkeypatch.setattr(P, "_plan_place_at", lambda *a: fake(*a, ok_from=3))
    plan = P.plan_place(None, cfg, T_OG, T_bo, None, 0.05)
    assert plan.ok and len(tried) == 3
    assert math.atan2(plan.T_bo_place[1, 0], plan.T_bo_place[0, 0]) == pytest.approx(
        cfg.place_yaw_rad - math.pi / 4
    )
    tried.clear()
    monkeypatch.setattr(P, "_plan_place_at", lambda *a: fake(*a, ok_from=99))
    plan = P.plan_place(None, cfg, T_OG, T_bo, None, 0.05)
    assert not plan.ok and len(tried) == 8
    assert (
        plan.reason
        == f"no straight retreat from the place pose (yaw {cfg.place_yaw_rad:.2f}) (and at 7 other yaws)"
    )


def test_the_retreat_backs_out_along_an_angled_approach_then_rises():
    """Released from a grasp whose approach is 40 deg off vertical: the hand first backs out the
    way the approach came in (-z_g, pregrasp_offset_m), then rises to the pre-place height;
    straight up would slide the fingers sideways past (and under) the object."""
    from grasp_executor.place import _retreat
    from messages.se3 import rot_y

    cfg = ExecutorConfig()
    with PlanningScene(cfg) as scene:
        T_bg = make_T(rot_y(0.7) @ np.diag([1.0, -1.0, -1.0]), (0.5, -0.2, 0.06))
        q = scene.ik(T_bg, np.asarray(cfg.home_q_rad))
        assert q is not None
        T_pre = make_T(t=(0.0, 0.0, cfg.lift_height_m)) @ T_bg
        path = _retreat(scene, cfg, T_bg, T_pre, q)
        assert path is not None
        tcp = np.array([scene.fk(qi)[:3, 3] for qi in path])
        z_g, p0 = T_bg[:3, 2], T_bg[:3, 3]
        back = p0 - cfg.pregrasp_offset_m * z_g
        k = int(np.argmin(np.linalg.norm(tcp - back, axis=1)))
        assert np.linalg.norm(tcp[k] - back) < 2e-3, "it passes the backed-out pose"
        for p in tcp[: k + 1]:  # on the approach line until then
            d = p - p0
            assert np.linalg.norm(d - (d @ z_g) * z_g) < 2e-3
        for p in tcp[k:]:  # then straight up
            assert np.linalg.norm(p[:2] - back[:2]) < 2e-3
        assert tcp[-1][2] == pytest.approx(T_pre[2, 3], abs=2e-3)
        np.testing.assert_allclose(path[0], q)


def test_a_descent_halted_at_the_table_goes_on_from_where_it_stopped(held):
    """A halt in the descent leaves the held box at (or near) the table, inside the collision
    margin: a fresh place plan from there has no transit at any yaw (the start is in collision,
    box_a at 5b0bf8b), the rest of the descent and the retreat do."""
    from grasp_executor.place import plan_descent_rest

    scene, cfg, T_bo, q_lift = held
    plan = plan_place(scene, cfg, T_OG, T_bo, q_lift, 0.05)
    assert plan.ok, plan.reason
    for q_halt in (plan.descend_q[-1], plan.descend_q[len(plan.descend_q) // 2]):
        if np.array_equal(q_halt, plan.descend_q[-1]):
            again = plan_place(scene, cfg, T_OG, T_bo, q_halt, 0.05)
            assert not again.ok and "start in collision" in again.reason, again.reason
        rest = plan_descent_rest(scene, cfg, plan, q_halt, 0.05)
        assert rest.ok, rest.reason
        assert np.array_equal(rest.transit_q, q_halt[None, :])  # no transit left
        np.testing.assert_allclose(rest.descend_q[0], q_halt, atol=1e-9)
        T_end = scene.fk(rest.descend_q[-1])
        np.testing.assert_allclose(T_end[:3, 3], plan.T_bg_place[:3, 3], atol=1e-3)
        np.testing.assert_allclose(rest.retreat_q[0], rest.descend_q[-1], atol=1e-9)
        assert scene.fk(rest.retreat_q[-1])[2, 3] > T_end[2, 3] + 0.5 * cfg.lift_height_m  # out and up
