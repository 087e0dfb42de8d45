"""Robot self filter: Panda FK against pybullet, and what the padded boxes remove/keep."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as pb
import pybullet_data
import pytest

from estimator.frontend.config import SelfFilterConfig
from estimator.frontend.self_filter import PANDA_READY_Q, panda_fk, robot_boxes, self_filter_mask
from messages.objects import load_obj_mesh, sample_surface
from messages.se3 import make_T, quat_to_R, rot_z

PANDA_URDF = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
MESH_DIR = PANDA_URDF.parent / "meshes" / "collision"
# pybullet link index -> our frame name (and its collision mesh)
LINKS = {i: f"link{i + 1}" for i in range(7)} | {
    7: "link8",
    8: "hand",
    9: "leftfinger",
    10: "rightfinger",
    11: "tcp",
}
MESHES = {f"link{i}": f"link{i}.obj" for i in range(8)} | {
    "hand": "hand.obj",
    "leftfinger": "finger.obj",
    "rightfinger": "finger.obj",
}
LIMITS = np.array([2.8973, 1.7628, 2.8973, 3.0718, 2.8973, 3.7525, 2.8973])


@pytest.fixture(scope="module")
def bullet():
    cid = pb.connect(pb.DIRECT)
    rid = pb.loadURDF(str(PANDA_URDF), useFixedBase=True, physicsClientId=cid)
    yield cid, rid
    pb.disconnect(cid)


def bullet_frames(bullet, q_arm, finger_m):
    """URDF link frames T_b_link from pybullet's forward kinematics."""
    cid, rid = bullet
    for j, q in enumerate(q_arm):
        pb.resetJointState(rid, j, q, physicsClientId=cid)
    for j in (9, 10):
        pb.resetJointState(rid, j, finger_m, physicsClientId=cid)
    frames = {"link0": np.eye(4)}
    for i, name in LINKS.items():
        st = pb.getLinkState(rid, i, computeForwardKinematics=True, physicsClientId=cid)
        frames[name] = make_T(quat_to_R(st[5]), st[4])
    return frames


def random_configs(n, seed):
    rng = np.random.default_rng(seed)
    qs = rng.uniform(-LIMITS, LIMITS, (n, 7))
    qs[:, 3] = rng.uniform(-3.0, -0.1, n)  # joint 4 range is [-3.07, -0.07]
    qs[:, 5] = rng.uniform(0.0, 3.7, n)  # joint 6 range is [-0.02, 3.75]
    return [np.array(PANDA_READY_Q)] + list(qs)


def test_fk_matches_pybullet(bullet):
    rng = np.random.default_rng(0)
    for q in random_configs(8, seed=1):
        finger = rng.uniform(0.0, 0.04)
        ours = panda_fk(q, finger)
        theirs = bullet_frames(bullet, q, finger)
        for name, T in theirs.items():
            np.testing.assert_allclose(ours[name], T, atol=2e-6, err_msg=name)


def robot_surface_points(frames, rng, n_per_link=800):
    pts = []
    for name, mesh in MESHES.items():
        V, F = load_obj_mesh(MESH_DIR / mesh)
        p, _ = sample_surface(V, F, n_per_link, rng)
        T = frames[name] @ make_T(rot_z(np.pi)) if name == "rightfinger" else frames[name]
        pts.append(p @ T[:3, :3].T + T[:3, 3])
    return np.vstack(pts)


def test_removes_every_robot_surface_point(bullet):
    rng = np.random.default_rng(2)
    for q in random_configs(4, seed=3):
        for width_m in (0.0, 0.03, 0.08):
            pts = robot_surface_points(bullet_frames(bullet, q, 0.5 * width_m), rng)
            keep = self_filter_mask(pts, q, width_m, SelfFilterConfig())
            assert not keep.any(), f"q {q}, width {width_m}: {keep.sum()} robot points kept"
            tight = self_filter_mask(pts, q, width_m, SelfFilterConfig(pad_m=0.0))
            assert tight.mean() < 1e-3  # the boxes bound the meshes even without padding


def held_box_points(T_b_tcp, rng, extent=(0.05, 0.07, 0.11), below_tcp_m=0.04, n=6000):
    """Surface samples of a box held between the fingers (its x along the closing axis)."""
    h = 0.5 * np.asarray(extent)
    V = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h
    F = np.array(
        [[4, 6, 7], [4, 7, 5], [0, 1, 3], [0, 3, 2], [2, 3, 7], [2, 7, 6]]
        + [[0, 4, 5], [0, 5, 1], [1, 5, 7], [1, 7, 3], [0, 2, 6], [0, 6, 4]]
    )
    p, _ = sample_surface(V, F, n, rng)
    T_bo = T_b_tcp @ make_T(rot_z(np.pi / 2), (0.0, 0.0, below_tcp_m))
    return p @ T_bo[:3, :3].T + T_bo[:3, 3]


