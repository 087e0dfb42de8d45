"""Grasp database: ray casting, antipodal grasps of every catalog object, symmetry closure,
consistency with the analytic box generator, storage, stale detection, progress and CLI."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil

import numpy as np
import pytest

from grasp_executor import grasp_db as gdb
from grasp_executor import mesh_grasps as mg
from grasp_executor.config import ExecutorConfig
from grasp_executor.grasps import box_grasps, symmetry_group
from messages.objects import ASSETS_DIR, list_object_models, load_object_model
from messages.se3 import exp_so3, make_T, rot_z

FAST = gdb.GraspDBConfig(n_seeds=300, max_grasps=96)
FLIP = make_T(rot_z(math.pi))


@pytest.fixture(scope="module")
def dbs():
    """The committed databases (load_database also proves they are not stale)."""
    return {oid: gdb.load_database(oid, assets_dir=ASSETS_DIR) for oid in list_object_models(ASSETS_DIR)}


@pytest.fixture(scope="module")
def models():
    return {oid: load_object_model(oid, ASSETS_DIR) for oid in list_object_models(ASSETS_DIR)}


def _reference_hits(V, F, o, d):
    """All line parameters t where o + t d crosses a triangle (Cramer's rule per triangle)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    M = np.stack([-np.broadcast_to(d, a.shape), b - a, c - a], axis=2)  # (M,3,3) columns
    ok = np.abs(np.linalg.det(M)) > 1e-15
    tuv = np.linalg.solve(M[ok], (o - a[ok])[:, :, None])[:, :, 0]
    inside = (tuv[:, 1] >= 0) & (tuv[:, 2] >= 0) & (tuv[:, 1] + tuv[:, 2] <= 1)
    return tuv[inside, 0]


def _find(stack, T, tol=1e-6):
    return np.flatnonzero(np.max(np.abs(stack - T), axis=(1, 2)) < tol)


def test_ray_cast_matches_reference():
    model = load_object_model("duck")
    cfg = ExecutorConfig()
    ctx = mg.mesh_context(model, cfg, gdb.GraspDBConfig())
    rng = np.random.default_rng(3)
    o = rng.uniform(-0.03, 0.03, size=(40, 3))
    d = rng.normal(size=(40, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t_lo, t_hi, i_lo, _ = mg.cast_lines(ctx, o, d)
    n_hit = 0
    for k in range(len(o)):
        ref = _reference_hits(ctx.V, ctx.F, o[k], d[k])
        if len(ref) == 0:
            assert i_lo[k] == -1
            continue
        n_hit += 1
        assert t_lo[k] == pytest.approx(ref.min(), abs=1e-9) and t_hi[k] == pytest.approx(ref.max(), abs=1e-9)
    assert n_hit > 20
    # one shared direction, a triangle subset: the same answer as all triangles
    same = mg.cast_lines(ctx, o, d[0])
    sub = mg.cast_lines(ctx, o, d[0], np.arange(len(ctx.F)))
    assert np.allclose(same[0], sub[0]) and np.array_equal(same[2], sub[2])


def test_committed_databases_are_fresh_and_small(dbs):
    for oid, db in dbs.items():
        npz = gdb.GRASP_DIR / f"{oid}.npz"
        header = json.loads((gdb.GRASP_DIR / f"{oid}.json").read_text())
        assert header == db.header and header["count"] == len(db) > 0
        c = gdb.GraspDBConfig()
        assert len(db) <= c.max_grasps + (c.max_grasps // 2 if any(db.header["fallback_per_pose"]) else 0)
        assert npz.stat().st_size < 1_000_000
        assert db.header["n_classes"] >= 5, oid


def test_every_grasp_is_antipodal_and_fits(dbs, models):
    cfg, dbc = ExecutorConfig(), gdb.GraspDBConfig()
    w_max = min(
        cfg.hardware.hand.max_width_m - cfg.advanced.grasp_gen.width_margin_m, cfg.gripper_open_width_m
    )
    for oid, db in dbs.items():
        mu = db.header["mu"]
        assert mu == pytest.approx(models[oid].friction)
        ctx = mg.mesh_context(models[oid], cfg, dbc)
        for i, g in enumerate(db.grasps):
            R, t, y = g.T_og[:3, :3], g.T_og[:3, 3], g.T_og[:3, 1]
            assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
            assert dbc.min_width_m < g.width_m < w_max
            c0, c1 = db.contacts_o[i]
            n0, n1 = db.normals_o[i]
            tol = dbc.contact_tol_m + 1e-9
            assert g.width_m / 2 - tol <= (c1 - t) @ y <= g.width_m / 2 + 1e-9
            assert -g.width_m / 2 - 1e-9 <= (c0 - t) @ y <= -g.width_m / 2 + tol
            u = (c1 - c0) / np.linalg.norm(c1 - c0)
            theta = max(math.acos(min(1.0, -n0 @ u)), math.acos(min(1.0, n1 @ u)))
            assert theta < math.atan(mu)  # friction cone at both contacts
            assert db.factors[i, 0] == pytest.approx(1.0 - theta / math.atan(mu), abs=1e-6)
            assert g.quality == pytest.approx(np.prod(db.factors[i]), abs=1e-12)
            assert g.quality >= dbc.min_quality
            assert np.allclose(db.pregrasp_T_og(i)[:3, 3], t - db.header["pregrasp_offset_m"] * R[:, 2])
        # contacts lie on the mesh surface (symmetric copies: up to the mesh's own asymmetry,
        # e.g. lego's differently tessellated studs)
        first = {}
        for i, g in enumerate(db.grasps):
            first.setdefault(g.equivalence_class, i)
        for i in range(0, len(db), max(1, len(db) // 30)):
            for c in db.contacts_o[i]:
                hits = _reference_hits(ctx.V, ctx.F, c, db.grasps[i].T_og[:3, 1])
                assert np.min(np.abs(hits)) < (1e-7 if i in first.values() else 3e-4), (oid, i)


def test_base_grasps_reproduce_with_the_evaluator(dbs, models):
    for oid, db in dbs.items():
        firsts = {}
        for g in db.grasps:
            firsts.setdefault(g.equivalence_class, g)
        for g in list(firsts.values())[:15]:
            r = gdb.evaluate_grasp(models[oid], g.T_og)
            assert isinstance(r, dict), (oid, g.grasp_id, r)
            assert r["quality"] == pytest.approx(g.quality, abs=1e-6)
            assert r["width_m"] == pytest.approx(g.width_m, abs=1e-9)
            assert np.allclose(r["T_og"], g.T_og, atol=1e-9)


def test_symmetry_closure_and_classes(dbs, models):
    for oid, db in dbs.items():
        model = models[oid]
        stack = np.stack([g.T_og for g in db.grasps])
        cls = np.array([g.equivalence_class for g in db.grasps])
        if model.symmetry == "continuous":
            spin = make_T(exp_so3(model.symmetry_axis * 2 * math.pi / gdb.GraspDBConfig().n_axis_steps))
            group = [spin, *model.symmetries]
        else:
            group = symmetry_group(tuple(model.symmetries)) if model.symmetry == "discrete" else [np.eye(4)]
        for i, g in enumerate(db.grasps):
            for T in [S @ g.T_og for S in group] + [g.T_og @ FLIP]:
                j = _find(stack, T)
                assert len(j) == 1 and cls[j[0]] == cls[i], (oid, g.grasp_id)
                assert db.grasps[j[0]].quality == g.quality and db.grasps[j[0]].width_m == g.width_m
        sizes = np.bincount(cls)
        if model.symmetry == "none":
            assert set(sizes) == {2}  # the grasp and its gripper flip
        assert len(_find(stack, stack[0], tol=1e-9)) == 1  # no duplicates


def test_grasps_of_different_classes_are_deduplicated(dbs):
    dbc = gdb.GraspDBConfig()
    for oid, db in dbs.items():
        stack = np.stack([g.T_og for g in db.grasps])
        cls = np.array([g.equivalence_class for g in db.grasps])
        for i, g in enumerate(db.grasps):
            dt = np.linalg.norm(stack[:, :3, 3] - g.T_og[:3, 3], axis=1)
            cos = (np.einsum("kij,ij->k", stack[:, :3, :3], g.T_og[:3, :3]) - 1) / 2
            close = (dt <= dbc.dedupe_dist_m - 1e-4) & (cos >= math.cos(dbc.dedupe_angle_rad) + 1e-6)
            assert np.all(cls[close] == cls[i]), oid


def test_box_database_consistent_with_box_grasps(dbs, models):
    model, db = models["box_a"], dbs["box_a"]
    ref = box_grasps(model)
    for g in ref:  # the mesh evaluator reproduces the analytic generator exactly
        r = gdb.evaluate_grasp(model, g.T_og)
        assert isinstance(r, dict), (g.grasp_id, r)
        assert r["width_m"] == pytest.approx(g.width_m, abs=1e-9)
        assert r["quality"] == pytest.approx(g.quality, abs=1e-9)
    h = np.asarray(model.extent_m) / 2
    for g in db.grasps:  # closing along a face normal that fits, width = face separation
        c = int(np.argmax(np.abs(g.T_og[:3, 1])))
        assert abs(g.T_og[c, 1]) == pytest.approx(1.0, abs=1e-9) and c in (0, 1)
        assert g.width_m == pytest.approx(2 * h[c], abs=1e-9)
    stack = np.stack([g.T_og for g in db.grasps])
    q = np.array([g.quality for g in db.grasps])
    for g in (g for g in ref if g.quality >= 0.85):  # the good box grasps are all covered
        dt = np.linalg.norm(stack[:, :3, 3] - g.T_og[:3, 3], axis=1)
        cos = (np.einsum("kij,ij->k", stack[:, :3, :3], g.T_og[:3, :3]) - 1) / 2
        near = (dt < 0.008) & (cos > math.cos(math.radians(1.0)))
        assert np.any(near), g.grasp_id
        assert np.min(np.abs(q[near] - g.quality)) < 0.03, g.grasp_id
    assert q.max() >= ref[0].quality - 0.01
    # margins measured on the mesh match the box geometry (grasp 34 mm deep from the +y face)
    g = next(g for g in ref if g.grasp_id == "cx+_ay+_d34_o+0")
    mg = gdb.grasp_margins(model, g)
    gc, m = (
        ExecutorConfig().hardware.hand,
        math.sqrt(ExecutorConfig().advanced.grasp_gen.min_contact_fraction),
    )
    assert mg.deep_clearance_m == pytest.approx(gc.tcp_to_palm_m - 0.034, abs=1e-6)
    z_lo = -0.034 - (gc.pad_center_z_m + gc.pad_length_m / 2) + m * gc.pad_length_m
    assert mg.z_shift_lo_m == pytest.approx(z_lo, abs=3e-4)
    assert mg.finger_lever_m == pytest.approx(0.034, abs=1e-3) and mg.friction_angle_rad == 0.0


def test_friction_coefficient_is_configurable():
    model = load_object_model("duck")
    low = gdb.generate_database(model, progress=False, db=dataclasses.replace(FAST, friction_mu=0.3))
    base = gdb.generate_database(model, progress=False, db=FAST)
    assert low.header["mu"] == 0.3 and low.header["config_hash"] != base.header["config_hash"]
    for i in range(len(low)):
        c0, c1 = low.contacts_o[i]
        u = (c1 - c0) / np.linalg.norm(c1 - c0)
        n0, n1 = low.normals_o[i]
        assert max(math.acos(min(1.0, -n0 @ u)), math.acos(min(1.0, n1 @ u))) < math.atan(0.3)
    assert len(low) <= len(base)


def _copy_box(tmp_path):
    assets = tmp_path / "objects"
    assets.mkdir()
    for name in ("box_a.toml", "box_a.obj"):
        shutil.copy(ASSETS_DIR / name, assets / name)
    return assets


def test_save_load_roundtrip_and_stale_detection(tmp_path):
    assets, grasps = _copy_box(tmp_path), tmp_path / "grasps"
    db = gdb.generate_database(load_object_model("box_a", assets), progress=False, db=FAST)
    npz, js = gdb.save_database(db, grasps)
    assert json.loads(js.read_text())["count"] == len(db)
    back = gdb.load_database("box_a", db=FAST, grasp_dir=grasps, assets_dir=assets)
    assert [g.grasp_id for g in back.grasps] == [g.grasp_id for g in db.grasps]
    assert np.array_equal(np.stack([g.T_og for g in back.grasps]), np.stack([g.T_og for g in db.grasps]))
    for name in ("contacts_o", "normals_o", "factors", "margins"):
        assert np.array_equal(getattr(back, name), getattr(db, name))
    assert back.margins_of(0) == db.margins_of(0) and back.margins_of(back.grasps[3]) == db.margins_of(3)
    other = gdb.GraspDBConfig(n_seeds=300, max_grasps=96, friction_mu=0.5)
    with pytest.raises(gdb.StaleDatabaseError, match="config_hash"):
        gdb.load_database("box_a", db=other, grasp_dir=grasps, assets_dir=assets)
    with pytest.raises(gdb.StaleDatabaseError, match="config_hash"):
        gdb.load_database("box_a", grasp_dir=grasps, assets_dir=assets)  # default config differs
    obj = assets / "box_a.obj"
    obj.write_text(obj.read_text().replace("0.025", "0.026"))  # the mesh changes
    with pytest.raises(gdb.StaleDatabaseError, match="mesh_hash.*posegrasp grasps generate"):
        gdb.load_database("box_a", db=FAST, grasp_dir=grasps, assets_dir=assets)
    fresh = gdb.load_database("box_a", db=FAST, grasp_dir=grasps, assets_dir=assets, on_stale="regenerate")
    assert fresh.header["mesh_hash"] != db.header["mesh_hash"]
    assert {round(g.width_m, 6) for g in fresh.grasps} <= {0.052, 0.07}
    npz.unlink()
    with pytest.raises(gdb.StaleDatabaseError, match="no grasp database"):
        gdb.load_database("box_a", db=FAST, grasp_dir=grasps, assets_dir=assets)
    with pytest.raises(ValueError, match="on_stale"):
        gdb.load_database("box_a", grasp_dir=grasps, assets_dir=assets, on_stale="ignore")


def test_progress_callback_and_stderr_bar(capsys):
    model = load_object_model("box_a")
    seen = []
    gdb.generate_database(model, progress=lambda f, s: seen.append(f), db=FAST)
    assert seen[-1] == 1.0 and all(b >= a - 1e-12 for a, b in zip(seen, seen[1:], strict=False))
    gdb.generate_database(model, progress=True, db=FAST)
    err = capsys.readouterr().err
    assert "\r[" in err and "100% box_a" in err and err.endswith("\n")


def test_bad_input_is_rejected_with_a_reason():
    for kwargs in (
        {"n_seeds": 0},
        {"mesh_source": "cad"},
        {"friction_mu": -1.0},
        {"pad_samples": (0, 3)},
        {"min_quality": 0.0},
        {"dedupe_dist_m": 0.0},
    ):
        with pytest.raises(ValueError, match="grasp_db"):
            gdb.GraspDBConfig(**kwargs)
    model = load_object_model("box_a")
    assert gdb.evaluate_grasp(model, make_T(t=[0.5, 0.0, 0.0])) == "closing line misses the object"
    across_z = make_T(np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]), [0, 0.02, 0])
    reason = gdb.evaluate_grasp(model, across_z)  # closing across the 0.11 m side
    assert isinstance(reason, str) and ("too wide" in reason or "collides" in reason)
    bad = box_grasps(model)[0]
    bad = type(bad)("bad", make_T(t=[0.5, 0.0, 0.0]), 0.05, 0.5, np.array([0.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="not valid"):
        gdb.grasp_margins(model, bad)
