"""tools.bench.pick and bench_pick_stats, the pure parts: trial parameters, generated TOML,
statistics, parsing, clean-up."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
import tomllib

import numpy as np
import pytest
from scipy.stats import binomtest

from grasp_executor.config import ExecutorConfig
from robot_sim.scenario import place_objects
from runtime.config import ConfigError, dumps_toml, scenario_path
from tools.bench.pick import (
    MODES,
    OPEN_LOOP_OVERRIDES,
    TrialSpace,
    check_overrides,
    parse_summary,
    stop_run,
    trial_config,
    trial_params,
    validate_config,
)
from tools.bench.pick_stats import aggregate, failure_class, time_to_grasp, wilson_interval


def test_trial_params_are_seeded_and_within_bounds():
    sp = TrialSpace(objects=("box_a", "cyl_a"), xy_jitter_m=0.05, yaw_range_rad=1.0)
    a = [trial_params(i, 7, sp, ["fixed"]) for i in range(200)]
    assert a == [trial_params(i, 7, sp, ["fixed"]) for i in range(200)]
    assert a[5] == trial_params(5, 7, sp, ["fixed"])  # independent of how many trials run
    assert a != [trial_params(i, 8, sp, ["fixed"]) for i in range(200)]
    xy = np.array([p["xy_m"] for p in a])
    assert np.all(np.abs(xy - [0.5, 0.0]) <= 0.05 + 1e-9)
    assert all(abs(p["yaw_rad"]) <= 1.0 for p in a)
    assert all(0.5 <= p["noise_scale"] <= 2.0 for p in a)
    assert {p["object_id"] for p in a} == {"box_a", "cyl_a"}
    t = np.array([p["calib_error"]["fixed"]["xyz_m"] for p in a])
    r = np.array([p["calib_error"]["fixed"]["rpy_rad"] for p in a])
    assert 0.0015 < t.std() < 0.0025 and abs(t.mean()) < 0.0005
    assert 0.0015 < r.std() < 0.0025  # the default: the sim's published 2 mm / 2 mrad
    assert len({p["sim_seed"] for p in a}) == 200
    assert json.loads(json.dumps(a)) == a  # recorded as plain JSON


def test_trial_space_rejects_bad_ranges():
    with pytest.raises(ConfigError, match="yaw"):
        TrialSpace(yaw_range_rad=4.0)
    with pytest.raises(ConfigError, match="object"):
        TrialSpace(objects=())


@pytest.mark.parametrize("mode", list(MODES))
def test_trial_toml_round_trips_through_the_config_loader(mode, tmp_path):
    assert TrialSpace().random_face  # the default: the sim draws the resting face
    p = trial_params(3, 0, TrialSpace(random_face=False), ["fixed"])  # upright: the yaw is the drawn one
    path = tmp_path / "t.toml"
    path.write_text(dumps_toml(trial_config(p, MODES[mode])))
    cfg = validate_config(path)
    sim, ex = cfg["sim"], cfg["executor"]
    assert sim.scenario.seed == p["sim_seed"]
    assert cfg["frontend"].registered_ids[0] == ex.object_id == sim.scenario.target == p["object_id"]
    assert all(c.scenario == sim.scenario for c in cfg.values())  # every node reads the same scenario
    assert ex.max_attempts == (1 if mode == "open_loop" else ExecutorConfig().max_attempts)
    (cam,) = sim.scenario.cameras
    assert cam.calib_error_xyz_m == tuple(p["calib_error"]["fixed"]["xyz_m"])
    assert cam.calib_error_rpy_rad == tuple(p["calib_error"]["fixed"]["rpy_rad"])
    assert cam.noise.axial_sigma0_m == pytest.approx(0.0012 * p["noise_scale"])
    assert cam.noise.axial_k_per_m2 == pytest.approx(0.0019 * p["noise_scale"])
    (obj,) = place_objects(sim)
    assert obj.T_bo[:2, 3] == pytest.approx(p["xy_m"])
    assert math.atan2(obj.T_bo[1, 0], obj.T_bo[0, 0]) == pytest.approx(p["yaw_rad"])


def test_trial_config_keeps_a_scenario_clutter_and_the_modes_share_the_sim(tmp_path):
    base = tomllib.loads(scenario_path("clutter5").read_text())
    p = trial_params(0, 1, TrialSpace(xy_jitter_m=0.03), ["fixed"])
    closed, opened = (trial_config(p, MODES[m], base) for m in ("closed_loop", "open_loop"))
    assert closed["scenario"] == opened["scenario"] and closed.get("sim") == opened.get("sim")
    path = tmp_path / "c.toml"
    path.write_text(dumps_toml(opened))
    placed = place_objects(validate_config(path)["sim"])
    assert [o.name for o in placed][0] == "box_a" and len(placed) == 6
    assert placed[0].T_bo[:2, 3] == pytest.approx(p["xy_m"])


def test_check_overrides_names_unknown_keys():
    check_overrides(OPEN_LOOP_OVERRIDES)
    check_overrides({"advanced": {"planner": {"max_attempts": 1}}, "max_attempts": 1})
    with pytest.raises(ConfigError, match="'approach_gain'"):
        check_overrides({"approach_gain": 0.5, "max_attempts": 1})
    with pytest.raises(ConfigError, match="executor.advanced.planner.*'closed_loop'"):
        check_overrides({"advanced": {"planner": {"closed_loop": False}}})
    with pytest.raises(ConfigError, match="not a table"):
        check_overrides({"max_attempts": {"x": 1}})


@pytest.mark.parametrize("k,n", [(0, 10), (10, 10), (5, 10), (196, 200), (1, 3), (0, 1)])
def test_wilson_interval_matches_scipy(k, n):
    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert wilson_interval(k, n) == pytest.approx((ref.low, ref.high), abs=1e-6)


def test_parse_summary_takes_the_last_json_line_after_junk():
    s = {"result": "succeeded", "attempts": 1}
    out = "[up      ] 12:00:00 starting\n{not json\n" + '{"other": 1}\n' + json.dumps(s) + "\n\n"
    assert parse_summary(out) == s
    assert parse_summary(json.dumps(s) + "\ntrailing log line\n") == s
    assert parse_summary("Traceback (most recent call last):\n  boom\n") is None
    assert parse_summary("") is None


def _s(result, reason="", attempts=1, t=None, err=None):
    d = {"result": result, "reason": reason, "attempts": attempts, "duration_s": 20.0}
    if t is not None:
        d["executor_detail"] = {"sim_time_to_success_s": t}
    if err is not None:
        d["grasp_estimate"] = {"error_mm": err}
    return d


def test_failure_class_and_time_to_grasp():
    assert failure_class(_s("succeeded")) is None
    assert failure_class(_s("failed", "missed")) == "missed"
    assert failure_class(_s("timeout", "no result within 90 s")) == "timeout: up timeout"
    assert failure_class(_s("error", "process(es) died: sim (exit 1)")) == "error: process"
    assert failure_class(_s("error", "liveliness lost: backend")) == "error: liveliness lost"
    assert failure_class({"result": "error"}) == "error"
    assert time_to_grasp(_s("succeeded", t=9.5)) == (9.5, "executor sim_time_to_success_s")
    assert time_to_grasp(_s("succeeded")) == (20.0, "run duration (wall)")
    assert time_to_grasp(_s("failed", "missed", t=9.5)) == (None, "")


def test_aggregate_fake_summaries():
    rows = [
        ("closed_loop", _s("succeeded", attempts=1, t=10.0, err=2.0)),
        ("closed_loop", _s("succeeded", attempts=2, t=20.0, err=4.0)),
        ("closed_loop", _s("failed", "slipped", attempts=3)),
        ("open_loop", _s("succeeded", attempts=1, t=8.0)),
        ("open_loop", _s("failed", "missed")),
        ("open_loop", _s("failed", "missed")),
    ]
    trials = [{"trial": i % 3, "mode": m, "summary": s} for i, (m, s) in enumerate(rows)]
    agg = aggregate(trials, ["closed_loop", "open_loop"])
    c, o = agg["closed_loop"], agg["open_loop"]
    assert (c["trials"], c["succeeded"], o["succeeded"]) == (3, 2, 1)
    assert c["success_rate"] == pytest.approx(2 / 3, abs=1e-4)
    assert c["wilson95"] == pytest.approx(wilson_interval(2, 3), abs=1e-4)
    assert c["attempts_mean"] == pytest.approx(2.0)
    assert c["time_to_grasp_median_s"] == pytest.approx(15.0)
    assert c["time_to_grasp_p90_s"] == pytest.approx(19.0)
    assert c["grasp_estimate_error_mm_median"] == pytest.approx(3.0)
    assert c["failure_classes"] == {"slipped": 1} and o["failure_classes"] == {"missed": 2}
    assert agg["paired"] == {
        "pairs": 3,
        "both_ok": 1,
        "only_closed_loop": 1,
        "only_open_loop": 0,
        "both_failed": 1,
    }
    empty = aggregate([], ["closed_loop"])["closed_loop"]
    assert empty["trials"] == 0 and empty["success_rate"] is None and empty["time_to_grasp_median_s"] is None


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_stop_run_kills_the_group_and_descendants_in_their_own_sessions(tmp_path):
    # like `up`: a parent that ignores SIGINT, with a child in its own session
    pidfile = tmp_path / "child.pid"
    code = (
        "import signal, subprocess, sys, time\n"
        "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
        "c = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'],\n"
        "                     start_new_session=True)\n"
        f"open({str(pidfile)!r}, 'w').write(str(c.pid))\n"
        "time.sleep(60)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
    t_end = time.monotonic() + 20
    while not (pidfile.exists() and pidfile.read_text()) and time.monotonic() < t_end:
        time.sleep(0.05)
    child = int(pidfile.read_text())
    assert _alive(child)
    stop_run(proc, grace_s=1.0)
    assert proc.poll() is not None
    t_end = time.monotonic() + 5
    while _alive(child) and time.monotonic() < t_end:
        time.sleep(0.05)
    assert not _alive(child)
    with pytest.raises(ProcessLookupError):
        os.kill(proc.pid, 0)


def _final_command(T_cmd, T_og, P) -> dict:
    return {
        "approach": {
            "final_command": {
                "T_og": T_og.ravel().tolist(),
                "T_bg_cmd": T_cmd.ravel().tolist(),
                "predicted_true_cov_g": P.ravel().tolist(),
            }
        }
    }


def test_approach_error_is_the_command_against_truth_modulo_symmetry():
    from messages.objects import load_object_model
    from messages.se3 import exp_se3, make_T, rot_z
    from messages.types import ObjectPoses
    from tools.evaluation import approach_error

    T_true = make_T(rot_z(0.4), (0.5, 0.02, 0.05))
    T_og = make_T(rot_z(0.1), (0.0, 0.0, 0.03))
    eps0 = np.array([0.002, -0.001, 0.003, 0.001, -0.002, 0.0005])
    T_cmd = T_true @ T_og @ exp_se3(-eps0)  # so that T_cmd^-1 T_true T_og = Exp(eps0)
    P = np.diag([1e-5] * 3 + [1e-6] * 3)
    S = load_object_model("box_a").symmetries[0]
    for T in (T_true, T_true @ S):  # the sim's truth may be any symmetric representative
        truth = ObjectPoses(stamp_s=1.0, object_ids=("box_a",), T_bo=(T,))
        a = approach_error(_final_command(T_cmd, T_og, P), truth, "box_a")
        assert np.allclose(a["eps_g"], eps0, atol=1e-6)
        assert a["nees"] == pytest.approx(float(eps0 @ np.linalg.solve(P, eps0)), rel=1e-3)
    assert approach_error({"approach": {}}, truth, "box_a") is None
    assert approach_error(_final_command(T_cmd, T_og, P), None, "box_a") is None


def test_errors_are_modulo_the_spin_about_a_continuous_axis():
    """cyl_a (continuous about z_o): a truth spun any angle about the axis is the same pose, for
    the grasp command's error and for the estimate's (the 96 deg median of a bench run was the
    unresolved spin)."""
    from messages.objects import load_object_model
    from messages.se3 import exp_se3, exp_so3, make_T, rot_x, rot_z
    from messages.types import ObjectEstimate, ObjectPoses
    from tools.evaluation import approach_error, final_error

    model = load_object_model("cyl_a")
    a = np.asarray(model.symmetry_axis, float)
    T_true = make_T(rot_x(math.pi / 2) @ rot_z(0.4), (0.5, 0.02, 0.03))
    T_og = make_T(rot_z(0.1), (0.0, 0.0, 0.01))
    eps0 = np.array([0.002, -0.001, 0.003, 0.001, -0.002, 0.0005])
    T_cmd = T_true @ T_og @ exp_se3(-eps0)
    P = np.diag([1e-5] * 3 + [1e-6] * 3)
    for phi in (0.0, 1.3, -2.9):
        T_spun = T_true @ make_T(exp_so3(phi * a))
        truth = ObjectPoses(stamp_s=1.0, object_ids=("cyl_a",), T_bo=(T_spun,))
        e = approach_error(_final_command(T_cmd, T_og, P), truth, "cyl_a")
        # the spin about the axis is resolved; what is left is eps0 without its part along the
        # axis (in g) that the spin absorbs: its other components match
        eps = np.array(e["eps_g"])
        assert (
            np.linalg.norm(eps[3:] - eps0[3:]) < 2e-3
            and np.linalg.norm(eps[:3]) <= np.linalg.norm(eps0[:3]) + 1e-6
        )
        T_est = T_true @ make_T(exp_so3(0.7 * a), (0.001, 0.0, 0.0))
        est = ObjectEstimate(stamp_s=1.0, object_id="cyl_a", T_bo=T_est, cov_bo=None)
        mm, deg = final_error(est, truth)
        assert mm == pytest.approx(1.0, abs=1e-6) and deg < 1e-6


def test_command_error_stats_pool_trials_against_the_prediction():
    from tools.bench.pick_stats import command_error_stats

    rng = np.random.default_rng(3)
    P = np.diag(np.array([2e-3, 2e-3, 4e-3, 1e-3, 2e-3, 1e-3]) ** 2)
    rs = []
    for _ in range(400):
        eps = rng.multivariate_normal(np.zeros(6), P)
        rs.append(
            {
                "approach_error": {
                    "eps_g": eps.tolist(),
                    "predicted_cov_g": P.ravel().tolist(),
                    "nees": float(eps @ np.linalg.solve(P, eps)),
                }
            }
        )
    rs.append({"approach_error": None})
    st = command_error_stats(rs)
    assert st["n"] == 400
    assert np.allclose(st["ratio"], 1.0, atol=0.1)
    assert st["anees_over_6"] == pytest.approx(1.0, abs=0.1)
    assert st["n_far_rotation"] == 0 and st["measured_std_without_far_mrad_mm"] == st["measured_std_mrad_mm"]
    # one command on a near-symmetric hypothesis, 180 deg about z: counted apart
    flip = {"approach_error": {**rs[0]["approach_error"], "eps_g": [0.0, 0.0, math.pi, 0.0, 0.0, 0.0]}}
    st2 = command_error_stats([*rs, flip])
    assert st2["n"] == 401 and st2["n_far_rotation"] == 1
    assert st2["measured_std_mrad_mm"][2] > 100.0  # 1 of 401 at pi: 157 mrad of rms
    assert st2["measured_std_without_far_mrad_mm"] == st["measured_std_mrad_mm"]
    assert command_error_stats([{"result": "failed"}]) is None


def test_calibration_split_explains_a_pure_calibration_error():
    """A command made from an estimate that is off only by the camera's drawn calibration:
    the split attributes all of it to the calibration."""
    from messages.camera_model import T_from_xyz_rpy
    from messages.se3 import inv, log_se3, look_at, make_T, rot_z
    from tools.bench.pick_stats import calibration_split

    T_bc = look_at((1.05, 0.0, 0.55), (0.5, 0.0, 0.05))
    T_og = make_T(rot_z(0.2), (0.0, 0.0, 0.02))
    recs = []
    rng = np.random.default_rng(4)
    for _ in range(5):
        T_bo = make_T(rot_z(rng.uniform(-3, 3)), (0.5 + rng.uniform(-0.05, 0.05), 0.0, 0.055))
        err = {"xyz_m": rng.normal(0, 0.002, 3).tolist(), "rpy_rad": rng.normal(0, 0.002, 3).tolist()}
        T_est = T_bc @ T_from_xyz_rpy(err["xyz_m"], err["rpy_rad"]) @ inv(T_bc) @ T_bo
        T_cmd = T_est @ T_og
        eps = log_se3(inv(T_cmd) @ T_bo @ T_og)
        detail = _final_command(T_cmd, T_og, np.eye(6) * 1e-6)
        summary = {
            "approach_error": {"eps_g": eps.tolist(), "predicted_cov_g": (np.eye(6) * 1e-6).ravel().tolist()}
        }
        recs.append(
            {"summary": {**summary, "executor_detail": detail}, "params": {"calib_error": {"fixed": err}}}
        )
    sp = calibration_split(recs, T_bc)
    assert sp["n"] == 5
    assert max(sp["rest_rms_mrad_mm"]) < 0.02 * max(sp["measured_rms_mrad_mm"])
    assert np.allclose(sp["calibration_part_rms_mrad_mm"], sp["measured_rms_mrad_mm"], rtol=0.02)


def test_recovered_attempt_failures_are_counted_for_successful_trials_only():
    ok = {"result": "succeeded", "attempts": 2, "attempt_failures": [{"attempt": 1, "class": "overrun"}]}
    bad = {
        "result": "failed",
        "reason": "missed",
        "attempts": 2,
        "attempt_failures": [{"class": "missed"}] * 2,
    }
    agg = aggregate(
        [
            {"trial": 0, "mode": "closed_loop", "summary": ok},
            {"trial": 1, "mode": "closed_loop", "summary": bad},
        ],
        ["closed_loop"],
    )
    assert agg["closed_loop"]["recovered_attempt_failures"] == {"overrun": 1}
    assert agg["closed_loop"]["failure_classes"] == {"missed": 1}


def test_grasp_outcomes_from_the_executor_states():
    from messages.types import ExecutorStatus
    from tools.evaluation import committed_grasp, grasp_outcomes

    st = lambda k, d: ExecutorStatus(0.0, "pregrasp", attempt=k, grasp_id=f"g{k}", detail=d)  # noqa: E731
    committed = [st(1, "grasp g1, score 0.400, P(success) 0.9500"), st(2, "grasp g2, score 0.3"),
                 st(3, "grasp g3, score 0.2, P(success) 0.8")]  # fmt: skip
    committed = [committed_grasp(s) for s in committed]
    assert [c["p_success"] for c in committed] == [0.95, None, 0.8]
    states = [("pregrasp", 1), ("approach", 1), ("closing", 1), ("lifting", 1), ("attempt_failed", 1),
              ("pregrasp", 2), ("approach", 2), ("attempt_failed", 2),
              ("pregrasp", 3), ("approach", 3), ("closing", 3), ("lifting", 3), ("checking", 3),
              ("placing", 3), ("failed", 3)]  # fmt: skip
    out = grasp_outcomes(committed, states)
    assert [c["outcome"] for c in out] == ["not_held", "not_closed", "held"]


def test_p_success_calibration_bins_and_brier():
    from tools.bench.pick_stats import p_success_calibration

    def s(*grasps):
        rows = [
            {"attempt": k, "grasp_id": "g", "p_success": p, "outcome": o} for k, (p, o) in enumerate(grasps)
        ]
        return {"result": "succeeded", "committed_grasps": rows}

    rs = [s((0.97, "held")), s((0.97, "not_held"), (0.5, "held")), s((0.999, "held"), (None, "held")),
          s((0.85, "not_closed"))]  # fmt: skip
    c = p_success_calibration(rs)
    assert c["n"] == 4 and c["held_fraction"] == 0.75
    assert c["mean_p"] == pytest.approx((0.97 + 0.97 + 0.5 + 0.999) / 4, abs=1e-4)
    brier = ((0.97 - 1) ** 2 + 0.97**2 + (0.5 - 1) ** 2 + (0.999 - 1) ** 2) / 4
    assert c["brier"] == pytest.approx(brier, abs=1e-5)
    assert [(b["p_range"], b["n"], b["held"]) for b in c["bins"]] == [
        ([0.0, 0.8], 1, 1), ([0.95, 0.99], 2, 1), ([0.99, 1.0], 1, 1)]  # fmt: skip
    assert p_success_calibration([{"result": "failed"}]) is None
    agg = aggregate([{"trial": 0, "mode": "closed_loop", "summary": rs[0]}], ["closed_loop"])
    assert agg["closed_loop"]["p_success_calibration"]["n"] == 1
