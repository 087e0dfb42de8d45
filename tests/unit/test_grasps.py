"""Box grasp generation: antipodal geometry, quality criterion, symmetry handling."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from grasp_executor.config import ExecutorAdvanced, ExecutorConfig, GraspGenConfig
from grasp_executor.grasps import Grasp, box_grasps, grasp_quality_factors, symmetry_group
from messages.objects import load_object_model
from messages.se3 import make_T, rot_z


@pytest.fixture(scope="module")
def model():
    return load_object_model("box_a")


@pytest.fixture(scope="module")
def grasps(model):
    return box_grasps(model, ExecutorConfig())


def _index(grasps, T, tol=1e-7):
    stack = np.stack([g.T_og for g in grasps])
    return list(np.flatnonzero(np.max(np.abs(stack - T), axis=(1, 2)) < tol))


def test_grasps_are_antipodal_and_fit(model, grasps):
    cfg = ExecutorConfig()
    h = np.asarray(model.extent_m) / 2
    assert len(grasps) > 0
    for g in grasps:
        R, t = g.T_og[:3, :3], g.T_og[:3, 3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
        y, z = R[:, 1], R[:, 2]
        c = int(np.argmax(np.abs(y)))
        # closing axis along a face normal, approach along another face normal
        assert abs(abs(y[c]) - 1.0) < 1e-12
        assert abs(np.max(np.abs(z)) - 1.0) < 1e-12 and abs(z[c]) < 1e-12
        assert g.width_m == pytest.approx(2 * h[c])
        assert g.width_m < cfg.hardware.hand.max_width_m - cfg.advanced.grasp_gen.width_margin_m
        assert 0.0 < g.quality <= 1.0
        assert np.allclose(g.approach_axis_o, z)
        # TCP inside the box; the closing line hits the two faces at +-h_c
        assert np.all(np.abs(t) <= h + 1e-12)
        for s in (-1.0, 1.0):
            p_contact = t + (s * h[c] - t[c]) * np.eye(3)[c]
            assert abs(abs(p_contact[c]) - h[c]) < 1e-12
    # the 0.11 m axis never fits between the fingers
    assert all(abs(g.T_og[2, 1]) < 0.5 for g in grasps)
    # depth below the entry face keeps the palm off the object
    max_depth = cfg.hardware.hand.tcp_to_palm_m - cfg.advanced.grasp_gen.palm_clearance_m
    for g in grasps:
        a = int(np.argmax(np.abs(g.approach_axis_o)))
        depth = h[a] + float(g.T_og[a, 3] * np.sign(g.approach_axis_o[a]))
        assert 0.0 < depth <= max_depth + 1e-12


def test_generation_covers_top_and_side_approaches(grasps):
    appr = {tuple(np.round(g.approach_axis_o).astype(int)) for g in grasps}
    assert (0, 0, -1) in appr  # from above (object upright)
    assert {(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0)} <= appr  # from the sides
    # both closing signs of every grasp are present (hand rotated by pi about z_g)
    flip = make_T(rot_z(math.pi))
    for g in grasps:
        assert len(_index(grasps, g.T_og @ flip)) == 1


def test_quality_ranks_centred_grasps_higher(model, grasps):
    assert [g.quality for g in grasps] == sorted((g.quality for g in grasps), reverse=True)
    cfg = ExecutorConfig()
    by_id = {g.grasp_id: g for g in grasps}
    # from above, deeper = closing line nearer the centre of mass = less gravity torque
    q = [by_id[f"cx+_az-_d{d}_o+0"].quality for d in (15, 25, 34)]
    assert q[0] < q[1] < q[2]
    # lateral offset from the centre costs quality
    assert by_id["cx+_az-_d25_o+15"].quality < by_id["cx+_az-_d25_o+0"].quality
    # the 0.07 m axis leaves 5 mm slack per side: half the slack score of a 50 mm grasp
    f = grasp_quality_factors(
        model,
        cfg,
        np.array([[0, -0.035, 0], [0, 0.035, 0]]),
        np.array([[0, -1, 0], [0, 1, 0]]),
        np.array([0.0, 1.0, 0.0]),
        1.0,
        0.07,
    )
    assert f["slack"] == pytest.approx(0.5) and f["friction"] == pytest.approx(1.0)
    assert f["torque"] == pytest.approx(1.0)  # closing line through the centre of mass


def test_friction_cone_factor():
    model = load_object_model("box_a")
    cfg = ExecutorConfig()
    mu = model.friction
    u = np.array([0.0, 1.0, 0.0])
    contacts = np.array([[0.0, -0.025, 0.0], [0.0, 0.025, 0.0]])
    for tilt_deg in (0.0, 10.0, 30.0, 50.0):
        th = math.radians(tilt_deg)
        n1 = np.array([math.sin(th), -math.cos(th), 0.0])  # outward normal, tilted face
        normals = np.array([n1, [0.0, 1.0, 0.0]])
        f = grasp_quality_factors(model, cfg, contacts, normals, u, 1.0, 0.05)
        expected = max(0.0, 1.0 - th / math.atan(mu))
        assert f["friction"] == pytest.approx(expected, abs=1e-12)
    assert f["friction"] == 0.0  # 50 deg is outside the 45 deg cone of mu = 1


def test_symmetry_closure_dedup_and_classes(model, grasps):
    group = symmetry_group(model.symmetries)
    assert len(group) == 4  # identity + three pi rotations (Klein four-group)
    for g in grasps:
        for S in group:
            assert len(_index(grasps, S @ g.T_og)) == 1  # present exactly once
    flip = make_T(rot_z(math.pi))
    classes: dict[int, list[Grasp]] = {}
    for g in grasps:
        classes.setdefault(g.equivalence_class, []).append(g)
    for members in classes.values():
        assert len({round(m.quality, 12) for m in members}) == 1
        assert len({m.width_m for m in members}) == 1
        ref = members[0].T_og
        for m in members:
            assert any(np.allclose(S @ ref @ F, m.T_og, atol=1e-9) for S in group for F in (np.eye(4), flip))
    # expected count: 4 (closing, approach) axis pairs x 3 depths x {centred, +-15 mm}
    cfg = ExecutorConfig().advanced.grasp_gen
    n_off = len({abs(o) for o in cfg.lateral_offsets_m})
    assert len(classes) == 4 * len(cfg.depths_m) * n_off


def test_symmetry_expansion_adds_missing_grasps(model):
    # one-sided lateral offsets: the generator alone is not closed under the box's symmetries
    cfg = ExecutorConfig(advanced=ExecutorAdvanced(grasp_gen=GraspGenConfig(lateral_offsets_m=(0.0, 0.01))))
    sym = box_grasps(model, cfg)
    plain = box_grasps(dataclasses.replace(model, symmetry="none", symmetries=()), cfg)
    added = [g for g in sym if "@S" in g.grasp_id]
    assert added and len(sym) == len(plain) + len(added)
    for g in sym:
        for S in symmetry_group(model.symmetries):
            assert len(_index(sym, S @ g.T_og)) == 1
    # without symmetry only the gripper flip pairs grasps up
    assert len({g.equivalence_class for g in plain}) == len(plain) // 2


def test_infeasible_objects_give_no_grasps(model):
    wide = dataclasses.replace(model, extent_m=(0.09, 0.10, 0.11))
    assert box_grasps(wide) == []
    heavy = dataclasses.replace(model, mass_kg=10.0)  # 98 N > 2 mu F = 80 N
    assert box_grasps(heavy) == []


def test_grasp_validation():
    with pytest.raises(ValueError, match="quality"):
        Grasp("g", np.eye(4), 0.05, 1.5, np.array([0, 0, 1.0]))
    with pytest.raises(ValueError, match="4x4"):
        Grasp("g", np.eye(3), 0.05, 0.5, np.array([0, 0, 1.0]))
    g = Grasp("g", np.eye(4), 0.05, 0.5, np.array([0, 0, 1.0]))
    with pytest.raises(ValueError):
        g.T_og[0, 0] = 2.0  # read-only
