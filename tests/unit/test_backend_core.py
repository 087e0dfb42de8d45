"""FusionCore (GTSAM iSAM2) on synthetic observation streams with known truth.

Scene: the box at (0.5, 0, 0.055) m in the base frame with yaw 0.3 rad, one camera at eye
(1.05, 0, 0.55) looking at (0.5, 0, 0.05) (optical frame: x right, y down, z forward).
Observations are generated as the back end's model says they are made:

    T_co = inv(T_bc @ Exp(eta)) @ T_bo @ Exp(xi),  eta ~ N(0, cov_bc),  xi ~ N(0, cov_co)

with covariances in GTSAM's convention ([rotation rad, translation m], right perturbation).
All randomness comes from seeded numpy Generators; GTSAM is real.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.stats import chi2

from estimator.backend.config import BackendConfig
from estimator.backend.core import AddResult, FusionCore, ObservationInput
from messages.objects import load_object_model
from messages.se3 import (
    adjoint,
    exp_se3,
    inv,
    log_se3,
    look_at,
    make_T,
    pose_error,
    rot_x,
    rot_z,
    rotation_angle_rad,
)
from messages.types import Symmetry

OBJ = "box_a"
SIGMA_CO = np.array([0.01, 0.01, 0.01, 0.002, 0.002, 0.002])  # rad, rad, rad, m, m, m
COV_CO = np.diag(SIGMA_CO**2)
COV_BC_SMALL = np.diag(np.full(6, 1e-4**2))  # a well-calibrated camera
T_BO_A = make_T(rot_z(0.3), (0.5, 0.0, 0.055))
# The box moved 8 cm and turned 0.6 rad on the table.
T_BO_B = make_T(rot_z(0.9), (0.56, 0.05, 0.055))
BOX_SYMMETRIES = load_object_model(OBJ).symmetries
GATE_D2 = float(chi2.ppf(BackendConfig().gate_probability, 6))


T_BC = look_at((1.05, 0.0, 0.55), (0.5, 0.0, 0.05))


def noisy_T_co(
    rng: np.random.Generator,
    T_bo: np.ndarray,
    cov_co=COV_CO,
    cov_bc=COV_BC_SMALL,
    T_bc: np.ndarray = T_BC,
) -> np.ndarray:
    eta = np.linalg.cholesky(cov_bc) @ rng.standard_normal(6)
    xi = np.linalg.cholesky(cov_co) @ rng.standard_normal(6)
    return inv(T_bc @ exp_se3(eta)) @ T_bo @ exp_se3(xi)


def obs(
    T_co: np.ndarray,
    k: int,
    cov_co=COV_CO,
    cov_bc=COV_BC_SMALL,
    object_id: str = OBJ,
    T_bc: np.ndarray = T_BC,
) -> ObservationInput:
    return ObservationInput(
        object_id=object_id, stamp_s=0.1 * k, T_bc=T_bc, cov_bc=cov_bc, T_co=T_co, cov_co=cov_co
    )


def body_error(T_hat: np.ndarray, T_true: np.ndarray) -> np.ndarray:
    """xi with T_true = T_hat @ Exp(xi) ([rotation, translation])."""
    return log_se3(inv(T_hat) @ T_true)


def nees(T_hat: np.ndarray, P: np.ndarray, T_true: np.ndarray) -> float:
    e = body_error(T_hat, T_true)
    return float(e @ np.linalg.solve(P, e))


def fuse(
    core: FusionCore, rng: np.random.Generator, T_bo: np.ndarray, n: int, k0: int = 0
) -> list[AddResult]:
    return [core.add_observation(obs(noisy_T_co(rng, T_bo), k0 + k)) for k in range(n)]


# ---------------------------------------------------------------- convergence
def test_outlier_free_stream_converges_like_one_over_sqrt_n():
    checkpoints = (4, 16, 64)
    err_t = {n: [] for n in checkpoints}
    err_r = {n: [] for n in checkpoints}
    tr_t = {n: [] for n in checkpoints}
    for seed in range(12):
        rng = np.random.default_rng(seed)
        core = FusionCore(BackendConfig())
        for k in range(max(checkpoints)):
            r = core.add_observation(obs(noisy_T_co(rng, T_BO_A), k))
            assert r.estimate.epoch == 0
            if k + 1 in checkpoints:
                e = r.estimate
                assert e.fused + e.rejected == k + 1
                assert e.cov_bo is not None and e.reason == ""
                xi = body_error(e.T_bo, T_BO_A)
                err_r[k + 1].append(np.linalg.norm(xi[:3]))
                err_t[k + 1].append(np.linalg.norm(xi[3:]))
                tr_t[k + 1].append(np.trace(e.cov_bo[3:, 3:]))
        # Every run: covariance shrinks at each checkpoint; the final estimate is close.
        assert tr_t[4][-1] > tr_t[16][-1] > tr_t[64][-1]
        assert err_t[64][-1] < 1.5e-3 and err_r[64][-1] < 8e-3
    rms = {
        n: (np.sqrt(np.mean(np.square(err_t[n]))), np.sqrt(np.mean(np.square(err_r[n])))) for n in checkpoints
    }
    # 16x the data: RMS error / 4, covariance / 16 (broad bands: 12 runs, robust reweighting).
    for i in (0, 1):
        assert 2.5 < rms[4][i] / rms[64][i] < 6.5, rms
    assert 8.0 < np.mean(tr_t[4]) / np.mean(tr_t[64]) < 32.0
    # The reported covariance is not wildly off the Gaussian CRB trace(cov_t)/N.
    crb_64 = np.trace(COV_CO[3:, 3:]) / 64
    assert 0.8 * crb_64 < np.mean(tr_t[64]) < 2.5 * crb_64


@pytest.mark.parametrize(
    ("kernel", "band"), [("cauchy", (3.0, 9.0)), ("none", (4.5, 7.5)), ("tls", (4.5, 7.5))]
)
def test_nees_over_seeded_runs(kernel, band):
    """Mean NEES of the final estimate over 40 runs of 20 observations is near 6 (6 dof).

    A Cauchy kernel reweights inliers too, so its marginals are conservative (mean ~4 here);
    the Gaussian model ("none") and TLS (inliers at full weight) must be consistent within
    sampling error (std of the mean of 40 chi2_6 draws is 0.55).
    """
    cfg = BackendConfig(robust_kernel=kernel)
    values = []
    for seed in range(40):
        rng = np.random.default_rng(1000 + seed)
        core = FusionCore(cfg)
        e = fuse(core, rng, T_BO_A, 20)[-1].estimate
        values.append(nees(e.T_bo, e.cov_bo, T_BO_A))
    values = np.array(values)
    assert band[0] < values.mean() < band[1], values.mean()
    # Coverage of the 95% ellipsoid is not collapsed (the DESIGN's Gaussian-with-outliers
    # failure mode is ~0%).
    assert np.mean(values < chi2.ppf(0.95, 6)) > 0.8


# ---------------------------------------------------------------- outliers
def gross_outlier(rng: np.random.Generator, T_co: np.ndarray) -> np.ndarray:
    """T_co moved 3-8 cm in a random direction and turned 10-30 deg about a random axis."""
    d = rng.standard_normal(3)
    w = rng.standard_normal(3)
    xi = np.concatenate(
        [
            w / np.linalg.norm(w) * rng.uniform(np.radians(10), np.radians(30)),
            d / np.linalg.norm(d) * rng.uniform(0.03, 0.08),
        ]
    )
    return T_co @ exp_se3(xi)


def test_gross_outliers_are_gated_counted_and_do_not_enter_the_graph():
    rng = np.random.default_rng(7)
    outlier_at = {5, 12, 20, 27, 33, 41, 50, 57}  # never two in a row, all after the gate opens
    stream = []
    for k in range(60):
        T_co = noisy_T_co(rng, T_BO_A)
        stream.append((gross_outlier(rng, T_co) if k in outlier_at else T_co, k in outlier_at))
    core = FusionCore(BackendConfig())
    clean = FusionCore(BackendConfig())  # the same stream without the outliers
    results = []
    for k, (T_co, is_outlier) in enumerate(stream):
        r = core.add_observation(obs(T_co, k))
        results.append(r)
        if is_outlier:
            assert not r.accepted, k
            assert "gate" in r.reason and r.mahalanobis2 > GATE_D2
            assert not r.new_epoch
        else:
            clean.add_observation(obs(T_co, k))
    rejected = [k for k, r in enumerate(results) if not r.accepted]
    assert set(rejected) >= outlier_at and len(rejected) <= len(outlier_at) + 2
    for k, r in enumerate(results):
        assert r.accepted == (r.reason == ""), k
    e = results[-1].estimate
    assert e.rejected == len(rejected) and e.fused == 60 - len(rejected) and e.epoch == 0
    e_t, e_r = pose_error(e.T_bo, T_BO_A)
    assert e_t < 1.5e-3 and e_r < 8e-3
    assert nees(e.T_bo, e.cov_bo, T_BO_A) < chi2.ppf(0.999, 6)
    if len(rejected) == len(outlier_at):  # no inlier was gated: the graphs are identical
        ref = clean.estimate(OBJ)
        np.testing.assert_allclose(e.T_bo, ref.T_bo, atol=1e-9)
        np.testing.assert_allclose(e.cov_bo, ref.cov_bo, rtol=1e-6, atol=1e-14)


def _early_outlier_runs(cfg: BackendConfig):
    """(with the outlier as 2nd observation, without it) for 4 seeded 12-observation streams."""
    for seed in range(4):
        T_cos = [noisy_T_co(np.random.default_rng([seed, k]), T_BO_A) for k in range(12)]
        bad = inv(T_BC) @ T_BO_A @ exp_se3(np.array([0.3, 0.0, 0.0, 0.05, 0.03, 0.0]))
        with_outlier, without = FusionCore(cfg), FusionCore(cfg)
        first = None
        for k, T_co in enumerate(T_cos):
            with_outlier.add_observation(obs(T_co, k))
            without.add_observation(obs(T_co, k))
            if k == 0:
                first = with_outlier.add_observation(obs(bad, k))
        yield first, with_outlier.estimate(OBJ), without.estimate(OBJ)


def test_outlier_before_the_gate_opens_is_removed_by_the_gnc_bootstrap():
    """An outlier as the 2nd observation (no consensus yet, gate closed) enters the graph; when 3
    observations agree GNC calls it an outlier: it is removed and counted as rejected."""
    for first, a, b in _early_outlier_runs(BackendConfig()):
        assert first.accepted
        assert a.fused == 12 and a.rejected == 1 and b.fused == 12 and b.rejected == 0
        e_t, e_r = pose_error(a.T_bo, b.T_bo)
        assert e_t < 1e-6 and e_r < 1e-5, (e_t, e_r)


def test_first_observation_an_outlier_is_recovered_by_the_bootstrap():
    """Outlier first: two agreeing observations re-seed the estimate at them (GNC), a third makes
    the consensus, the outlier is removed and counted, and the gate opens."""
    rng = np.random.default_rng(81)
    core = FusionCore(BackendConfig())
    r = core.add_observation(obs(gross_outlier(rng, noisy_T_co(rng, T_BO_A)), 0))
    assert r.accepted and pose_error(r.estimate.T_bo, T_BO_A)[0] > 0.02
    core.add_observation(obs(noisy_T_co(rng, T_BO_A), 1))
    e = core.add_observation(obs(noisy_T_co(rng, T_BO_A), 2)).estimate
    assert e.fused == 3 and e.rejected == 0 and pose_error(e.T_bo, T_BO_A)[0] < 5e-3
    e = core.add_observation(obs(noisy_T_co(rng, T_BO_A), 3)).estimate
    assert e.fused == 3 and e.rejected == 1 and e.epoch == 0 and pose_error(e.T_bo, T_BO_A)[0] < 5e-3
    later = fuse(core, rng, T_BO_A, 10, k0=4)
    assert all(r.accepted for r in later) and later[-1].estimate.fused == 13


def test_outlier_before_the_gate_opens_is_downweighted_by_the_robust_kernel():
    """Without the GNC bootstrap the outlier stays in the graph; with Cauchy and forced
    relinearization it barely moves the estimate after 10 observations."""
    cfg = BackendConfig(robust_kernel="cauchy", bootstrap_gnc=False)
    for first, a, b in _early_outlier_runs(cfg):
        assert first.accepted and a.fused == 13 and b.fused == 12
        e_t, e_r = pose_error(a.T_bo, b.T_bo)
        assert e_t < 2e-4 and e_r < 2e-3, (e_t, e_r)


@pytest.mark.parametrize("kernel", ["cauchy", "huber", "tls"])
def test_robust_kernels_beat_the_gaussian_one_without_gate(kernel):
    """Gate and GNC off, 20% gross outliers after the first observation: every robust kernel
    ends far closer to the truth than the Gaussian model on the same seeded streams."""
    errs = {}
    for name in ("none", kernel):
        cfg = BackendConfig(robust_kernel=name, gate_enabled=False, bootstrap_gnc=False)
        e = []
        for seed in range(6):
            rng = np.random.default_rng([seed, 61])
            core = FusionCore(cfg)
            for k in range(40):
                T_co = noisy_T_co(rng, T_BO_A)
                if k > 0 and rng.random() < 0.2:
                    T_co = gross_outlier(rng, T_co)
                r = core.add_observation(obs(T_co, k))
                assert r.accepted  # no gate: everything is fused
            e.append(pose_error(core.estimate(OBJ).T_bo, T_BO_A)[0])
        errs[name] = np.sqrt(np.mean(np.square(e)))
    assert errs[kernel] < 1.5e-3 and errs[kernel] < errs["none"] / 4, errs


# ---------------------------------------------------------------- epochs
def test_moved_object_opens_a_new_epoch_after_consistent_rejections():
    cfg = BackendConfig()
    rng = np.random.default_rng(11)
    core = FusionCore(cfg)
    before = fuse(core, rng, T_BO_A, 15)
    rejected_before = before[-1].estimate.rejected
    after = fuse(core, rng, T_BO_B, 12, k0=15)
    n_run = cfg.epoch_after_consistent_rejects
    for r in after[: n_run - 1]:
        assert not r.accepted and "gate" in r.reason and r.estimate.epoch == 0
        assert not r.new_epoch
    opened = after[n_run - 1]
    assert opened.accepted and opened.new_epoch
    assert opened.estimate.epoch == 1 and opened.estimate.fused == n_run
    # The run of rejected measurements became the new epoch's data: not counted as rejected.
    assert opened.estimate.rejected == rejected_before
    for r in after[n_run:]:
        assert r.estimate.epoch == 1 and not r.new_epoch
    e = after[-1].estimate
    assert e.fused + (e.rejected - rejected_before) == 12
    e_t, e_r = pose_error(e.T_bo, T_BO_B)
    assert e_t < 2e-3 and e_r < 1e-2
    assert nees(e.T_bo, e.cov_bo, T_BO_B) < chi2.ppf(0.999, 6)
    assert core.objects() == [OBJ]


def test_start_new_epoch_opens_an_epoch_on_the_next_observation():
    rng = np.random.default_rng(12)
    core = FusionCore(BackendConfig())
    fuse(core, rng, T_BO_A, 10)
    core.start_new_epoch(OBJ)
    still = core.estimate(OBJ)  # nothing changes until the next observation
    assert still.epoch == 0 and still.fused == 10
    T_co = noisy_T_co(rng, T_BO_B)
    r = core.add_observation(obs(T_co, 10))
    assert r.accepted and r.new_epoch and r.estimate.epoch == 1 and r.estimate.fused == 1
    assert np.isnan(r.mahalanobis2)  # first of its epoch: no innovation test
    # One observation plus a loose random walk: the estimate is that measurement.
    e_t, e_r = pose_error(r.estimate.T_bo, T_BC @ T_co)
    assert e_t < 1e-5 and e_r < 1e-4
    later = fuse(core, rng, T_BO_B, 15, k0=11)
    assert all(not r.new_epoch for r in later)
    e = later[-1].estimate
    assert e.epoch == 1
    e_t, e_r = pose_error(e.T_bo, T_BO_B)
    assert e_t < 2e-3 and e_r < 1e-2
    # An unknown object: nothing to restart, no error, still no estimate.
    core.start_new_epoch("box_b")
    with pytest.raises(KeyError):
        core.estimate("box_b")


def test_start_new_epoch_twice_before_an_observation_opens_one_epoch():
    rng = np.random.default_rng(13)
    core = FusionCore(BackendConfig())
    fuse(core, rng, T_BO_A, 5)
    core.start_new_epoch(OBJ)
    core.start_new_epoch(OBJ)
    r = fuse(core, rng, T_BO_A, 1, k0=5)[0]
    assert r.new_epoch and r.estimate.epoch == 1


# ---------------------------------------------------------------- camera covariance
def test_camera_covariance_is_folded_into_the_measurement():
    """One observation: the marginal equals cov_co + the spread that camera noise causes at the
    object, estimated here by Monte Carlo (not by the adjoint formula the core uses)."""
    rng = np.random.default_rng(21)
    cov_bc = np.diag([0.02**2] * 3 + [0.005**2] * 3)  # 20 mrad, 5 mm: a poor calibration
    T_co = inv(T_BC) @ T_BO_A
    core = FusionCore(BackendConfig())
    e = core.add_observation(obs(T_co, 0, cov_bc=cov_bc)).estimate
    etas = rng.multivariate_normal(np.zeros(6), cov_bc, size=5000)
    xis = np.array([body_error(T_BC @ T_co, T_BC @ exp_se3(eta) @ T_co) for eta in etas])
    expected = COV_CO + np.cov(xis.T)
    rel = np.linalg.norm(e.cov_bo - expected) / np.linalg.norm(expected)
    assert rel < 0.08, rel
    # The lever arm: 20 mrad at ~0.74 m range adds ~15 mm of position sigma (two axes).
    range_m = np.linalg.norm(T_co[:3, 3])
    assert np.trace(e.cov_bo[3:, 3:]) > np.trace(COV_CO[3:, 3:]) + 2 * (0.8 * 0.02 * range_m) ** 2
    precise = FusionCore(BackendConfig()).add_observation(obs(T_co, 0)).estimate
    assert np.linalg.eigvalsh(e.cov_bo - precise.cov_bo)[0] > 0


def test_uncertain_camera_widens_the_gate():
    """A 2 cm offset is an outlier from a calibrated camera but not from a poorly calibrated one."""
    rng = np.random.default_rng(22)
    cov_bc_poor = np.diag([0.03**2] * 3 + [0.01**2] * 3)
    history = [noisy_T_co(rng, T_BO_A) for _ in range(10)]
    off = inv(T_BC) @ make_T(T_BO_A[:3, :3], T_BO_A[:3, 3] + [0.0, 0.02, 0.0])
    verdicts = {}
    for name, cov_bc in (("precise", COV_BC_SMALL), ("poor", cov_bc_poor)):
        core = FusionCore(BackendConfig())
        for k, T_co in enumerate(history):
            core.add_observation(obs(T_co, k))
        verdicts[name] = core.add_observation(obs(off, 10, cov_bc=cov_bc))
    assert not verdicts["precise"].accepted and verdicts["precise"].mahalanobis2 > GATE_D2
    assert verdicts["poor"].accepted and verdicts["poor"].mahalanobis2 < GATE_D2


# ---------------------------------------------------------------- symmetry
def test_symmetric_observations_fuse_modulo_symmetry_without_flipping():
    """box_a's 180 deg symmetries applied at random to T_co: the estimate stays on the first
    observation's representative and equals (up to that symmetry) the fusion of the same
    noise without symmetry flips."""
    cov_co = np.diag(np.array([0.01, 0.02, 0.005, 0.001, 0.002, 0.004]) ** 2)  # anisotropic
    rng = np.random.default_rng(31)
    choices = (np.eye(4), *BOX_SYMMETRIES)
    sym_core = FusionCore(BackendConfig(), {OBJ: BOX_SYMMETRIES})
    plain_core = FusionCore(BackendConfig())
    no_table = FusionCore(BackendConfig())  # negative control: symmetries unknown
    S0 = None
    for k in range(30):
        T_co = noisy_T_co(rng, T_BO_A, cov_co=cov_co)
        S = choices[rng.integers(len(choices))]
        S0 = S if S0 is None else S0
        A = adjoint(inv(S))
        cov_rep = A @ cov_co @ A.T  # the reported pose is T_co @ S: its body frame turned
        r = sym_core.add_observation(obs(T_co @ S, k, cov_co=cov_rep))
        plain_core.add_observation(obs(T_co, k, cov_co=cov_co))
        no_table.add_observation(obs(T_co @ S, k, cov_co=cov_rep))
        assert r.accepted and r.estimate.epoch == 0, k
        # No flip: always within a few sigma of the first observation's representative.
        assert rotation_angle_rad((T_BO_A @ S0)[:3, :3].T @ r.estimate.T_bo[:3, :3]) < 0.08, k
    e, p = sym_core.estimate(OBJ), plain_core.estimate(OBJ)
    assert e.fused == 30 and e.rejected == 0 and p.fused == 30
    assert e.symmetry.kind == "discrete" and len(e.symmetry.transforms) == 3
    assert p.symmetry.kind == "none"
    np.testing.assert_allclose(e.T_bo, p.T_bo @ S0, atol=1e-8)
    A0 = adjoint(inv(S0))
    np.testing.assert_allclose(e.cov_bo, A0 @ p.cov_bo @ A0.T, rtol=1e-6, atol=1e-12)
    e_t, e_r = pose_error(e.T_bo, T_BO_A, list(BOX_SYMMETRIES))
    assert e_t < 1.5e-3 and e_r < 1e-2
    assert no_table.estimate(OBJ).rejected >= 5  # without the table the flips are "outliers"


CYL = load_object_model("cyl_a")  # continuous about z, plus the end-over-end flip about x


@pytest.mark.parametrize(
    "T_bo", [make_T(rot_z(0.7), (0.5, 0.05, 0.05)), make_T(rot_x(np.pi / 2), (0.45, 0.0, 0.03))]
)
def test_continuous_symmetry_fuses_random_spins_without_flips(T_bo):
    """A cylinder seen with a random spin about its axis (and random end-over-end flips) in every
    observation: the core picks the representative nearest its estimate, so everything is fused,
    the estimate never jumps, and its first spin is the canonical one (object x nearest base +x
    in the plane normal to the axis)."""
    sym = Symmetry.of_model(CYL)
    assert sym.kind == "continuous"
    cov_co = np.diag(np.array([0.01, 0.01, 0.3, 0.002, 0.002, 0.003]) ** 2)  # spin barely seen
    rng = np.random.default_rng(71)
    core = FusionCore(BackendConfig())
    first = None
    for k in range(25):
        G = make_T(rot_z(rng.uniform(0, 2 * np.pi)))
        if rng.random() < 0.5:
            G = G @ make_T(rot_x(np.pi))
        A = adjoint(inv(G))
        T_co = noisy_T_co(rng, T_bo, cov_co=cov_co) @ G
        o = dataclasses.replace(obs(T_co, k, cov_co=A @ cov_co @ A.T), symmetry=sym)
        r = core.add_observation(o)
        assert r.accepted, (k, r.reason)
        e = r.estimate
        first = e.T_bo if first is None else first
        assert rotation_angle_rad(first[:3, :3].T @ e.T_bo[:3, :3]) < 0.05, k  # no spin jump, no flip
    assert e.symmetry.kind == "continuous" and e.fused == 25 and e.rejected == 0
    np.testing.assert_allclose(e.symmetry.axis, [0.0, 0.0, 1.0])
    axis_err = np.arccos(min(1.0, abs(float(e.T_bo[:3, 2] @ T_bo[:3, 2]))))
    assert axis_err < 0.01 and np.linalg.norm(e.T_bo[:3, 3] - T_bo[:3, 3]) < 1.5e-3
    # canonical spin: the object x axis is the unit vector nearest base +x normal to the axis
    a_b = e.T_bo[:3, 2]
    x_target = np.array([1.0, 0.0, 0.0]) - a_b[0] * a_b
    assert np.degrees(np.arccos(e.T_bo[:3, 0] @ x_target / np.linalg.norm(x_target))) < 3.0


# ---------------------------------------------------------------- bookkeeping
def test_estimate_of_unknown_object_raises_key_error():
    core = FusionCore(BackendConfig())
    with pytest.raises(KeyError):
        core.estimate(OBJ)
    assert core.objects() == []


def test_objects_are_fused_independently():
    rng = np.random.default_rng(41)
    core = FusionCore(BackendConfig())
    for k in range(12):
        core.add_observation(obs(noisy_T_co(rng, T_BO_A), k, object_id="box_a"))
        core.add_observation(obs(noisy_T_co(rng, T_BO_B), k, object_id="box_b"))
    assert sorted(core.objects()) == ["box_a", "box_b"]
    for oid, T_true in (("box_a", T_BO_A), ("box_b", T_BO_B)):
        e = core.estimate(oid)
        assert e.object_id == oid and e.epoch == 0 and e.fused + e.rejected == 12
        assert e.stamp_s == pytest.approx(1.1)
        e_t, e_r = pose_error(e.T_bo, T_true)
        assert e_t < 2.5e-3 and e_r < 1.5e-2


def test_moving_object_is_not_fused_and_stale_observations_are_rejected():
    """set_moving(True): observations are rejected; set_moving(False) at t opens a new epoch
    with observations stamped from t on; older (in-flight) ones are rejected as stale."""
    rng = np.random.default_rng(51)
    core = FusionCore(BackendConfig())
    fuse(core, rng, T_BO_A, 8)  # stamps 0.0 .. 0.7 s
    base_rejected = core.estimate(OBJ).rejected
    core.set_moving(OBJ, True, stamp_s=0.8)
    r = core.add_observation(obs(noisy_T_co(rng, T_BO_A), 9))
    assert not r.accepted and "moved" in r.reason and r.estimate.epoch == 0
    core.set_moving(OBJ, False, stamp_s=1.5)
    stale = core.add_observation(obs(noisy_T_co(rng, T_BO_B), 14))  # stamped 1.4 s
    assert not stale.accepted and "before the current epoch" in stale.reason
    first = core.add_observation(obs(noisy_T_co(rng, T_BO_B), 15))  # stamped 1.5 s
    assert first.accepted and first.new_epoch and first.estimate.epoch == 1
    e = fuse(core, rng, T_BO_B, 10, k0=16)[-1].estimate
    assert e.epoch == 1 and e.rejected - base_rejected == 2
    e_t, e_r = pose_error(e.T_bo, T_BO_B)
    assert e_t < 2e-3 and e_r < 1e-2


def test_observation_of_an_object_moving_before_it_was_seen_has_no_estimate():
    core = FusionCore(BackendConfig())
    core.set_moving(OBJ, True, stamp_s=0.0)
    r = core.add_observation(obs(inv(T_BC) @ T_BO_A, 1))
    assert not r.accepted and r.estimate is None
    with pytest.raises(KeyError):
        core.estimate(OBJ)


def test_factors_the_kernel_ignores_add_nothing_to_the_published_covariance():
    """Calibration "common": the published covariance is the consider covariance P M P + S
    Sigma_bc S^T of the weighted fusion. TLS gives a gross outlier weight 0 in the solve; its
    terms must weigh 0 too, or every ignored frame adds to M and B and nothing to P^-1, and the
    covariance grows with them (the duck's rose to 556 mm of translation std over 136 frames that
    agreed within 1 mm). Gate and bootstrap off, so the outliers stay in the graph."""
    cfg = BackendConfig(gate_enabled=False, bootstrap_gnc=False)
    rng = np.random.default_rng(5)
    clean, dirty = FusionCore(cfg), FusionCore(cfg)
    for k in range(40):
        o = dataclasses.replace(obs(noisy_T_co(rng, T_BO_A), k), camera_id="fixed")
        clean.add_observation(o)
        dirty.add_observation(o)
        if k % 3 == 2:  # a third more frames, all gross outliers
            bad = dataclasses.replace(obs(gross_outlier(rng, noisy_T_co(rng, T_BO_A)), k), camera_id="fixed")
            dirty.add_observation(bad)
    a, b = clean.estimate(OBJ), dirty.estimate(OBJ)
    assert pose_error(a.T_bo, b.T_bo)[0] < 1e-3  # TLS ignores them
    sd = lambda e: np.sqrt(np.diag(e.cov_bo))  # noqa: E731
    np.testing.assert_allclose(sd(b), sd(a), rtol=0.05)


def test_a_loose_first_observation_does_not_hold_the_estimate_against_tighter_ones():
    """The first registration 3 sigma off along its own, loose covariance (65 mrad at 22 mrad),
    then tight ones (4 mrad) that agree: at the bootstrap's consensus the estimate moves to them
    and its covariance shrinks with every frame. Linearised at the first one, the TLS kernel
    gave each tight frame weight 0 (16 sigma of its own covariance) and the estimate stayed
    there, 3.7 deg off, however many frames came."""
    loose = np.diag([0.022, 0.011, 0.011, 0.0003, 0.0005, 0.0002]) ** 2
    tight = np.diag([0.004, 0.004, 0.009, 0.0001, 0.00013, 0.0001]) ** 2
    core = FusionCore(BackendConfig())
    T_co_true = inv(T_BC) @ T_BO_A
    first = T_co_true @ exp_se3(np.array([0.065, 0.0, 0.0, 0.0, 0.0, 0.0]))
    core.add_observation(obs(first, 0, cov_co=loose))
    rng = np.random.default_rng(3)
    for k in range(1, 30):
        xi = np.linalg.cholesky(tight) @ rng.standard_normal(6)
        core.add_observation(obs(T_co_true @ exp_se3(xi), k, cov_co=tight))
    e = core.estimate(OBJ)
    assert e.fused == 30 and e.rejected == 0
    assert pose_error(e.T_bo, T_BO_A)[1] < 0.005  # rad: at the tight ones, not the first
    assert np.sqrt(e.cov_bo[0, 0]) < 0.004
