"""Symmetry closure of the grasp-database generator (GraspSymmetry.orbit): a grasp's copies start
at the grasp itself (about a continuous axis: at its own azimuth, not a canonical one), are
closed under the spins, the discrete symmetries and the gripper flip; a faceted prism declared
continuous keeps the grasps it evaluated (across its flats, never re-aimed at its vertices).
Frames: o object, g grasp (z_g approach, y_g closing). Units m, rad."""

from __future__ import annotations

import math

import numpy as np
import pytest

from grasp_executor import grasp_db as gdb
from grasp_executor.grasp_db_candidates import GraspSymmetry
from messages.objects import load_object_model
from messages.se3 import exp_so3, make_T, rot_z
from tests.support.meshes import write_model
from tools.objects import shapes as S

FLIP = make_T(rot_z(math.pi))


def _member(stack: np.ndarray, T: np.ndarray) -> bool:
    return bool(np.min(np.max(np.abs(stack - T), axis=(1, 2))) < 1e-9)


@pytest.mark.parametrize(("oid", "size"), [("cyl_a", 12 * 2 * 2), ("box_a", 4 * 2)])
def test_orbit_starts_at_the_grasp_and_is_closed(oid, size):
    model = load_object_model(oid)
    n_steps = gdb.GraspDBConfig().n_axis_steps
    sym = GraspSymmetry(model, n_steps)
    gens = [*model.symmetries]
    if model.symmetry == "continuous":
        gens.append(make_T(exp_so3(np.asarray(model.symmetry_axis) * 2.0 * math.pi / n_steps)))
    rng = np.random.default_rng(4)
    for _ in range(5):
        T = make_T(exp_so3(rng.normal(size=3)), rng.uniform(-0.02, 0.02, 3))  # a generic azimuth
        orbit = sym.orbit(T)
        assert len(orbit) == size
        T0, G0, flipped0 = orbit[0]
        np.testing.assert_allclose(T0, T, atol=1e-15)
        np.testing.assert_allclose(G0, np.eye(4), atol=1e-15)
        assert not flipped0
        stack = np.array([m[0] for m in orbit])
        for Tm, G, flipped in orbit:
            np.testing.assert_allclose(Tm, G @ T @ (FLIP if flipped else np.eye(4)), atol=1e-12)
            assert all(_member(stack, A @ Tm) for A in gens), oid  # closed under the symmetries
            assert _member(stack, Tm @ FLIP), oid  # ... and the gripper flip


def test_a_faceted_prism_declared_continuous_keeps_the_grasps_it_evaluated(tmp_path):
    """A hexagonal prism (52 mm across the flats, 60 mm across the vertices, a vertex on +x)
    declared continuous about z: every kept grasp is stored as it was evaluated. Turned to a
    canonical azimuth first (a vertex on +x), a grasp across two flats would close across the
    vertices and store that width and quality for its whole class. (The other kept grasps are
    low ones of the prism on a side, a pad's edge on a slanted face.)"""
    V, F = S.extrude_polygon(S.ngon(6, 0.03), 0.08)
    write_model(tmp_path, "hexc", V - [0.0, 0.0, 0.04], F, 0.112, ((math.pi, 0.0, 0.0),), (0.0, 0.0, 1.0))
    model = load_object_model("hexc", tmp_path)
    assert model.symmetry == "continuous"
    fast = gdb.GraspDBConfig(n_seeds=400, max_grasps=160)
    db = gdb.generate_database(model, progress=False, db=fast)
    flats_m = 0.06 * math.cos(math.pi / 6)
    widths = np.array([g.width_m for g in db.grasps])
    flats = np.isclose(widths, flats_m, atol=1e-6)
    assert len(db) >= 96 and np.sum(flats) >= 48
    cls = np.array([g.equivalence_class for g in db.grasps])
    for c in np.unique(cls):  # some copy of each class is the evaluated grasp itself
        reproduced = []
        for i in np.flatnonzero(cls == c):
            r = gdb.evaluate_grasp(model, db.grasps[i].T_og, db=fast)
            g = db.grasps[i]
            reproduced.append(
                isinstance(r, dict)
                and r["quality"] == pytest.approx(g.quality, abs=1e-9)
                and np.allclose(r["T_og"], g.T_og, atol=1e-9)
            )
        assert any(reproduced), c
    ends = [k for k, p in enumerate(db.resting) if abs(p.normal_o[2]) > 0.99]
    assert len(ends) == 2 and min(db.header["usable_per_pose"][k] for k in ends) >= 48
