"""When no grasp is feasible the planner says why: counts and the best rejected candidates per reason."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from grasp_executor.config import ExecutorConfig
from grasp_executor.errors import ExecutionError
from grasp_executor.planner import REPORT_MAX_CHARS, NoFeasibleGrasp, ScenePlanner, format_best_rejections
from grasp_executor.selection import Rejection
from messages.codec import MAX_STRING
from messages.se3 import make_T, rot_z
from messages.types import ObjectEstimate
from tests.support.configs import with_advanced

CFG = ExecutorConfig()  # target: box_a
COV = np.diag([0.01**2] * 3 + [0.001**2] * 3)  # GTSAM order [rot, trans]: 0.6 deg, 1 mm


@pytest.fixture(scope="module")
def planner():
    pl = ScenePlanner(CFG)
    yield pl
    pl.scene.close()


def _estimate(T_bo: np.ndarray) -> ObjectEstimate:
    return ObjectEstimate(stamp_s=1.0, object_id="box_a", T_bo=T_bo, cov_bo=COV, observations_fused=5)


def _no_grasp(planner, T_bo) -> NoFeasibleGrasp:
    with pytest.raises(NoFeasibleGrasp) as info:
        planner.select(_estimate(T_bo), np.asarray(CFG.home_q_rad))
    return info.value


def _check_best(e: NoFeasibleGrasp, n: int = 3) -> None:
    """``best`` holds, per reason, the n best-scored rejections of that reason, in the message."""
    assert set(e.best) == set(e.counts) and sum(e.counts.values()) == len(e.rejections)
    for reason, best in e.best.items():
        scores = sorted((r.score for r in e.rejections if r.reason == reason), reverse=True)
        assert [r.score for r in best] == scores[:n]
        assert all(f"{r.grasp_id} (score {r.score:.3f})" in e.reason for r in best)
    assert isinstance(e, ExecutionError) and len(e.reason) < MAX_STRING - 200


def test_out_of_reach_reports_the_best_rejected_per_reason(planner):
    e = _no_grasp(planner, make_T(rot_z(0.4), (1.5, 0.0, 0.055)))
    assert e.failure_class == "unreachable"
    assert set(e.counts) <= {"out_of_reach", "approach_from_below", "pregrasp_below_table"}
    assert "out_of_reach" in e.counts
    assert e.ik_calls == 0 and e.stopped == "exhausted"  # nothing reached IK
    _check_best(e)
    top = max((r for r in e.rejections if r.reason == "out_of_reach"), key=lambda r: r.score)
    assert e.best["out_of_reach"][0] == top and "from shoulder" in top.detail
    assert top.score == pytest.approx(next(g.quality for g in planner.grasps if g.grasp_id == top.grasp_id))


def test_ik_failures_and_the_spent_budget_are_reported_with_prior_scores(planner):
    """The box walled in on four sides with a tiny IK budget: what IK tried failed on collisions,
    the rest was never reached; each rejection has its quality x P(success) bound."""
    T_bo = make_T(rot_z(0.0), (0.5, 0.0, 0.055))
    sel = dataclasses.replace(CFG.advanced.selection, max_ik_calls=3)
    planner.cfg = with_advanced(CFG, selection=sel)
    walls = {f"wall_y{s}": ((0.3, 0.02, 0.14), (0.5, s * 0.11, 0.07)) for s in (-1, 1)}
    walls |= {f"wall_x{s}": ((0.02, 0.2, 0.14), (0.5 + s * 0.11, 0.0, 0.07)) for s in (-1, 1)}
    for name, (ext, t) in walls.items():
        planner.scene.set_box(name, ext, make_T(t=t))
    try:
        e = _no_grasp(planner, T_bo)
        # the retries search further: twice the budget each time, up to max_ik_budget_factor (4)
        again = [_no_grasp(planner, T_bo) for _ in range(3)]
    finally:
        planner.cfg = CFG
        planner._ik_budget_factor = 1
        for name in walls:
            planner.scene.remove_object(name)
    assert [a.stopped for a in again] == ["calls"] * 3
    calls = [a.ik_calls for a in again]
    assert 6 <= calls[0] <= 8 and 12 <= calls[1] <= 14 and 12 <= calls[2] <= 14, calls
    assert e.failure_class == "unreachable" and e.stopped == "calls" and 3 <= e.ik_calls <= 5
    assert "ik_budget_spent" in e.counts and "pregrasp_in_collision" in e.counts
    assert "wall" in e.best["pregrasp_in_collision"][0].detail
    assert all(0.0 < r.score <= 1.0 for v in e.best.values() for r in v)
    _check_best(e)
    assert f"({e.ik_calls} IK solves, search calls)" in e.reason


def test_the_report_is_bounded():
    best = {
        f"reason_{k}": [Rejection(f"g{k}.{i}", f"reason_{k}", "x" * 500, 0.5) for i in range(3)]
        for k in range(20)
    }
    text = format_best_rejections(best)
    assert len(text) == REPORT_MAX_CHARS and text.endswith("...")
    assert "g0.0 (score 0.500): " + "x" * 67 + "..." in text  # details cut to 70 characters


def test_ik_goes_to_the_grasps_usable_from_the_resting_pose_it_lies_on(planner):
    db = planner.db
    assert db.usable is not None and len(db.resting) >= 2
    for k, pose in enumerate(db.resting):
        T_bo = make_T(rot_z(0.7) @ pose.R_bo, (0.5, 0.0, pose.height_m))
        assert db.resting_pose_of(T_bo) == k
        ids = [g.grasp_id for g in planner.grasps_for(T_bo)]
        assert ids == [db.grasps[i].grasp_id for i in db.usable_from(k)]
        assert 0 < len(ids) < len(planner.grasps)
    tilted = make_T(rot_z(0.3) @ _tilt(0.6), (0.5, 0.0, 0.05))
    assert db.resting_pose_of(tilted) is None
    assert planner.grasps_for(tilted) == planner.grasps  # lying on nothing stored: all


def _tilt(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def test_a_refusal_counts_only_the_grasps_tried_from_that_pose(planner):
    pose = planner.db.resting[0]
    T_bo = make_T(pose.R_bo, (1.6, 0.0, pose.height_m))  # far out of reach, lying on pose 0
    e = _no_grasp(planner, T_bo)
    n = len(planner.db.usable_from(0))
    assert f"no feasible grasp of {n} " in str(e)
    assert sum(e.counts.values()) == n


def test_a_resting_pose_is_matched_up_to_half_the_angle_to_the_next(planner):
    pose = planner.db.resting[0]
    for tilt, expect in ((0.3, 0), (0.4, None)):  # box_a's faces are 90 deg apart: 0.35 rad cap
        T_bo = make_T(_tilt(tilt) @ pose.R_bo, (0.5, 0.0, 0.05))
        got = planner.grasps_for(T_bo)
        if expect is None:
            assert got == planner.grasps
        else:
            assert len(got) == len(planner.db.usable_from(expect))


# ------------------------------------------------------------ grasps raised off the table
def _jenga_planner(**selection):
    from tests.support.configs import with_scenario
    from tests.support.pick_rig import planning_scene

    cfg = with_scenario(CFG, target_object_id="jenga")
    if selection:
        cfg = with_advanced(cfg, selection=dataclasses.replace(cfg.advanced.selection, **selection))
    return ScenePlanner(cfg, scene=planning_scene())


def _lying_flat(pl, dz: float) -> tuple[np.ndarray, list]:
    """The jenga block on its lowest resting pose, its estimate ``dz`` off in height, and the
    grasps usable from that pose."""
    k = int(np.argmin([r.height_m for r in pl.db.resting]))
    rest = pl.db.resting[k]
    T_bo = make_T(rot_z(0.3) @ rest.R_bo, (0.5, 0.05, rest.height_m + dz))
    return T_bo, [pl.grasps[i] for i in pl.db.usable_from(k)]


def test_grasps_whose_hand_an_estimate_too_low_puts_in_the_tables_margin_are_raised():
    """2 mm low: the fingertips the generator kept 1 mm above the 3 mm margin come within it;
    those grasps are raised along -z_g by what they lack (at most 3 mm), the others are kept, and
    a raised grasp's tolerance region is the original's with its depth room moved by the lift."""
    from grasp_executor.planner import TABLE_LIFT_CLEARANCE_M
    from grasp_executor.resting_grasps import lift_needed_m

    pl = _jenga_planner()
    T_bo, grasps = _lying_flat(pl, -0.002)
    out = pl.table_lifted(grasps, T_bo)
    assert len(out) == len(grasps)
    raised = [(g, h) for g, h in zip(grasps, out, strict=True) if h.grasp_id != g.grasp_id]
    assert raised, "a low block 2 mm low: some grasps need raising"
    for g, h in raised:
        back = np.linalg.inv(g.T_og) @ h.T_og
        d = -back[2, 3]
        assert 0.0 < d <= 0.003 and np.allclose(back[:3, :3], np.eye(3)) and np.allclose(back[:2, 3], 0.0)
        assert h.grasp_id == f"{g.grasp_id}+{round(d * 1e4)}" and h.width_m == g.width_m
        left = lift_needed_m((T_bo @ h.T_og)[None], pl.cfg, pl.cfg.pregrasp_offset_m, TABLE_LIFT_CLEARANCE_M)
        assert left[0] == pytest.approx(0.0, abs=1e-9)  # clear of the margin now
        r0, r1 = pl._region(g), pl._region(h)
        np.testing.assert_allclose(r1.lower, r0.lower + [0, 0, 0, 0, 0, d])
        np.testing.assert_allclose(r1.upper, r0.upper + [0, 0, 0, 0, 0, d])
    # at the true height nothing needs it; 10 mm low, the grasps that lack more than 3 mm are kept
    # as they are (then refused in the table's margin)
    T_true, _ = _lying_flat(pl, 0.0)
    assert [h.grasp_id for h in pl.table_lifted(grasps, T_true)] == [g.grasp_id for g in grasps]
    T_far, _ = _lying_flat(pl, -0.010)
    need = lift_needed_m(
        T_far @ np.array([g.T_og for g in grasps]), pl.cfg, pl.cfg.pregrasp_offset_m, TABLE_LIFT_CLEARANCE_M
    )
    kept = [h.grasp_id == g.grasp_id for g, h in zip(grasps, pl.table_lifted(grasps, T_far), strict=True)]
    assert any(need > 0.003) and all(k for k, n in zip(kept, need, strict=True) if n > 0.003)


def test_no_grasp_is_raised_when_it_is_turned_off():
    pl = _jenga_planner(max_table_lift_m=0.0)
    T_bo, grasps = _lying_flat(pl, -0.002)
    assert pl.table_lifted(grasps, T_bo) == grasps
