"""The Cramer-Rao bound of ``bench frontend`` (tools.bench.frontend_crb) on simulator frames."""

from __future__ import annotations

import numpy as np
import pytest

from messages.camera_model import DepthNoiseConfig
from messages.objects import load_object_model
from messages.se3 import inv
from robot_sim.depth_noise import apply_depth_noise
from tools.bench.frontend_common import render_pose
from tools.bench.frontend_crb import crb_std, dense_model


@pytest.fixture(scope="module")
def dense():
    return dense_model(load_object_model("box_a"))


def _frame(seed: int):
    pose = render_pose("box_a", seed, 0.05)
    noisy = apply_depth_noise(
        pose.depth_m, pose.cos_incidence, pose.K, DepthNoiseConfig(), np.random.default_rng(0)
    )
    return pose, noisy, inv(pose.T_bc_true) @ pose.T_bo_true


def test_bound_is_finite_on_three_faces_and_zero_without_noise(dense):
    """A box seen on three faces has a finite bound on every axis; a noiseless camera has none."""
    pose, noisy, T_co = _frame(1)
    std, n = crb_std(pose.depth_m, noisy, pose.cos_incidence, pose.K, T_co, dense, DepthNoiseConfig())
    assert n > 500 and np.all(np.isfinite(std)) and np.all(std > 0)
    assert np.all(std[3:] < 5e-4) and np.all(std[:3] < 0.01)  # sub-mm, sub-10 mrad at 0.7 m
    zero, _ = crb_std(
        pose.depth_m, pose.depth_m, pose.cos_incidence, pose.K, T_co, dense, DepthNoiseConfig.perfect()
    )
    assert np.all(zero == 0.0)


def test_an_axis_only_the_silhouette_holds_has_no_bound(dense):
    """Seed 5: the box shows two faces, the third is edge-on and dropped: the shift along their
    common edge (object y) is unbounded by the surface (inf), the other axes are finite."""
    pose, noisy, T_co = _frame(5)
    std, _ = crb_std(pose.depth_m, noisy, pose.cos_incidence, pose.K, T_co, dense, DepthNoiseConfig())
    assert np.isinf(std[4]) and np.all(np.isfinite(np.delete(std, 4)))


def test_a_pixel_with_a_neighbours_depth_is_left_out(dense):
    """A pixel whose noisy depth is far from its own surface (lateral edge noise swapped it) is not
    counted as a measurement of that surface; with its own depth it is."""
    pose, noisy, T_co = _frame(1)
    c = pose.K @ (T_co[:3, 3] / T_co[2, 3])  # the box's centre is on the box in the image
    v, u = int(round(c[1])), int(round(c[0]))
    counts = []
    for offset_m in (0.0, 0.05):
        img = noisy.copy()
        img[v, u] = pose.depth_m[v, u] + offset_m
        counts.append(
            crb_std(pose.depth_m, img, pose.cos_incidence, pose.K, T_co, dense, DepthNoiseConfig())[1]
        )
    assert counts[1] == counts[0] - 1
