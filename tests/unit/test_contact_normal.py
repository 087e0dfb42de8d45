"""The contact normal of a flat pad (mesh_grasps.contact_normal): the direction nearest the pad's
normal in the cone of the touched faces' outward normals. A face gives its normal, a convex edge
or vertex whose cone holds the pad's normal gives the pad's normal, a pad edge on a slanted face
gives that face's. Frames: o object, g grasp (z_g approach, y_g closing). Units m, rad."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from grasp_executor import mesh_grasps as mg
from messages.objects import load_object_model
from messages.se3 import rot_z


def _ctx(*normals_deg: float) -> SimpleNamespace:
    """A context with one triangle normal per angle (deg, from +y towards +x, in the x-y plane)."""
    a = np.radians(normals_deg)
    return SimpleNamespace(n=np.column_stack([np.sin(a), np.cos(a), np.zeros_like(a)]))


def test_cone_projection():
    y = np.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(mg.contact_normal(_ctx(0.0), [0], y, 1.0), y, atol=1e-12)
    # an edge between faces at -30 and +30 deg: the pad's own normal (on either side)
    np.testing.assert_allclose(mg.contact_normal(_ctx(-30.0, 30.0), [0, 1], y, 1.0), y, atol=1e-9)
    np.testing.assert_allclose(mg.contact_normal(_ctx(-30.0, 30.0), [0, 1], y, -1.0), -y, atol=1e-9)
    # both faces tilted one way (a pad edge on a slanted face): the one nearest the pad's normal
    n = mg.contact_normal(_ctx(20.0, 40.0), [1, 0, 1], y, 1.0)
    assert math.degrees(math.acos(n @ y)) == pytest.approx(20.0, abs=1e-6) and n[0] > 0
    # inconsistent winding: a face normal pointing inwards is turned outwards first
    n = mg.contact_normal(_ctx(180.0 + 25.0), [0], y, 1.0)
    assert math.degrees(math.acos(n @ y)) == pytest.approx(25.0, abs=1e-6)
    # no touched triangle (-1 = no hit): the pad's normal
    np.testing.assert_allclose(mg.contact_normal(_ctx(10.0), [-1], y, 1.0), y)


def test_hexagon_corners_and_flats():
    """hex_a (a vertex on +x): level across the corners, lying on the -y face, from above; and
    across two flats. Both antipodal with friction factor 1."""
    model = load_object_model("hex_a")
    y_g, z_g = (
        np.array([1.0, 0.0, 0.0]),
        np.array([0.0, 1.0, 0.0]),
    )  # resting on -y_o: from below; geometry only
    T = np.eye(4)
    T[:3, :3] = np.column_stack([np.cross(y_g, z_g), y_g, z_g])
    r = mg.evaluate_grasp(model, T)
    assert isinstance(r, dict) and r["width_m"] == pytest.approx(0.06, abs=1e-6)
    np.testing.assert_allclose(r["normals_o"], [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], atol=1e-9)
    assert r["factors"]["friction"] == pytest.approx(1.0)
    Tf = np.eye(4)
    Tf[:3, :3] = rot_z(math.pi / 6) @ T[:3, :3]  # closing along a face normal (30 deg)
    rf = mg.evaluate_grasp(model, Tf)
    assert isinstance(rf, dict) and rf["width_m"] == pytest.approx(0.06 * math.cos(math.pi / 6), abs=1e-6)
    assert rf["factors"]["friction"] == pytest.approx(1.0)
    # turned 5 deg about the prism axis: both corners still inside the pads (2.6 mm from the
    # TCP's row), the pads rest on the corners' edges, the normals the pads'
    Tt = np.eye(4)
    Tt[:3, :3] = rot_z(math.radians(5.0)) @ T[:3, :3]
    rt = mg.evaluate_grasp(model, Tt)
    assert isinstance(rt, dict)
    np.testing.assert_allclose(np.abs(rt["normals_o"] @ Tt[:3, 1]), 1.0, atol=1e-9)
    # turned 15 deg: one corner lies 7.8 mm from the TCP's row, beyond the pad's end (7 mm), so
    # that pad's edge rests on the slanted face next to it: the face's normal, 15 deg off
    Tt[:3, :3] = rot_z(math.radians(15.0)) @ T[:3, :3]
    rt = mg.evaluate_grasp(model, Tt)
    assert isinstance(rt, dict)
    off = np.degrees(np.arccos(np.clip(np.abs(rt["normals_o"] @ Tt[:3, 1]), -1.0, 1.0)))
    np.testing.assert_allclose(sorted(off), [0.0, 15.0], atol=1e-6)
