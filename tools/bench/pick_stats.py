"""Statistics and output of ``posegrasp bench pick`` (:mod:`tools.bench.pick` runs the trials).

Per mode, in total and per object: success rate with a Wilson 95 % interval, attempts, time to
the verified place, failure classes, the estimate's error at grasp time, the closed-loop
approach's measured vs predicted error std, and, across trials, the final grasp command's true
error against the executor's predicted covariance of it (with the part the drawn calibration
error explains split off). The table and the PNG: :mod:`tools.bench.pick_report`. Units: mrad /
mm in reports, rad / m inside.
"""

from __future__ import annotations

import math
import typing
from collections import Counter

import numpy as np

__all__ = [
    "aggregate",
    "aggregate_per_object",
    "calibration_split",
    "p_success_calibration",
    "command_error_stats",
    "failure_class",
    "grasp_estimate_errors",
    "time_to_grasp",
    "wilson_interval",
]


# ------------------------------------------------------------------ statistics
def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (95% for the default z)."""
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def time_to_grasp(summary: dict) -> tuple[float | None, str]:
    """Time to a confirmed grasp of a successful run (s) and its source.

    The executor's ``sim_time_to_success_s`` (sim s from its start to the success check) when
    its detail has it, else the run's wall duration; None for a failed run.
    """
    if summary.get("result") != "succeeded":
        return None, ""
    d = summary.get("executor_detail")
    if isinstance(d, dict) and isinstance(d.get("sim_time_to_success_s"), (int, float)):
        return float(d["sim_time_to_success_s"]), "executor sim_time_to_success_s"
    if isinstance(summary.get("duration_s"), (int, float)):
        return float(summary["duration_s"]), "run duration (wall)"
    return None, ""


def failure_class(summary: dict) -> str | None:
    """None for a success; else the executor's failure class or the kind of run error."""
    result = summary.get("result", "error")
    if result == "succeeded":
        return None
    reason = str(summary.get("reason") or "").strip()
    if result in ("failed", "aborted") and reason:
        return reason  # the executor's last_error: missed, slipped, unreachable, no_plan, ...
    short = reason.split(":", 1)[0].split("(", 1)[0].strip()
    if short.startswith("no result within"):
        short = "up timeout"
    return f"{result}: {short}" if short else str(result)


#: a grasp command this far (rad) in rotation from the truth was made on an estimate at a
#: near-symmetric pose of the object, e.g. another hypothesis (counted apart by
#: :func:`command_error_stats`)
FAR_ROTATION_RAD = 0.5


def command_error_stats(summaries: list[dict]) -> dict | None:
    """Across trials: the true error of the final grasp command (``up``'s "approach_error":
    eps = Log(T_bg_cmd^-1 T_bo_true T_og), grasp frame, at closing) against the executor's
    predicted covariance of it. Per axis [rx ry rz tx ty tz]: measured std = RMS of eps,
    predicted std = sqrt(mean predicted variance) (mrad, mm) and their ratio; ANEES / 6."""
    ae = [s["approach_error"] for s in summaries if isinstance(s.get("approach_error"), dict)]
    if not ae:
        return None
    eps = np.array([a["eps_g"] for a in ae], dtype=float)
    var = np.array([np.diag(np.reshape(a["predicted_cov_g"], (6, 6))) for a in ae], dtype=float)
    meas, pred = np.sqrt(np.mean(eps**2, axis=0)), np.sqrt(np.mean(var, axis=0))
    nees = [a["nees"] for a in ae if isinstance(a.get("nees"), (int, float))]
    # a command made on another near-symmetric hypothesis (a mug spun about its axis, its grasp on
    # the body valid under every hypothesis) is off by tens of degrees and still holds: one such
    # trial in 200 at 180 deg alone puts 222 mrad into the rotation RMS, so those trials are
    # counted apart and the RMS is also given without them
    far = np.linalg.norm(eps[:, :3], axis=1) > FAR_ROTATION_RAD
    near = eps[~far]
    return {
        "n": len(ae),
        "measured_std_mrad_mm": np.round(1e3 * meas, 4).tolist(),
        "predicted_std_mrad_mm": np.round(1e3 * pred, 4).tolist(),
        "ratio": np.round(meas / np.maximum(pred, 1e-15), 3).tolist(),
        "anees_over_6": round(float(np.mean(nees)) / 6.0, 3) if nees else None,
        "n_far_rotation": int(np.count_nonzero(far)),
        "measured_std_without_far_mrad_mm": (
            np.round(1e3 * np.sqrt(np.mean(near**2, axis=0)), 4).tolist() if len(near) else None
        ),
    }


