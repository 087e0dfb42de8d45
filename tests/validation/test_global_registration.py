"""Global registration (FPFH + RANSAC + ICP) on ray-cast partial views with no pose prior.

Scene: the object alone (no table) at a seeded random orientation, centred near
(0.5, 0, 0.06) in the base frame, seen by the shared default camera (eye (1.05, 0, 0.55)
looking at (0.5, 0, 0.05), 320x240, 45 deg vertical FOV) with 1 mm Gaussian depth noise.
Success = within 5 mm and 5 deg of the truth modulo the model's symmetries.
"""

from __future__ import annotations

import numpy as np
import pytest

from estimator.frontend.config import IcpConfig
from estimator.frontend.global_registration import (
    GlobalRegConfig,
    global_register,
    prepare_global_model,
    voxel_representatives,
)
from estimator.frontend.registration import prepare_model_target
from estimator.frontend.segmentation import backproject
from messages.objects import load_object_model
from messages.se3 import exp_so3, inv, make_T, pose_error
from tests.support.synthetic_scene import camera
from tests.support.synthetic_scene import render as scene_render

POS_TOL_M, ROT_TOL_RAD = 0.005, np.deg2rad(5.0)
N_POSES = 50


def render(V_b, F, T_bc, K, seed) -> np.ndarray:
    """float32 z-depth image (NaN = no hit) of one triangle mesh given in frame b."""
    return scene_render([(V_b, F)], T_bc, K, seed=seed)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniform random rotation (axis-angle from a uniform unit quaternion)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    angle = 2.0 * np.arccos(np.clip(q[0], -1.0, 1.0))
    axis = q[1:] / max(np.linalg.norm(q[1:]), 1e-12)
    return exp_so3(angle * axis)


def random_views(model, n: int, seed: int):
    """``n`` (cluster points in c, true T_co) pairs of seeded random poses."""
    V, F = model.mesh()
    T_bc, K = camera()
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        t = (0.5 + rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 0.06)
        T_bo = make_T(random_rotation(rng), t)
        depth = render(V @ T_bo[:3, :3].T + T_bo[:3, 3], F, T_bc, K, seed=1000 * seed + i)
        out.append((backproject(depth, K), inv(T_bc) @ T_bo))
    return out


def success_rate(
    model, cfg: GlobalRegConfig, n: int, seed: int, model_samples: int = 2000
) -> tuple[float, float]:
    """(fraction of views registered within tolerance, median seconds per call)."""
    target = prepare_model_target(model, IcpConfig(model_samples=model_samples))
    gm = prepare_global_model(target, cfg)
    ok, times = 0, []
    for i, (pts_c, T_co_true) in enumerate(random_views(model, n, seed)):
        res = global_register(pts_c, target, cfg, rng_seed=i, model=gm)
        e_t, e_r = pose_error(res.T_co, T_co_true, list(model.symmetries))
        ok += int(e_t < POS_TOL_M and e_r < ROT_TOL_RAD)
        times.append(res.time_s)
        assert res.n_correspondences > 0 and 0.0 <= res.fitness <= 1.0
    return ok / n, float(np.median(times))


def test_duck_random_poses_success_rate():
    # Measured 49/50 (98%). RANSAC runs on threads and is not bit-reproducible, so the test
    # keeps a floor with margin; the 95% target is for the front-end benchmark to show.
    rate, _ = success_rate(load_object_model("duck"), GlobalRegConfig(), N_POSES, seed=123)
    assert rate >= 0.9


def test_box_random_poses_success_rate_up_to_symmetry():
    # Measured 74% over 50 poses: with two faces in view a 90 deg turn also fits (fitness > 0.9);
    # the front end's free-space check is what rejects those.
    rate, _ = success_rate(load_object_model("box_a"), GlobalRegConfig(), 10, seed=7)
    assert rate >= 0.5


def test_mug_random_poses_measured_floor():
    # The mug is a surface of revolution but for its handle: FPFH finds few distinctive
    # matches: measured 22% over 50 poses with 2000 model samples, 40-60% over 20 with 6000
    # (thin walls: the inside doubles the surface). This pins the floor, not a target.
    model = load_object_model("mug")
    rate, _ = success_rate(model, GlobalRegConfig(), 10, seed=123, model_samples=6000)
    assert rate >= 0.2


def test_result_is_consistent_with_a_transformed_cluster():
    """Moving the cluster by a known rigid motion moves the estimate by the same motion."""
    model = load_object_model("duck")
    target = prepare_model_target(model, IcpConfig())
    cfg = GlobalRegConfig()
    pts_c, T_co_true = random_views(model, 1, seed=5)[0]
    T_move = make_T(exp_so3(np.array([0.3, -0.2, 0.5])), (0.02, -0.01, 0.03))
    moved = pts_c @ T_move[:3, :3].T + T_move[:3, 3]
    a = global_register(pts_c, target, cfg, rng_seed=0)
    b = global_register(moved, target, cfg, rng_seed=0)
    e_t, e_r = pose_error(a.T_co, T_co_true)
    assert e_t < POS_TOL_M and e_r < ROT_TOL_RAD
    e_t, e_r = pose_error(b.T_co, T_move @ T_co_true)
    assert e_t < POS_TOL_M and e_r < ROT_TOL_RAD
    assert a.time_s > 0.0 and a.rmse < 0.003


def test_voxel_representatives_one_per_cell():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0.0, 0.02, size=(500, 3))
    idx = voxel_representatives(pts, 0.005)
    keys = np.floor(pts / 0.005).astype(int)
    assert len(np.unique(keys[idx], axis=0)) == len(idx) == len(np.unique(keys, axis=0))
    assert np.all(np.diff(idx) > 0)
    assert len(voxel_representatives(np.zeros((0, 3)), 0.005)) == 0


def test_too_small_cluster_and_bad_input_raise():
    model = load_object_model("duck")
    target = prepare_model_target(model, IcpConfig())
    with pytest.raises(ValueError, match="need >= 10"):
        global_register(np.full((5, 3), 0.5), target, GlobalRegConfig(), 0)
    with pytest.raises(ValueError, match="finite Nx3"):
        global_register(np.full((20, 2), 0.5), target, GlobalRegConfig(), 0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"voxel_m": 0.0}, "voxel_m"),
        ({"edge_length_ratio": 1.5}, "edge_length_ratio"),
        ({"confidence": 0.0}, "confidence"),
        ({"n_trials": 0}, "n_trials"),
        ({"refine_max_iterations": (10,)}, "refinement"),
        ({"refine_kernel": "l3"}, "refinement"),
    ],
)
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GlobalRegConfig(**kwargs)
