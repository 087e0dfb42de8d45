"""``random_face`` on the model's resting poses (robot_sim.scenario.rest_orientations): for the
box-like models the same faces in the same order as the bounding-box rule the simulator used
before (so seeded scenarios land on the same faces); the hexagonal prism keeps those four and
gains the four slanted flats; every drawn pose is one of the model's resting poses.
Frames: o object (origin = centre of mass), b base (table z = 0). Units m, rad."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from messages.objects import load_object_model
from messages.scenario import ObjectSpawn
from messages.se3 import rot_x, rot_y
from robot_sim.scenario import resolve_spawns, rest_orientations

# the bounding-box faces (outward normal d in o) and the rotations putting each down, in the
# order the simulator drew them before resting poses were hull faces
_OLD_FACES = (
    ((0.0, 0.0, -1.0), np.eye(3)),
    ((0.0, 0.0, 1.0), rot_x(math.pi)),
    ((1.0, 0.0, 0.0), rot_y(math.pi / 2)),
    ((-1.0, 0.0, 0.0), rot_y(-math.pi / 2)),
    ((0.0, 1.0, 0.0), rot_x(-math.pi / 2)),
    ((0.0, -1.0, 0.0), rot_x(math.pi / 2)),
)


def _old_bounding_box_rule(V_o: np.ndarray) -> list[np.ndarray]:
    """The previous rule: a bounding-box face whose support polygon holds the centre of mass
    max(2 mm, h tan(0.12)) inside (h its height above the face)."""
    out = []
    for d, R in _OLD_FACES:
        h = V_o @ np.asarray(d)
        S = (V_o[h >= h.max() - 1e-4] @ R.T)[:, :2]
        need = max(0.002, float(h.max()) * math.tan(0.12))
        try:
            margin = float(np.min(-ConvexHull(S).equations[:, 2]))
        except Exception:  # fewer than three support points, or collinear ones: an edge
            margin = -math.inf
        if margin >= need:
            out.append(R)
    return out


@pytest.mark.parametrize("oid", ["box_a", "jenga", "lego", "cyl_a"])
def test_box_like_models_keep_their_faces_and_order(oid):
    V = load_object_model(oid).collision_mesh()[0]
    old, new = _old_bounding_box_rule(V), rest_orientations(V)
    assert len(new) == len(old) == (2 if oid == "cyl_a" else 6)
    for R_old, R_new in zip(old, new, strict=True):
        np.testing.assert_allclose(R_new, R_old, atol=1e-12)


def test_the_hex_prism_keeps_its_four_faces_first_and_gains_its_slanted_flats():
    model = load_object_model("hex_a")
    V = model.collision_mesh()[0]
    old, new = _old_bounding_box_rule(V), rest_orientations(V)
    assert len(old) == 4 and len(new) == 8  # the ends and the flats at +-y; then the four others
    for R_old, R_new in zip(old, new[:4], strict=True):
        np.testing.assert_allclose(R_new, R_old, atol=1e-12)
    for R in new[4:]:  # a flat at 30 deg from x_o: on the table, the prism's axis lies flat
        down_o = R.T @ [0.0, 0.0, -1.0]
        assert (
            abs(down_o[2]) < 1e-9
            and abs(abs(math.degrees(math.atan2(down_o[1], down_o[0]))) % 60 - 30) < 1e-6
        )


@pytest.mark.parametrize("oid", ["lego", "hex_a"])
def test_seeded_random_faces_are_the_models_resting_poses(oid):
    model = load_object_model(oid)
    V = model.collision_mesh()[0]
    faces = rest_orientations(V)
    spawn = ObjectSpawn(
        object_id=oid, region_xy_m=(0.32, 0.72, -0.25, 0.25), random_face=True, random_yaw=True
    )
    seen = set()
    for seed in range(48):
        rng = np.random.default_rng(seed)
        ((_, _, T),) = resolve_spawns((spawn,), {oid: model}, rng, (-0.4, 1.0), (-0.7, 0.7), drop_m=0.0)
        down_o = T[:3, :3].T @ [0.0, 0.0, -1.0]  # the face normal (frame o) into the table
        k = [i for i, R in enumerate(faces) if np.allclose(R.T @ [0.0, 0.0, -1.0], down_o, atol=1e-9)]
        assert len(k) == 1
        seen.add(k[0])
        z = (V @ T[:3, :3].T)[:, 2] + T[2, 3]
        assert abs(z.min()) < 1e-12
    assert seen == set(range(len(faces)))  # uniform: every one comes up in 48 draws
