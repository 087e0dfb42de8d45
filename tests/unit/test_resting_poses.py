"""Resting poses belong to the object model (messages.resting, ObjectModel.resting_poses): known
shapes (a box's six faces, a cylinder's two ends, a wedge's five faces with their tip angles), the
rotation onto the table, the cache on the model, bad input. Frames: o object (origin = centre of
mass), b base (table z = 0). Units m, rad."""

from __future__ import annotations

import math

import numpy as np
import pytest

from messages.objects import load_object_model
from messages.resting import MIN_TIP_RAD, resting_poses, rotation_onto, support_faces
from messages.se3 import rot_x, rot_y
from tests.support.meshes import write_model
from tools.objects import shapes as S


def _wedge(a: float, h: float, w: float) -> tuple[np.ndarray, np.ndarray]:
    """Right triangular prism: the triangle (0,0), (a,0), (0,h) in x-z extruded w along y,
    shifted so its centre of mass (the triangle's centroid, mid-width) is the origin."""
    V, F = S.extrude_polygon([[0.0, 0.0], [a, 0.0], [0.0, h]], w)  # triangle in x-y, along z
    V = V[:, [0, 2, 1]]  # -> triangle in x-z, along y
    F = F[:, ::-1]  # the swap mirrors: keep the winding outward
    return V - [a / 3, w / 2, h / 3], F


def test_box_has_six_faces_and_the_simulators_rotations():
    V, _ = S.box((0.05, 0.07, 0.11))
    poses = resting_poses(V)
    assert len(poses) == 6
    want = {  # the rotations the simulator always used for the bounding-box faces
        (0, 0, -1): np.eye(3),
        (0, 0, 1): rot_x(math.pi),
        (1, 0, 0): rot_y(math.pi / 2),
        (-1, 0, 0): rot_y(-math.pi / 2),
        (0, 1, 0): rot_x(-math.pi / 2),
        (0, -1, 0): rot_x(math.pi / 2),
    }
    for p in poses:
        key = tuple(int(x) for x in p.normal_o)
        assert np.array_equal(p.normal_o, np.array(key, float))  # snapped onto the axis exactly
        np.testing.assert_allclose(p.R_bo, want[key], atol=1e-15)
        np.testing.assert_allclose(p.R_bo @ p.normal_o, [0, 0, -1], atol=1e-15)
        z = (V @ p.T_bo[:3, :3].T + p.T_bo[:3, 3])[:, 2]
        assert z.min() == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(p.height_of(V), z, atol=1e-12)


def test_cylinder_rests_on_its_ends_only():
    V, _ = S.revolve([(0.0, -0.05), (0.03, -0.05), (0.03, 0.05), (0.0, 0.05)], 48)
    poses = resting_poses(V)
    assert sorted(tuple(p.normal_o) for p in poses) == [(0, 0, -1), (0, 0, 1)]
    assert poses[0].tip_angle_rad == pytest.approx(math.atan2(0.03 * math.cos(math.pi / 48), 0.05), abs=1e-9)
    sides = [p for p in support_faces(V) if abs(p.normal_o[2]) < 1e-9]
    assert len(sides) == 48  # each side facet holds the centre of mass, but tips at pi / 48 < 6.9 deg
    assert max(p.tip_angle_rad for p in sides) == pytest.approx(math.pi / 48, abs=1e-9)
    assert math.pi / 48 < MIN_TIP_RAD


def test_wedge_rests_on_its_five_faces_with_the_expected_tip_angles():
    a, h, w = 0.06, 0.03, 0.05
    V, _ = _wedge(a, h, w)
    poses = resting_poses(V)
    L = math.hypot(a, h)
    alt = a * h / L  # the triangle's altitude onto the hypotenuse
    foot = (2 * a * a / 3 + h * h / 3) / L  # where the centre of mass projects on it, from (a, 0)
    expected = [  # (outward normal, height of the centre of mass, margin)
        ((h / L, 0.0, a / L), alt / 3, min(foot, L - foot, w / 2)),  # the slope
        ((0.0, 0.0, -1.0), h / 3, min(a / 3, w / 2)),  # the base
        ((-1.0, 0.0, 0.0), a / 3, min(h / 3, w / 2)),  # the back
        ((0.0, -1.0, 0.0), w / 2, min(h / 3, a / 3, alt / 3)),  # the triangular ends
        ((0.0, 1.0, 0.0), w / 2, min(h / 3, a / 3, alt / 3)),
    ]
    assert len(poses) == 5
    for p, (n, height, margin) in zip(poses, expected, strict=True):  # most stable first
        np.testing.assert_allclose(p.normal_o, n, atol=1e-9)
        assert p.height_m == pytest.approx(height, abs=1e-9)
        assert p.margin_m == pytest.approx(margin, abs=1e-9)
        assert p.tip_angle_rad == pytest.approx(math.atan2(margin, height), abs=1e-9)
        np.testing.assert_allclose(p.R_bo @ p.normal_o, [0, 0, -1], atol=1e-12)


def test_rotation_onto_any_pair_and_the_half_turn():
    rng = np.random.default_rng(4)
    for _ in range(50):
        a, b = rng.normal(size=(2, 3))
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        R = rotation_onto(a, b)
        np.testing.assert_allclose(R @ a, b, atol=1e-12)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(rotation_onto(a, -a) @ a, -a, atol=1e-12)
        np.testing.assert_allclose(rotation_onto(a, a), np.eye(3), atol=1e-12)


def test_the_model_caches_its_resting_poses_of_the_collision_mesh(tmp_path):
    V, F = _wedge(0.06, 0.03, 0.05)
    write_model(tmp_path, "wedge", V, F, mass_kg=0.03)
    model = load_object_model("wedge", tmp_path)
    first = model.resting_poses()
    assert isinstance(first, tuple) and len(first) == 5
    assert model.resting_poses() is first  # computed once per model
    lego = load_object_model("lego")  # a pybullet_data mesh: its studs on top, its hollow underside
    assert len(lego.resting_poses()) == 6
    mug = load_object_model("mug")  # the mug lies on its side leaning on the handle, either way
    tilted = [p for p in mug.resting_poses() if abs(p.normal_o[2]) < 1e-6]
    assert len(mug.resting_poses()) == 4 and len(tilted) == 2


def test_bad_vertices_are_refused_with_a_reason():
    with pytest.raises(ValueError, match="at least 4 finite vertices"):
        support_faces(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="at least 4 finite vertices"):
        support_faces(np.full((8, 3), np.nan))
    flat = np.c_[np.random.default_rng(0).uniform(-1, 1, (20, 2)), np.zeros(20)]
    with pytest.raises(ValueError, match="span no volume"):
        support_faces(flat)
