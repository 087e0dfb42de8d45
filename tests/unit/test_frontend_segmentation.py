"""Segmentation core: back-projection, crop, table plane, clustering and cluster choice."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.frontend.config import ClusterConfig, PlaneConfig, WorkspaceConfig
from estimator.frontend.segmentation import (
    backproject,
    cluster_points,
    crop_mask,
    fit_table_plane,
    pca_shape,
    select_cluster,
    table_keep_mask,
)
from messages.se3 import rot_x, rot_z

K = np.array([[290.0, 0.0, 159.5], [0.0, 290.0, 119.5], [0.0, 0.0, 1.0]])
BOX_EXTENT_M = np.array([0.11, 0.07, 0.05])  # box_a, sorted descending


def table_points(rng, n=20000, noise_m=0.001, tilt_rad=0.0, z0=0.0):
    xy = rng.uniform([0.2, -0.4], [0.9, 0.4], (n, 2))
    p = np.column_stack([xy, np.full(n, z0)]) @ rot_x(tilt_rad).T
    return p + rng.normal(0.0, noise_m, (n, 3))


def box_surface(rng, centre, extent=(0.05, 0.07, 0.11), yaw=0.3, n=1500, noise_m=0.001, bottom=False):
    """Points on the faces of a box at ``centre`` (the bottom face only if ``bottom``)."""
    h = 0.5 * np.asarray(extent)
    p = rng.uniform(-h, h, (n, 3))
    axis = rng.integers(0, 3, n)
    side = rng.choice([-1.0, 1.0], n)
    if not bottom:
        side[axis == 2] = 1.0
    p[np.arange(n), axis] = side * h[axis]
    return p @ rot_z(yaw).T + centre + rng.normal(0.0, noise_m, (n, 3))


def test_backproject_inverts_the_projection():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 2.0, (240, 320)).astype(np.float32)
    depth[10, 20] = np.nan
    depth[11, 20] = np.inf
    depth[12, 20] = 0.05  # below min_depth_m
    pts = backproject(depth, K)
    assert len(pts) == 240 * 320 - 3 and np.all(np.isfinite(pts))
    u = K[0, 0] * pts[:, 0] / pts[:, 2] + K[0, 2]
    v = K[1, 1] * pts[:, 1] / pts[:, 2] + K[1, 2]
    np.testing.assert_allclose(u, np.rint(u), atol=1e-3)
    iu, iv = np.rint(u).astype(int), np.rint(v).astype(int)
    np.testing.assert_allclose(pts[:, 2], depth[iv, iu], rtol=1e-6)
    sub = backproject(depth, K, stride=2)
    assert len(sub) == 120 * 160 - 2  # (10, 20) and (12, 20) are on the stride-2 grid
    assert backproject(np.full((4, 4), np.nan), K).shape == (0, 3)


def test_backproject_rejects_bad_inputs():
    with pytest.raises(ValueError, match="depth_m"):
        backproject(np.ones(10), K)
    with pytest.raises(ValueError, match="K"):
        backproject(np.ones((4, 4)), np.eye(2))
    with pytest.raises(ValueError, match="stride"):
        backproject(np.ones((4, 4)), K, stride=0)


def test_crop_mask_keeps_the_workspace_box():
    ws = WorkspaceConfig()
    pts = np.array([[0.5, 0.0, 0.1], [0.1, 0.0, 0.1], [0.5, 0.6, 0.1], [0.5, 0.0, -0.05]])
    np.testing.assert_array_equal(crop_mask(pts, ws), [True, False, False, False])


def test_table_plane_found_despite_a_larger_wall_and_a_box():
    rng = np.random.default_rng(1)
    table = table_points(rng, 15000)
    wall = np.column_stack(  # vertical wall with more points than the table
        [np.full(25000, 0.85), rng.uniform(-0.4, 0.4, 25000), rng.uniform(0.0, 0.6, 25000)]
    ) + rng.normal(0.0, 0.001, (25000, 3))
    box = box_surface(rng, (0.5, 0.0, 0.055))
    pts = np.vstack([wall, table, box])
    plane = fit_table_plane(pts, PlaneConfig())
    assert plane is not None
    assert plane.normal_b[2] > np.cos(np.deg2rad(0.3)) and abs(plane.offset_m) < 5e-4
    keep = table_keep_mask(pts, plane, PlaneConfig())
    assert keep[: len(wall) + len(table)][len(wall) :].sum() < 0.001 * len(table)
    box_high = box[:, 2] > 0.01
    assert keep[-len(box) :][box_high].all()  # the box above the margin survives


def test_tilted_table_within_limit_is_found_steep_one_is_not():
    rng = np.random.default_rng(2)
    box = box_surface(rng, (0.5, 0.0, 0.055))
    plane = fit_table_plane(np.vstack([table_points(rng, tilt_rad=0.1), box]), PlaneConfig())
    assert plane is not None
    assert np.rad2deg(np.arccos(plane.normal_b[2])) == pytest.approx(np.rad2deg(0.1), abs=0.3)
    steep = np.vstack([table_points(rng, tilt_rad=0.6), box])
    assert fit_table_plane(steep, PlaneConfig()) is None


def test_no_table_returns_none_even_with_a_horizontal_box_top():
    rng = np.random.default_rng(3)
    box = box_surface(rng, (0.5, 0.0, 0.3), n=6000)  # floating box, 1200-point top face
    assert fit_table_plane(box, PlaneConfig()) is None
    assert fit_table_plane(np.zeros((2, 3)), PlaneConfig()) is None


def test_points_below_the_table_are_dropped():
    rng = np.random.default_rng(4)
    table = table_points(rng, 10000)
    below = np.column_stack([rng.uniform(0.3, 0.8, (200, 2)), np.full(200, -0.015)])
    plane = fit_table_plane(np.vstack([table, below]), PlaneConfig())
    assert not table_keep_mask(below, plane, PlaneConfig()).any()


def test_pca_shape_of_a_box_surface():
    rng = np.random.default_rng(5)
    pts = box_surface(rng, (0.0, 0.0, 0.0), yaw=0.0, n=20000, noise_m=0.0, bottom=True)
    shape = pca_shape(pts)
    np.testing.assert_allclose(shape.extents_m, BOX_EXTENT_M, atol=1e-3)
    assert abs(shape.axes[2, 0]) > 0.999  # first axis is the box's long (z) axis
    assert np.linalg.det(shape.axes) == pytest.approx(1.0)


def test_cluster_choice_by_size_with_reasons():
    rng = np.random.default_rng(6)
    box = box_surface(rng, (0.5, 0.0, 0.055))
    rod = np.column_stack(  # 0.4 m long: too long for box_a
        [rng.uniform(0.3, 0.7, 800), np.full(800, 0.3), np.full(800, 0.05)]
    ) + rng.normal(0.0, 0.002, (800, 3))
    speck = rng.normal((0.4, -0.3, 0.05), 0.003, (40, 3))
    pts = np.vstack([rod, box, speck])
    labels = cluster_points(pts, ClusterConfig())
    assert len(np.unique(labels[labels >= 0])) == 3
    choice = select_cluster(pts, labels, BOX_EXTENT_M, ClusterConfig())
    assert choice.reason == "" and choice.n_clusters == 3
    picked = np.zeros(len(pts), bool)
    picked[choice.indices] = True
    assert picked[len(rod) : len(rod) + len(box)].mean() > 0.98 and picked.sum() <= len(box)
    others = np.vstack([rod, speck])
    none = select_cluster(others, cluster_points(others, ClusterConfig()), BOX_EXTENT_M, ClusterConfig())
    assert none.indices is None
    assert "too long" in none.reason and "too small" in none.reason


def test_cluster_choice_prefers_the_reference_position():
    rng = np.random.default_rng(7)
    a = box_surface(rng, (0.5, 0.2, 0.055), n=1500)
    b = box_surface(rng, (0.5, -0.2, 0.055), n=1000)
    pts = np.vstack([a, b])
    labels = cluster_points(pts, ClusterConfig())
    by_size = select_cluster(pts, labels, BOX_EXTENT_M, ClusterConfig())
    assert by_size.indices.min() < len(a)  # the bigger one
    by_ref = select_cluster(pts, labels, BOX_EXTENT_M, ClusterConfig(), np.array([0.5, -0.2, 0]))
    assert by_ref.indices.min() >= len(a)
    empty = select_cluster(np.zeros((0, 3)), np.zeros(0, int), BOX_EXTENT_M, ClusterConfig())
    assert empty.indices is None and "no clusters" in empty.reason


def test_config_validation():
    with pytest.raises(ValueError, match="max_normal_angle_deg"):
        PlaneConfig(max_normal_angle_deg=95.0)
    with pytest.raises(ValueError, match="eps_m"):
        ClusterConfig(eps_m=0.0)
