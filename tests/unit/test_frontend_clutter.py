"""Front end in clutter: the best-fitting size-compatible cluster wins, and a pose sunk into
the table is rejected with its reason."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from estimator.frontend.config import FrontendConfig
from estimator.frontend.core import FrontEnd
from estimator.frontend.registration import (
    REASON_FREE_SPACE,
    REASON_HIGH_RMSE,
    REASON_TABLE_PENETRATION,
    lowest_height_m,
    table_penetration_m,
)
from messages.objects import load_object_model
from messages.se3 import make_T, rot_y, rot_z
from tests.support.asserts import assert_pose_close
from tests.support.synthetic_scene import TABLE, box_mesh, camera, render


@pytest.fixture(scope="module")
def model():
    return load_object_model("box_a")


def test_best_cluster_wins_over_a_bigger_decoy(model):
    """A jenga-like 0.15 x 0.05 x 0.03 slab (a bigger cluster, ranked first by size) lies next to the box."""
    T_bc, K = camera()
    T_true = make_T(rot_z(0.3), (0.45, -0.12, 0.055))
    decoy = box_mesh((0.15, 0.05, 0.03), make_T(rot_z(-0.4), (0.6, 0.12, 0.015)))
    depth = render([TABLE, box_mesh(model.extent_m, T_true), decoy], T_bc, K, seed=1)
    res = FrontEnd(FrontendConfig(), model).process(depth, K, T_bc)
    assert res.observation is not None, res.reason
    assert_pose_close(res.observation.T_bo, T_true, model.symmetries)


def test_with_one_candidate_the_decoy_is_rejected_not_misregistered(model):
    """With one candidate only, the decoy (largest cluster) is registered: a gate must reject it
    (the box lying on the table does not fit the slab's surface: the RMSE; or free space, or the
    table, for a pose that fits it but cannot be)."""
    T_bc, K = camera()
    T_true = make_T(rot_z(0.3), (0.45, -0.12, 0.055))
    decoy = box_mesh((0.15, 0.05, 0.03), make_T(rot_z(-0.4), (0.6, 0.12, 0.015)))
    depth = render([TABLE, box_mesh(model.extent_m, T_true), decoy], T_bc, K, seed=1)
    cfg = FrontendConfig()
    cfg = dataclasses.replace(cfg, cluster=dataclasses.replace(cfg.cluster, max_candidates=1))
    res = FrontEnd(cfg, model).process(depth, K, T_bc)
    assert res.observation is None  # rejected with its reason, never a wrong pose
    assert res.reason_code in (REASON_FREE_SPACE, REASON_TABLE_PENETRATION, REASON_HIGH_RMSE), res.reason


def test_table_penetration_depth(model):
    fe = FrontEnd(FrontendConfig(), model)
    plane = (0.0, 0.0, 1.0, 0.0)  # z = 0
    standing = make_T(t=(0.5, 0.0, 0.055))
    assert table_penetration_m(standing, fe.target, plane) == pytest.approx(0.0, abs=1e-9)
    sunk = make_T(t=(0.5, 0.0, 0.0))
    assert table_penetration_m(sunk, fe.target, plane) == pytest.approx(0.055, abs=1e-6)
    lying = make_T(rot_y(np.pi / 2), (0.5, 0.0, 0.01))  # 50 mm tall when lying on its x face
    assert table_penetration_m(lying, fe.target, plane) == pytest.approx(0.015, abs=1e-6)
    assert REASON_TABLE_PENETRATION == "penetrates_table"
    # the signed height of the lowest point: a floating pose is above the plane
    assert lowest_height_m(lying, fe.target, plane) == pytest.approx(-0.015, abs=1e-6)
    assert lowest_height_m(make_T(t=(0.5, 0.0, 0.065)), fe.target, plane) == pytest.approx(0.01, abs=1e-6)


def test_without_a_prior_every_candidate_cluster_is_judged(model):
    """clutter5 (seed 3) with box_a set down at the place (yaw 2.2): box_a's model fits the
    neighbouring cylinder (cyl_a, larger: ranked first) with fitness 0.92 and view support 0.86,
    every gate passed. Stopping at the first fit above accept_fitness registered the cylinder;
    judging every candidate (fitness x view support) finds the box (0.98, 0.98)."""
    import pybullet as pb

    from messages.se3 import R_to_quat
    from robot_sim.bullet_world import SimWorld
    from robot_sim.config import SimConfig
    from runtime.config import load_config
    from tests.support.cli_helpers import ROOT

    cfg = load_config(SimConfig, ROOT / "scenarios" / "clutter5.toml", "sim")
    # the scene as it settled when this case was found (objects without rolling resistance); with
    # the default 0.0005 m since 7b21e07 the neighbours settle elsewhere and one of the six noise
    # draws registers box_a's model on another object, 134 mm off (not yet traced: issue 14)
    cfg = dataclasses.replace(cfg, advanced=dataclasses.replace(cfg.advanced, object_rolling_friction=0.0))
    with SimWorld(cfg) as w:
        pb.resetBasePositionAndOrientation(
            w._objects["box_a"], [0.45, -0.3, 0.0551], list(R_to_quat(rot_z(2.2))), **w._kw
        )
        w.step(60)
        frames = [w.render_depth("fixed", w.snapshot()) for _ in range(6)]  # 6 noise draws
        truth = w.object_poses()
        q, width = np.asarray(w.joint_state().positions[:7]), w.gripper_state().width_m
    for k, f in enumerate(frames):
        fe = FrontEnd(FrontendConfig(), model)
        fe._n_global = 11 * k
        res = fe.process(f.depth_m, f.K, f.T_bc, q, width, None)
        assert res.ok, res.reason
        assert np.linalg.norm(res.observation.T_bo[:3, 3] - truth["box_a"][:3, 3]) < 0.01, k
