"""The grasp database knows how the object can lie: the table rules of selection, a flat plate
taken from above in its flat pose (fingertips just above the table), the per-grasp resting-pose
labels of every committed database, the per-pose fill, and the stale check of labels and version.
Frames: o object, g grasp (z_g approach, y_g closing), b base (table z = 0). Units m, rad."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math

import numpy as np
import pytest

from grasp_executor import grasp_db as gdb
from grasp_executor.config import CollisionConfig, ExecutorAdvanced, ExecutorConfig
from grasp_executor.resting_grasps import REASONS, hand_boxes_g, table_pullback_m, table_reasons
from messages.objects import ASSETS_DIR, list_object_models, load_object_model
from messages.resting import resting_poses
from messages.se3 import make_T, rot_x, rot_y
from tests.support.meshes import ball, write_model
from tools.objects import shapes as S
from tools.objects.stability import usable_from_labels

FAST = gdb.GraspDBConfig(n_seeds=400, max_grasps=160)
D2 = ((math.pi, 0.0, 0.0), (0.0, math.pi, 0.0), (0.0, 0.0, math.pi))


@pytest.fixture(scope="module")
def dbs():
    return {oid: gdb.load_database(oid, assets_dir=ASSETS_DIR) for oid in list_object_models(ASSETS_DIR)}


def _plate(tmp_path, thickness_m: float):
    V, F = S.box((0.09, 0.06, thickness_m))
    write_model(tmp_path, "plate", V, F, mass_kg=600.0 * 0.09 * 0.06 * thickness_m, rotvecs=D2)
    return load_object_model("plate", tmp_path)


def _corners_b(T_bg: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    C = np.array([c for b in boxes for c in itertools.product(*b)])
    return C @ T_bg[:3, :3].T + T_bg[:3, 3]


def test_table_rules_are_those_of_selection():
    cfg = ExecutorConfig()
    V, _ = S.box((0.05, 0.07, 0.11))
    upright = next(p for p in resting_poses(V) if p.normal_o[2] < -0.99)  # standing: COM 55 mm up
    top = make_T(rot_x(math.pi), [0.0, 0.0, 0.03])  # z_g down onto the top
    below = make_T(np.eye(3), [0.0, 0.0, -0.03])  # z_g up
    side_low = make_T(rot_y(math.pi / 2), [0.0, 0.0, -0.05])  # pre-grasp 5 mm up
    top_low = make_T(rot_x(math.pi), [0.0, 0.0, -0.052])  # TCP 3 mm up: the fingertips in the table
    codes = table_reasons(np.array([top, below, side_low, top_low]), [upright], cfg, cfg.pregrasp_offset_m)
    assert [REASONS[c] for c in codes[:, 0]] == ["usable", "from_below", "pregrasp_low", "hand_hits_table"]
    # the closed form equals the corners of the swept boxes, against the collision margin
    rng = np.random.default_rng(2)
    boxes = hand_boxes_g(cfg, cfg.pregrasp_offset_m)
    for _ in range(40):
        T = make_T(rot_x(rng.uniform(2.4, 3.9)) @ rot_y(rng.uniform(-0.6, 0.6)), rng.uniform(-0.03, 0.05, 3))
        z_min = _corners_b(upright.T_bo @ T, boxes)[:, 2].min()
        hit = z_min < cfg.advanced.collision.env_margin_m
        code = table_reasons(T[None], [upright], cfg, cfg.pregrasp_offset_m)[0, 0]
        if code in (0, 3):
            assert (code == 3) == hit
    # the back-off lifts the lowest point of the hand to the margin + clearance
    d = table_pullback_m(top_low[None], upright, cfg, cfg.pregrasp_offset_m, 0.001)[0]
    T = top_low @ make_T(t=[0.0, 0.0, -d])
    z_min = _corners_b(upright.T_bo @ T, boxes)[:, 2].min()
    assert z_min == pytest.approx(cfg.advanced.collision.env_margin_m + 0.001, abs=1e-12)
    for margin_m, code in ((0.07, 0), (0.08, 3)):  # the fingertips are 78 mm up
        adv = dataclasses.replace(cfg.advanced, collision=CollisionConfig(margin_m))
        c2 = dataclasses.replace(cfg, advanced=adv)
        assert table_reasons(top[None], [upright], c2, cfg.pregrasp_offset_m)[0, 0] == code


@pytest.mark.parametrize("thickness_m", [0.010, 0.012, 0.015])
def test_a_flat_plate_is_taken_from_above_in_its_flat_pose(tmp_path, thickness_m):
    cfg = ExecutorConfig()
    model = _plate(tmp_path, thickness_m)
    db = gdb.generate_database(model, progress=False, db=FAST)
    flat = next(k for k, p in enumerate(db.resting) if p.normal_o[2] < -0.99)
    pose = db.resting[flat]
    usable = db.usable_from(flat)
    assert all((pose.T_bo @ db.grasps[i].T_og)[2, 2] < -0.5 for i in usable)  # all from above
    idx = [i for i in usable if (pose.T_bo @ db.grasps[i].T_og)[2, 2] < -0.99]  # from straight above
    assert len(idx) >= 10, db.header["usable_per_pose"]
    boxes = hand_boxes_g(cfg, db.header["pregrasp_offset_m"])
    h = cfg.hardware.hand
    for i in idx:
        g = db.grasps[i]
        T_bg = pose.T_bo @ g.T_og
        assert g.width_m == pytest.approx(0.06, abs=1e-9)  # across the 60 mm width
        z = _corners_b(T_bg, boxes)[:, 2]
        assert z.min() >= cfg.advanced.collision.env_margin_m - 1e-9  # the open hand clears the table
        tip_z = T_bg[2, 3] - h.tcp_to_fingertip_m
        assert tip_z < thickness_m - 0.005  # the fingertips end more than 5 mm below the top face
        assert db.factors[i, 2] >= FAST.min_contact_fraction  # pad contact on the plate's edge
        r = gdb.evaluate_grasp(model, g.T_og, db=FAST)  # the evaluator reproduces it
        assert isinstance(r, dict) and r["quality"] == pytest.approx(g.quality, abs=1e-9)
    # every resting pose has its own usable grasps
    assert min(db.header["usable_per_pose"]) >= 10


def test_labels_of_every_committed_database_follow_the_table_rules(dbs):
    cfg = ExecutorConfig()
    for oid, db in dbs.items():
        model = load_object_model(oid)
        assert [tuple(p.normal_o) for p in db.resting] == [tuple(p.normal_o) for p in model.resting_poses()]
        T_og = np.array([g.T_og for g in db.grasps])
        codes = table_reasons(T_og, db.resting, cfg, db.header["pregrasp_offset_m"])
        assert np.array_equal(db.usable, codes == 0), oid
        assert db.header["usable_per_pose"] == db.usable.sum(axis=0).tolist()
        cls = np.array([g.equivalence_class for g in db.grasps])
        for c in np.unique(cls):  # no class is usable from no resting pose
            assert db.usable[cls == c].any(), (oid, c)
        counts = usable_from_labels(db, cfg)
        assert [u.usable for u in counts] == db.header["usable_per_pose"]
        assert all(u.usable + u.from_below + u.pregrasp_low + u.hand_hits_table == len(db) for u in counts)


def test_every_resting_pose_of_the_box_like_objects_gets_grasps(dbs):
    for oid in ("box_a", "jenga", "lego", "cyl_a", "mug", "duck", "hex_a"):
        per_pose = dbs[oid].header["usable_per_pose"]
        assert len(per_pose) == len(load_object_model(oid).resting_poses()) and min(per_pose) >= 50, oid


def test_a_hexagonal_prism_on_a_side_is_taken_from_above_across_its_corners(dbs):
    """hex_a lying on a side face has no level face normal: the grasp from above closes level
    across the two side corners (60 mm), the pads on the edges pushing along their own normal
    (friction factor 1). Generation proposes those level lines (GraspDBConfig.rest_level_lines)."""
    db = dbs["hex_a"]
    for k, pose in enumerate(db.resting):
        if abs(pose.normal_o[2]) > 0.5:
            continue  # standing on an end
        down = np.asarray(pose.normal_o, float)
        top = [i for i in db.usable_from(k) if db.grasps[i].T_og[:3, 2] @ down > 0.95]
        assert len(top) >= 10, k
        for i in top:
            assert (
                0.0585 < db.grasps[i].width_m <= 0.06 + 1e-9 and abs(db.grasps[i].T_og[:3, 1] @ down) < 1e-6
            )
            assert db.factors[i, 0] == pytest.approx(1.0)
            np.testing.assert_allclose(np.abs(db.normals_o[i] @ db.grasps[i].T_og[:3, 1]), 1.0, atol=1e-9)


def test_resting_pose_of_an_estimate_and_usable_from(dbs):
    db = dbs["box_a"]
    for k, p in enumerate(db.resting):
        T_bo = make_T(rot_x(0.05)) @ p.T_bo  # a little tilted (estimate error)
        assert db.resting_pose_of(T_bo) == k
        assert set(db.usable_from(k)) == set(np.flatnonzero(db.usable[:, k]))
    assert db.resting_pose_of(make_T(rot_x(math.pi / 4))) is None  # balanced on an edge
    with pytest.raises(ValueError, match="no resting pose 6"):
        db.usable_from(6)


def test_stale_after_the_version_bump_and_when_the_table_rules_change(tmp_path):
    model = _plate(tmp_path / "objects", 0.012)
    grasps = tmp_path / "grasps"
    db = gdb.generate_database(model, progress=False, db=FAST)
    npz, js = gdb.save_database(db, grasps)
    back = gdb.load_database("plate", db=FAST, grasp_dir=grasps, assets_dir=tmp_path / "objects")
    assert np.array_equal(back.usable, db.usable)
    assert [tuple(p.normal_o) for p in back.resting] == [tuple(p.normal_o) for p in db.resting]
    assert back.resting[0].height_m == db.resting[0].height_m and back.header == db.header
    # a database of the previous generator (version 1, no labels) is stale
    with np.load(npz) as f:
        old = {k: f[k] for k in f.files if k != "usable"}
    header = dict(db.header, generator_version=1)
    old["header"] = np.array(json.dumps(header))
    np.savez_compressed(npz, **old)
    with pytest.raises(gdb.StaleDatabaseError, match="generator_version.*posegrasp grasps generate"):
        gdb.load_database("plate", db=FAST, grasp_dir=grasps, assets_dir=tmp_path / "objects")
    old["header"] = np.array(json.dumps(db.header))  # current header, labels missing: corrupt
    np.savez_compressed(npz, **old)
    with pytest.raises(gdb.StaleDatabaseError, match="no usable labels"):
        gdb.load_database("plate", db=FAST, grasp_dir=grasps, assets_dir=tmp_path / "objects")
    gdb.save_database(db, grasps)
    cfg = ExecutorConfig()
    wider = dataclasses.replace(cfg, advanced=ExecutorAdvanced(collision=CollisionConfig(env_margin_m=0.006)))
    with pytest.raises(gdb.StaleDatabaseError, match="labels_hash"):
        gdb.load_database("plate", wider, db=FAST, grasp_dir=grasps, assets_dir=tmp_path / "objects")


def test_an_object_that_rolls_keeps_every_candidate_without_labels(tmp_path):
    V, F = ball(0.025, 16, 32)  # no stable resting pose: one group, the round-robin over bins alone
    write_model(tmp_path / "objects", "ball", V, F, mass_kg=0.05)
    fast = gdb.GraspDBConfig(n_seeds=150, max_grasps=20, exact_greedy_evals=100)
    db = gdb.generate_database(load_object_model("ball", tmp_path / "objects"), progress=False, db=fast)
    assert len(db) == 20 and db.usable.shape == (20, 0) and db.resting == ()
    assert db.header["usable_per_pose"] == [] and db.resting_pose_of(np.eye(4)) is None
    gdb.save_database(db, tmp_path / "grasps")
    back = gdb.load_database("ball", db=fast, grasp_dir=tmp_path / "grasps", assets_dir=tmp_path / "objects")
    assert back.usable.shape == (20, 0) and usable_from_labels(back) == []


def _grasp_rows(db) -> tuple:
    return tuple((g.grasp_id, g.T_og.round(12).tobytes(), round(g.quality, 12)) for g in db.grasps)


def test_a_plate_too_low_for_the_contact_bound_gets_fallback_grasps_from_above(tmp_path):
    """8 mm thick, lying flat: the fingertips stop 4 mm above the table (margin 3 + clearance 1),
    so a pad keeps 2 of its 10 rows on the edge (0.2 < min_contact_fraction 0.25). The first pass
    gives the flat poses nothing; the fallback pass fills them from the remaining candidates at
    fallback_contact_fraction, with the grasps' own (low) contact factor and quality."""
    cfg = ExecutorConfig()
    model = _plate(tmp_path, 0.008)
    off = gdb.generate_database(model, progress=False, db=dataclasses.replace(FAST, fallback_min_usable=0))
    db = gdb.generate_database(model, progress=False, db=FAST)
    flat = [k for k, p in enumerate(db.resting) if abs(p.normal_o[2]) > 0.99]
    assert len(flat) == 2
    assert all(off.header["usable_per_pose"][k] == 0 for k in flat)
    assert all(db.header["usable_per_pose"][k] >= 10 for k in flat), db.header["usable_per_pose"]
    # the first pass's grasps are all still there, as they were
    assert len(off) < len(db) <= len(off) + FAST.max_grasps // 2 + 4
    T_db = np.array([g.T_og for g in db.grasps])
    old = [int(np.argmin(np.abs(T_db - g.T_og).reshape(len(db), -1).max(axis=1))) for g in off.grasps]
    for g, i in zip(off.grasps, old, strict=True):
        assert np.allclose(db.grasps[i].T_og, g.T_og, atol=1e-12) and db.grasps[i].quality == g.quality
    for k in range(len(db.resting)):
        assert db.header["usable_per_pose"][k] >= off.header["usable_per_pose"][k]
    new = sorted(set(range(len(db))) - set(old))
    assert db.header["fallback_per_pose"] == db.usable[new].sum(axis=0).tolist()
    boxes = hand_boxes_g(cfg, db.header["pregrasp_offset_m"])
    for i in new:
        contact = db.factors[i, 2]
        assert FAST.fallback_contact_fraction <= contact < FAST.min_contact_fraction
        assert db.grasps[i].quality >= FAST.fallback_min_quality
        for k in np.flatnonzero(db.usable[i]):
            T_bg = db.resting[k].T_bo @ db.grasps[i].T_og
            assert T_bg[2, 2] < -0.5  # from above
            assert _corners_b(T_bg, boxes)[:, 2].min() >= cfg.advanced.collision.env_margin_m - 1e-9
        r = gdb.evaluate_grasp(model, db.grasps[i].T_og, db=FAST)  # the first pass refuses it, saying why
        assert isinstance(r, str) and "contact fraction" in r