def test_keeps_a_box_between_the_fingers():
    rng = np.random.default_rng(4)
    q = np.array(PANDA_READY_Q)
    T_b_tcp = panda_fk(q, 0.0)["tcp"]
    cfg = SelfFilterConfig()
    # Slightly open around the 50 mm faces: nothing of the box is removed.
    box = held_box_points(T_b_tcp, rng)
    assert self_filter_mask(box, q, 0.056, cfg).all()
    # Closed on it: only the contact patches under the finger pads go.
    keep = self_filter_mask(box, q, 0.05, cfg)
    assert keep.mean() > 0.8  # the 50 mm contact faces are 46 % of the box's area
    local = (box - T_b_tcp[:3, 3]) @ T_b_tcp[:3, :3]
    near_pad_y = np.abs(local[:, 1]) > 0.025 - cfg.finger_inner_pad_m - 1e-9
    under_pads = near_pad_y & (np.abs(local[:, 0]) < 0.011 + cfg.pad_m)
    assert keep[~under_pads].all()


def test_gap_between_fingers_is_kept_only_when_the_width_is_known():
    q = np.array(PANDA_READY_Q)
    T_b_tcp = panda_fk(q, 0.0)["tcp"]
    rng = np.random.default_rng(5)
    # tcp frame; the palm is 39 mm above the tcp, its padded face 37 mm
    gap = rng.uniform([-0.02, -0.035, -0.036], [0.02, 0.035, 0.0], (500, 3))
    gap_b = gap @ T_b_tcp[:3, :3].T + T_b_tcp[:3, 3]
    assert self_filter_mask(gap_b, q, 0.08, SelfFilterConfig()).all()
    # Unknown width: the fingers' whole travel counts as robot (conservative).
    assert not self_filter_mask(gap_b, q, None, SelfFilterConfig()).any()
    # Just outside the fingers' outer faces is removed (padding).
    outer = np.array([[0.0, 0.04 + 0.0264 + 0.01, -0.02], [0.0, -(0.04 + 0.0264 + 0.01), -0.02]])
    outer_b = outer @ T_b_tcp[:3, :3].T + T_b_tcp[:3, 3]
    assert not self_filter_mask(outer_b, q, 0.08, SelfFilterConfig()).any()


def test_far_points_kept_disabled_filter_keeps_all_and_bad_inputs_raise():
    rng = np.random.default_rng(6)
    table = np.column_stack([rng.uniform(0.4, 0.9, (1000, 2)), np.zeros(1000)])
    q = np.array(PANDA_READY_Q)
    assert self_filter_mask(table, q, 0.04, SelfFilterConfig()).all()
    near = panda_fk(q)["link4"][:3, 3][None, :]
    assert not self_filter_mask(near, q, 0.04, SelfFilterConfig()).any()
    assert self_filter_mask(near, q, 0.04, SelfFilterConfig(enabled=False)).all()
    with pytest.raises(ValueError, match="7 finite joint angles"):
        self_filter_mask(table, q[:6], 0.04, SelfFilterConfig())
    with pytest.raises(ValueError, match="gripper_width_m"):
        robot_boxes(q, -0.01, SelfFilterConfig())


def test_base_pose_moves_the_boxes():
    q = np.array(PANDA_READY_Q)
    cfg = SelfFilterConfig(base_xyz_m=(1.0, 0.0, 0.0), base_yaw_rad=np.pi)
    hand = {b.name: b for b in robot_boxes(q, 0.04, cfg)}["hand"]
    at_origin = panda_fk(q)["hand"]
    expected = make_T(rot_z(np.pi), (1.0, 0.0, 0.0)) @ at_origin
    np.testing.assert_allclose(hand.T_b_box, expected, atol=1e-12)


@pytest.mark.parametrize("centre", [(0.5, 0.0, 0.05), (0.35, 0.0, 0.45), (0.1, 0.0, 0.3)])
def test_mask_equals_the_exact_box_test_on_every_point(centre):
    """The bounds pre-checks only skip work: the mask is the exact oriented-box test, for a
    window away from the robot (every box skipped), at the hand and around the shoulder."""
    rng = np.random.default_rng(11)
    cfg = SelfFilterConfig()
    pts = np.asarray(centre) + rng.uniform(-0.12, 0.12, (4000, 3))
    exact = np.ones(len(pts), dtype=bool)
    for box in robot_boxes(np.asarray(PANDA_READY_Q), 0.08, cfg):
        exact &= ~box.contains(pts)
    got = self_filter_mask(pts, np.asarray(PANDA_READY_Q), 0.08, cfg)
    np.testing.assert_array_equal(got, exact)
    assert centre[2] < 0.1 or not exact.all()  # the hand / shoulder windows do hit the robot
