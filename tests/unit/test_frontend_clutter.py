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