def test_the_fallback_pass_changes_nothing_where_every_pose_is_served(tmp_path):
    model = _plate(tmp_path, 0.012)
    on = gdb.generate_database(model, progress=False, db=FAST)
    off = gdb.generate_database(model, progress=False, db=dataclasses.replace(FAST, fallback_min_usable=0))
    assert min(off.header["usable_per_pose"]) >= FAST.fallback_min_usable
    assert _grasp_rows(on) == _grasp_rows(off)
    assert np.array_equal(on.usable, off.usable)


def test_fallback_bounds_are_checked():
    with pytest.raises(ValueError, match="fallback_contact_fraction"):
        gdb.GraspDBConfig(fallback_contact_fraction=0.3)
    with pytest.raises(ValueError, match="fallback_min_quality"):
        gdb.GraspDBConfig(fallback_min_quality=0.0)
    with pytest.raises(ValueError, match="fallback_min_usable"):
        gdb.GraspDBConfig(fallback_min_usable=-1)


def test_a_cone_whose_pads_touch_its_slope_on_a_strip_gets_fallback_grasps(tmp_path):
    """A cone standing on its base (54 mm across, 42 mm high: the side 33 deg off vertical):
    the level pads touch its slope on a ~2 mm strip, contact fraction ~0.1, so the first pass
    keeps nothing; the fallback pass stores level grasps across the cone, inside the friction
    cone (atan 0.8 = 38.7 deg)."""
    h, r = 0.042, 0.027
    V, F = S.revolve([(0.0, -h / 4), (r, -h / 4), (0.0, 3 * h / 4)], 48)
    write_model(tmp_path, "cone", V, F, mass_kg=0.02, axis=(0.0, 0.0, 1.0))
    model = load_object_model("cone", tmp_path)
    off = gdb.generate_database(model, progress=False, db=dataclasses.replace(FAST, fallback_min_usable=0))
    db = gdb.generate_database(model, progress=False, db=FAST)
    stand = next(k for k, p in enumerate(db.resting) if p.normal_o[2] < -0.99)
    assert off.header["usable_per_pose"][stand] == 0
    idx = db.usable_from(stand)
    assert len(idx) >= 10, db.header["usable_per_pose"]
    for i in idx:
        y = db.grasps[i].T_og[:3, 1]
        assert abs(y[2]) < 0.2  # closing (nearly) level, across the axis
        assert db.factors[i, 0] > 0.0 and db.factors[i, 2] < FAST.min_contact_fraction
        n = db.normals_o[i]
        assert np.all(n[:, 2] > 0.4)  # both pads on the slope (outward normals 57 deg up)
