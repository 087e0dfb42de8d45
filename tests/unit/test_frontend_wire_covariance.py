"""Every observation the front end makes is one the message contract carries: a continuous
symmetry's spin prior beside a well-measured translation must not exceed the contract's
condition number (cyl_a's observations were all rejected by the back end's decoder)."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.frontend.config import CovarianceConfig, FrontendConfig
from estimator.frontend.core import FrontEnd
from estimator.frontend.registration import _bounded_condition
from messages.codec import decode, encode
from messages.objects import load_object_model
from messages.types import PoseObservation
from tests.support.sim_frames import render_object


def test_cyl_a_observation_survives_the_wire() -> None:
    model = load_object_model("cyl_a")
    f = render_object("cyl_a")
    res = FrontEnd(FrontendConfig(), model).process(f.noisy(np.random.default_rng(0)), f.K, f.T_bc)
    assert res.ok, res.reason
    w = np.linalg.eigvalsh(res.observation.cov_co)
    assert w[-1] / w[0] <= CovarianceConfig().max_condition * (1 + 1e-6)
    o = res.observation
    msg = PoseObservation(
        stamp_s=1.0, object_id="cyl_a", camera_id="fixed", T_co=o.T_co, cov_co=o.cov_co, T_bc=f.T_bc,
        cov_bc=np.diag([1e-6] * 3 + [4e-6] * 3) + o.cov_systematic_c, fitness=o.fitness,
        inlier_rmse_m=o.inlier_rmse_m, correspondences=o.correspondences, points_used=o.points_used,
    )  # fmt: skip
    back = decode(PoseObservation, encode(msg))
    np.testing.assert_allclose(back.cov_co, o.cov_co, rtol=1e-5, atol=1e-12)


def test_bounded_condition_raises_only_the_smallest() -> None:
    cfg = CovarianceConfig(max_condition=1e4)
    C = np.diag([2.0, 1e-3, 1e-6, 1e-9, 1e-9, 1e-9])
    out = _bounded_condition(C, cfg)
    np.testing.assert_allclose(np.diag(out), [2.0, 1e-3, 2e-4, 2e-4, 2e-4, 2e-4])
    fine = np.diag([1e-6] * 3 + [1e-8] * 3)
    assert _bounded_condition(fine, cfg) is fine
    with pytest.raises(ValueError, match="max_condition"):
        CovarianceConfig(max_condition=1.0)
