"""The front end's covariance against the spread of repeated noise draws (Monte Carlo)."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.frontend.config import CovarianceConfig, FrontendConfig
from estimator.frontend.core import FrontEnd
from messages.objects import load_object_model
from messages.se3 import inv, log_se3, make_T, rot_z
from tests.support.synthetic_scene import TABLE, box_mesh, camera, render


@pytest.fixture(scope="module")
def model():
    return load_object_model("box_a")


def box_pose(yaw_deg: float, x: float = 0.5, y: float = 0.0, z: float = 0.055) -> np.ndarray:
    return make_T(rot_z(np.deg2rad(yaw_deg)), (x, y, z))


def frame(model, T_bo, seed=0):
    T_bc, K = camera()
    return render([TABLE, box_mesh(model.extent_m, T_bo)], T_bc, K, seed=seed), K, T_bc


def test_covariance_matches_empirical_spread(model):
    """Censi covariance (no floor) vs the spread of 30 noise draws at generic views."""
    ratios = []
    for yaw_deg in (30.0, -50.0):
        cfg = FrontendConfig(covariance=CovarianceConfig(floor_sigma_rot_rad=0, floor_sigma_t_m=0))
        fe = FrontEnd(cfg, model)
        T_bo = box_pose(yaw_deg, 0.5, 0.05)
        T_bc, _ = camera()
        T_co_true = inv(T_bc) @ T_bo
        xi, covs = [], []
        for seed in range(30):
            depth, K, T_bc = frame(model, T_bo, seed=100 + seed)
            res = fe.process(depth, K, T_bc, T_bo_ref=T_bo)
            assert res.ok, res.reason
            xi.append(log_se3(inv(T_co_true) @ res.observation.T_co))
            covs.append(res.observation.cov_co / cfg.covariance.inflation)
        raw = np.sqrt(np.diag(np.mean(covs, axis=0))) / np.std(xi, axis=0, ddof=1)
        ratios.append(raw)
        # predicted sigma / empirical sigma per axis [rx ry rz tx ty tz] (independent 1 mm noise)
        assert np.all((raw > 0.6) & (raw < 1.6)), f"yaw {yaw_deg}: {np.round(raw, 2)}"
