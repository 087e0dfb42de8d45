"""Symmetric objects in the front end: the free spin of a continuous symmetry and discrete
representatives are resolved deterministically, and the spin is flagged as a weak direction."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.frontend.config import FrontendConfig
from estimator.frontend.core import FrontEnd
from estimator.frontend.registration import resolve_symmetry
from messages.objects import load_object_model
from messages.se3 import (
    adjoint,
    exp_so3,
    inv,
    make_T,
    pose_error,
    rot_x,
    rot_z,
    rotation_angle_rad,
    spin_towards,
)
from tests.support.synthetic_scene import TABLE, camera, render


def _random_R(rng):
    return exp_so3(rng.normal(size=3))


def _angles_over_spins(A: np.ndarray, a: np.ndarray, g: np.ndarray) -> np.ndarray:
    """rotation_angle_rad(A @ exp_so3(g_i a)) for every g_i, vectorised (Rodrigues: the trace of
    A exp(g K) is tr A + sin g tr(A K) + (1 - cos g) tr(A K^2))."""
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    tr = np.trace(A) + np.sin(g) * np.trace(A @ K) + (1.0 - np.cos(g)) * np.trace(A @ K @ K)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def test_spin_towards_is_the_brute_force_minimum():
    rng = np.random.default_rng(0)
    grid = np.linspace(-np.pi, np.pi, 200001)
    for _ in range(50):
        R, R_ref = _random_R(rng), _random_R(rng)
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        phi = spin_towards(R, a, R_ref)
        A = R_ref.T @ R
        brute = _angles_over_spins(A, a, grid)
        # the vectorised angle is the library's one (checked at a few spins)
        for g in grid[:: len(grid) // 7]:
            assert (
                abs(_angles_over_spins(A, a, np.array([g]))[0] - rotation_angle_rad(A @ exp_so3(g * a)))
                < 1e-9
            )
        err = rotation_angle_rad(A @ exp_so3(phi * a))
        assert err <= float(brute.min()) + 1e-6


@pytest.fixture(scope="module")
def cyl():
    return load_object_model("cyl_a")


def test_continuous_representative_does_not_depend_on_the_spin(cyl):
    """The same physical pose, reported at any spin about the axis (and flip), resolves to one."""
    rng = np.random.default_rng(1)
    T_bc, _ = camera()
    T_bo = make_T(rot_x(0.3) @ rot_z(0.4), (0.5, 0.0, 0.05))
    axis = np.asarray(cyl.symmetry_axis)
    cov = np.diag([1e-4, 2e-4, 3e-4, 1e-6, 2e-6, 3e-6])
    for ref in (None, T_bo @ make_T(exp_so3(np.array([0.05, -0.02, 0.8])))):
        outs = []
        for _ in range(8):
            spin = make_T(exp_so3(rng.uniform(-np.pi, np.pi) * axis))
            S0 = spin @ (cyl.symmetries[0] if rng.uniform() < 0.5 else np.eye(4))
            T_co = inv(T_bc) @ T_bo @ S0
            T_rep, cov_rep, S = resolve_symmetry(T_co, cov, T_bc, cyl.symmetries, ref, axis)
            np.testing.assert_allclose(T_rep, T_co @ S, atol=1e-12)
            A = adjoint(inv(S))
            np.testing.assert_allclose(cov_rep, A @ cov @ A.T, atol=1e-15)
            outs.append(T_bc @ T_rep)
        for T in outs[1:]:
            assert rotation_angle_rad(outs[0][:3, :3].T @ T[:3, :3]) < 1e-6
            assert np.linalg.norm(outs[0][:3, 3] - T[:3, 3]) < 1e-9
        if ref is not None:  # nearest the reference among all symmetric poses
            e = rotation_angle_rad(ref[:3, :3].T @ outs[0][:3, :3])
            assert e <= pose_error(ref, T_bo, list(cyl.symmetry_transforms(360)))[1] + 1e-3


def _cyl_frame(model, T_bo, seed):
    T_bc, K = camera()
    V, F = model.mesh()
    return render([TABLE, (V @ T_bo[:3, :3].T + T_bo[:3, 3], F)], T_bc, K, seed=seed), K, T_bc


def test_upright_cylinder_is_observed_with_its_spin_flagged_weak(cyl):
    """A standing cylinder at three true spins: the same reported pose, the spin about the
    axis flagged weak (and loose in the covariance), everything else tight."""
    fe = FrontEnd(FrontendConfig(), cyl)
    reported = []
    for k, spin in enumerate((0.0, 1.1, -2.4)):
        T_bo = make_T(rot_z(spin), (0.5, 0.02, 0.05))
        depth, K, T_bc = _cyl_frame(cyl, T_bo, seed=k)
        res = fe.process(depth, K, T_bc)
        assert res.ok, res.reason
        o = res.observation
        e_t, e_r = pose_error(o.T_bo, T_bo, list(cyl.symmetry_transforms(720)))
        assert e_t < 3e-3 and e_r < np.deg2rad(2.0), (e_t, np.rad2deg(e_r))
        # the spin about object z, in the body frame of the reported pose
        assert len(o.weak_directions) >= 1
        assert max(abs(d @ np.eye(6)[2]) for d in o.weak_directions) > 0.95
        sigma = np.sqrt(np.diag(o.cov_co))
        assert sigma[2] > 20 * max(sigma[0], sigma[1])
        reported.append(o.T_bo)
    for T in reported[1:]:  # no reference: one canonical spin, whatever the truth's
        assert rotation_angle_rad(reported[0][:3, :3].T @ T[:3, :3]) < np.deg2rad(2.0)


def test_box_representative_is_stable_across_flips():
    """box_a has discrete symmetries only: the representative follows the reference."""
    box = load_object_model("box_a")
    T_bc, _ = camera()
    T_bo = make_T(rot_z(0.7), (0.5, 0.0, 0.055))
    cov = np.eye(6) * 1e-6
    ref = T_bo @ make_T(exp_so3(np.array([0.0, 0.0, 0.3])))
    outs = []
    for S0 in (np.eye(4), *box.symmetries):
        T_rep, _, _ = resolve_symmetry(inv(T_bc) @ T_bo @ S0, cov, T_bc, box.symmetries, ref)
        outs.append(T_bc @ T_rep)
    for T in outs:
        assert rotation_angle_rad(outs[0][:3, :3].T @ T[:3, :3]) < 1e-9
