"""Several models per frame (MultiFrontEnd): shared segmentation, exclusive association."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from estimator.frontend.config import FrontendConfig
from estimator.frontend.multi import REASON_ASSOCIATION, MultiFrontEnd
from messages.objects import load_object_model
from messages.se3 import make_T, pose_error, rot_z
from tests.support.synthetic_scene import TABLE, box_mesh, camera, render


@pytest.fixture(scope="module")
def box():
    return load_object_model("box_a")


@pytest.fixture(scope="module")
def cyl():
    return load_object_model("cyl_a")


T_BOX = make_T(rot_z(0.5), (0.5, -0.12, 0.055))
T_CYL = make_T(rot_z(0.0), (0.55, 0.12, 0.05))


def _scene(box, cyl, seed=0, with_cyl=True):
    T_bc, K = camera()
    V, F = cyl.mesh()
    meshes = [TABLE, box_mesh(box.extent_m, T_BOX)]
    if with_cyl:
        meshes.append((V @ T_CYL[:3, :3].T + T_CYL[:3, 3], F))
    return render(meshes, T_bc, K, seed=seed), K, T_bc


ROT_TOL_RAD = np.deg2rad(2.0)


def _close(T_est, T_true, model, tol_m=3e-3, tol_rad=ROT_TOL_RAD):
    e_t, e_r = pose_error(T_est, T_true, list(model.symmetry_transforms(720)))
    assert e_t < tol_m and e_r < tol_rad, (e_t, np.rad2deg(e_r))


def test_two_models_one_frame_each_finds_its_object(box, cyl):
    mfe = MultiFrontEnd(FrontendConfig(), [box, cyl])
    depth, K, T_bc = _scene(box, cyl)
    res = mfe.process(depth, K, T_bc)
    assert set(res) == {"box_a", "cyl_a"}
    assert res["box_a"].ok, res["box_a"].reason
    assert res["cyl_a"].ok, res["cyl_a"].reason
    _close(res["box_a"].observation.T_bo, T_BOX, box)
    _close(res["cyl_a"].observation.T_bo, T_CYL, cyl)
    # the frame was segmented once: the second model reused the first one's points
    assert "back_projection" in res["box_a"].timings_s
    assert "shared_segmentation" in res["cyl_a"].timings_s
    assert "back_projection" not in res["cyl_a"].timings_s
    # next frame, tracking both from their estimates: each in its own window
    depth, K, T_bc = _scene(box, cyl, seed=1)
    priors = {k: r.observation.T_bo for k, r in res.items()}
    res2 = mfe.process(depth, K, T_bc, priors=priors)
    for k in res2:
        assert res2[k].ok and res2[k].used_roi, (k, res2[k].reason)
    _close(res2["box_a"].observation.T_bo, T_BOX, box)
    _close(res2["cyl_a"].observation.T_bo, T_CYL, cyl)


def test_a_cluster_is_explained_by_one_model_only(box, cyl):
    """A twin of box_a (same mesh, other id) cannot claim the one box in the scene."""
    twin = dataclasses.replace(box, object_id="box_twin")
    mfe = MultiFrontEnd(FrontendConfig(), [box, twin])
    depth, K, T_bc = _scene(box, cyl, with_cyl=False)
    res = mfe.process(depth, K, T_bc)
    assert res["box_a"].ok, res["box_a"].reason
    assert not res["box_twin"].ok
    assert res["box_twin"].reason_code in ("no_cluster", REASON_ASSOCIATION), res["box_twin"].reason
    # both tracked at the same place: the conflict is resolved with a reason
    prior = res["box_a"].observation.T_bo
    res = mfe.process(depth, K, T_bc, priors={"box_a": prior, "box_twin": prior})
    assert [r.ok for r in res.values()].count(True) == 1
    loser = next(r for r in res.values() if not r.ok)
    assert loser.reason_code in (REASON_ASSOCIATION, "no_cluster"), loser.reason


def test_bad_arguments(box, cyl):
    with pytest.raises(ValueError, match="at least one"):
        MultiFrontEnd(FrontendConfig(), [])
    with pytest.raises(ValueError, match="distinct"):
        MultiFrontEnd(FrontendConfig(), [box, box])
    mfe = MultiFrontEnd(FrontendConfig(), [box])
    depth, K, T_bc = _scene(box, cyl)
    with pytest.raises(ValueError, match="unknown object models"):
        mfe.process(depth, K, T_bc, priors={"duck": np.eye(4)})


def test_models_without_a_prior_are_searched_in_turns_the_target_every_frame(box, cyl):
    """Four models, none seen yet, one search per frame besides the target's: the target (the
    first model) is searched in every frame, the others in turns; a model not searched in a
    frame has no result for it. Once tracked, a model is processed in every frame."""
    duck, jenga = load_object_model("duck"), load_object_model("jenga")
    cfg = FrontendConfig()
    mfe = MultiFrontEnd(cfg, [box, cyl, duck, jenga])
    assert cfg.init.searches_per_frame == 2
    depth, K, T_bc = _scene(box, cyl)
    seen = []
    for _ in range(3):
        res = mfe.process(depth, K, T_bc)
        assert "box_a" in res and len(res) == 2
        seen.append(next(k for k in res if k != "box_a"))
    assert seen == ["cyl_a", "duck", "jenga"]
    # tracked (a prior and no failures): processed every frame, and with the target tracked
    # both search slots go to the others
    res = mfe.process(depth, K, T_bc)
    assert set(res) == {"box_a", "cyl_a"}
    res = mfe.process(depth, K, T_bc, priors={"box_a": T_BOX, "cyl_a": T_CYL})
    assert set(res) == {"box_a", "cyl_a", "duck", "jenga"}
    res = mfe.process(depth, K, T_bc, priors={"box_a": T_BOX, "cyl_a": T_CYL})
    assert len(res) == 4
    with pytest.raises(ValueError, match="searches_per_frame"):
        dataclasses.replace(cfg.init, searches_per_frame=0)


def _result(T_bo, view_support):
    from estimator.frontend.core import FrameResult, Observation

    o = Observation(np.eye(4), np.eye(6) * 1e-6, 0.95, 0.001, 500, 500, T_bo, view_support=view_support)
    return FrameResult(o, "", {}, {})


def test_objects_whose_boxes_interpenetrate_cannot_both_be_observed_touching_ones_can(box, cyl):
    """box_a (50 x 70 x 110 mm) and cyl_a (60 mm across): observed 40 mm into each other, the
    better supported one stays; touching (their boxes 1 mm apart) both stay. A searched-for
    model's pose inside a tracked object's estimate (that object unseen this frame) is
    rejected; a tracked one's is not (both tracked: the same-frame rule decides)."""
    mfe = MultiFrontEnd(FrontendConfig(), [box, cyl])
    T_b = make_T(t=(0.5, 0.0, 0.055))
    into, touching = make_T(t=(0.5 + 0.015, 0.0, 0.05)), make_T(t=(0.5 + 0.025 + 0.03 + 0.001, 0.0, 0.05))
    for T_c, kept in ((into, {"box_a"}), (touching, {"box_a", "cyl_a"})):
        res = {"box_a": _result(T_b, 0.9), "cyl_a": _result(T_c, 0.8)}
        centres = {k: r.observation.T_bo[:3, 3] for k, r in res.items()}
        mfe._resolve_conflicts(res, centres, {}, searched=set())
        assert {k for k, r in res.items() if r.ok} == kept
    assert res["cyl_a"].ok
    lost = {"box_a": _result(T_b, 0.9), "cyl_a": _result(into, 0.8)}
    mfe._resolve_conflicts(lost, {k: r.observation.T_bo[:3, 3] for k, r in lost.items()}, {}, searched=set())
    assert lost["cyl_a"].reason.startswith(
        f"{REASON_ASSOCIATION}: the same points are better explained by box_a"
    )
    for searched, ok in (({"box_a"}, False), (set(), True)):
        res = {"box_a": _result(T_b, 0.9)}
        mfe._resolve_conflicts(res, {"box_a": T_b[:3, 3]}, {"cyl_a": into}, searched=searched)
        assert res["box_a"].ok == ok
    assert res["box_a"].ok
    res = {"box_a": _result(T_b, 0.9)}
    mfe._resolve_conflicts(res, {"box_a": T_b[:3, 3]}, {"cyl_a": into}, searched={"box_a"})
    assert res["box_a"].reason == f"{REASON_ASSOCIATION}: the pose interpenetrates the estimate of cyl_a"


