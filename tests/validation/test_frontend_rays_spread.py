"""The ray-refined pose's covariance against the spread of repeated noise draws (Monte Carlo)."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.frontend.config import CovarianceConfig, IcpConfig
from estimator.frontend.registration import censi_covariance, prepare_model_target, refine_icp
from messages.objects import load_object_model
from messages.se3 import inv, log_se3
from tests.support.box_rays import T_CO_TRUE, render_box_rays


@pytest.fixture(scope="module")
def target():
    return prepare_model_target(load_object_model("box_a"), IcpConfig())


def test_ray_covariance_agrees_with_the_spread_of_repeated_draws(target):
    """The covariance of the ray-refined pose (its information) matches 60 noise draws within 1.3x."""
    errs, sig = [], []
    for k in range(60):
        pts = render_box_rays(target, T_CO_TRUE, seed=100 + k)
        reg = refine_icp(pts, target, T_CO_TRUE, IcpConfig())
        fit = censi_covariance(reg, target, CovarianceConfig())
        errs.append(log_se3(inv(T_CO_TRUE) @ reg.T_co))
        sig.append(np.sqrt(np.diag(fit.cov)))
    ratio = np.sqrt((np.array(errs) ** 2).mean(axis=0)) / np.sqrt((np.array(sig) ** 2).mean(axis=0))
    assert np.all(ratio < 1.3) and np.all(ratio > 1 / 1.3), ratio
