"""Registration core: Jacobian, ICP from candidates, gates, covariance, symmetry.

Scene clouds here are the camera-facing part of box_a's surface (a convex box has no
self-occlusion), sampled densely and perturbed along the viewing ray with seeded noise.
"""

from __future__ import annotations

import numpy as np
import pytest

from estimator.frontend.config import CovarianceConfig, GateConfig, IcpConfig, InitConfig
from estimator.frontend.registration import (
    REASON_DEGENERATE,
    REASON_FEW_CORRESPONDENCES,
    REASON_FREE_SPACE,
    REASON_HIGH_RMSE,
    REASON_LOW_FITNESS,
    censi_covariance,
    gate_registration,
    initial_candidates,
    point_to_plane_jacobian,
    point_to_plane_residuals,
    prepare_model_target,
    refine_icp,
    register_candidates,
    resolve_symmetry,
    view_support,
)
from estimator.frontend.segmentation import mesh_surface_shape, transform_points
from messages.objects import ObjectModel, load_object_model, sample_surface
from messages.se3 import adjoint, exp_se3, inv, log_se3, make_T, pose_error, rot_x, rot_y, rot_z

# Camera 0.7 m from the box, looking at it from the front and above (camera frame c).
T_CO_TRUE = make_T(rot_x(-2.2) @ rot_z(0.6), (0.02, -0.01, 0.7))
K = np.array([[290.0, 0.0, 159.5], [0.0, 290.0, 119.5], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def model() -> ObjectModel:
    return load_object_model("box_a")


@pytest.fixture(scope="module")
def target(model):
    return prepare_model_target(model, IcpConfig())


def visible_cloud(model, T_co, n=6000, noise_m=0.001, seed=0, faces=None):
    """Camera-frame points on the camera-facing faces, noise along the viewing ray."""
    rng = np.random.default_rng(seed)
    V, F = model.mesh()
    q, nrm = sample_surface(V, F, n, rng)
    p = transform_points(T_co, q)
    n_c = nrm @ T_co[:3, :3].T
    keep = np.einsum("ij,ij->i", n_c, p) < 0
    if faces is not None:  # restrict to faces with these object-frame normals
        keep &= np.any([np.all(np.isclose(nrm, f), axis=1) for f in faces], axis=0)
    p = p[keep]
    ray = p / np.linalg.norm(p, axis=1, keepdims=True)
    return p + rng.normal(0.0, noise_m, (len(p), 1)) * ray


def test_mesh_shape_of_box_is_exact(model):
    V, F = model.mesh()
    shape = mesh_surface_shape(V, F)
    np.testing.assert_allclose(shape.centroid, 0.0, atol=1e-12)
    np.testing.assert_allclose(shape.extents_m, [0.11, 0.07, 0.05], atol=1e-12)
    np.testing.assert_allclose(np.abs(shape.axes), [[0, 0, 1], [0, 1, 0], [1, 0, 0]], atol=1e-12)
    assert np.linalg.det(shape.axes) == pytest.approx(1.0)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    T_co = make_T(rot_x(0.4) @ rot_y(-0.3), (0.05, -0.02, 0.6))
    p_c = rng.normal([0, 0, 0.6], 0.05, (40, 3))
    q_o = rng.normal(0.0, 0.05, (40, 3))
    n_o = rng.normal(size=(40, 3))
    n_o /= np.linalg.norm(n_o, axis=1, keepdims=True)
    J = point_to_plane_jacobian(transform_points(inv(T_co), p_c), n_o)
    h = 1e-6
    J_num = np.zeros_like(J)
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        r_p = point_to_plane_residuals(T_co @ exp_se3(e), p_c, q_o, n_o)
        r_m = point_to_plane_residuals(T_co @ exp_se3(-e), p_c, q_o, n_o)
        J_num[:, k] = (r_p - r_m) / (2 * h)
    np.testing.assert_allclose(J, J_num, atol=1e-8)


def test_candidates_are_distinct_up_to_symmetry(model, target):
    cloud = visible_cloud(model, T_CO_TRUE)
    cfg = InitConfig()
    cands = initial_candidates(cloud, target, cfg)
    assert len(target.flips) == 1  # box_a: all four sign flips are symmetries
    assert len(cands) == len(cfg.spin_angles_deg) * len(cfg.view_push_fractions)
    asym = ObjectModel("box_asym", model.mesh_path, model.extent_m, 0.1, 1.0, "none", symmetries=())
    t_asym = prepare_model_target(asym, IcpConfig())
    assert len(t_asym.flips) == 4
    assert len(initial_candidates(cloud, t_asym, cfg)) == 4 * len(cands)
    best = min(pose_error(T, T_CO_TRUE, list(model.symmetries))[1] for T in cands)
    assert best < np.deg2rad(35)  # the PCA guess is coarse but in the basin


def test_icp_recovers_pose_from_the_candidates(model, target):
    cloud = visible_cloud(model, T_CO_TRUE, seed=2)
    cands = initial_candidates(cloud, target, InitConfig())
    reg = register_candidates(cloud, target, cands, InitConfig(), IcpConfig())
    e_t, e_r = pose_error(reg.T_co, T_CO_TRUE, list(model.symmetries))
    assert e_t < 1e-3 and e_r < np.deg2rad(0.3)
    fit = censi_covariance(reg, target, CovarianceConfig())
    assert gate_registration(reg, fit, GateConfig()) == ""
    assert 0.0004 < fit.plane_rmse_m < 0.001  # 1 mm ray noise seen along the face normals


def test_wildly_wrong_init_is_gated_by_correspondences(model, target):
    cloud = visible_cloud(model, T_CO_TRUE, seed=3)
    far = T_CO_TRUE @ make_T(t=(1.0, 0.0, 0.0))  # 1 m off
    reg = refine_icp(cloud, target, far, IcpConfig())
    # Open3D's failure mode: fitness 0 and RMSE 0 -- an RMSE-only check would pass it.
    assert reg.n_correspondences == 0 and reg.fitness == 0.0 and reg.inlier_rmse_m == 0.0
    fit = censi_covariance(reg, target, CovarianceConfig())
    reason = gate_registration(reg, fit, GateConfig())
    assert reason.startswith(REASON_FEW_CORRESPONDENCES), reason


def test_clutter_is_gated_by_fitness(model, target):
    cloud = visible_cloud(model, T_CO_TRUE, seed=4)
    rng = np.random.default_rng(4)
    clutter = rng.uniform(-0.1, 0.1, (len(cloud), 3)) + T_CO_TRUE[:3, 3]
    local = transform_points(inv(T_CO_TRUE), clutter)
    clutter = clutter[np.any(np.abs(local) > 0.5 * np.array(model.extent_m) + 0.01, axis=1)]
    scene = np.vstack([cloud, clutter[: len(cloud) // 2 + 50]])
    reg = refine_icp(scene, target, T_CO_TRUE, IcpConfig())
    fit = censi_covariance(reg, target, CovarianceConfig())
    reason = gate_registration(reg, fit, GateConfig())
    assert reason.startswith(REASON_LOW_FITNESS), reason
    assert pose_error(reg.T_co, T_CO_TRUE)[0] < 2e-3  # the robust kernel held the pose


def test_noisy_cloud_is_gated_by_rmse(model, target):
    gate = GateConfig(max_rmse_m=0.0012)
    for noise_m, ok in ((0.001, True), (0.003, False)):
        cloud = visible_cloud(model, T_CO_TRUE, noise_m=noise_m, seed=5)
        reg = refine_icp(cloud, target, T_CO_TRUE, IcpConfig())
        reason = gate_registration(reg, censi_covariance(reg, target, CovarianceConfig()), gate)
        assert (reason == "") == ok, reason
        if not ok:
            assert reason.startswith(REASON_HIGH_RMSE), reason


def test_one_face_is_weak_in_its_spin_two_faces_weak_along_their_edge(model, target):
    # This view sees only the +z and +y faces (the x faces are edge-on).
    T_co = make_T(rot_x(-2.2), (0.0, 0.0, 0.7))
    cloud = visible_cloud(model, T_co, seed=6, faces=[(0, 0, 1)])
    reg = refine_icp(cloud, target, T_co, IcpConfig())
    fit = censi_covariance(reg, target, CovarianceConfig())
    # One face: the spin about its normal (object z) rests on a thin silhouette: flagged, not hidden
    # (with the shift along the face's long side, which only that outline holds too).
    assert 1 <= fit.n_weak <= 2 and fit.info_eig_ratio < CovarianceConfig().weak_eig_ratio
    assert max(abs(d @ np.eye(6)[2]) for d in fit.weak_directions) > 0.99  # omega_z
    assert np.all(np.isfinite(fit.cov))
    sigma = np.sqrt(np.diag(fit.cov))
    assert sigma[2] > 5.0 * max(sigma[0], sigma[1])  # by far the least certain direction
    assert gate_registration(reg, fit, GateConfig()) == ""
    reason = gate_registration(reg, fit, GateConfig(max_weak_directions=0))
    assert reason.startswith(REASON_DEGENERATE) and f"{fit.n_weak} weak directions > 0" in reason, reason
    # Two faces: translation along their common edge (object x) is fixed only by the
    # silhouette (edge pairs), so it is accepted but by far the least certain direction.
    cloud = visible_cloud(model, T_co, seed=6, faces=[(0, 0, 1), (0, 1, 0)])
    reg = refine_icp(cloud, target, T_co, IcpConfig())
    fit = censi_covariance(reg, target, CovarianceConfig(1.0, 0.0, 0.0))
    assert gate_registration(reg, fit, GateConfig()) == ""
    sigma_t = np.sqrt(np.diag(fit.cov)[3:])
    assert sigma_t[0] > 4.0 * max(sigma_t[1], sigma_t[2])
    assert 1e-4 < fit.info_eig_ratio < 0.05
    cloud = visible_cloud(model, T_CO_TRUE, seed=6)  # three faces: well constrained
    reg = refine_icp(cloud, target, T_CO_TRUE, IcpConfig())
    assert censi_covariance(reg, target, CovarianceConfig()).info_eig_ratio > 0.05


def test_covariance_floor_and_inflation(model, target):
    cloud = visible_cloud(model, T_CO_TRUE, seed=7)
    reg = refine_icp(cloud, target, T_CO_TRUE, IcpConfig())
    raw = censi_covariance(reg, target, CovarianceConfig()).cov
    cfg = CovarianceConfig(inflation=2.0, floor_sigma_rot_rad=0.005, floor_sigma_t_m=0.0005)
    cov = censi_covariance(reg, target, cfg).cov
    floor = np.diag([0.005**2] * 3 + [0.0005**2] * 3)
    np.testing.assert_allclose(cov, 2.0 * raw + floor, rtol=1e-9, atol=1e-18)
    assert np.linalg.eigvalsh(raw).min() > 0


def test_view_support_flags_a_model_larger_than_the_scene(model, target):
    # Depth image of the true box at T_CO_TRUE: splat dense visible points.
    pts = visible_cloud(model, T_CO_TRUE, n=40000, noise_m=0.0, seed=8)
    depth = np.full((240, 320), 1.5)  # a wall 1.5 m behind everything
    u = np.rint(K[0, 0] * pts[:, 0] / pts[:, 2] + K[0, 2]).astype(int)
    v = np.rint(K[1, 1] * pts[:, 1] / pts[:, 2] + K[1, 2]).astype(int)
    np.minimum.at(depth, (v, u), pts[:, 2])
    good, bad = view_support(T_CO_TRUE, target, depth, K, 0.01)
    assert good / (good + bad) > 0.95
    shifted = T_CO_TRUE @ make_T(t=(0.0, 0.0, 0.04))  # model 4 cm off along its long axis
    good, bad = view_support(shifted, target, depth, K, 0.01)
    assert good / (good + bad) < 0.85
    reg = refine_icp(pts, target, T_CO_TRUE, IcpConfig())
    fit = censi_covariance(reg, target, CovarianceConfig())
    reason = gate_registration(reg, fit, GateConfig(), support=(good, bad))
    assert reason.startswith(REASON_FREE_SPACE), reason


def _angle_to(T_a, T_b):
    return np.arccos(np.clip((np.trace(T_a[:3, :3].T @ T_b[:3, :3]) - 1) / 2, -1, 1))


def test_symmetry_picks_the_representative_nearest_the_reference(model):
    rng = np.random.default_rng(9)
    T_bc = make_T(rot_x(-2.0), (1.0, 0.0, 0.5))
    A = rng.normal(size=(6, 6))
    cov = A @ A.T * 1e-6 + np.eye(6) * 1e-7
    for S_true in (np.eye(4), *model.symmetries):
        T_co = T_CO_TRUE @ S_true
        ref = T_bc @ T_CO_TRUE @ make_T(rot_z(0.2) @ rot_x(-0.15))  # near the identity rep
        T_new, cov_new, S = resolve_symmetry(T_co, cov, T_bc, model.symmetries, ref)
        np.testing.assert_allclose(T_new, T_CO_TRUE, atol=1e-12)
        errs = [_angle_to(T_bc @ T_co @ C, ref) for C in (np.eye(4), *model.symmetries)]
        assert _angle_to(T_bc @ T_new, ref) == pytest.approx(min(errs))
        # The covariance is the same distribution seen from the new body frame.
        A_s = adjoint(inv(S))
        np.testing.assert_allclose(cov_new, A_s @ cov @ A_s.T, atol=1e-15)
        xi = rng.normal(size=6) * 1e-3  # T_co exp(xi) S = (T_co S) exp(Ad(S^-1) xi)
        lhs = T_co @ exp_se3(xi) @ S
        np.testing.assert_allclose(lhs, T_new @ exp_se3(A_s @ xi), atol=1e-12)
        np.testing.assert_allclose(log_se3(inv(T_new) @ lhs), A_s @ xi, atol=1e-12)


def test_symmetry_without_reference_is_canonical(model):
    T_bc = make_T(rot_x(-2.0), (1.0, 0.0, 0.5))
    cov = np.eye(6) * 1e-6
    T_bo = make_T(rot_z(2.5) @ rot_x(0.1), (0.5, 0.0, 0.06))
    reps = set()
    for S in (np.eye(4), *model.symmetries):
        T_co = inv(T_bc) @ T_bo @ S
        T_new, _, _ = resolve_symmetry(T_co, cov, T_bc, model.symmetries)
        R = (T_bc @ T_new)[:3, :3]
        assert R[2, 2] > 0.9 and R[0, 0] > 0  # z up, then x towards base +x
        reps.add(tuple(np.round(T_new, 9).ravel()))
    assert len(reps) == 1  # every member of the orbit maps to one representative