def test_of_many_tracked_models_the_focus_and_the_longest_unprocessed_go_first(box, cyl):
    duck, jenga = load_object_model("duck"), load_object_model("jenga")
    cfg = FrontendConfig()
    cfg = dataclasses.replace(cfg, init=dataclasses.replace(cfg.init, tracked_per_frame=2))
    mfe = MultiFrontEnd(cfg, [box, cyl, duck, jenga])
    ids = ["box_a", "cyl_a", "duck", "jenga"]
    got = []
    for frame in range(1, 5):
        now = mfe._tracked_now(ids, "duck")
        for o in now:
            mfe._processed_at[o] = frame
        got.append(now)
    assert all(g[0] == "duck" and len(g) == 2 for g in got)
    assert [g[1] for g in got] == ["box_a", "cyl_a", "jenga", "box_a"]
    assert mfe._tracked_now(ids[:2], "duck") == ids[:2]  # within the budget: all
    depth, K, T_bc = _scene(box, cyl)
    with pytest.raises(ValueError, match="focus on an unknown object model"):
        mfe.process(depth, K, T_bc, focus="mug")


def test_each_model_is_given_the_boxes_of_the_others_to_leave_out_of_its_window(box, cyl, monkeypatch):
    """The others observed in this frame (box_a, tracked first) or tracked (their priors) are
    passed to each model as boxes (its model bounds grown 5 mm) to leave out of its window."""
    from estimator.frontend.core import FrontEnd

    given = {}
    real = FrontEnd.process

    def spy(self, *a, exclude_boxes=(), **k):
        given[id(self)] = exclude_boxes
        return real(self, *a, exclude_boxes=exclude_boxes, **k)

    monkeypatch.setattr(FrontEnd, "process", spy)
    mfe = MultiFrontEnd(FrontendConfig(), [box, cyl])
    depth, K, T_bc = _scene(box, cyl)
    res = mfe.process(depth, K, T_bc, priors={"box_a": T_BOX, "cyl_a": T_CYL})
    (to_box,), (to_cyl,) = given[id(mfe.fronts["box_a"])], given[id(mfe.fronts["cyl_a"])]
    np.testing.assert_allclose(to_box[0][:3, 3], T_CYL[:3, 3], atol=1e-9)  # cyl_a's prior
    np.testing.assert_allclose(to_box[1], [0.035, 0.035, 0.055], atol=1e-6)
    np.testing.assert_allclose(to_cyl[0], res["box_a"].observation.T_bo, atol=1e-9)  # observed
    np.testing.assert_allclose(to_cyl[1], np.asarray(box.extent_m) / 2 + 0.005, atol=1e-6)


