"""The ray-consistent refinement after ICP (registration.refine_along_rays) and its covariance.

Scene clouds are box_a seen by a pinhole camera: each pixel's ray is intersected with the true box
(the mesh ray-cast), its depth perturbed along the ray with seeded noise, as a depth camera does.
"""

from __future__ import annotations

import numpy as np
import pytest

from estimator.frontend import o3d_engine
from estimator.frontend.config import IcpConfig
from estimator.frontend.registration import (
    prepare_model_target,
    refine_along_rays,
    refine_icp,
)
from messages.objects import load_object_model
from messages.se3 import exp_se3, inv, log_se3, make_T, rot_x
from tests.support.box_rays import T_CO_TRUE, render_box_rays


@pytest.fixture(scope="module")
def model():
    return load_object_model("box_a")


@pytest.fixture(scope="module")
def target(model):
    return prepare_model_target(model, IcpConfig())


def test_raycaster_hits_the_box_and_misses_beside_it(target):
    """MeshRaycaster: the distance to the first face along a ray, its normal, inf on a miss."""
    t, n = target.raycaster.cast(np.array([0.0, 0.0, -1.0]), np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]))
    assert t[0] == pytest.approx(1.0 - 0.055, abs=1e-6)  # the box's -z face is at z = -0.055
    assert abs(n[0] @ np.array([0.0, 0.0, 1.0])) == pytest.approx(1.0, abs=1e-6)
    assert np.isinf(t[1])
    with pytest.raises(ValueError):
        o3d_engine.MeshRaycaster(np.zeros((3, 3)), np.zeros((0, 3), dtype=int))


def test_rays_recover_the_pose_from_noisy_depth(target):
    """From a pose 2 mm / 0.6 deg off, the ray steps land within a few noise-limited tenths of a mm."""
    pts = render_box_rays(target, T_CO_TRUE, seed=1)
    start = T_CO_TRUE @ exp_se3(np.array([0.01, -0.006, 0.004, 0.002, -0.001, 0.0015]))
    T_co, fit = refine_along_rays(pts, target, start, IcpConfig(ray_iterations=10))
    err = log_se3(inv(T_CO_TRUE) @ T_co)
    assert fit is not None and fit.J.shape == (len(fit.weights), 6) and fit.sigma2 > 0
    std = np.sqrt(np.diag(fit.sigma2 * np.linalg.inv((fit.J * fit.weights[:, None]).T @ fit.J)))
    assert np.all(np.abs(err) < 4.0 * std), (err, std)  # within the noise the fit itself states
    assert np.abs(err[3:]).max() < 3e-4
    assert np.sqrt(fit.sigma2) == pytest.approx(0.0015, rel=0.25)  # sigma_z estimated from the residuals


def test_ghost_points_beside_the_silhouette_do_not_pull_the_pose(target):
    """Points on rays that miss the model pair with nothing; nearest-sample ICP is pulled by them."""
    clean = refine_icp(render_box_rays(target, T_CO_TRUE, seed=2), target, T_CO_TRUE, IcpConfig())
    pts = render_box_rays(target, T_CO_TRUE, seed=2, ghosts=80)
    with_rays = refine_icp(pts, target, T_CO_TRUE, IcpConfig())
    without = refine_icp(pts, target, T_CO_TRUE, IcpConfig(ray_iterations=0))
    e_rays = np.abs(log_se3(inv(T_CO_TRUE) @ with_rays.T_co)[3:]).max()
    e_icp = np.abs(log_se3(inv(T_CO_TRUE) @ without.T_co)[3:]).max()
    e_clean = np.abs(log_se3(inv(T_CO_TRUE) @ clean.T_co)[3:]).max()
    assert e_rays < 3e-4 and e_rays < e_icp
    assert e_rays < e_clean + 2e-4


def test_a_direction_no_ray_constrains_does_not_move(target):
    """One visible face: its in-plane shift is not moved by the ray steps (no ray constrains it)."""
    T_co = make_T(rot_x(np.pi), (0.0, 0.0, 0.7))  # the +z face head on; the sides face away
    pts = render_box_rays(target, T_co, seed=3)
    start = T_co @ exp_se3(np.array([0.0, 0.0, 0.0, 0.003, 0.0, 0.001]))
    T_new, _ = refine_along_rays(pts, target, start, IcpConfig(ray_iterations=10))
    d = log_se3(inv(start) @ T_new)
    assert abs(d[3]) < 1e-5  # the in-plane shift along object x stays
    assert abs(log_se3(inv(T_co) @ T_new)[5]) < 3e-4  # the depth along the face normal is fixed


def test_ray_config_is_validated():
    """Bad ray settings are refused with the field named."""
    with pytest.raises(ValueError, match="ray_iterations"):
        IcpConfig(ray_iterations=-1)
    with pytest.raises(ValueError, match="ray_tukey_c"):
        IcpConfig(ray_tukey_c=0.0)
    with pytest.raises(ValueError, match="ray_min_cos"):
        IcpConfig(ray_min_cos=0.0)
