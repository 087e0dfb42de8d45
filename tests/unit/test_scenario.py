"""robot_sim/scenario.py and scenarios/*.toml: seeded, non-overlapping object placement
resting on the table; scenario files load and round-trip through TOML; the placed scene
is physically at rest in PyBullet.

Frames: b robot base (table top z = 0), o object. Units m, rad, s.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pybullet as p
import pytest
from scipy.spatial import cKDTree

from messages.objects import load_object_model
from messages.scenario import ObjectSpawn
from messages.se3 import R_to_quat, make_T, quat_to_R, rot_x, rot_z, rotation_angle_rad
from robot_sim.config import SimConfig
from robot_sim.scenario import (
    footprint_xy,
    place_objects,
    polygon_distance,
    resolve_spawns,
    rest_orientations,
)
from runtime.config import (
    SCENARIOS_DIR,
    ConfigError,
    dump_toml,
    list_scenarios,
    load_config,
    scenario_path,
)
from tests.support.configs import sim_config, with_scenario

TABLE_X, TABLE_Y = (-0.4, 1.0), (-0.7, 0.7)
REGION = (0.32, 0.72, -0.25, 0.25)
CLUTTER_IDS = ("box_a", "cyl_a", "mug", "duck", "lego", "jenga", "hex_a")
SCENARIO_FILES = sorted(SCENARIOS_DIR.glob("*.toml"))


@pytest.fixture(scope="module")
def models():
    return {oid: load_object_model(oid) for oid in CLUTTER_IDS}


def clutter_spawns(**kw) -> tuple[ObjectSpawn, ...]:
    return tuple(ObjectSpawn(object_id=o, region_xy_m=REGION, random_yaw=True, **kw) for o in CLUTTER_IDS)


def resolve(spawns, models, seed=0, **kw):
    return resolve_spawns(spawns, models, np.random.default_rng(seed), TABLE_X, TABLE_Y, **kw)


def footprints(result, models):
    return {n: footprint_xy(models[o].collision_mesh()[0], T[:3, :3], T[:2, 3]) for n, o, T in result}


# ---------------------------------------------------------------- ObjectSpawn / SimConfig
def test_spawn_name_defaults_to_the_model_id_and_two_instances_are_allowed():
    assert ObjectSpawn().name == "box_a"
    assert ObjectSpawn(object_id="mug", name="mug_2").name == "mug_2"
    cfg = sim_config(objects=(ObjectSpawn(), ObjectSpawn(name="box_b", xyz_m=(0.5, 0.3, 0.0))))
    assert [o.name for o in cfg.scenario.objects] == ["box_a", "box_b"]
    with pytest.raises(ValueError, match="instance names must be unique"):
        sim_config(objects=(ObjectSpawn(), ObjectSpawn(xyz_m=(0.5, 0.3, 0.0))))


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"region_xy_m": (0.3, 0.6, 0.1)}, "needs 4 values"),
        ({"region_xy_m": (0.6, 0.3, -0.1, 0.1)}, "empty region_xy_m"),
        ({"region_xy_m": REGION, "randomize_xy_m": 0.05}, "leave randomize_xy_m at 0"),
        ({"random_yaw": True, "randomize_yaw_rad": 0.3}, "leave randomize_yaw_rad at 0"),
        ({"object_id": ""}, "object_id must not be empty"),
    ],
)
def test_bad_spawns_are_rejected(kw, match):
    with pytest.raises(ValueError, match=match):
        ObjectSpawn(**kw)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"spawn_clearance_m": -0.01}, "spawn_clearance_m"),
        ({"spawn_keep_out_half_xy_m": (0.25, -1.0)}, "spawn_keep_out_half_xy_m"),
        ({"spawn_drop_m": -0.001}, "spawn_drop_m"),
        ({"spawn_max_tries": 0}, "spawn_max_tries"),
    ],
)
def test_bad_placement_settings_are_rejected(kw, match):
    with pytest.raises(ValueError, match=match):
        sim_config(**kw)


# ---------------------------------------------------------------- geometry helpers
def _in_convex(A: np.ndarray, x: np.ndarray) -> bool:
    """x inside (or on) the counter-clockwise convex polygon A."""
    E = np.roll(A, -1, axis=0) - A
    return bool(np.all(E[:, 0] * (x[1] - A[:, 1]) - E[:, 1] * (x[0] - A[:, 0]) >= 0.0))


def _dense_boundary(A: np.ndarray, n: int = 400) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)[:, None]
    return np.vstack([a + t * (b - a) for a, b in zip(A, np.roll(A, -1, axis=0), strict=True)])


def test_polygon_distance_matches_brute_force():
    rng = np.random.default_rng(0)
    sq = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]) * 0.05
    n_overlap = 0
    for _ in range(300):
        P = footprint_xy(np.c_[rng.normal(size=(8, 2)) * 0.04, np.zeros(8)], np.eye(3), (0, 0))
        Q = sq @ rot_z(rng.uniform(-np.pi, np.pi))[:2, :2].T * rng.uniform(0.5, 2) + rng.uniform(-0.2, 0.2, 2)
        d = polygon_distance(P, Q)
        assert d == polygon_distance(Q, P)
        brute = cKDTree(_dense_boundary(P)).query(_dense_boundary(Q))[0].min()  # < 0.2 mm spacing
        contains = any(_in_convex(A, x) for A, B in ((P, Q), (Q, P)) for x in B)
        if d == 0.0:
            n_overlap += 1
            assert brute < 5e-4 or contains  # boundaries cross, or one holds a vertex of the other
        else:
            assert abs(d - brute) < 5e-4 and not contains
    assert 30 < n_overlap < 270  # both cases were exercised


def test_rest_orientations_are_the_models_resting_poses(models):
    n_faces = {o: len(rest_orientations(models[o].collision_mesh()[0])) for o in CLUTTER_IDS}
    # boxes on any face; the cylinder on its ends (its 48 sides tip at 3.75 deg); the hex on its
    # ends and its six sides; the mug on its base, its rim, or on its side leaning on the handle
    # (either way round); the duck upright only
    assert n_faces == {"box_a": 6, "jenga": 6, "lego": 6, "cyl_a": 2, "hex_a": 8, "mug": 4, "duck": 1}
    for o in CLUTTER_IDS:
        faces = rest_orientations(models[o].collision_mesh()[0])
        np.testing.assert_array_equal(faces[0], np.eye(3))  # upright first
        assert len(faces) == len(models[o].resting_poses()) > 0
    # box-like models: the six faces in the order the simulator always drew them
    box = rest_orientations(models["box_a"].collision_mesh()[0])
    down = [tuple(np.round(R.T @ [0.0, 0.0, -1.0], 12) + 0.0) for R in box]
    assert down == [(0, 0, -1), (0, 0, 1), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0)]
    np.testing.assert_allclose(box[1], rot_x(np.pi), atol=1e-15)  # +z down: a half turn about x


def test_random_face_draws_every_resting_pose_of_the_mug(models):
    spawn = ObjectSpawn(object_id="mug", region_xy_m=REGION, random_face=True, random_yaw=True)
    V = models["mug"].collision_mesh()[0]
    normals = [p.normal_o for p in models["mug"].resting_poses()]
    seen = []
    for seed in range(40):
        ((_, _, T),) = resolve((spawn,), models, seed=seed, drop_m=0.0)
        down = T[:3, :3].T @ [0.0, 0.0, -1.0]  # the face normal (frame o) pointing into the table
        seen.append(int(np.argmax([n @ down for n in normals])))
        assert max(n @ down for n in normals) > 1 - 1e-9
        z = (V @ T[:3, :3].T)[:, 2] + T[2, 3]
        assert abs(z.min()) < 1e-12
    counts = np.bincount(seen, minlength=len(normals))
    assert len(normals) == 4 and counts.min() >= 4  # uniform over the four: 10 each expected


# ---------------------------------------------------------------- resolve_spawns
def test_default_spawn_keeps_its_pose_and_rests_on_the_table(models):
    ((name, oid, T),) = resolve((ObjectSpawn(),), models, drop_m=0.001)
    assert (name, oid) == ("box_a", "box_a")
    np.testing.assert_allclose(T, make_T(rot_z(0.4), [0.5, 0.0, 0.055 + 0.001]), atol=1e-12)
    ((_, _, T2),) = resolve((ObjectSpawn(rest_on_table=False, xyz_m=(0.5, 0.0, 0.3)),), models)
    assert T2[2, 3] == 0.3


def test_fixed_spawns_do_not_draw_from_the_generator(models):
    rng = np.random.default_rng(5)
    state = rng.bit_generator.state
    resolve_spawns((ObjectSpawn(),), models, rng, TABLE_X, TABLE_Y)
    assert rng.bit_generator.state == state


def test_placement_is_seeded_and_reproducible(models):
    a = resolve(clutter_spawns(), models, seed=11)
    b = resolve(clutter_spawns(), models, seed=11)
    c = resolve(clutter_spawns(), models, seed=12)
    assert [x[:2] for x in a] == [(o, o) for o in CLUTTER_IDS]  # input order kept
    for (_, _, Ta), (_, _, Tb) in zip(a, b, strict=True):
        np.testing.assert_array_equal(Ta, Tb)
    assert (
        max(np.abs(Ta[:3, 3] - Tc[:3, 3]).max() for (_, _, Ta), (_, _, Tc) in zip(a, c, strict=True)) > 0.01
    )


@pytest.mark.parametrize("clearance_m", [0.0, 0.03])
def test_random_placement_never_overlaps_and_stays_in_its_region(models, clearance_m):
    spawns = clutter_spawns()
    for seed in range(25):
        res = resolve(spawns, models, seed=seed, clearance_m=clearance_m)
        fps = footprints(res, models)
        for (n1, f1), (n2, f2) in itertools.combinations(fps.items(), 2):
            assert polygon_distance(f1, f2) >= clearance_m - 1e-12, (seed, n1, n2)
        pts = {n: (T[:3, :3] @ models[o].collision_mesh()[0].T).T + T[:3, 3] for n, o, T in res}
        for (n1, p1), (n2, p2) in itertools.combinations(pts.items(), 2):  # independent check
            d = np.min(np.linalg.norm(p1[:, None, :2] - p2[None, :, :2], axis=2))
            assert d >= clearance_m - 1e-12, (seed, n1, n2, d)
        for _, _, T in res:
            x, y = T[:2, 3]
            assert REGION[0] <= x <= REGION[1] and REGION[2] <= y <= REGION[3]
            np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
            np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, 1.0], atol=1e-12)  # upright, yawed


def test_resting_z_puts_the_lowest_point_on_the_table(models):
    spawns = clutter_spawns(random_face=False) + (
        ObjectSpawn(
            object_id="box_a", name="box_side", region_xy_m=REGION, random_face=True, random_yaw=True
        ),
    )
    for seed in range(10):
        for _, oid, T in resolve(spawns, models, seed=seed, drop_m=0.002):
            zc = (models[oid].collision_mesh()[0] @ T[:3, :3].T)[:, 2] + T[2, 3]
            zv = (models[oid].mesh()[0] @ T[:3, :3].T)[:, 2] + T[2, 3]
            assert abs(zc.min() - 0.002) < 1e-12
            assert abs(zv.min() - 0.002) < 1e-3


def test_random_faces_land_on_several_faces_and_each_is_flat(models):
    spawn = ObjectSpawn(object_id="box_a", region_xy_m=REGION, random_face=True, random_yaw=True)
    ups = set()
    V = models["box_a"].collision_mesh()[0]
    for seed in range(40):
        ((_, _, T),) = resolve((spawn,), models, seed=seed, drop_m=0.0)
        z = np.sort((V @ T[:3, :3].T)[:, 2] + T[2, 3])
        np.testing.assert_allclose(z[:4], 0.0, atol=1e-12)  # a whole face on the table
        ups.add(int(np.argmax(np.abs(T[2, :3]))) * 2 + int(T[2, np.argmax(np.abs(T[2, :3]))] > 0))
    assert len(ups) == 6  # every face of the box came up


def test_keep_out_and_table_edges_are_respected(models):
    near_base = ObjectSpawn(xyz_m=(0.2, 0.0, 0.0))
    with pytest.raises(ValueError, match="fixed spawn 'box_a'.*robot-base keep-out"):
        resolve((near_base,), models)
    resolve((near_base,), models, keep_out_half_xy_m=None)  # allowed without a keep-out
    with pytest.raises(ValueError, match="off the table"):
        resolve((ObjectSpawn(xyz_m=(0.99, 0.0, 0.0)),), models)
    spawn = ObjectSpawn(object_id="jenga", region_xy_m=(-0.4, 1.0, -0.7, 0.7), random_yaw=True)
    for seed in range(30):
        ((_, _, T),) = resolve((spawn,), models, seed=seed, keep_out_half_xy_m=(0.25, 0.25), clearance_m=0.05)
        fp = footprint_xy(models["jenga"].collision_mesh()[0], T[:3, :3], T[:2, 3])
        assert np.all(fp[:, 0] >= TABLE_X[0]) and np.all(fp[:, 0] <= TABLE_X[1])
        assert np.all(np.abs(fp[:, 1]) <= TABLE_Y[1])
        box = np.array([[-0.25, -0.25], [0.25, -0.25], [0.25, 0.25], [-0.25, 0.25]])
        assert polygon_distance(fp, box) >= 0.05


def test_fixed_spawns_too_close_are_an_error(models):
    a = ObjectSpawn()
    b = ObjectSpawn(name="box_b", xyz_m=(0.5, 0.08, 0.0))
    with pytest.raises(ValueError, match=r"fixed spawn 'box_b'.*too close to 'box_a'"):
        resolve((a, b), models, clearance_m=0.02)


def test_impossible_placement_is_a_clear_error(models):
    tiny = (0.45, 0.55, -0.05, 0.05)
    spawns = tuple(ObjectSpawn(name=f"box_{i}", region_xy_m=tiny, random_yaw=True) for i in range(4))
    with pytest.raises(ValueError, match=r"cannot place 'box_\d' \(box_a\) in 300 draws.*too close to"):
        resolve(spawns, models, max_tries=300)
    with pytest.raises(ValueError, match=r"no object model given for \['nope'\]"):
        resolve((ObjectSpawn(object_id="nope"),), models)


def test_place_objects_loads_models_and_uses_the_config_seed():
    cfg = load_config(SimConfig, scenario_path("clutter5"), section="sim")
    a, b = place_objects(cfg), place_objects(cfg)
    assert [x.name for x in a] == [o.name for o in cfg.scenario.objects]
    assert all(x.model.object_id == o.object_id for x, o in zip(a, cfg.scenario.objects, strict=True))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.T_bo, y.T_bo)
    c = place_objects(with_scenario(cfg, seed=cfg.scenario.seed + 1))
    assert any(np.abs(x.T_bo - y.T_bo).max() > 1e-3 for x, y in zip(a, c, strict=True))


# ---------------------------------------------------------------- scenario files
def test_list_and_resolve_scenarios(tmp_path):
    assert {"default", "clutter5", "fast"} <= set(list_scenarios())
    assert scenario_path("clutter5") == SCENARIOS_DIR / "clutter5.toml"
    assert scenario_path("clutter5.toml") == SCENARIOS_DIR / "clutter5.toml"
    own = tmp_path / "mine.toml"
    own.write_text("[sim]\nseed = 3\n")
    assert scenario_path(str(own)) == own
    with pytest.raises(ValueError, match=r"no scenario 'nope'.*clutter5"):
        scenario_path("nope")
    with pytest.raises(ValueError, match="no scenario"):
        scenario_path(tmp_path / "missing.toml")


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.stem)
def test_scenario_round_trips_through_toml(path: Path, tmp_path: Path):
    cfg = load_config(SimConfig, path, section="sim")
    text = dump_toml(cfg, prefix="sim.")
    (tmp_path / "again.toml").write_text(text)
    again = load_config(SimConfig, tmp_path / "again.toml", section="sim")
    assert again == cfg
    assert dump_toml(again, prefix="sim.") == text


def test_default_scenario_is_the_built_in_default():
    assert load_config(SimConfig, scenario_path("default"), section="sim") == SimConfig()


def test_fast_scenario_is_the_default_at_four_times_real_time():
    cfg = load_config(SimConfig, scenario_path("fast"), section="sim")
    assert cfg.real_time_factor == 4.0
    assert dataclasses.replace(cfg, real_time_factor=1.0) == SimConfig()


def test_clutter_scenario_places_box_a_and_at_least_four_others_for_many_seeds():
    cfg = load_config(SimConfig, scenario_path("clutter5"), section="sim")
    ids = [o.object_id for o in cfg.scenario.objects]
    assert ids[0] == "box_a" and len(ids) >= 5 and len(set(ids)) == len(ids)
    assert {"mug", "duck", "lego", "jenga"} & set(ids) and {"cyl_a", "hex_a"} & set(ids)
    for seed in range(20):
        placed = place_objects(with_scenario(cfg, seed=seed))
        box = placed[0].T_bo
        assert abs(box[0, 3] - 0.5) <= 0.03 and abs(box[1, 3]) <= 0.03  # the target stays near home


def test_unknown_spawn_key_in_a_scenario_is_an_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[scenario.objects]]\nobject_id = "mug"\nrandom_roll = true\n')
    with pytest.raises(ConfigError, match="random_roll"):
        load_config(SimConfig, bad, section="sim")


# ---------------------------------------------------------------- PyBullet
def spawn_body(cid: int, model, T_bo: np.ndarray, cfg: SimConfig) -> int:
    """How the simulator spawns a model: the collision/visual meshes scaled by mesh_scale and
    placed by T_o_mesh in the body frame (= o, centre of mass at its origin)."""
    T = model.T_o_mesh
    frame_q = R_to_quat(T[:3, :3]).tolist()
    kw = {"physicsClientId": cid}
    col = p.createCollisionShape(
        p.GEOM_MESH,
        fileName=str(model.collision_path),
        meshScale=list(model.mesh_scale),
        collisionFramePosition=T[:3, 3].tolist(),
        collisionFrameOrientation=frame_q,
        **kw,
    )
    body = p.createMultiBody(
        model.mass_kg, col, -1, T_bo[:3, 3].tolist(), R_to_quat(T_bo[:3, :3]).tolist(), **kw
    )
    p.changeDynamics(
        body,
        -1,
        lateralFriction=model.friction,
        spinningFriction=cfg.advanced.object_spinning_friction,
        rollingFriction=cfg.advanced.object_rolling_friction,
        **kw,
    )
    return body


@pytest.fixture
def bullet():
    cfg = SimConfig()
    cid = p.connect(p.DIRECT)
    kw = {"physicsClientId": cid}
    p.setGravity(0, 0, -9.81, **kw)
    p.setTimeStep(1.0 / cfg.advanced.physics_hz, **kw)
    p.setPhysicsEngineParameter(numSolverIterations=cfg.advanced.solver_iterations, **kw)
    half = [0.7, 0.7, 0.5 * cfg.hardware.table.thickness_m]
    table = p.createMultiBody(
        0.0, p.createCollisionShape(p.GEOM_BOX, halfExtents=half, **kw), -1, [0.3, 0.0, -half[2]], **kw
    )
    p.changeDynamics(table, -1, lateralFriction=cfg.advanced.table_lateral_friction, **kw)
    yield cid, cfg
    p.disconnect(cid)


def pose(cid: int, body: int) -> np.ndarray:
    pos, q = p.getBasePositionAndOrientation(body, physicsClientId=cid)
    return make_T(quat_to_R(q), pos)


@pytest.mark.parametrize("oid", CLUTTER_IDS)
def test_pybullet_body_frame_is_the_model_frame(bullet, oid):
    cid, cfg = bullet
    m = load_object_model(oid)
    body = spawn_body(cid, m, make_T(t=[0.5, 0.0, 0.3]), cfg)
    lo, hi = (np.asarray(v) for v in p.getAABB(body, physicsClientId=cid))
    V = m.collision_mesh()[0] + [0.5, 0.0, 0.3]
    np.testing.assert_allclose(0.5 * (lo + hi), 0.5 * (V.min(0) + V.max(0)), atol=5e-4)
    np.testing.assert_allclose(hi - lo, np.ptp(V, axis=0), atol=5e-3)  # + pybullet's contact margin


def test_clutter_scene_settles_in_pybullet(bullet):
    cid, cfg = bullet
    scene = load_config(SimConfig, scenario_path("clutter5"), section="sim")
    extra = (
        ObjectSpawn(object_id="hex_a", region_xy_m=REGION, random_yaw=True, random_face=True),
        ObjectSpawn(object_id="box_a", name="box_b", region_xy_m=REGION, random_yaw=True, random_face=True),
    )
    scene = with_scenario(scene, objects=scene.scenario.objects + extra, spawn_clearance_m=0.02)
    for seed in (0, 1):
        placed = place_objects(with_scenario(scene, seed=seed))
        bodies = [spawn_body(cid, x.model, x.T_bo, cfg) for x in placed]
        for _ in range(int(cfg.advanced.physics_hz)):  # 1 s
            p.stepSimulation(physicsClientId=cid)
        for x, b in zip(placed, bodies, strict=True):
            T = pose(cid, b)
            drift_m = np.linalg.norm(T[:3, 3] - x.T_bo[:3, 3])
            tilt_rad = rotation_angle_rad(T[:3, :3].T @ x.T_bo[:3, :3])
            assert drift_m < 0.02 and tilt_rad < 0.1, (seed, x.name, drift_m, tilt_rad)
            V = x.model.collision_mesh()[0] @ T[:3, :3].T + T[:3, 3]
            assert -0.003 < V[:, 2].min() < 0.003, (x.name, V[:, 2].min())  # resting on the table
            lin, ang = p.getBaseVelocity(b, physicsClientId=cid)
            assert np.linalg.norm(lin) < 0.01 and np.linalg.norm(ang) < 0.2, (x.name, lin, ang)
        for b in bodies:
            p.removeBody(b, physicsClientId=cid)


@pytest.mark.parametrize("oid", ["mug", "hex_a", "lego"])
def test_every_resting_pose_rests_in_pybullet(bullet, oid):
    """The hull-face resting poses the simulator draws are physically stable: put down on each,
    the body stays put (the mug lying on its side leans on its handle, the hex lies on a side)."""
    cid, cfg = bullet
    model = load_object_model(oid)
    for k, rest in enumerate(model.resting_poses()):
        T0 = rest.T_bo.copy()
        T0[:3, 3] += [0.5, 0.1, 0.001]
        b = spawn_body(cid, model, T0, cfg)
        for _ in range(int(cfg.advanced.physics_hz)):  # 1 s
            p.stepSimulation(physicsClientId=cid)
        T = pose(cid, b)
        tilt_rad = rotation_angle_rad(T[:3, :3].T @ T0[:3, :3])
        assert np.linalg.norm(T[:2, 3] - T0[:2, 3]) < 0.01 and tilt_rad < 0.1, (oid, k, tilt_rad)
        p.removeBody(b, physicsClientId=cid)
