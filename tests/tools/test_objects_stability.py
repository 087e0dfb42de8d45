"""Resting poses on the table and the grasps each leaves usable (tools.objects.stability), and the
symmetry tolerance (tools.objects.symmetry). Frames: o object (origin = centre of mass), b base
(table z = 0), g grasp (z_g approach, y_g closing). Units m, rad."""

from __future__ import annotations

import math

import numpy as np
import pytest

from grasp_executor.config import ExecutorConfig
from messages.se3 import make_T, rot_x, rot_y
from tests.support.meshes import ball
from tools.objects import shapes as S
from tools.objects.stability import resting_poses, support_faces, usable_grasps
from tools.objects.symmetry import SymmetryConfig, detect_symmetry


def test_box_rests_on_all_six_faces_upright_first():
    V, _ = S.box((0.11, 0.07, 0.05))  # flat: lying on its 110 x 70 mm face is the most stable
    poses = resting_poses(V)
    assert len(poses) == 6
    np.testing.assert_allclose(poses[0].normal_o, [0, 0, -1], atol=1e-12)  # ties: -z_o down first
    tips = sorted({round(p.tip_angle_rad, 9) for p in poses})
    expected = [math.atan2(0.025, 0.055), math.atan2(0.025, 0.035), math.atan2(0.035, 0.025)]
    np.testing.assert_allclose(tips, sorted(expected), atol=1e-9)
    assert poses[0].tip_angle_rad == pytest.approx(math.atan2(0.035, 0.025))
    for p in poses:  # T_bo puts the face on the table
        z = (V @ p.T_bo[:3, :3].T + p.T_bo[:3, 3])[:, 2]
        assert z.min() == pytest.approx(0.0, abs=1e-12)


def test_a_lying_cylinder_rolls_and_a_ball_has_no_resting_pose():
    V, _ = S.revolve([(0.0, -0.05), (0.03, -0.05), (0.03, 0.05), (0.0, 0.05)], 48)
    assert len(resting_poses(V)) == 2  # on its ends only
    lying = [p for p in support_faces(V) if abs(p.normal_o[2]) < 1e-6]
    assert lying and max(p.tip_angle_rad for p in lying) == pytest.approx(math.pi / 48, abs=1e-6)
    assert resting_poses(ball(0.03)[0]) == []


def test_usable_grasps_from_a_resting_pose():
    cfg = ExecutorConfig()
    V, _ = S.box((0.05, 0.07, 0.11))
    upright = next(p for p in resting_poses(V) if p.normal_o[2] < -0.99)  # standing: COM 55 mm up
    top = make_T(rot_x(math.pi), [0.0, 0.0, 0.03])  # z_g down onto the top, closing across y
    below = make_T(np.eye(3), [0.0, 0.0, -0.03])  # z_g up: from below
    side_low = make_T(rot_y(math.pi / 2), [-0.0, 0.0, -0.05])  # z_g along +x, TCP and pre-grasp 5 mm up
    side_mid = make_T(rot_y(math.pi / 2), [0.0, 0.0, 0.0])  # the same at the centre height
    top_low = make_T(rot_x(math.pi), [0.0, 0.0, -0.052])  # TCP 3 mm up: the fingertips in the table
    u = usable_grasps(np.array([top, below, side_low, side_mid, top_low]), upright, cfg)
    assert (u.usable, u.from_below, u.pregrasp_low, u.hand_hits_table) == (2, 1, 1, 1)
    lying = next(p for p in resting_poses(V) if p.normal_o[0] > 0.99)  # on its +x face: z_g horizontal
    u = usable_grasps(np.array([top, side_mid]), lying, cfg)
    # side_mid now comes from above; top is horizontal, its palm (+-32 mm along x_g, now vertical,
    # from 25 mm up) reaches into the table
    assert (u.usable, u.from_below, u.hand_hits_table) == (1, 0, 1)


def test_symmetry_tolerance_decides_a_near_square_box():
    V, F = S.box((0.05, 0.0505, 0.11))  # 0.5 mm off square
    loose = detect_symmetry(V, F, cfg=SymmetryConfig(tol_m=0.001))
    strict = detect_symmetry(V, F, cfg=SymmetryConfig(tol_m=0.0001))
    assert len(loose.rotvecs) == 7 and len(strict.rotvecs) == 3  # D4 within 1 mm, D2 within 0.1 mm
    assert strict.residual_m < 1e-6 < loose.residual_m < 0.001
