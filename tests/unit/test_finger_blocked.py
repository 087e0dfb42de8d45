"""A finger's inner face above its pad (mesh_grasps.finger_blocked): the generator evaluates the
pad window, but the finger goes on, flat, up to the palm; a part of the object wider there stops
the closing before the pads touch. Frames: o object, g grasp (z_g approach, y_g closing, x_g =
y_g x z_g). Units m."""

from __future__ import annotations

import numpy as np
import pytest

from grasp_executor import mesh_grasps as mg
from grasp_executor.config import ExecutorConfig
from grasp_executor.grasp_db import load_database
from messages.objects import load_object_model
from messages.se3 import make_T

CFG = ExecutorConfig()
CYL = load_object_model("cyl_a")  # radius 0.03 m, axis z_o, origin at the centre
# approach along -x_o towards the axis, closing along y_o: x_g = z_o
R_SIDE = np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def _ctx(model):
    return mg.mesh_context(model, CFG, CFG.advanced.grasp_db)


def _width_at(x_o: float) -> float:
    return 2.0 * float(np.sqrt(0.03**2 - x_o**2))


def test_pads_at_the_widest_line_are_clear():
    """TCP on the axis: the pads span the diameter, the faces above them see a narrower cylinder."""
    ctx = _ctx(CYL)
    T = make_T(R_SIDE, (0.0, 0.0, 0.0))
    assert mg.finger_blocked(ctx, T, 0.06) == ""


def test_pads_past_the_widest_line_are_blocked_above_them():
    """TCP 30 mm past the axis: the pads touch where the cylinder is at most 49 mm across (their
    upper end, 17 mm from the axis), the faces above them cross its 60 mm diameter and stop the
    fingers 5 mm earlier on each side."""
    ctx = _ctx(CYL)
    T = make_T(R_SIDE, (-0.03, 0.0, 0.0))
    gc = CFG.hardware.hand
    pad_top = -0.03 + (gc.pad_length_m / 2 - gc.pad_center_z_m)  # nearest the axis, in x_o
    width = _width_at(pad_top)
    why = mg.finger_blocked(ctx, T, width)
    assert why.startswith("a finger meets the object") and "before the pad touches" in why
    before_mm = float(why.split("mm above its pad, ")[1].split(" mm")[0])
    assert before_mm == pytest.approx(1e3 * (0.06 - width) / 2, abs=1.0)  # the 48-gon's corners


def test_no_box_grasp_is_blocked():
    """Flat faces: whatever the depth, the face above a pad is no wider than the pads' width."""
    ctx = _ctx(load_object_model("box_a"))
    db = load_database("box_a", CFG)
    assert all(mg.finger_blocked(ctx, g.T_og, g.width_m) == "" for g in db.grasps)
