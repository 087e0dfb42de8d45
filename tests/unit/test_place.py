"""plan_place with the carried object attached to the hand in the planning scene."""

from __future__ import annotations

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
