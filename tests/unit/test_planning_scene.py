"""PlanningScene: FK/IK (verified), TCP convention, collisions (the objects' collision meshes, as the
simulator builds them), attached objects, state restoration."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from grasp_executor.config import ExecutorConfig
from grasp_executor.planning_scene import PlanningScene
from messages.objects import ObjectModel, load_object_model
from messages.scenario import ObjectSpawn
from messages.se3 import make_T, rot_x, rot_z
from tools.objects import shapes as S

POS_TOL_M = 1e-4
ROT_TOL_RAD = math.radians(0.1)


@pytest.fixture(scope="module")
def scene():
    s = PlanningScene(ExecutorConfig())
    yield s
    s.close()


@pytest.fixture(scope="module")
def box_model():
    return load_object_model("box_a")


def _pose_close(scene, T, q):
    e_t, e_r = scene.pose_error(T, q)
    return e_t <= POS_TOL_M and e_r <= ROT_TOL_RAD


def test_fk_home_is_sane(scene):
    q = np.asarray(scene.cfg.home_q_rad)
    T = scene.fk(q)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    # Ready pose: TCP ~0.31 m in front of the base, ~0.49 m up, pointing straight down.
    assert T[:3, 3] == pytest.approx([0.307, 0.0, 0.485], abs=2e-3)
    assert T[2, 2] == pytest.approx(-1.0, abs=1e-4)
    assert scene.within_limits(q)


def test_tcp_frame_convention(scene):
    """g = link 11: z from palm to fingertips (approach), fingers slide along +-y (closing)."""
    q = np.asarray(scene.cfg.home_q_rad)
    for width in (0.02, 0.08):
        L = scene.link_poses(q, width)
        T_gb = np.linalg.inv(L["panda_grasptarget"])
        hand = T_gb @ L["panda_hand"][:, 3]
        left = T_gb @ L["panda_leftfinger"][:, 3]
        right = T_gb @ L["panda_rightfinger"][:, 3]
        assert hand[:3] == pytest.approx([0.0, 0.0, -0.105], abs=1e-6)  # palm behind, -z_g
        assert left[:3] == pytest.approx([0.0, width / 2, 0.0584 - 0.105], abs=1e-6)
        assert right[:3] == pytest.approx([0.0, -width / 2, 0.0584 - 0.105], abs=1e-6)
    assert np.allclose(scene.T_link_g, np.eye(4))


def test_ik_verified_on_reachable_poses(scene):
    rng = np.random.default_rng(11)
    lo, hi = scene.joint_lower_rad, scene.joint_upper_rad
    n, ok = 60, 0
    for _ in range(n):
        q_true = rng.uniform(lo + 0.1, hi - 0.1)
        T = scene.fk(q_true)
        q = scene.ik(T, q_true + rng.uniform(-0.3, 0.3, 7))
        if q is not None:
            ok += 1
            assert _pose_close(scene, T, q)
            assert scene.within_limits(q)
    assert ok / n >= 0.95


def test_ik_workspace_targets_from_home(scene):
    """Top-down and side poses over the table, solved from the ready pose."""
    home = np.asarray(scene.cfg.home_q_rad)
    targets = []
    for x in (0.35, 0.5, 0.65):
        for y in (-0.2, 0.0, 0.2):
            targets.append(make_T(rot_x(math.pi) @ rot_z(0.3), (x, y, 0.15)))  # from above
            targets.append(make_T(rot_x(-math.pi / 2) @ rot_z(0.0), (x, y, 0.20)))  # z_g = +y
    for T in targets:
        q = scene.ik(T, home)
        assert q is not None, T
        assert _pose_close(scene, T, q)


def test_ik_none_on_unreachable(scene):
    home = np.asarray(scene.cfg.home_q_rad)
    far = make_T(rot_x(math.pi), (1.5, 0.0, 0.3))  # beyond the arm's length
    high = make_T(rot_x(math.pi), (0.9, 0.0, 0.9))  # inside the reach sphere, wrong way up
    for T in (far, high):
        assert scene.ik(T, home) is None
    assert not scene.reach_ok(far[:3, 3])
    assert scene.reach_ok(high[:3, 3])


def test_ik_accept_predicate_and_max_seeds(scene):
    home = np.asarray(scene.cfg.home_q_rad)
    T = make_T(rot_x(math.pi), (0.5, 0.1, 0.2))
    q1 = scene.ik(T, home)
    assert q1 is not None
    calls = []

    def reject_first(q):
        calls.append(q)
        return len(calls) > 1

    q2 = scene.ik(T, home, accept=reject_first)
    assert q2 is not None and len(calls) >= 2 and _pose_close(scene, T, q2)
    assert scene.ik(T, home, accept=lambda q: False, max_seeds=2) is None


def test_queries_restore_joint_state(scene):
    before = scene._get_joints()
    q = np.asarray(scene.cfg.home_q_rad) + 0.2
    scene.fk(q)
    scene.ik(scene.fk(q), q)
    scene.in_collision(q, 0.03)
    scene.link_poses(q, 0.01)
    assert scene._get_joints() == pytest.approx(before, abs=1e-12)


def test_collisions_table_and_self(scene):
    home = np.asarray(scene.cfg.home_q_rad)
    assert not scene.in_collision(home, 0.08)
    down = home.copy()
    down[1] = 1.6  # shoulder forward: hand driven through the table
    hits = scene.collisions(down, 0.08)
    assert any(other == "table" for _, other, _ in hits)
    folded = home.copy()
    folded[5] = scene.joint_lower_rad[5]  # wrist bent back: hand/link7 into link5
    hits = scene.collisions(folded, 0.08)
    assert hits and all(other != "table" for _, other, _ in hits)
    assert ("panda_link5", "panda_link7") in {(a, b) for a, b, _ in hits}


def test_object_collision_and_ignore_fingers(scene, box_model):
    home = np.asarray(scene.cfg.home_q_rad)
    T_bg = scene.fk(home)
    # box centred between the open fingers, narrow axis (0.05 m) along the closing axis y_g
    T_bo = T_bg @ make_T(rot_z(math.pi / 2), (0.0, 0.0, 0.0))
    scene.set_object("box_a", box_model, T_bo)
    try:
        hits = scene.collisions(home, 0.04)  # fingers at 40 mm squeeze a 50 mm box
        assert {link for link, other, _ in hits if other == "box_a"} >= {"panda_leftfinger"}
        # fingers may touch the target; the hand (box top is 55 mm up, palm 39 mm) may not
        hand_hits = scene.collisions(home, 0.04, ignore_object="box_a")
        assert all(link == "panda_hand" for link, _, _ in hand_hits)
        assert any(link == "panda_hand" for link, _, _ in hand_hits)
        # moved down by 0.1 m the box clears the hand: only finger contacts remained
        scene.set_object("box_a", box_model, make_T(t=(0, 0, -0.04)) @ T_bo)
        assert scene.in_collision(home, 0.04)
        assert not scene.in_collision(home, 0.04, ignore_object="box_a")
        assert not scene.in_collision(home, 0.08)  # open fingers clear the 50 mm box
    finally:
        scene.remove_object("box_a")
    assert scene.object_ids == ()
    assert not scene.in_collision(home, 0.04)


def test_validation_errors(scene, box_model):
    with pytest.raises(ValueError, match="7 finite"):
        scene.fk(np.zeros(6))
    with pytest.raises(ValueError, match="4x4"):
        scene.ik(np.eye(3), np.zeros(7))
    with pytest.raises(ValueError, match="unknown object"):
        scene.in_collision(np.asarray(scene.cfg.home_q_rad), 0.08, ignore_object="nope")
    with pytest.raises(ValueError, match="finger_width_m"):
        scene.in_collision(np.asarray(scene.cfg.home_q_rad), 0.2)
    with pytest.raises(ValueError, match="T_bo"):
        scene.set_object("box_a", box_model, np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="unknown object"):
        scene.remove_object("nope")


def test_attached_object_follows_the_hand_and_is_checked(scene, box_model):
    """A held box hanging below the fingers: the hand and fingers holding it are not hits; the
    box itself is checked against the table (unless setting it down) and other objects."""
    home = np.asarray(scene.cfg.home_q_rad)
    T_bg = scene.fk(home)
    drop = 0.04  # the box hangs 4 cm lower than a centred grasp: clear of the hand
    T_go = make_T(rot_z(math.pi / 2), (0.0, 0.0, drop))  # grasp z points down: +z_g is down
    half_z = box_model.extent_m[2] / 2
    scene.attach("box_a", box_model, T_go)
    try:
        assert scene.attached == ("box_a",)
        assert not scene.in_collision(home, 0.05)  # held between the fingers, in the air
        # lower the hand until the held box's bottom is 5 mm into the table
        z_tcp = drop + half_z - 0.005
        T_low = make_T(T_bg[:3, :3], (T_bg[0, 3], T_bg[1, 3], z_tcp))
        q_low = scene.ik(T_low, home)
        assert q_low is not None
        hits = scene.collisions(q_low, 0.05)
        assert ("box_a", "table") in {(a, b) for a, b, _ in hits}, hits
        assert all(a == "box_a" for a, _, _ in hits), hits  # the arm itself is clear
        with scene.table_contact_allowed("box_a"):
            assert not scene.in_collision(q_low, 0.05)
        assert scene.in_collision(q_low, 0.05)  # allowed only within the block
        # an obstacle only the carried box reaches (below the hand, at home)
        T_obs = T_bg @ T_go @ make_T(t=(0.0, 0.0, box_model.extent_m[2]))
        scene.set_object("obstacle", box_model, T_obs)
        try:
            assert ("box_a", "obstacle") in {(a, b) for a, b, _ in scene.collisions(home, 0.05)}
        finally:
            scene.remove_object("obstacle")
        scene.detach("box_a", T_bo=make_T(t=(0.5, 0.3, half_z)))
        assert scene.attached == ()
        assert not scene.in_collision(q_low, 0.05)  # it stayed where it was let go
        with pytest.raises(ValueError, match="not attached"):
            scene.detach("box_a")
    finally:
        scene.remove_object("box_a")
    assert scene.object_ids == () and scene.attached == ()


# ------------------------------------------------------------------ the object's collision mesh
def _boxes_obj(path, boxes) -> None:
    """A multi-part OBJ: one ``o`` part per (centre, size) box (m), as a convex decomposition."""
    lines, base = [], 1
    for k, (centre, size) in enumerate(boxes):
        V, F = S.box(size)
        lines.append(f"o part_{k}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in V + np.asarray(centre)]
        lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in F]
        base += len(V)
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def u_model(tmp_path_factory):
    """A U open towards -z_o, 80 mm long along x_o: two walls (inner faces at |y_o| = 50 mm) on a
    base slab at z_o in [20, 30] mm; o is the centre of its bounding box. Placed at the grasp
    frame, the fingers (29 mm along x_g, tips ~10 mm past the TCP along z_g) hang inside the
    U, and the palm (35 mm behind the TCP) is 15 mm above the walls."""
    d = tmp_path_factory.mktemp("u_shape")
    walls = [((0.0, s * 0.055, 0.005), (0.08, 0.01, 0.05)) for s in (-1, 1)]
    _boxes_obj(d / "u.obj", [((0.0, 0.0, 0.025), (0.08, 0.12, 0.01)), *walls])
    return ObjectModel("u_shape", d / "u.obj", (0.08, 0.12, 0.05), 0.1, 0.8, "none", ())


def test_finger_inside_a_concave_object_is_free_and_walls_still_collide(scene, u_model):
    """The object collides as its convex parts, not as its bounding box: fingers inside the U are
    free (the extent box would hold them), fingers on a wall hit it, and only fingers may touch
    the target when it is ignored."""
    home = np.asarray(scene.cfg.home_q_rad)
    T_bg = scene.fk(home)
    scene.set_object("u", u_model, T_bg)
    try:
        assert not scene.in_collision(home, 0.04)  # fingers (outer faces ~30 mm out) in the slot
        scene.set_box("u_box", u_model.extent_m, T_bg)  # the old model: a box of extent_m
        assert {"panda_leftfinger", "panda_rightfinger"} <= {a for a, b, _ in scene.collisions(home, 0.04)}
        scene.remove_object("u_box")
        hits = scene.collisions(home, 0.08)  # fully open: the finger's outer faces reach the walls
        assert hits and {b for _, b, _ in hits} == {"u"}
        assert {a for a, _, _ in hits} <= {"panda_leftfinger", "panda_rightfinger"}
        assert not scene.in_collision(home, 0.08, ignore_object="u")  # finger contacts allowed
        # raised by 2 cm the walls reach the palm: the hand is never exempt
        scene.set_object("u", u_model, T_bg @ make_T(t=(0.0, 0.0, -0.02)))
        hand = scene.collisions(home, 0.04, ignore_object="u")
        assert hand and {a for a, _, _ in hand} == {"panda_hand"}
    finally:
        scene.remove_object("u")


def test_object_attached_to_the_hand_keeps_its_mesh(scene, u_model):
    """Held, the U follows the hand with its parts: a post inside the U, beside the fingers, is
    clear (the extent box would hold it); a wider one reaches the walls."""
    home = np.asarray(scene.cfg.home_q_rad)
    T_bg = scene.fk(home)
    scene.attach("u", u_model, np.eye(4))
    try:
        T_obs = T_bg @ make_T(t=(0.03, 0.0, 0.0))  # 10 mm from the fingers, slab and walls further
        scene.set_box("post", (0.01, 0.02, 0.02), T_obs)
        assert not scene.in_collision(home, 0.04)
        scene.set_box("post", (0.01, 0.11, 0.02), T_obs)  # wider: it reaches into the walls
        assert ("u", "post") in {(a, b) for a, b, _ in scene.collisions(home, 0.04)}
    finally:
        scene.remove_object("post")
        scene.remove_object("u")
    assert scene.object_ids == ()


@pytest.mark.parametrize("object_id", ["mug", "duck"])
def test_collision_shape_is_the_simulators(scene, object_id):
    """Same file, scale and T_o_mesh as robot_sim.bullet_world: part for part the same vertices."""
    from robot_sim.bullet_world import SimWorld
    from tests.support.configs import sim_config

    cfg = sim_config(objects=(ObjectSpawn(object_id=object_id),), cameras=(), settle_s=0.0)
    with SimWorld(cfg) as world:
        sim_body, sim_c = world._objects[object_id], world._cid
        scene.set_object(object_id, load_object_model(object_id), np.eye(4))
        try:
            body, c = scene._objects[object_id][0], scene._client
            n = len(p.getCollisionShapeData(body, -1, physicsClientId=c))
            assert n == len(p.getCollisionShapeData(sim_body, -1, physicsClientId=sim_c)) > 1
            for i in range(n):
                V = p.getMeshData(body, -1, collisionShapeIndex=i, physicsClientId=c)[1]
                V_sim = p.getMeshData(sim_body, -1, collisionShapeIndex=i, physicsClientId=sim_c)[1]
                np.testing.assert_allclose(V, V_sim, atol=1e-9)
        finally:
            scene.remove_object(object_id)


def test_shapes_are_built_once_per_model(scene, box_model):
    scene.set_object("a", box_model, make_T(t=(0.5, 0.3, 0.1)))
    scene.set_object("b", box_model, make_T(t=(0.5, -0.3, 0.1)))
    try:
        assert len({scene._objects[k][1] for k in ("a", "b")}) == 1
        n_shapes = len(scene._shapes)
        scene.set_object("a", box_model, make_T(t=(0.4, 0.3, 0.1)))  # moved: same body, same shape
        assert len(scene._shapes) == n_shapes
    finally:
        scene.remove_object("a")
        scene.remove_object("b")
    with pytest.raises(ValueError, match="extent_m"):
        scene.set_box("bad", (0.1, 0.0, 0.1), np.eye(4))
