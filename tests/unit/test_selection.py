"""Grasp selection on the shared scene: box on the table at (0.5, 0, 0.055)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from grasp_executor.config import ExecutorConfig, SelectionConfig
from grasp_executor.grasps import box_grasps
from grasp_executor.motion import joint_path_collision_free
from grasp_executor.planning_scene import PlanningScene
from grasp_executor.selection import REJECTION_REASONS, rank_grasps, search_grasps, select_grasp
from messages.objects import load_object_model
from messages.se3 import make_T, rot_x, rot_z
from tests.support.configs import with_advanced

CFG = ExecutorConfig()
POS_TOL_M = CFG.advanced.ik.position_tol_m
ROT_TOL_RAD = CFG.advanced.ik.rotation_tol_rad


@pytest.fixture(scope="module")
def model():
    return load_object_model("box_a")


@pytest.fixture(scope="module")
def grasps(model):
    return box_grasps(model, CFG)


@pytest.fixture(scope="module")
def scene():
    s = PlanningScene(CFG)
    yield s
    s.close()


def _place(scene, model, T_bo):
    scene.set_object("box_a", model, T_bo)
    return T_bo


def _assert_valid_selection(scene, sel, T_bo):
    c = sel.chosen
    q0 = np.asarray(CFG.home_q_rad)
    assert np.allclose(c.T_bg, T_bo @ c.grasp.T_og)
    for T, q in ((c.T_bg_pregrasp, c.q_pregrasp), (c.T_bg, c.q_grasp), (c.T_bg_lift, c.q_lift)):
        e_t, e_r = scene.pose_error(T, q)
        assert e_t <= POS_TOL_M and e_r <= ROT_TOL_RAD
        assert scene.within_limits(q)
    # pre-grasp backed off along -z_g; lift straight up
    assert np.allclose(c.T_bg_pregrasp[:3, 3], c.T_bg[:3, 3] - CFG.pregrasp_offset_m * c.T_bg[:3, 2])
    assert np.allclose(c.T_bg_lift[:3, 3], c.T_bg[:3, 3] + [0, 0, CFG.lift_height_m])
    assert c.T_bg[2, 2] <= CFG.advanced.selection.max_approach_up_cos  # never from below
    assert not scene.in_collision(c.q_pregrasp, CFG.gripper_open_width_m)
    assert not scene.in_collision(c.q_grasp, CFG.gripper_open_width_m, ignore_object="box_a")
    P = c.transit_path_q  # planned transit: from the current configuration to the pre-grasp
    assert P is not None and np.array_equal(P[0], q0) and np.array_equal(P[-1], c.q_pregrasp)
    res = CFG.advanced.collision.joint_path_resolution_rad
    assert all(joint_path_collision_free(scene, a, b, res) for a, b in zip(P[:-1], P[1:], strict=True))
    assert c.approach_path_q is not None and np.array_equal(c.approach_path_q[-1], c.q_grasp)
    assert np.array_equal(c.approach_path_q[0], c.q_pregrasp)
    assert c.lift_path_q is not None and np.array_equal(c.lift_path_q[0], c.q_grasp)
    # score is the product of its factors; best of the candidates that were left
    assert c.score == pytest.approx(np.prod([f for _, f in c.factors]))
    assert all(c.score >= a.score for a in sel.alternatives)
    assert all(r.reason in REJECTION_REASONS for r in sel.rejections)
    assert c.grasp.grasp_id not in {r.grasp_id for r in sel.rejections}


@pytest.mark.parametrize("yaw", [0.0, 0.4, 1.2])
def test_selects_reachable_collision_free_grasp(scene, model, grasps, yaw):
    T_bo = _place(scene, model, make_T(rot_z(yaw), (0.5, 0.0, 0.055)))
    sel = select_grasp(grasps, T_bo, scene, np.asarray(CFG.home_q_rad), CFG, object_id="box_a")
    assert sel is not None
    _assert_valid_selection(scene, sel, T_bo)
    # from above the upright box wins at these poses (side grasps clip the table or reach)
    assert sel.chosen.T_bg[2, 2] < -0.99
    reasons = {r.reason for r in sel.rejections}
    assert "approach_from_below" in reasons
    n_from_below = sum(
        1 for g in grasps if (T_bo @ g.T_og)[2, 2] > CFG.advanced.selection.max_approach_up_cos
    )
    assert sum(r.reason == "approach_from_below" for r in sel.rejections) == n_from_below


def test_rejects_object_out_of_reach_with_reason(scene, model, grasps):
    T_bo = _place(scene, model, make_T(rot_z(0.4), (1.5, 0.0, 0.055)))
    q0 = np.asarray(CFG.home_q_rad)
    assert select_grasp(grasps, T_bo, scene, q0, CFG, object_id="box_a") is None
    cands, rej = rank_grasps(grasps, T_bo, scene, q0, CFG, object_id="box_a")
    assert cands == [] and len(rej) == len(grasps)
    assert {r.reason for r in rej} == {"out_of_reach", "approach_from_below"}
    assert all("from shoulder" in r.detail for r in rej if r.reason == "out_of_reach")


def test_rejects_object_at_edge_of_reach_by_ik(scene, model, grasps):
    # within the reach bound but no verified IK (the arm cannot point down there)
    T_bo = _place(scene, model, make_T(rot_z(0.0), (0.95, 0.0, 0.055)))
    q0 = np.asarray(CFG.home_q_rad)
    cands, rej = rank_grasps(grasps, T_bo, scene, q0, CFG, object_id="box_a")
    assert cands == []
    assert "ik_pregrasp_failed" in {r.reason for r in rej}


def test_symmetric_flipped_estimate_still_grasped_from_above(scene, model, grasps):
    # an estimate upside down (a symmetry of the box) is the same box on the table
    T_bo = _place(scene, model, make_T(rot_z(0.4) @ rot_x(math.pi), (0.5, 0.0, 0.055)))
    sel = select_grasp(grasps, T_bo, scene, np.asarray(CFG.home_q_rad), CFG, object_id="box_a")
    assert sel is not None
    _assert_valid_selection(scene, sel, T_bo)
    assert sel.chosen.T_bg[2, 2] < -0.99


def test_p_success_factor_changes_the_choice(scene, model, grasps):
    T_bo = _place(scene, model, make_T(rot_z(0.0), (0.5, 0.0, 0.055)))
    q0 = np.asarray(CFG.home_q_rad)
    first = select_grasp(grasps, T_bo, scene, q0, CFG, object_id="box_a")
    assert first is not None
    banned = first.chosen.grasp.equivalence_class

    def p_success(grasp, T_bg):
        assert np.allclose(T_bg, T_bo @ grasp.T_og)
        return 0.05 if grasp.equivalence_class == banned else 0.9

    second = select_grasp(grasps, T_bo, scene, q0, CFG, object_id="box_a", p_success=p_success)
    assert second is not None
    assert second.chosen.grasp.equivalence_class != banned
    assert dict(second.chosen.factors)["p_success"] == pytest.approx(0.9)
    _assert_valid_selection(scene, second, T_bo)


def test_obstacle_above_forces_side_grasp_or_nothing(scene, model, grasps):
    """A plate 7 cm above the box: no pre-grasp from above, and no straight lift at all."""
    T_bo = _place(scene, model, make_T(rot_z(0.0), (0.5, 0.0, 0.055)))
    scene.set_box("plate", (0.1, 0.1, 0.02), make_T(t=(0.5, 0.0, 0.15)))
    q0 = np.asarray(CFG.home_q_rad)
    try:
        assert select_grasp(grasps, T_bo, scene, q0, CFG, object_id="box_a") is None
        cands, rej = rank_grasps(grasps, T_bo, scene, q0, CFG, object_id="box_a", validate_all=True)
        assert cands == []
        by_id = {g.grasp_id: g for g in grasps}
        top = [r for r in rej if (T_bo @ by_id[r.grasp_id].T_og)[2, 2] < -0.99]
        side = {r.reason for r in rej if abs((T_bo @ by_id[r.grasp_id].T_og)[2, 2]) < 0.1}
        # from above, the hand would be inside the plate at the grasp pose
        assert {r.reason for r in top} == {"grasp_in_collision"}
        assert all("plate" in r.detail for r in top)
        assert "lift_path_infeasible" in side  # side grasps would lift the box into the plate
        # without the lift requirement a side grasp is chosen, passing under the plate
        cfg = with_advanced(CFG, selection=SelectionConfig(check_lift=False))
        sel = select_grasp(grasps, T_bo, scene, q0, cfg, object_id="box_a")
        assert sel is not None and abs(sel.chosen.T_bg[2, 2]) < 1e-6
        assert sel.chosen.lift_path_q is None
        assert not scene.in_collision(sel.chosen.q_pregrasp, CFG.gripper_open_width_m)
        assert not scene.in_collision(sel.chosen.q_grasp, CFG.gripper_open_width_m, "box_a")
    finally:
        scene.remove_object("plate")


def test_blocked_transit_is_planned_around_the_obstacle(scene, model, grasps):
    """A tall box between the ready pose and the target: the straight joint-space line to the
    pre-grasp collides, so the transit is planned (OMPL) and every segment is free."""
    from messages.objects import ObjectModel

    T_bo = _place(scene, model, make_T(rot_z(0.3), (0.5, -0.3, 0.055)))
    wall = ObjectModel(
        "wall", model.mesh_path, (0.05, 0.05, 0.30), 1.0, 0.5, "none", (), mesh_scale=(1.0, 5 / 7, 30 / 11)
    )
    scene.set_object("wall", wall, make_T(t=(0.5, -0.15, 0.15)))
    try:
        q0 = np.asarray(CFG.home_q_rad)
        sel = select_grasp(grasps, T_bo, scene, q0, CFG, object_id="box_a")
        assert sel is not None
        c = sel.chosen
        res = CFG.advanced.collision.joint_path_resolution_rad
        P = c.transit_path_q
        assert all(joint_path_collision_free(scene, a, b, res) for a, b in zip(P[:-1], P[1:], strict=True))
        assert not joint_path_collision_free(scene, q0, c.q_pregrasp, res)  # the straight line collides
        assert len(P) > 2  # so the transit is a planned detour
    finally:
        scene.remove_object("wall")


# ------------------------------------------------------------------ the lazy IK search
@pytest.fixture
def walled(scene, model):
    """The upright box between two 14 cm walls 11 cm to either side (along y_b): every side
    approach (the grasps of highest quality) is blocked, only those from above are left."""
    T_bo = _place(scene, model, make_T(rot_z(0.0), (0.5, 0.0, 0.055)))
    for s in (-1, 1):
        scene.set_box(f"wall{s}", (0.3, 0.02, 0.14), make_T(t=(0.5, s * 0.11, 0.07)))
    yield T_bo
    for s in (-1, 1):
        scene.remove_object(f"wall{s}")


def test_round_robin_finds_a_grasp_the_old_quality_cut_excluded(scene, grasps, walled):
    """With the budget the old selection spent (IK for the best N by quality), the old cut finds
    nothing; the round robin spends N IK solves across approach directions and finds a grasp
    from above, outside the best N."""
    T_bo, q0, n = walled, np.asarray(CFG.home_q_rad), 24
    up = [g for g in grasps if (T_bo @ g.T_og)[2, 2] <= CFG.advanced.selection.max_approach_up_cos]
    best_n = sorted(up, key=lambda g: (-g.quality, g.grasp_id))[:n]
    assert select_grasp(best_n, T_bo, scene, q0, CFG, object_id="box_a") is None  # the old cut
    cfg = with_advanced(CFG, selection=SelectionConfig(max_ik_calls=n))
    res = search_grasps(grasps, T_bo, scene, q0, cfg, object_id="box_a")
    assert res.selection is not None and res.ik_calls <= n + 2
    _assert_valid_selection(scene, res.selection, T_bo)
    chosen = res.selection.chosen
    assert chosen.T_bg[2, 2] < -0.99 and all(g is not chosen.grasp for g in best_n)
    assert {"pregrasp_in_collision", "not_reached"} <= set(res.counts)


def test_ik_budget_is_respected_and_every_grasp_is_accounted_for(scene, grasps, walled):
    T_bo, q0 = walled, np.asarray(CFG.home_q_rad)
    cfg = with_advanced(CFG, selection=SelectionConfig(max_ik_calls=2))  # the two best sides only
    res = search_grasps(grasps, T_bo, scene, q0, cfg, object_id="box_a")
    assert res.selection is None and res.stopped == "calls"
    assert 2 <= res.ik_calls <= 2 + 2  # a candidate once started is finished (<= 3 solves)
    assert len(res.rejections) == len(grasps) == len({r.grasp_id for r in res.rejections})
    spent = [r for r in res.rejections if r.reason == "ik_budget_spent"]
    assert spent and all(f"{res.ik_calls} of 2 solves" in r.detail for r in spent)
    assert res.counts == {k: sum(r.reason == k for r in res.rejections) for k in res.counts}
    assert {r.reason for r in res.rejections} <= set(REJECTION_REASONS)
    # a selection that succeeds accounts for every grasp too: chosen, alternative or rejected
    sel = select_grasp(grasps, T_bo, scene, q0, CFG, object_id="box_a")
    assert sel is not None
    assert 1 + len(sel.alternatives) + len(sel.rejections) == len(grasps)


def test_the_search_is_deterministic(scene, model, grasps, walled):
    T_bo, q0 = walled, np.asarray(CFG.home_q_rad)

    def run(sc):
        res = search_grasps(grasps, T_bo, sc, q0, CFG, object_id="box_a")
        rej = [(r.grasp_id, r.reason, r.score) for r in res.rejections]
        return res.selection.chosen.grasp.grasp_id, res.ik_calls, rej, res.selection.chosen.transit_path_q

    first = run(scene)
    again = run(scene)
    with PlanningScene(CFG) as fresh:  # a second scene built the same way: the same answer
        fresh.set_object("box_a", model, T_bo)
        for s in (-1, 1):
            fresh.set_box(f"wall{s}", (0.3, 0.02, 0.14), make_T(t=(0.5, s * 0.11, 0.07)))
        other = run(fresh)
    for r in (again, other):
        assert r[:3] == first[:3]
        np.testing.assert_array_equal(r[3], first[3])