@pytest.mark.xfail(
    strict=True,
    reason="known gap (issue 14): a cylinder a third hidden behind a box fails the RMSE gate at its "
    "true pose (point-to-plane RMSE 5.75 mm > 2 mm with ICP at the truth, inlier RMSE 2.1 mm); "
    "the neighbour's own points are left out of its window, the occlusion is not handled",
)
def test_a_neighbour_set_down_next_to_an_object_stays_out_of_its_tracking_window(box, cyl):
    """box_a and cyl_a set down 10 cm apart (the second place spot behind the first, as the
    camera sees them; the executor's first version placed them so): each tracked from its prior,
    each registers, the other's points left out of its window."""
    T_b, T_c = make_T(t=(0.45, -0.30, 0.055)), make_T(t=(0.35, -0.30, 0.05))
    T_bc, K = camera()
    V, F = cyl.mesh()
    meshes = [TABLE, box_mesh(box.extent_m, T_b), (V @ T_c[:3, :3].T + T_c[:3, 3], F)]
    depth = render(meshes, T_bc, K, seed=4)
    mfe = MultiFrontEnd(FrontendConfig(), [box, cyl])
    mfe.process(depth, K, T_bc)  # the table plane (tracking windows need it)
    for seed in (5, 6):
        depth = render(meshes, T_bc, K, seed=seed)
        res = mfe.process(depth, K, T_bc, priors={"box_a": T_b, "cyl_a": T_c}, focus="cyl_a")
        assert res["cyl_a"].ok and res["box_a"].ok, (res["cyl_a"].reason, res["box_a"].reason)
        _close(res["cyl_a"].observation.T_bo, T_c, cyl)
        _close(res["box_a"].observation.T_bo, T_b, box)
