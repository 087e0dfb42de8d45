"""The rest of the table in the planning scene: neighbours at their estimates with margins from
their covariances, unknown obstacles as boxes; what would be the target or the robot itself is
left out; grasps that would hit a neighbour are refused naming it."""

from __future__ import annotations

import numpy as np
import pytest

from grasp_executor.config import ExecutorConfig
from grasp_executor.planner import NoFeasibleGrasp, ScenePlanner
from grasp_executor.ports import SceneView
from grasp_executor.scene_view import neighbour_margin_m
from messages.boxes import boxes_overlap, model_box
from messages.se3 import make_T, rot_x, rot_y, rot_z
from messages.types import ObjectEstimate, SceneObstacles

CFG = ExecutorConfig()  # target: box_a
COV = np.diag([0.01**2] * 3 + [0.001**2] * 3)  # GTSAM order [rot, trans]: 0.6 deg, 1 mm
HOME = np.asarray(CFG.home_q_rad)
T_BOX = make_T(rot_z(0.0), (0.5, 0.0, 0.055))


@pytest.fixture(scope="module")
def planner():
    pl = ScenePlanner(CFG)
    yield pl
    pl.scene.close()


def _est(oid: str, T: np.ndarray, cov=COV) -> ObjectEstimate:
    return ObjectEstimate(stamp_s=1.0, object_id=oid, T_bo=T, cov_bo=cov, observations_fused=5)


def test_the_neighbour_margin_grows_with_its_uncertainty():
    C = np.diag([0.02**2, 0.01**2, 0.0, 0.003**2, 0.001**2, 0.0])
    assert neighbour_margin_m(C, 0.05, 2.0, 0.03) == pytest.approx(2.0 * (0.003 + 0.02 * 0.05))
    assert neighbour_margin_m(C, 0.05, 2.0, 0.005) == 0.005  # capped
    assert neighbour_margin_m(None, 0.05, 2.0, 0.03) == 0.03  # no covariance: the most
    assert neighbour_margin_m(np.full((6, 6), np.nan), 0.05, 2.0, 0.03) == 0.03
    assert neighbour_margin_m(np.zeros((6, 6)), 0.05, 2.0, 0.03) == 0.0


def test_oriented_boxes_overlap_by_the_separating_axis_test():
    h = np.array([0.05, 0.01, 0.01])
    a = make_T(t=(0.0, 0.0, 0.0))
    assert boxes_overlap(a, h, make_T(t=(0.09, 0.0, 0.0)), h)
    assert not boxes_overlap(a, h, make_T(t=(0.11, 0.0, 0.0)), h)
    assert boxes_overlap(a, h, make_T(t=(0.10, 0.0, 0.0)), h)  # touching
    # turned 90 deg about z, its long axis along y from y = 0.005: it reaches into a (to y = 0.01)
    b = make_T(rot_z(np.pi / 2), (0.0, 0.055, 0.0))
    assert boxes_overlap(a, h, b, h) and boxes_overlap(b, h, a, h)
    # two thin boxes crossing diagonally in different planes: only an edge-cross axis separates
    c = make_T(rot_x(np.pi / 4) @ rot_z(np.pi / 4), (0.0, 0.0, 0.035))
    assert boxes_overlap(a, h, c, h) == boxes_overlap(c, h, a, h)
    assert not boxes_overlap(a, h, make_T(rot_z(0.7), (0.0, 0.0, 0.025)), h)


def test_a_model_box_is_centred_on_the_model_bounds_at_the_pose():
    T, h = model_box(
        make_T(rot_z(np.pi / 2), (1.0, 2.0, 3.0)), np.array([0.0, -0.01, -0.02]), np.array([0.04, 0.01, 0.02])
    )
    np.testing.assert_allclose(T[:3, 3], (1.0, 2.02, 3.0), atol=1e-12)  # the +x_o offset turned onto +y_b
    np.testing.assert_allclose(h, (0.02, 0.01, 0.02))
    assert np.all(model_box(np.eye(4), -np.ones(3), np.ones(3), -2.0)[1] == 0.0)  # shrunk at most to nothing


