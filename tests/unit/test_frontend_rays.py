"""The ray-consistent refinement after ICP (registration.refine_along_rays) and its covariance.

Scene clouds are box_a seen by a pinhole camera: each pixel's ray is intersected with the true box
(the mesh ray-cast), its depth perturbed along the ray with seeded noise, as a depth camera does.
"""

from __future__ import annotations

import numpy as np
import pytest

from estimator.frontend import o3d_engine
from estimator.frontend.config import CovarianceConfig, IcpConfig
from estimator.frontend.registration import (
    censi_covariance,
    prepare_model_target,
    refine_along_rays,
    refine_icp,
)
from messages.objects import load_object_model
from messages.se3 import exp_se3, inv, log_se3, make_T, rot_x, rot_z

T_CO_TRUE = make_T(rot_x(-2.2) @ rot_z(0.6), (0.02, -0.01, 0.7))
K = np.array([[290.0, 0.0, 159.5], [0.0, 290.0, 119.5], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def model():
    return load_object_model("box_a")


@pytest.fixture(scope="module")
def target(model):
    return prepare_model_target(model, IcpConfig())


def _pixel_rays(shape=(240, 320)) -> np.ndarray:
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]]
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], axis=-1).reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _render(target, T_co, sigma_z=0.0015, seed=0, ghosts=0):
    """(camera-frame points of the pixels whose ray hits the box, depth noise sigma_z along the
    ray; plus ``ghosts`` points on rays that just miss it at the depth of a neighbour)."""
    rng = np.random.default_rng(seed)
    d_c = _pixel_rays()
    T_oc = inv(T_co)
    t_hit, _ = target.raycaster.cast(T_oc[:3, 3], d_c @ T_oc[:3, :3].T)
    hit = np.isfinite(t_hit)
    p = d_c[hit] * t_hit[hit, None]
    z = p[:, 2] + rng.normal(0.0, sigma_z, hit.sum())
    pts = p * (z / p[:, 2])[:, None]
    if ghosts:
        # rays next to the silhouette that miss the box, given the depth of the nearest hit
        h, w = 240, 320
        mask = hit.reshape(h, w)
        ring = np.zeros_like(mask)
        ring[1:, :] |= mask[:-1, :]
        ring[:-1, :] |= mask[1:, :]
        ring[:, 1:] |= mask[:, :-1]
        ring[:, :-1] |= mask[:, 1:]
        ring &= ~mask
        idx = rng.choice(np.flatnonzero(ring.ravel()), size=ghosts, replace=False)
        z_near = np.median(pts[:, 2])
        g = d_c[idx] / d_c[idx, 2:3] * z_near
        pts = np.vstack([pts, g])
    return pts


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
    pts = _render(target, T_CO_TRUE, seed=1)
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
    clean = refine_icp(_render(target, T_CO_TRUE, seed=2), target, T_CO_TRUE, IcpConfig())
    pts = _render(target, T_CO_TRUE, seed=2, ghosts=80)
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
    pts = _render(target, T_co, seed=3)
    start = T_co @ exp_se3(np.array([0.0, 0.0, 0.0, 0.003, 0.0, 0.001]))
    T_new, _ = refine_along_rays(pts, target, start, IcpConfig(ray_iterations=10))
    d = log_se3(inv(start) @ T_new)
    assert abs(d[3]) < 1e-5  # the in-plane shift along object x stays
    assert abs(log_se3(inv(T_co) @ T_new)[5]) < 3e-4  # the depth along the face normal is fixed


def test_ray_covariance_agrees_with_the_spread_of_repeated_draws(target):
    """The covariance of the ray-refined pose (its information) matches 60 noise draws within 1.3x."""
    errs, sig = [], []
    for k in range(60):
        pts = _render(target, T_CO_TRUE, seed=100 + k)
        reg = refine_icp(pts, target, T_CO_TRUE, IcpConfig())
        fit = censi_covariance(reg, target, CovarianceConfig())
        errs.append(log_se3(inv(T_CO_TRUE) @ reg.T_co))
        sig.append(np.sqrt(np.diag(fit.cov)))
    ratio = np.sqrt((np.array(errs) ** 2).mean(axis=0)) / np.sqrt((np.array(sig) ** 2).mean(axis=0))
    assert np.all(ratio < 1.3) and np.all(ratio > 1 / 1.3), ratio


def test_ray_config_is_validated():
    """Bad ray settings are refused with the field named."""
    with pytest.raises(ValueError, match="ray_iterations"):
        IcpConfig(ray_iterations=-1)
    with pytest.raises(ValueError, match="ray_tukey_c"):
        IcpConfig(ray_tukey_c=0.0)
    with pytest.raises(ValueError, match="ray_min_cos"):
        IcpConfig(ray_min_cos=0.0)
