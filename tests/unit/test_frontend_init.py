"""Front-end initialisation: global registration without a prior, the prior estimate with one."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.frontend.config import FrontendConfig
from estimator.frontend.core import FrontEnd
from messages.objects import load_object_model
from messages.se3 import exp_se3, make_T, rot_z
from tests.support.asserts import assert_pose_close
from tests.support.synthetic_scene import TABLE, camera, render


def _scene(model, T_bo, seed=0):
    V, F = model.mesh()
    T_bc, K = camera()
    mesh = (V @ T_bo[:3, :3].T + T_bo[:3, 3], F)
    return render([TABLE, mesh], T_bc, K, seed=seed), K, T_bc


@pytest.fixture(scope="module")
def duck():
    return load_object_model("duck")


def _resting(model, yaw: float, x=0.5, y=0.0) -> np.ndarray:
    V, _ = model.mesh()
    return make_T(rot_z(yaw), (x, y, -V[:, 2].min()))


@pytest.mark.parametrize("yaw", [0.3, 2.0, -2.5])
def test_without_prior_global_registration_runs_and_the_pose_is_right(duck, yaw):
    T_true = _resting(duck, yaw)
    depth, K, T_bc = _scene(duck, T_true, seed=3)
    fe = FrontEnd(FrontendConfig(), duck)
    res = fe.process(depth, K, T_bc)
    assert fe._n_global == 1
    assert res.observation is not None, res.reason
    assert_pose_close(res.observation.T_bo, T_true, duck.symmetries)


def test_frame_reports_the_ransac_seed_that_repeats_its_global_registration(duck):
    """FrameResult.global_seed: the global registration of the registered cluster with that seed
    is the one the frame ran (the benchmark times raw registration with it); None from a prior."""
    T_true = _resting(duck, 0.9)
    depth, K, T_bc = _scene(duck, T_true, seed=6)
    fe = FrontEnd(FrontendConfig(), duck)
    fe.process(depth, K, T_bc)  # a second frame: the seed is no longer the first one
    res = fe.process(depth, K, T_bc)
    assert res.observation is not None, res.reason
    assert res.global_seed == fe._n_global == 2
    again = fe.global_registration(res.cluster_points_c, res.global_seed)
    assert_pose_close(T_bc @ again.T_co, res.observation.T_bo, duck.symmetries)
    tracked = fe.process(depth, K, T_bc, T_bo_ref=res.observation.T_bo)
    assert tracked.observation is not None and tracked.global_seed is None


def test_with_a_prior_no_global_registration_and_the_prior_seeds_icp(duck):
    T_true = _resting(duck, 1.1)
    depth, K, T_bc = _scene(duck, T_true, seed=4)
    fe = FrontEnd(FrontendConfig(), duck)
    prior = T_true @ exp_se3(np.array([0.0, 0.0, 0.08, 0.01, -0.01, 0.0]))  # 4.6 deg, 1.4 cm off
    res = fe.process(depth, K, T_bc, T_bo_ref=prior)
    assert fe._n_global == 0
    assert res.observation is not None, res.reason
    assert_pose_close(res.observation.T_bo, T_true, duck.symmetries)


def test_prior_from_another_object_is_not_used_as_a_seed(duck):
    """A prior 30 cm away belongs to another cluster: the PCA candidates still find the duck."""
    T_true = _resting(duck, -0.7)
    depth, K, T_bc = _scene(duck, T_true, seed=5)
    far = make_T(rot_z(0.2), (0.5, 0.3, 0.04))
    res = FrontEnd(FrontendConfig(), duck).process(depth, K, T_bc, T_bo_ref=far)
    if res.observation is not None:  # PCA alone may or may not resolve the duck; never a wrong pose
        assert_pose_close(res.observation.T_bo, T_true, duck.symmetries)
    else:
        assert res.reason


def test_tracking_lost_reinitialises_globally(duck):
    """After reinit_after_failures empty frames the prior no longer seeds ICP: global registration runs."""
    T_true = _resting(duck, 0.9)
    depth, K, T_bc = _scene(duck, T_true, seed=6)
    empty = np.full_like(depth, np.nan)
    fe = FrontEnd(FrontendConfig(), duck)
    n = FrontendConfig().init.reinit_after_failures
    for _ in range(n - 1):
        assert fe.process(empty, K, T_bc, T_bo_ref=T_true).observation is None
    fe.process(depth, K, T_bc, T_bo_ref=T_true)
    assert fe._n_global == 0  # still tracking: the prior seeds ICP
    for _ in range(n):
        assert fe.process(empty, K, T_bc, T_bo_ref=T_true).observation is None
    res = fe.process(depth, K, T_bc, T_bo_ref=T_true)
    assert fe._n_global == 1  # lost: global registration again
    assert res.observation is not None, res.reason
    assert_pose_close(res.observation.T_bo, T_true, duck.symmetries)
    fe.process(depth, K, T_bc, T_bo_ref=T_true)
    assert fe._n_global == 1  # the success reset the failure count


@pytest.mark.parametrize("rest_index", [0, 1, 2])
@pytest.mark.parametrize("yaw", [0.4, -2.2])
def test_resting_candidates_contain_the_true_pose_on_the_table(duck, rest_index, yaw):
    """An object lying on the table is one of its resting poses turned and shifted in the plane:
    among the guesses from the table plane is one within a yaw step and a few cm of the truth."""
    from estimator.frontend.registration import resting_candidates
    from messages.se3 import rotation_angle_rad

    rests = duck.resting_poses()
    rest = rests[rest_index % len(rests)]
    T_true = make_T(rot_z(yaw), (0.5, 0.05, 0.0)) @ rest.T_bo
    depth, K, T_bc = _scene(duck, T_true, seed=5)
    fe = FrontEnd(FrontendConfig(), duck)
    res = fe.process(depth, K, T_bc)
    assert res.cluster_points_c is not None, res.reason
    cluster_c = res.cluster_points_c
    steps = 12
    cands = resting_candidates(
        cluster_c, T_bc, (0.0, 0.0, 1.0, 0.0), fe.target, [r.R_bo for r in rests], steps, (0.5,)
    )
    assert len(cands) == steps * len(rests)
    errs = []
    for T_co in cands:
        T_bo = T_bc @ T_co
        errs.append(
            (rotation_angle_rad(T_true[:3, :3].T @ T_bo[:3, :3]), np.linalg.norm(T_bo[:3, 3] - T_true[:3, 3]))
        )
        # every guess stands on the plane: its lowest vertex at z = 0
        V = fe.target.vertices_o @ T_bo[:3, :3].T + T_bo[:3, 3]
        assert V[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    best = min(errs, key=lambda e: e[0])
    assert best[0] <= np.pi / steps + 1e-6 and best[1] < 0.04, best
    with pytest.raises(ValueError, match="finite normal"):  # an ill-posed plane is refused
        resting_candidates(cluster_c, T_bc, (0.0, 0.0, 0.0, 0.0), fe.target, [rests[0].R_bo], 1, (0.5,))