def test_a_neighbour_beside_the_target_refuses_the_grasps_that_would_hit_it(planner):
    """A jenga block standing on its end 16 mm from the box's 50 mm face: grasps whose fingers
    close across the box's 70 mm hit it and are refused with it named; the chosen grasp clears
    it by its margin."""
    T_block = make_T(rot_y(np.pi / 2), (0.5, 0.076, 0.075))
    view = SceneView({"jenga": _est("jenga", T_block)})
    try:
        summary = planner.update_scene(view, T_BOX, HOME, CFG.gripper_open_width_m)
        assert summary == "1 neighbours, 0 obstacle boxes"
        assert "jenga" in planner.scene.object_ids
        sel = planner.select(_est("box_a", T_BOX), HOME)
        hits = [r for r in sel.rejections if "jenga" in r.detail]
        assert hits and all(r.reason.endswith("_in_collision") for r in hits)
        for q in (sel.chosen.q_pregrasp, sel.chosen.q_grasp):
            assert not [
                h for h in planner.scene.collisions(q, CFG.gripper_open_width_m, "box_a") if h[1] == "jenga"
            ]
        half_diag = planner._neighbour_model("jenga").half_diagonal_m
        assert planner.scene._margins["jenga"] == pytest.approx(neighbour_margin_m(COV, half_diag, 2.0, 0.03))
        # the next view replaces this one: the neighbour is gone
        assert planner.update_scene(SceneView(), T_BOX, HOME, 0.08) == "0 neighbours, 0 obstacle boxes"
        assert "jenga" not in planner.scene.object_ids
    finally:
        planner.update_scene(SceneView(), None, HOME, 0.08)


def test_obstacle_boxes_on_the_target_or_the_robot_are_left_out_the_others_block(planner):
    hand = planner.scene.fk(HOME)
    boxes = (
        make_T(t=(0.5, 0.0, 0.06)),  # the target's own points, seen off its estimate
        hand,  # around the hand: the robot itself (or what it holds)
        make_T(t=(0.5, 0.0, 0.2)),  # a wall above the box: nothing reaches it from above
    )
    sizes = (np.array([0.03, 0.03, 0.03]), np.array([0.12, 0.12, 0.12]), np.array([0.4, 0.4, 0.02]))
    rep = SceneObstacles(1.0, "fixed", boxes, sizes, (100, 100, 100))
    try:
        summary = planner.update_scene(SceneView({}, (rep,)), T_BOX, HOME, CFG.gripper_open_width_m)
        assert summary == (
            "0 neighbours, 1 obstacle boxes (left out: 1 box on the target, 1 box touching the robot)"
        )
        ids = set(planner.scene.object_ids)
        assert "obstacle/fixed/2" in ids and not {"obstacle/fixed/0", "obstacle/fixed/1"} & ids
        try:
            rejected = planner.select(_est("box_a", T_BOX), HOME).rejections
        except NoFeasibleGrasp as e:
            rejected = e.rejections
        assert any("obstacle/fixed/2" in r.detail for r in rejected)  # the pre-grasps above it
    finally:
        planner.update_scene(SceneView(), None, HOME, 0.08)
    assert "obstacle/fixed/2" not in planner.scene.object_ids


def test_a_neighbour_without_a_model_is_left_out_and_said(planner):
    view = SceneView({"no_such_object": _est("no_such_object", make_T(t=(0.6, 0.2, 0.03)))})
    assert (
        planner.update_scene(view, T_BOX, HOME, 0.08)
        == "0 neighbours, 0 obstacle boxes (left out: 1 unknown model)"
    )
    planner.update_scene(SceneView(), None, HOME, 0.08)
