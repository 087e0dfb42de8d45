"""The executor under near-symmetric hypotheses: P(success) is the mixture over them, a grasp that
works only if the estimate is right is refused, and views rank by how well they separate them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from grasp_executor.config import ExecutorConfig
from grasp_executor.grasp_db import load_database
from grasp_executor.hypotheses import relative_symmetries
from grasp_executor.planner import ScenePlanner
from grasp_executor.uncertainty import REFUSAL_REASON
from grasp_executor.view_planning import DEFAULT_WRIST_CAMERA, ViewCamera, ViewPlanner, ViewPlanningConfig
from grasp_executor.view_separation import separation_nats
from messages.near_symmetry import near_symmetries
from messages.objects import load_object_model
from messages.se3 import look_at, make_T, rot_z
from messages.types import ObjectEstimate, PoseHypothesis
from tests.support.configs import with_scenario

LEGO = load_object_model("lego")
CFG = with_scenario(ExecutorConfig(), target_object_id="lego")
T_BO = make_T(rot_z(0.3), [0.5, 0.05, LEGO.extent_m[2] / 2])
COV = np.diag([1e-5] * 3 + [1e-6] * 3)  # 3 mrad, 1 mm
FLIP = next(n for n in near_symmetries(LEGO) if n.kind == "turn").N  # studs down


def _estimate(p_flip: float, T_bo: np.ndarray = T_BO) -> ObjectEstimate:
    hyp = (PoseHypothesis(T_bo @ FLIP, p_flip),) if p_flip > 0 else ()
    return ObjectEstimate(
        stamp_s=1.0, object_id="lego", T_bo=T_bo, cov_bo=COV, observations_fused=5,
        probability=1.0 - p_flip, hypotheses=hyp,
    )  # fmt: skip


@pytest.fixture(scope="module")
def planner():
    from grasp_executor.planning_scene import PlanningScene

    with PlanningScene(CFG) as sc:
        yield ScenePlanner(CFG, scene=sc)


def _mixture(planner, est):
    p, b = planner._p_success_fns(est.cov_bo)
    return planner._hypotheses.p_success_fns(est, p, b), (p, b)


def test_no_hypotheses_leaves_the_single_pose_functions_as_they_are(planner) -> None:
    (pm, bm), (p, b) = _mixture(planner, _estimate(0.0))
    assert pm is p and bm is b


def test_relative_symmetry_is_the_flip() -> None:
    (t,) = relative_symmetries(_estimate(0.4))
    assert t.probability == pytest.approx(0.4)
    np.testing.assert_allclose(t.N, FLIP, atol=1e-9)


def test_mixture_weighs_each_hypothesis_and_refuses_grasps_that_fail_the_flip(planner) -> None:
    """At 50/50 a grasp counts only as far as it works under both poses; the DB has grasps across
    the brick's sides that survive the flip (the flip about x_o maps the side faces onto
    themselves) and top grasps that do not (the studs: under the flip the fingers meet the hollow
    bottom, or the pads land elsewhere)."""
    grasps = load_database("lego", CFG).grasps[::3]
    (pm, bm), (p, b) = _mixture(planner, _estimate(0.5))
    hg = planner._hypotheses
    both, only_primary = 0, 0
    for g in grasps:
        p0, _ = p(g, None)
        pmix, why = pm(g, None)
        c = hg.conditional(g, FLIP)
        assert 0.0 <= pmix <= 1.0 + 1e-9
        assert pmix <= bm(g, None) + 1e-9  # the bound stays a bound
        if c.T_c is None:  # invalid under the flip: only the primary's half counts
            assert pmix == pytest.approx(0.5 * p0, abs=1e-9)
        if pmix >= CFG.advanced.uncertainty.min_p_success:
            assert why is None
            both += 1
        elif p0 >= CFG.advanced.uncertainty.min_p_success:
            assert why.startswith(REFUSAL_REASON) and "near-symmetric hypotheses" in why
            only_primary += 1
    assert both > 0, "some grasp works whichever way up the brick is"
    assert only_primary > 0, "some grasp would only work if the estimate is right"


def test_a_confident_estimate_is_nearly_the_single_pose_answer(planner) -> None:
    grasps = load_database("lego", CFG).grasps[:20]
    (pm, _), (p, _) = _mixture(planner, _estimate(0.001))
    for g in grasps:
        assert pm(g, None)[0] == pytest.approx(p(g, None)[0], abs=0.002)


def test_select_with_hypotheses_chooses_a_grasp_valid_under_both(planner) -> None:
    q = np.asarray(CFG.home_q_rad, dtype=float)
    sel = planner.select(_estimate(0.5), q)
    c = planner._hypotheses.conditional(sel.chosen.grasp, FLIP)
    assert c.T_c is not None, "the chosen grasp must also hold the flipped brick"


# ----------------------------------------------------------------------- separating views
CAM = ViewCamera.of(DEFAULT_WRIST_CAMERA)
VCFG = ViewPlanningConfig()


def _sep(vp: ViewPlanner, T_bc, T_a, T_b) -> float:
    a = vp.samples(LEGO)[2]
    return separation_nats(vp.visible_points_c(T_bc, T_a, LEGO), vp.visible_points_c(T_bc, T_b, LEGO), a, CAM)


def test_separation_is_zero_for_the_same_pose_and_large_for_the_flip_from_above(planner) -> None:
    vp = ViewPlanner(planner.scene, VCFG)
    c = T_BO[:3, 3]
    T_top = look_at(c + [0.0, 0.0, 0.3], c, up=(1.0, 0.0, 0.0))
    assert _sep(vp, T_top, T_BO, T_BO) == 0.0
    top = _sep(vp, T_top, T_BO, T_BO @ FLIP)
    assert top > 10.0, "studs up or down is plain from above"
    T_far = look_at(c + [0.0, 0.0, 5.0], c, up=(1.0, 0.0, 0.0))  # beyond the depth range
    assert _sep(vp, T_far, T_BO, T_BO @ FLIP) == 0.0


def test_separation_is_symmetric_in_its_poses(planner) -> None:
    vp = ViewPlanner(planner.scene, VCFG)
    c = T_BO[:3, 3]
    T_side = look_at(c + [0.25, 0.1, 0.15], c)
    a = _sep(vp, T_side, T_BO, T_BO @ FLIP)
    b = _sep(vp, T_side, T_BO @ FLIP, T_BO)
    assert a == pytest.approx(b, rel=0.35)  # the same cells, either way round


def test_view_plan_with_hypotheses_ranks_separating_views_first(planner) -> None:
    q = np.asarray(CFG.home_q_rad, dtype=float)
    vp = ViewPlanner(planner.scene, VCFG)
    g = planner.best_by_quality()
    planner.scene.set_object("lego", LEGO, T_BO)
    plan = vp.plan(T_BO, COV, LEGO, g.T_og, q, (T_BO @ FLIP,))
    assert plan.ranked, "some view is reachable"
    seps = [min(v.separation_nats, VCFG.separation_target_nats) for v in plan.ranked]
    assert seps == sorted(seps, reverse=True)
    assert math.isfinite(plan.ranked[0].separation_nats) and seps[0] > 3.0
    plain = vp.plan(T_BO, COV, LEGO, g.T_og, q)
    assert all(math.isnan(v.separation_nats) for v in plain.ranked)


# ------------------------------------------------------- hypotheses a resting object cannot be in
MUG = load_object_model("mug")
MUG_CFG = with_scenario(ExecutorConfig(), target_object_id="mug")


@pytest.fixture(scope="module")
def mug_planner():
    from grasp_executor.planning_scene import PlanningScene

    with PlanningScene(MUG_CFG) as sc:
        yield ScenePlanner(MUG_CFG, scene=sc)


def _mug_estimate(planner, pose_index: int) -> ObjectEstimate:
    rest = planner.db.resting[pose_index]
    T = make_T(rot_z(0.4) @ rest.R_bo, [0.5, 0.0, rest.height_m])
    Ns = [n.N for n in near_symmetries(MUG)]
    p = 0.5 / len(Ns)
    return ObjectEstimate(
        stamp_s=1.0, object_id="mug", T_bo=T, cov_bo=COV, observations_fused=5, probability=0.5,
        hypotheses=tuple(PoseHypothesis(T @ N, p) for N in Ns),
    )  # fmt: skip


def test_a_mug_on_its_side_keeps_only_the_hypotheses_it_could_rest_in(mug_planner) -> None:
    """On its side the mug rests on its body and handle: spun about its axis by most steps the
    handle would float or sink into the table (no resting pose), and those hypotheses go, their
    mass spread over the rest; the half turn that puts the handle on the other side stays."""
    db = mug_planner.db
    side = next(k for k, r in enumerate(db.resting) if abs(r.normal_o[2]) < 0.5)
    est = _mug_estimate(mug_planner, side)
    out = mug_planner.resting_hypotheses(est)
    assert 0 < len(out.hypotheses) < len(est.hypotheses)
    assert all(db.resting_pose_of(h.T_bo) is not None for h in out.hypotheses)
    dropped = [h for h in est.hypotheses if db.resting_pose_of(h.T_bo) is None]
    assert len(dropped) == len(est.hypotheses) - len(out.hypotheses)
    total = lambda e: e.probability + sum(h.probability for h in e.hypotheses)  # noqa: E731
    assert total(out) == pytest.approx(total(est))
    assert out.probability > est.probability


def test_an_upright_mug_keeps_every_spin(mug_planner) -> None:
    """Upright, every spin about its axis rests on the same base: nothing to drop."""
    up = next(k for k, r in enumerate(mug_planner.db.resting) if r.normal_o[2] < -0.9)
    est = _mug_estimate(mug_planner, up)
    spins = [h for h in est.hypotheses if mug_planner.db.resting_pose_of(h.T_bo) is not None]
    out = mug_planner.resting_hypotheses(est)
    assert len(out.hypotheses) == len(spins)