def calibration_split(records: list[dict], T_bc_true: np.ndarray) -> dict | None:
    """Split the grasp command's true error (:func:`command_error_stats`) into the part the
    trial's drawn calibration error of the one fixed camera explains and the rest.

    The sim publishes ``T_bc_true @ E`` (E from the trial's calib_error): an estimate that has
    converged on that camera's frames is off by ``xi_o = Log(T_co^-1 E T_co)`` in the object frame,
    so the command by ``-Ad(T_og^-1) xi_o`` (first order; T_co from the truth at closing). The
    rest is the front end's and the fusion's error. Per axis [rx ry rz tx ty tz] RMS (mrad, mm);
    None without records that have both.
    """
    from messages.camera_model import T_from_xyz_rpy
    from messages.se3 import adjoint, exp_se3, inv, log_se3

    eps, cal, var = [], [], []
    for r in records:
        s, err = r["summary"], (r.get("params") or {}).get("calib_error") or {}
        ae = s.get("approach_error")
        d = s.get("executor_detail")
        if not isinstance(ae, dict) or len(err) != 1 or not isinstance(d, dict):
            continue
        fc = (d.get("approach") or {}).get("final_command")
        if not isinstance(fc, dict):
            continue
        (e,) = err.values()
        T_og = np.reshape(fc["T_og"], (4, 4))
        e_g = np.asarray(ae["eps_g"], dtype=float)
        T_bo = np.reshape(fc["T_bg_cmd"], (4, 4)) @ exp_se3(e_g) @ inv(T_og)
        T_co = inv(T_bc_true) @ T_bo
        xi_o = log_se3(inv(T_co) @ T_from_xyz_rpy(e["xyz_m"], e["rpy_rad"]) @ T_co)
        eps.append(e_g)
        cal.append(-adjoint(inv(T_og)) @ xi_o)
        var.append(np.diag(np.reshape(ae["predicted_cov_g"], (6, 6))))
    if not eps:
        return None
    E, C = np.array(eps), np.array(cal)

    def rms(a):
        return np.round(1e3 * np.sqrt(np.mean(a**2, axis=0)), 3).tolist()

    return {
        "n": len(eps),
        "measured_rms_mrad_mm": rms(E),
        "calibration_part_rms_mrad_mm": rms(C),
        "rest_rms_mrad_mm": rms(E - C),
        "predicted_std_mrad_mm": np.round(1e3 * np.sqrt(np.mean(var, axis=0)), 3).tolist(),
    }


#: bins of the predicted P(success) for the reliability table
P_BINS = (0.0, 0.8, 0.9, 0.95, 0.99, 1.0)


def p_success_calibration(summaries: list[dict]) -> dict | None:
    """The executor's predicted P(success) of each committed grasp against whether it held
    (``summary["committed_grasps"]``, :func:`tools.evaluation.grasp_outcomes`; grasps whose
    approach ended before closing are left out): count, mean predicted, held fraction, Brier
    score, and per bin of :data:`P_BINS` (lower edge included, the last bin closed)."""
    rows = [
        (float(c["p_success"]), c["outcome"] == "held")
        for s in summaries
        for c in s.get("committed_grasps") or []
        if isinstance(c.get("p_success"), (int, float)) and c.get("outcome") in ("held", "not_held")
    ]
    if not rows:
        return None
    p = np.array([r[0] for r in rows])
    y = np.array([r[1] for r in rows], float)
    bins = []
    for lo, hi in zip(P_BINS[:-1], P_BINS[1:], strict=True):
        m = (p >= lo) & ((p < hi) if hi < 1.0 else (p <= hi))
        if np.any(m):
            k, n = int(y[m].sum()), int(m.sum())
            w = wilson_interval(k, n)
            bins.append({"p_range": [lo, hi], "n": n, "mean_p": round(float(p[m].mean()), 4),
                         "held": k, "held_wilson95": [round(w[0], 4), round(w[1], 4)]})  # fmt: skip
    return {
        "n": len(rows),
        "mean_p": round(float(p.mean()), 4),
        "held_fraction": round(float(y.mean()), 4),
        "brier": round(float(np.mean((p - y) ** 2)), 5),
        "bins": bins,
    }


def _q(xs: list[float], q: float) -> float | None:
    return round(float(np.quantile(xs, q)), 3) if xs else None


def grasp_estimate_errors(summaries: list[dict]) -> tuple[list[float], list[float]]:
    """The estimate's error against truth when the executor committed to a grasp (``up``'s
    ``grasp_estimate.error_mm`` / ``error_deg``, modulo symmetry), of the runs that got there."""
    ge = [s["grasp_estimate"] for s in summaries if isinstance(s.get("grasp_estimate"), dict)]
    mm = [float(g["error_mm"]) for g in ge if isinstance(g.get("error_mm"), (int, float))]
    deg = [float(g["error_deg"]) for g in ge if isinstance(g.get("error_deg"), (int, float))]
    return mm, deg


