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
