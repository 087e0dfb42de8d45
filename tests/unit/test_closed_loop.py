"""Closed-loop approach: gain check, Lyapunov prediction vs Monte-Carlo, controller in a scene."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np
import pytest

from grasp_executor.closed_loop import ApproachController
from grasp_executor.config import ApproachConfig, ExecutorConfig
from grasp_executor.gain import (
    check_gain,
    gain_matrix,
    independent_noise_covariances,
    stationary_error_covariance,
)
from grasp_executor.planning_scene import PlanningScene
from messages.objects import load_object_model
from messages.se3 import exp_se3, inv, log_se3, make_T, rot_z, rotation_angle_rad

T_BO = make_T(rot_z(0.4), [0.5, 0.0, 0.055])  # box_a standing on the table
# Top-down grasp of box_a: z_g = -z_o, closing y_g = x_o (0.05 m face pair), TCP 25 mm deep.
T_OG = make_T(np.column_stack([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]), [0.0, 0.0, 0.03])
SIG_O = np.diag([0.01**2] * 3 + [0.002**2] * 3)  # estimate noise (rad, m), object frame


def _true_error(ctl, T_bo_true):
    """(translation m, rotation rad) between the controller's commanded grasp pose and the grasp
    at the known object pose (the executor itself never has that pose)."""
    E = inv(ctl.T_bg_cmd) @ T_bo_true @ ctl.T_og
    return float(np.linalg.norm(E[:3, 3])), rotation_angle_rad(E[:3, :3])


def _spd(rng: np.random.Generator, scale: np.ndarray) -> np.ndarray:
    L = rng.normal(size=(6, 6)) * scale[:, None]
    return L @ L.T + np.diag(0.1 * scale**2)


@pytest.fixture(scope="module")
def scene() -> Iterator[PlanningScene]:
    with PlanningScene(ExecutorConfig()) as sc:
        sc.set_object("box_a", load_object_model("box_a"), T_BO)
        yield sc


def _controller(scene: PlanningScene, rng, cfg: ApproachConfig, T_bo_plan=None, **kw):
    """A started controller at the pre-grasp of ``T_bo_plan`` (default: a noisy estimate)."""
    if T_bo_plan is None:
        T_bo_plan = T_BO @ exp_se3(rng.multivariate_normal(np.zeros(6), SIG_O))
    ctl = ApproachController(scene, cfg, T_OG, object_id="box_a", **kw)
    T_pre = T_bo_plan @ T_OG @ make_T(t=[0.0, 0.0, -ctl.pregrasp_offset_m])
    q = scene.ik(T_pre, np.asarray(scene.cfg.home_q_rad))
    assert q is not None
    ctl.start(T_bo_plan, SIG_O, q)
    return ctl, q


# ------------------------------------------------------------------------------------- gain
def test_check_gain_refuses_an_unstable_gain_and_accepts_a_stable_one() -> None:
    with pytest.raises(ValueError, match=r"unstable approach gain: spectral radius of I - K = 1\.50 >= 1"):
        check_gain([2.5] * 6)
    with pytest.raises(ValueError, match=r"= 1\.00 >= 1"):
        check_gain(np.zeros(6))  # no correction: the error never decays
    assert check_gain([0.5] * 6) == pytest.approx(0.5)
    assert check_gain([0.2, 0.5, 0.5, 0.5, 0.5, 1.7]) == pytest.approx(0.8)
    # Non-diagonal: I - K = 0.9 x a rotation has complex eigenvalues of modulus 0.9.
    A = np.eye(6)
    A[:2, :2] = [[np.cos(1.0), -np.sin(1.0)], [np.sin(1.0), np.cos(1.0)]]
    assert check_gain(np.eye(6) - 0.9 * A) == pytest.approx(0.9)
    for bad in ([0.5] * 5, np.full((6, 5), 0.5), [0.5] * 5 + [np.nan]):
        with pytest.raises(ValueError, match="approach gain K"):
            check_gain(bad)
    with pytest.raises(ValueError, match="unstable approach gain"):
        ApproachConfig(gain=(2.5,) * 6)
    ApproachConfig(gain=(2.5,) * 6, closed_loop=False)  # open loop never applies it
    np.testing.assert_array_equal(gain_matrix(np.arange(36.0)), np.arange(36.0).reshape(6, 6))


# ----------------------------------------------------------------------------------- Lyapunov
def test_lyapunov_solution_satisfies_its_equation_and_matches_monte_carlo() -> None:
    rng = np.random.default_rng(3)
    K = 0.5 * np.eye(6) + 0.08 * rng.normal(size=(6, 6))
    A = np.eye(6) - K
    assert check_gain(K) < 0.9
    Sw = _spd(rng, np.r_[np.full(3, 0.01), np.full(3, 0.002)])
    S = stationary_error_covariance(K, Sw)
    np.testing.assert_allclose(A @ S @ A.T + Sw, S, rtol=0, atol=1e-12 * np.abs(S).max())
    assert np.min(np.linalg.eigvalsh(S)) > 0
    # e_k+1 = (I - K) e_k + w_k over 4000 independent chains, 60 steps from e_0 = 0.
    Lw = np.linalg.cholesky(Sw)
    e = np.zeros((4000, 6))
    for _ in range(60):
        e = e @ A.T + rng.normal(size=e.shape) @ Lw.T
    emp = e.T @ e / len(e)
    np.testing.assert_allclose(np.diag(emp), np.diag(S), rtol=0.1)
    assert np.linalg.norm(emp - S) < 0.1 * np.linalg.norm(S)
    with pytest.raises(ValueError, match="unstable"):
        stationary_error_covariance(np.eye(6) * 2.5, Sw)
    with pytest.raises(ValueError, match="positive semi-definite"):
        stationary_error_covariance(np.eye(6) * 0.5, -Sw)


def test_independent_noise_closed_form() -> None:
    S = np.diag([4.0, 3.0, 2.0, 1.0, 0.5, 0.25]) * 1e-6
    true, meas = independent_noise_covariances([0.5] * 6, S)
    np.testing.assert_allclose(true, S / 3.0, rtol=1e-12)  # k / (2 - k)
    np.testing.assert_allclose(meas, S * 4.0 / 3.0, rtol=1e-12)


# --------------------------------------------------------------------------------- controller
@pytest.mark.parametrize("model", ["independent", "fused"])
def test_controller_converges_and_predicts_its_error(scene: PlanningScene, model: str) -> None:
    rng = np.random.default_rng(11 if model == "independent" else 12)
    cfg = ApproachConfig(estimate_model=model, hold_steps=100, max_steps=120, settle_steps=3)
    stats, final = None, []
    n_runs = 1 if model == "independent" else 4  # the fused error decays: pool approaches
    for _ in range(n_runs):
        ctl, q = _controller(scene, rng, cfg)
        k_obs, obs_sum = 1, rng.multivariate_normal(np.zeros(6), SIG_O)
        while not ctl.complete:
            if model == "fused":
                obs_sum += rng.multivariate_normal(np.zeros(6), SIG_O)
                k_obs += 1
                xi, cov = obs_sum / k_obs, SIG_O / k_obs
            else:
                xi, cov = rng.multivariate_normal(np.zeros(6), SIG_O), SIG_O
            res = ctl.update(T_BO @ exp_se3(xi), cov, q)
            assert res.ok, res.reason
            e_t, e_r = scene.pose_error(res.T_bg_tcp, res.q)
            assert e_t < 1e-4 and e_r < np.radians(0.1)  # IK verified by FK
            q = res.q
        assert ctl.history[-1].remaining_m == 0.0 and len(ctl.history) == 109
        stats = ctl.stats if stats is None else stats.merge(ctl.stats)
        final.append(_true_error(ctl, T_BO)[0])
    rep = ctl.report()
    print(model, stats.summary(), rep)
    assert rep["steps"] == 109 and len(rep["stationary_measured_std_mrad_mm"]) == 6
    assert np.all(stats.ratio < 1.5) and np.all(stats.ratio > 1.0 / 1.5), stats.ratio
    assert np.all(np.abs(stats.ratio - 1.0) < 0.3), stats.ratio
    # The commanded grasp ends near the true pose: within 4 predicted true-error stds.
    sd_true = np.sqrt(np.trace(ctl.predictor.true_error_covariance()[3:, 3:]))
    assert max(final) < 4.0 * sd_true + 1e-4


def test_an_estimate_jump_mid_approach_is_corrected(scene: PlanningScene) -> None:
    ctl, q = _controller(scene, None, ApproachConfig(gain=(0.5,) * 6), T_bo_plan=T_BO)
    jump = exp_se3([0.0, 0.0, np.radians(3.0), 0.0, 0.0, 0.0]) @ make_T(t=[0.0, 0.008, 0.0])
    T_new = T_BO @ T_OG @ jump @ inv(T_OG)  # the estimate jumps 8 mm along y_g, 3 deg about z_g
    errs = []
    for k in range(10):
        res = ctl.update(T_BO if k < 4 else T_new, SIG_O, q)
        assert res.ok, res.reason
        errs.append(res.e)
        q = res.q
    assert ctl.complete and res.status == "complete"
    errs = np.asarray(errs)
    assert np.allclose(errs[:4], 0.0, atol=1e-12)
    np.testing.assert_allclose(errs[4], log_se3(jump), atol=1e-12)
    for a, b in zip(errs[4:-1], errs[5:], strict=True):  # e_k+1 = (I - K) e_k, exact for K = k I
        np.testing.assert_allclose(b, 0.5 * a, atol=1e-12)
    e_t, e_r = _true_error(ctl, T_new)  # 6 corrections: 0.5^6 of the jump is left
    assert e_t == pytest.approx(0.5**6 * np.linalg.norm(log_se3(jump)[3:]), rel=0.02)
    assert e_r == pytest.approx(0.5**6 * np.radians(3.0), rel=1e-6)


def test_refused_steps_leave_the_command_unchanged(scene: PlanningScene) -> None:
    ctl, q = _controller(scene, None, ApproachConfig(), T_bo_plan=T_BO)
    V0 = ctl.T_bg_cmd
    far = ctl.update(T_BO @ make_T(t=[0.05, 0.0, 0.0]), SIG_O, q)
    assert not far.ok and far.status == "error_too_large" and far.q is None
    assert "re-plan" in far.reason
    np.testing.assert_array_equal(ctl.T_bg_cmd, V0)
    assert ctl.update(T_BO, SIG_O, q).ok  # the next good estimate proceeds
    # A tiny joint-step limit refuses an ordinary step.
    ctl2, q2 = _controller(scene, None, ApproachConfig(max_joint_step_rad=1e-4), T_bo_plan=T_BO)
    res = ctl2.update(T_BO, SIG_O, q2)
    assert res.status == "joint_jump" and "joint step" in res.reason and not res.ok
    # ... and with an error to correct, a step whose uncorrected advance also jumps is refused.
    res = ctl2.update(T_BO @ make_T(t=[0.0, 0.003, 0.0]), SIG_O, q2)
    assert res.status == "joint_jump" and not res.ok and "uncorrected: joint_jump" in res.reason
    np.testing.assert_array_equal(ctl2.T_bg_cmd, V0)


def test_a_correction_that_collides_or_is_out_of_reach_is_held_back(scene: PlanningScene) -> None:
    """The corrected pose is refused but advancing along the current command is free: the step
    goes on uncorrected (as the open loop would), says why, and the predictor takes K = 0."""
    # A target 4 cm deeper drives the palm into the box (the fingers may touch it, the hand not).
    deep = T_BO @ T_OG @ make_T(t=[0.0, 0.0, 0.04]) @ inv(T_OG)
    cfg = ApproachConfig(max_error_translation_m=0.05)
    ctl3, q3 = _controller(scene, None, cfg, T_bo_plan=T_BO, pregrasp_offset_m=0.01)
    V0, P0 = ctl3.T_bg_cmd, ctl3.predictor.true_error_covariance()
    res = ctl3.update(deep, SIG_O, q3)
    assert res.ok and res.status == "complete", res.reason
    assert res.reason.startswith("correction held back (collision: ") and "panda_hand-box_a" in res.reason
    np.testing.assert_array_equal(res.T_bg_cmd, V0)  # uncorrected
    np.testing.assert_allclose(ctl3.predictor.true_error_covariance(), P0, atol=1e-15)  # eps kept
    assert ctl3.report()["held_back_steps"] == 1
    # Out of reach: held back as well.
    ctl4, q4 = _controller(scene, None, dataclasses.replace(cfg, max_error_translation_m=5.0), T_bo_plan=T_BO)
    res = ctl4.update(T_BO @ make_T(t=[2.0, 0.0, 0.0]), SIG_O, q4)
    assert res.ok and "held back (unreachable" in res.reason


def test_open_loop_keeps_the_planned_line(scene: PlanningScene) -> None:
    ctl, q = _controller(scene, None, ApproachConfig(closed_loop=False), T_bo_plan=T_BO)
    V0 = ctl.T_bg_cmd
    shifted = T_BO @ make_T(t=[0.0, 0.004, 0.0])
    while not ctl.complete:
        res = ctl.update(shifted, SIG_O, q)
        q = res.q
        np.testing.assert_array_equal(res.T_bg_cmd, V0)
    assert _true_error(ctl, T_BO)[0] < 1e-9


def test_bad_input_is_refused_with_a_reason(scene: PlanningScene) -> None:
    ctl = ApproachController(scene, ApproachConfig(), T_OG, object_id="box_a")
    q = np.asarray(scene.cfg.home_q_rad)
    with pytest.raises(ValueError, match="not started"):
        ctl.update(T_BO, SIG_O, q)
    with pytest.raises(ValueError, match="off the pre-grasp"):
        ctl.start(T_BO, SIG_O, q)
    ctl, q = _controller(scene, None, ApproachConfig(), T_bo_plan=T_BO)
    with pytest.raises(ValueError, match="positive definite"):
        ctl.update(T_BO, -SIG_O, q)
    with pytest.raises(ValueError, match="4x4"):
        ctl.update(np.eye(3), SIG_O, q)
    with pytest.raises(ValueError, match="7 finite joint angles"):
        ctl.update(T_BO, SIG_O, q[:6])
    with pytest.raises(ValueError, match="estimate_model"):
        ApproachConfig(estimate_model="kalman")
    with pytest.raises(ValueError, match="model given without object_id"):
        ApproachController(scene, ApproachConfig(), T_OG, model=load_object_model("box_a"))