def aggregate(trials: list[dict], modes: typing.Sequence[str], T_bc_true: np.ndarray | None = None) -> dict:
    """Per-mode aggregates of trial records ``{"mode", "summary", ...}`` (+ paired counts);
    ``T_bc_true``: the true pose of the one fixed camera (for :func:`calibration_split`)."""
    out: dict = {}
    for m in modes:
        rs = [t["summary"] for t in trials if t["mode"] == m]
        split = (
            None if T_bc_true is None else calibration_split([t for t in trials if t["mode"] == m], T_bc_true)
        )
        ok = sum(s.get("result") == "succeeded" for s in rs)
        lo, hi = wilson_interval(ok, len(rs))
        times, sources = [], set()
        for s in rs:
            v, src = time_to_grasp(s)
            if v is not None:
                times.append(v)
                sources.add(src)
        att = [s["attempts"] for s in rs if isinstance(s.get("attempts"), int)]
        err_mm, err_deg = grasp_estimate_errors(rs)
        fails = Counter(c for c in (failure_class(s) for s in rs) if c is not None)
        # failed attempts of trials that went on to succeed (the retry recovered them)
        recovered = Counter(
            f.get("class") or "?"
            for s in rs
            if s.get("result") == "succeeded"
            for f in s.get("attempt_failures") or []
        )
        # closed-loop approach: the executor's measured vs predicted std of the pose error per
        # axis, pooled over the trials (sqrt of the mean variances)
        st = [
            s["executor_detail"]["approach"]["stats"]
            for s in rs
            if isinstance(s.get("executor_detail"), dict)
            and isinstance(s["executor_detail"].get("approach"), dict)
            and s["executor_detail"]["approach"].get("stats", {}).get("n")
        ]
        ratio = None
        if st:
            meas = np.sqrt(np.mean([np.square(x["measured_std_mrad_mm"]) for x in st], axis=0))
            pred = np.sqrt(np.mean([np.square(x["predicted_std_mrad_mm"]) for x in st], axis=0))
            ratio = [round(float(v), 3) for v in meas / np.maximum(pred, 1e-12)]
        out[m] = {
            "approach_measured_over_predicted_std": ratio,
            "command_error_vs_truth": command_error_stats(rs),
            "command_error_calibration_split": split,
            "trials": len(rs),
            "succeeded": ok,
            "success_rate": round(ok / len(rs), 4) if rs else None,
            "wilson95": [round(lo, 4), round(hi, 4)],
            "attempts_mean": round(float(np.mean(att)), 3) if att else None,
            "time_to_grasp_median_s": _q(times, 0.5),
            "time_to_grasp_p90_s": _q(times, 0.9),
            "time_to_grasp_source": sorted(sources),
            "time_to_grasp_s": times,
            "grasp_estimate_error_mm_median": _q(err_mm, 0.5),
            "grasp_estimate_error_deg_median": _q(err_deg, 0.5),
            "grasp_estimate_error_mm_max": max(err_mm) if err_mm else None,
            "grasp_estimate_error_deg_max": max(err_deg) if err_deg else None,
            "grasp_estimate_error_mm": err_mm,
            "grasp_estimate_error_deg": err_deg,
            "failure_classes": dict(fails.most_common()),
            "recovered_attempt_failures": dict(recovered.most_common()),
            "p_success_calibration": p_success_calibration(rs),
        }
    if len(modes) == 2:
        a, b = modes
        res = {(t["trial"], t["mode"]): t["summary"].get("result") == "succeeded" for t in trials}
        pairs = [(res[(i, a)], res[(i, b)]) for i, m in res if m == a and (i, b) in res]
        out["paired"] = {
            "pairs": len(pairs),
            "both_ok": sum(x and y for x, y in pairs),
            f"only_{a}": sum(x and not y for x, y in pairs),
            f"only_{b}": sum(y and not x for x, y in pairs),
            "both_failed": sum(not x and not y for x, y in pairs),
        }
    return out


def aggregate_per_object(
    trials: list[dict],
    modes: typing.Sequence[str],
    objects: typing.Sequence[str] = (),
    T_bc_true: np.ndarray | None = None,
) -> dict:
    """``{object id: aggregate(its trials)}`` (:func:`aggregate`, the object from each record's
    ``params["object_id"]``): ``objects`` first in their order (those without trials yet too),
    then any other object the records hold, sorted."""
    oid = [str((t.get("params") or {}).get("object_id", "?")) for t in trials]
    ids = list(dict.fromkeys([*objects, *sorted(set(oid) - set(objects))]))
    return {
        o: aggregate([t for t, k in zip(trials, oid, strict=True) if k == o], modes, T_bc_true) for o in ids
    }
