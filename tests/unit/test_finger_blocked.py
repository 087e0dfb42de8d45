"""A finger's inner face above its pad (mesh_grasps.finger_blocked): the generator evaluates the
pad window, but the finger goes on, flat, up to the palm; a part of the object wider there stops
the closing before the pads touch. Frames: o object, g grasp (z_g approach, y_g closing, x_g =
y_g x z_g). Units m."""

from __future__ import annotations

import dataclasses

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


# ------------------------------------------------------------ the planning scene's own fingers
@pytest.fixture
def cyl_scene():
    """The pick tests' shared planning scene with cyl_a in it, taken out again afterwards (the
    scene outlives this module)."""
    from tests.support.pick_rig import planning_scene

    scene = planning_scene()
    yield scene
    if "cyl_a" in scene.object_ids:
        scene.remove_object("cyl_a")


def _planner(scene, cfg=None):
    from grasp_executor.planner import ScenePlanner
    from tests.support.configs import with_scenario

    pl = ScenePlanner(cfg or with_scenario(CFG, target_object_id="cyl_a"), scene=scene)
    pl.scene.set_object("cyl_a", pl.model, make_T(t=(0.5, 0.0, 0.05)))
    return pl


def _grasp(T, width, gid="test/0"):
    from grasp_executor.grasps import Grasp

    return Grasp(gid, T, width, 0.5, T[:3, 2])


def test_fingertips_on_a_wider_part_beyond_them_block_the_closing(cyl_scene):
    """TCP 35 mm off the axis: the pads' window ends 28 mm off it, where the cylinder is 21.5 mm
    across; just beyond the fingertips it is wider (30 mm at 26 mm): the mesh check of the faces
    above the pads passes, the planning scene's fingers (PyBullet's hulls and margins, as the
    simulator closes them) touch the object well above the grasp's width."""
    pl = _planner(cyl_scene)
    gc = CFG.hardware.hand
    tip_x = 0.035 - (gc.pad_center_z_m + gc.pad_length_m / 2)  # the pad's end, nearest the axis
    width = _width_at(tip_x)
    T = make_T(R_SIDE, (0.035, 0.0, 0.0))
    assert mg.finger_blocked(_ctx(CYL), T, width) == ""
    why = pl.finger_check(_grasp(T, width))
    assert why.startswith("the fingers touch the object at") and "wider than the grasp's" in why
    # at the widest line nothing is touched 7.5 mm wider than the diameter
    assert pl.finger_check(_grasp(make_T(R_SIDE, (0.0, 0.0, 0.0)), 0.06, "test/1")) == ""


def test_finger_distance_is_the_gap_to_the_object_and_checks_its_arguments(cyl_scene):
    """Across the 60 mm cylinder: apart at 70 mm, touching (within the shapes' margins) at 60."""
    pl = _planner(cyl_scene)
    T = make_T(R_SIDE, (0.0, 0.0, 0.0))
    assert pl.scene.finger_distance("cyl_a", T, 0.075) > 0.002
    assert pl.scene.finger_distance("cyl_a", T, 0.060) <= 0.0
    q_before = pl.scene.link_poses(np.asarray(CFG.home_q_rad), 0.08)  # nothing moved for good
    with pytest.raises(ValueError, match="unknown object"):
        pl.scene.finger_distance("nope", T, 0.06)
    with pytest.raises(ValueError, match="finger_width_m"):
        pl.scene.finger_distance("cyl_a", T, 0.2)
    assert pl.scene.link_poses(np.asarray(CFG.home_q_rad), 0.08).keys() == q_before.keys()


def test_the_closure_check_can_be_turned_off(cyl_scene):
    from tests.support.configs import with_advanced, with_scenario

    cfg = with_scenario(CFG, target_object_id="cyl_a")
    off = with_advanced(cfg, selection=dataclasses.replace(cfg.advanced.selection, closure_clearance_m=0.0))
    pl = _planner(cyl_scene, off)
    gc = CFG.hardware.hand
    width = _width_at(0.035 - (gc.pad_center_z_m + gc.pad_length_m / 2))
    assert pl.finger_check(_grasp(make_T(R_SIDE, (0.035, 0.0, 0.0)), width)) == ""
