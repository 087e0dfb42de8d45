"""Camera calibration as one offset per camera ("common" calibration model of the back end).

A fixed camera's calibration error is drawn once and is the same in every frame. Fusing its
frames averages the registration noise away but not that offset: the estimate's covariance must
keep the calibration term (NEES over Monte-Carlo runs, each with its own offset), the gate must
not count the shared offset twice, and two cameras with different offsets must fuse without
either being rejected.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.stats import chi2

from estimator.backend.config import BackendConfig
from estimator.backend.core import FusionCore, ObservationInput
from messages import codec
from messages.codec import MessageError
from messages.se3 import adjoint, exp_se3, inv, log_se3, look_at, make_T, rot_z
from messages.types import ObjectEstimate

OBJ = "box_a"
COV_CO = np.diag(np.array([0.004, 0.004, 0.004, 0.0005, 0.0005, 0.0005]) ** 2)
COV_BC = np.diag([0.002**2] * 3 + [0.002**2] * 3)  # rad^2, m^2: the sim's published extrinsic sigma
T_BO = make_T(rot_z(0.3), (0.5, 0.0, 0.055))
CAMS = {
    "fixed": look_at((1.05, 0.0, 0.55), (0.5, 0.0, 0.05)),
    "side": look_at((0.5, -0.7, 0.6), (0.5, 0.0, 0.05)),
}


def observation(cam: str, delta: np.ndarray, rng, k: int, named: bool = True) -> ObservationInput:
    """A frame of camera ``cam`` whose true pose is the published one times Exp(delta)."""
    T_bc = CAMS[cam]
    xi = np.linalg.cholesky(COV_CO) @ rng.standard_normal(6)
    T_co = inv(T_bc @ exp_se3(delta)) @ T_BO @ exp_se3(xi)
    return ObservationInput(
        object_id=OBJ,
        stamp_s=0.1 * k,
        T_bc=T_bc,
        cov_bc=COV_BC,
        T_co=T_co,
        cov_co=COV_CO,
        camera_id=cam if named else "",
    )


def nees(core: FusionCore) -> float:
    e = core.estimate(OBJ)
    err = log_se3(inv(e.T_bo) @ T_BO)
    return float(err @ np.linalg.solve(e.cov_bo, err))


def run(cfg: BackendConfig, cams: tuple[str, ...], n: int, seed: int, named: bool = True) -> FusionCore:
    rng = np.random.default_rng(seed)
    deltas = {c: np.linalg.cholesky(COV_BC) @ rng.standard_normal(6) for c in cams}
    core = FusionCore(cfg)
    for k in range(n):
        c = cams[k % len(cams)]
        core.add_observation(observation(c, deltas[c], rng, k, named))
    return core


@pytest.mark.parametrize("cams", [("fixed",), ("fixed", "side")])
def test_common_calibration_keeps_the_estimate_consistent(cams):
    """ANEES/6 over 60 runs (each with its own offsets) inside the 99% band; folding the
    calibration in as independent per frame is overconfident by far at 40 frames."""
    runs, n = 60, 40
    common = [nees(run(BackendConfig(), cams, n, s)) for s in range(runs)]
    lo, hi = chi2.ppf([0.005, 0.995], 6 * runs) / runs
    assert lo < np.mean(common) < hi, (np.mean(common), lo, hi)
    indep = [nees(run(BackendConfig(calibration_model="independent"), cams, n, s)) for s in range(runs)]
    assert np.mean(indep) > 3 * hi, np.mean(indep)


def test_calibration_term_does_not_shrink_with_more_frames():
    """One camera: the calibration part tends to J Sigma_bc J^T, the rest falls as 1/N."""
    e10 = run(BackendConfig(), ("fixed",), 10, 3).estimate(OBJ)
    e80 = run(BackendConfig(), ("fixed",), 80, 3).estimate(OBJ)
    T_co = inv(CAMS["fixed"]) @ T_BO
    J = adjoint(inv(T_co))
    expected = J @ COV_BC @ J.T
    for e in (e10, e80):
        assert np.linalg.norm(e.cov_calib - expected) < 0.02 * np.linalg.norm(expected)
        assert np.linalg.eigvalsh(e.cov_bo - e.cov_calib)[0] > 0  # the noise part is PD
    noise10 = np.trace(e10.cov_bo - e10.cov_calib)
    noise80 = np.trace(e80.cov_bo - e80.cov_calib)
    assert 5.0 < noise10 / noise80 < 11.0  # ~8 = 80 / 10


def test_fixed_lag_condensation_keeps_the_calibration_sensitivity():
    full = run(BackendConfig(window_factors=0), ("fixed", "side"), 30, 5).estimate(OBJ)
    lag = run(BackendConfig(window_factors=4, condense_batch=4), ("fixed", "side"), 30, 5).estimate(OBJ)
    assert np.linalg.norm(lag.cov_calib - full.cov_calib) < 0.02 * np.linalg.norm(full.cov_calib)
    assert np.linalg.norm(lag.cov_bo - full.cov_bo) < 0.02 * np.linalg.norm(full.cov_bo)


def test_two_offset_cameras_fuse_without_rejections():
    """3-sigma offsets in opposite directions: the noise-only gate would reject one camera."""
    rng = np.random.default_rng(7)
    sig = np.sqrt(np.diag(COV_BC))
    deltas = {"fixed": 2.5 * sig * np.array([1, -1, 1, 1, -1, 1]), "side": -2.5 * sig}
    core = FusionCore(BackendConfig())
    results = [
        core.add_observation(observation(c, deltas[c], rng, k)) for k, c in enumerate(["fixed", "side"] * 15)
    ]
    assert all(r.accepted for r in results), [r.reason for r in results if not r.accepted]
    assert core.estimate(OBJ).rejected == 0


def test_new_epoch_carries_the_calibration_of_the_prior():
    core = run(BackendConfig(), ("fixed",), 20, 9)
    before = core.estimate(OBJ).cov_calib
    core.start_new_epoch(OBJ)
    rng = np.random.default_rng(10)
    core.add_observation(observation("fixed", np.zeros(6), rng, 100))
    e = core.estimate(OBJ)
    assert e.epoch == 1
    # one new frame: its own calibration term (the walk swamps the prior)
    assert np.linalg.norm(e.cov_calib - before) < 0.02 * np.linalg.norm(before)


# ---------------------------------------------------------------- wire form
def _estimate(**kw) -> ObjectEstimate:
    e = run(BackendConfig(), ("fixed",), 10, 1).estimate(OBJ)
    base = dict(stamp_s=1.0, object_id=OBJ, T_bo=e.T_bo, cov_bo=e.cov_bo, cov_calib=e.cov_calib)
    return ObjectEstimate(**{**base, **kw})


def test_calibration_covariance_round_trips():
    m = _estimate()
    back = codec.decode(ObjectEstimate, codec.encode(m))
    assert np.allclose(back.cov_calib, m.cov_calib, rtol=1e-9, atol=1e-18)
    none = codec.decode(ObjectEstimate, codec.encode(dataclasses.replace(m, cov_calib=None)))
    assert none.cov_calib is None


@pytest.mark.parametrize(
    "bad, why",
    [
        (lambda C, P: 2.0 * P, "within pose.covariance"),
        (
            lambda C, P: C - 2.0 * np.diag(np.diag(C)),
            "calibration_covariance: covariance is not positive semi-definite",
        ),
    ],
)
def test_bad_calibration_covariance_is_rejected(bad, why):
    m = _estimate()
    wire = codec.encode(dataclasses.replace(m, cov_calib=bad(m.cov_calib, m.cov_bo)))
    with pytest.raises(MessageError, match=why):
        codec.decode(ObjectEstimate, wire)
