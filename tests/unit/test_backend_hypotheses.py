"""The back end keeps near-symmetric hypotheses apart and weighs them (estimator.backend.hypotheses)
on synthetic streams (estimator.backend.synthetic.make_near_symmetric_stream): the alternative is
the truth turned upside down (a lego brick's flip), both observed with noise, scored, the better
one the primary. Real GTSAM; seeded."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from estimator.backend.config import BackendConfig
from estimator.backend.core import FusionCore
from estimator.backend.hypotheses import Hypotheses, HypothesisConfig
from estimator.backend.synthetic import make_near_symmetric_stream, make_stream
from messages.se3 import adjoint, inv, make_T, rot_x, rotation_angle_rad
from messages.types import Symmetry

FLIP = make_T(rot_x(math.pi), (0.0, 0.0, 0.004))  # upside down, shifted 4 mm (the studs)


def _run(stream, cfg: BackendConfig | None = None):
    core = FusionCore(cfg or BackendConfig())
    results = [core.add_observation(o) for o in stream.obs]
    return core, results


def _angle(T_a: np.ndarray, T_b: np.ndarray) -> float:
    return rotation_angle_rad(T_a[:3, :3].T @ T_b[:3, :3])


def _kept_apart(est, T_bo: np.ndarray) -> None:
    """The estimate is the truth or its flip (not a mix of them) and its alternative the other."""
    to_truth, to_flip = _angle(est.T_bo, T_bo), _angle(est.T_bo, T_bo @ FLIP)
    assert min(to_truth, to_flip) < math.radians(1.5), (math.degrees(to_truth), math.degrees(to_flip))
    other = T_bo @ FLIP if to_truth < to_flip else T_bo
    assert len(est.hypotheses) == 1
    assert _angle(est.hypotheses[0][0], other) < math.radians(1.5)
    assert np.linalg.norm(est.hypotheses[0][0][:3, 3] - other[:3, 3]) < 0.005


@pytest.mark.parametrize("cameras", [(0,), (0, 1, 2)], ids=["one_view", "three_views"])
def test_ambiguous_stream_keeps_both_hypotheses_near_even(cameras):
    """Scores within the noise (d ~ N(0, 0.7) nats): whichever pose each frame puts first, the
    estimate stays one hypothesis, fuses every frame (mapped, not gated), and both stay ~50/50."""
    rng = np.random.default_rng(1)
    stream = make_near_symmetric_stream(rng, 40, FLIP, d_mean=0.0, d_std=0.7, cameras=cameras)
    assert 5 < int(np.sum(~stream.inlier)) < 35  # the front end's primary flips between them
    core, results = _run(stream)
    est = results[-1].estimate
    assert all(r.accepted for r in results)
    assert (est.fused, est.rejected) == (40, 0)
    _kept_apart(est, stream.T_bo)
    p_alt = est.hypotheses[0][1]
    assert 0.3 < est.probability < 0.7 and 0.3 < p_alt < 0.7
    assert est.probability + p_alt == pytest.approx(1.0)


def test_one_clear_view_resolves_the_ambiguity():
    """After 30 ambiguous frames of one camera, one clear frame from another view decides."""
    rng = np.random.default_rng(2)
    amb = make_near_symmetric_stream(rng, 30, FLIP, d_mean=0.0, d_std=0.7, cameras=(0,))
    clear = make_near_symmetric_stream(rng, 1, FLIP, d_mean=-20.0, cameras=(1,))
    # the same object: move the clear frame's poses onto the ambiguous stream's truth
    o = clear.obs[0]
    M = amb.T_bo @ inv(clear.T_bo)
    T_bc = M @ o.T_bc  # the camera moved with the object: the same view of it
    o = dataclasses.replace(o, stamp_s=10.0, T_bc=T_bc)
    core, results = _run(amb)
    before = results[-1].estimate
    assert 0.2 < before.probability < 0.8
    r = core.add_observation(o)
    est = r.estimate
    assert r.accepted
    assert _angle(est.T_bo, amb.T_bo) < math.radians(1.5)  # the truth, switched to if need be
    assert est.probability > 0.99 and est.hypotheses == ()  # the flip is below the floor
    assert r.switched == (_angle(before.T_bo, amb.T_bo) > math.radians(90.0))


@pytest.mark.parametrize("cameras", [(0,), (0, 1, 2)], ids=["one_view", "three_views"])
def test_flipped_first_observation_does_not_win_against_many_correct_ones(cameras):
    """The first frame favours the flip clearly (+8 nats) and starts the estimate there; the
    20 frames after it favour the truth (-6 nats each): the estimate switches to the truth."""
    rng = np.random.default_rng(3)
    stream = make_near_symmetric_stream(rng, 21, FLIP, d_mean=-6.0, d_std=1.0, first_d=8.0, cameras=cameras)
    assert not stream.inlier[0] and stream.inlier[1:].all()
    core, results = _run(stream)
    assert _angle(results[0].estimate.T_bo, stream.T_bo @ FLIP) < math.radians(5.0)  # one frame
    switches = [k for k, r in enumerate(results) if r.switched]
    assert len(switches) == 1
    est = results[-1].estimate
    assert _angle(est.T_bo, stream.T_bo) < math.radians(1.5)
    assert np.linalg.norm(est.T_bo[:3, 3] - stream.T_bo[:3, 3]) < 0.004
    assert est.epoch == results[0].estimate.epoch + 1  # the switch is a new epoch: the pose jumped
    assert est.fused == 21 and est.probability > 0.99


def test_switch_moves_the_covariance_with_the_near_symmetry():
    """At a switch the estimate becomes T_hat @ N with covariance Ad(N^-1) P Ad(N^-1)^T."""
    rng = np.random.default_rng(4)
    stream = make_near_symmetric_stream(rng, 12, FLIP, d_mean=-6.0, d_std=1.0, first_d=3.0, cameras=(0, 1))
    core = FusionCore(BackendConfig())
    results = []
    for o in stream.obs:
        results.append(core.add_observation(o))
        if results[-1].switched:
            break
    else:
        pytest.fail("no switch")
    r, prev, k = results[-1], results[-2].estimate, len(results) - 1
    # what the estimate before the switch says, fused with this frame as it was mapped
    ref = FusionCore(dataclasses.replace(BackendConfig(), hypotheses=HypothesisConfig(switch_llr=1e9)))
    for o in stream.obs[: k + 1]:
        last = ref.add_observation(o).estimate
    assert _angle(prev.T_bo, last.T_bo) < math.radians(2.0)
    N = inv(last.T_bo) @ r.estimate.T_bo
    assert rotation_angle_rad(N[:3, :3] @ FLIP[:3, :3].T) < math.radians(3.0)
    A = adjoint(inv(N))
    C = A @ last.cov_bo @ A.T  # to the iSAM2 rebuilt at the moved estimate's relinearisation (< 1 %)
    np.testing.assert_allclose(r.estimate.cov_bo, C, rtol=0, atol=0.02 * np.abs(C).max())
    assert r.estimate.fused == last.fused


def test_objects_without_alternatives_fuse_exactly_as_before():
    """No alternatives: hypotheses on or off give bit-identical estimates, none published."""
    stream = make_stream(np.random.default_rng(5), 30, 0.1, shared_calibration=True)
    off = dataclasses.replace(BackendConfig(), hypotheses=HypothesisConfig(enabled=False))
    _, a = _run(stream)
    _, b = _run(stream, off)
    for x, y in zip(a, b, strict=True):
        assert x.accepted == y.accepted
        np.testing.assert_array_equal(x.estimate.T_bo, y.estimate.T_bo)
        np.testing.assert_array_equal(x.estimate.cov_bo, y.estimate.cov_bo)
        assert (x.estimate.probability, x.estimate.hypotheses) == (1.0, ())


def test_new_epoch_starts_without_hypotheses():
    rng = np.random.default_rng(6)
    stream = make_near_symmetric_stream(rng, 10, FLIP, d_mean=0.0, d_std=0.5)
    core, results = _run(stream)
    assert results[-1].estimate.hypotheses
    core.start_new_epoch("obj", not_before_s=5.0)
    o = stream.obs[-1]
    r = core.add_observation(dataclasses.replace(o, stamp_s=6.0, alternatives=()))
    assert r.new_epoch and r.estimate.hypotheses == () and r.estimate.probability == 1.0


def test_probabilities_floor_and_llr_clipping():
    """Direct: evidence per view is the clipped mean; views add; p below the floor is not live."""
    cfg = HypothesisConfig(view_max_llr=4.0, max_llr=6.0, floor=0.05)
    h = Hypotheses(cfg)
    T_hat = make_T(t=(0.5, 0.0, 0.05))
    T_bc0, T_bc1 = make_T(t=(1.0, 0.0, 0.5)), make_T(t=(0.5, 0.6, 0.5))
    poses = [T_hat, T_hat @ FLIP]
    sym = Symmetry()

    def rep(R_m, R_ref):
        return None

    for d in (-1.0, -3.0):  # one view: mean -2
        h.observe(T_hat, "a", T_bc0, poses, [0.0, d], sym, rep)
    assert h.llr() == {1: pytest.approx(-2.0)}
    h.observe(
        T_hat, "a", T_bc1 @ make_T(t=(0.0, 0.0, 0.1)), poses, [0.0, -50.0], sym, rep
    )  # new view: clipped
    assert h.llr() == {1: pytest.approx(-6.0)}  # -2 - 4, inside max_llr
    p0, live = h.live(T_hat)
    assert p0 == pytest.approx(1.0 / (1.0 + math.exp(-6.0))) and live == ()  # 0.25 % < 5 %
    assert h.winner() is None
    N = h.rebase(1)  # the flip as the estimate: the old one is 6 nats better than it
    np.testing.assert_allclose(N, FLIP)
    (new_id,) = h.alts
    assert h.llr() == {new_id: pytest.approx(6.0)}
    np.testing.assert_allclose(h.alts[new_id].N, inv(FLIP), atol=1e-12)


def test_logged_core_replays_the_hypotheses_and_the_message_carries_them(tmp_path):
    """Through the observation log (CDR) and back: the same probabilities; the estimate's wire
    form holds the live hypothesis."""
    from estimator.backend.config import ObsLogConfig
    from estimator.backend.node import to_message
    from estimator.backend.obs_log import LoggedCore, open_log, read_log
    from messages import codec
    from messages.types import ObjectEstimate
    from tests.support.observation_stream import LEGO, observation_with_flip

    rng = np.random.default_rng(7)
    cfg = ObsLogConfig(dir=str(tmp_path / "log"))
    writer, _ = open_log(cfg)
    live = LoggedCore(FusionCore(BackendConfig()), writer)
    for k in range(8):
        live.add_observation(observation_with_flip(rng, 0.1 * (k + 1), d=float(rng.normal(-0.5, 0.5))))
    writer.close()
    replayed = LoggedCore(FusionCore(BackendConfig()))
    replayed.replay(read_log(cfg.path).records)
    a, b = live.core.estimate(LEGO), replayed.core.estimate(LEGO)
    assert a.probability == b.probability and len(a.hypotheses) == len(b.hypotheses) == 1
    np.testing.assert_array_equal(a.hypotheses[0][0], b.hypotheses[0][0])
    assert 0.4 < a.probability < 0.9
    msg = codec.decode(ObjectEstimate, codec.encode(to_message(a)))
    assert msg.probability == pytest.approx(a.probability)
    assert msg.hypotheses[0].probability == pytest.approx(a.hypotheses[0][1])
    np.testing.assert_allclose(msg.hypotheses[0].T_bo, a.hypotheses[0][0], atol=1e-9)


def test_a_pose_far_from_the_estimate_is_no_near_symmetric_alternative():
    """A new epoch whose first observation is wrong (the object still hanging on a finger, 25 cm
    above where it was set down) and then consistent ones where it lies: their alternatives are no
    near-symmetric hypotheses of the wrong estimate (further than match_t_m), so they are not
    fused mapped back onto it; the bootstrap removes the wrong one and the estimate goes where
    the object is (before match_t_m it stayed at the wrong pose with every observation "fused")."""
    from tests.unit.test_backend_core import T_BO_A, noisy_T_co, obs

    rng = np.random.default_rng(3)
    core = FusionCore(BackendConfig())
    turn = make_T(rot_x(math.pi))

    def observed(T_bo, k):
        o = obs(noisy_T_co(rng, T_bo), k, object_id="rnd")
        return dataclasses.replace(o, score=-10.0, alternatives=((o.T_co @ turn, -10.3),))

    for k in range(10):
        core.add_observation(observed(T_BO_A, k))
    core.start_new_epoch("rnd")
    hanging = make_T(rot_x(0.4), (0.488, -0.157, 0.256))
    lying = make_T(rot_x(0.0), (0.582, -0.099, 0.055))
    core.add_observation(observed(hanging, 20))
    for k in range(8):
        e = core.add_observation(observed(lying, 21 + k)).estimate
    assert e.epoch == 1 and e.rejected >= 1
    assert np.linalg.norm(e.T_bo[:3, 3] - lying[:3, 3]) < 0.005
    assert all(
        np.linalg.norm(T[:3, 3] - lying[:3, 3]) < HypothesisConfig().match_t_m for T, _ in e.hypotheses
    )
    with pytest.raises(ValueError, match="match_t_m"):
        HypothesisConfig(match_t_m=0.0)
