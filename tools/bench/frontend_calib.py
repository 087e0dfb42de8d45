"""Covariance calibration, raw-registration timing and the issue's targets for ``bench frontend``.

Calibration (the issue's definition): for each of ``n_poses`` random resting poses per object,
``n_draws`` independent draws of the simulator's default depth noise, each processed with a prior
offset 1 cm / 5 deg in a random direction. Errors ``xi`` are in the body frame of the object
([rot, trans], GTSAM order) at the symmetry representative nearest the truth. The SPREAD ratio per
axis pools the draws of every pose after removing that pose's mean (its bias):
``sqrt(sum_(pose,draw) ((xi - mean_pose) / sigma_pred)^2 / sum_pose (n_pose - 1))`` (1 = calibrated,
> 1 overconfident). The TRUTH ratio is the same without removing the mean (bias included).
SYSTEMATIC: the rms over poses of each pose's mean error in predicted-std units, with the
sampling variance of that mean (spread^2 / n) removed: the fraction of a frame's error that the
next frames of the same view repeat (FrontendConfig covariance.systematic_fraction states it).

Raw registration: the registration alone on the same object cloud the front end registered, from
the same start: point-to-plane ICP (the front end's schedule) from the prior when there is one,
else FPFH + RANSAC global registration and then ICP. ``frame / raw`` is the whole front end's time
for the frame over that. The global registration runs with the RANSAC seed the frame used
(``FrameResult.global_seed``), so both make the same hypotheses and spend the same RANSAC time;
the frame's extra is segmentation, covariance, gating and, when the global result fails a gate,
the search over the other initial poses. RANSAC time varies several-fold between seeds on the
same cloud (duck: 37-223 ms), so with another seed the per-frame ratio mostly measures that
(reported as ``frame / raw, other seed``).
"""

from __future__ import annotations

import math
import time

import numpy as np

from estimator.frontend import registration as reg
from estimator.frontend.config import FrontendConfig
from estimator.frontend.core import FrontEnd
from messages.camera_model import DepthNoiseConfig
from messages.objects import load_object_model
from messages.se3 import adjoint, exp_se3, inv, log_se3
from robot_sim.depth_noise import apply_depth_noise
from tools.bench.frontend_common import nearest_symmetry, random_offset, render_pose

__all__ = ["CALIBRATION_LIMIT", "raw_registration_s", "run_calibration", "targets"]

CALIBRATION_LIMIT = 1.3  # spread ratio per axis within [1/1.3, 1.3]
FRAME_OVER_RAW_LIMIT = 1.5
CRB_LIMIT = 1.5
GLOBAL_SUCCESS_MIN = 0.95


def raw_registration_s(
    fe: FrontEnd, cluster_c: np.ndarray, T_co_init: np.ndarray | None, global_seed: int | None = None
) -> float:
    """Wall time (s) of the bare registration of ``cluster_c`` (see the module docstring): ICP
    from ``T_co_init``, or without one global registration with RANSAC seed ``global_seed`` (None:
    1, for a frame that ran none) first."""
    t0 = time.perf_counter()
    if T_co_init is None:
        T_co_init = fe.global_registration(cluster_c, 1 if global_seed is None else global_seed).T_co
    reg.refine_icp(cluster_c, fe.target, T_co_init, fe.cfg.icp)
    return time.perf_counter() - t0


def run_calibration(objects: list[str], n_poses: int, n_draws: int, seed: int, fcfg: FrontendConfig) -> dict:
    """Spread and truth ratios per object and axis (see the module docstring)."""
    noise = DepthNoiseConfig()
    out: dict = {}
    for oi, oid in enumerate(objects):
        fe = FrontEnd(fcfg, load_object_model(oid))
        z_spread, z_truth, dof, frames, accepted, per_pose = [], [], 0, 0, 0, []
        bias2, floor2 = [], []  # per pose: squared mean z, and its sampling variance (spread^2 / n)
        for k in range(n_poses):
            pose_seed = seed * 100003 + 50000 + 1000 * oi + k
            pose = render_pose(oid, pose_seed, xy_m=0.05)
            rng = np.random.default_rng(pose_seed)
            T_co_true = inv(pose.T_bc_true) @ pose.T_bo_true
            xis, sig = [], []
            for _ in range(n_draws):
                depth = apply_depth_noise(pose.depth_m, pose.cos_incidence, pose.K, noise, rng)
                ref = pose.T_bo_true @ exp_se3(random_offset(0.01, math.radians(5.0), rng))
                r = fe.process(depth, pose.K, pose.T_bc, pose.arm_q, pose.gripper_width_m, ref)
                frames += 1
                if not r.ok:
                    continue
                accepted += 1
                o = r.observation
                S = nearest_symmetry(T_co_true, o.T_co, tuple(fe.model.symmetries))
                A = adjoint(inv(S))
                xis.append(log_se3(inv(T_co_true) @ o.T_co @ S))
                sig.append(np.sqrt(np.clip(np.diag(A @ o.cov_co @ A.T), 1e-30, None)))
            if len(xis) < 3:
                continue
            xis, sig = np.array(xis), np.array(sig)
            z_spread.append((xis - xis.mean(axis=0)) / sig)
            z_truth.append(xis / sig)
            z = xis / sig
            bias2.append(z.mean(axis=0) ** 2)
            floor2.append(z.var(axis=0, ddof=1) / len(z))
            dof += len(xis) - 1
            per_pose.append(
                {
                    "pose_seed": pose_seed,
                    "n": len(xis),
                    "spread_ratio": (xis.std(axis=0, ddof=1) / np.sqrt((sig**2).mean(axis=0))).tolist(),
                    "bias_over_pred": (xis.mean(axis=0) / np.sqrt((sig**2).mean(axis=0))).tolist(),
                }
            )
        res: dict = {"frames": frames, "accepted": accepted, "poses": per_pose}
        if dof > 0:
            zs, zt = np.vstack(z_spread), np.vstack(z_truth)
            res["spread_ratio"] = np.sqrt((zs**2).sum(axis=0) / dof).tolist()
            res["truth_ratio"] = np.sqrt((zt**2).mean(axis=0)).tolist()
            # the per-pose mean error in units of the predicted std, its sampling noise removed:
            # what the frames of one view repeat (compare covariance.systematic_fraction)
            sysf = np.mean(bias2, axis=0) - np.mean(floor2, axis=0)
            res["systematic_fraction"] = np.sqrt(np.clip(sysf, 0.0, None)).tolist()
        out[oid] = res
    return out


def _row(name: str, measured: float | None, limit: str, ok: bool | None, detail: str) -> dict:
    return {"target": name, "measured": measured, "limit": limit, "ok": ok, "detail": detail}


def targets(conditions: list[dict], calibration: dict, symmetric: dict[str, bool]) -> list[dict]:
    """The issue's targets, measured (default noise for time and CRB; ``ok`` None = no data)."""
    rows = []
    for oid, cal in calibration.items():
        r = cal.get("spread_ratio")
        worst = None if r is None else max(max(r), 1.0 / min(r))
        rows.append(
            _row(
                f"covariance spread ratio per axis, {oid}",
                worst,
                f"within [1/{CALIBRATION_LIMIT}, {CALIBRATION_LIMIT}]",
                None if worst is None else worst <= CALIBRATION_LIMIT,
                "" if r is None else " ".join(f"{x:.2f}" for x in r),
            )
        )
    for c in conditions:
        a, oid = c["stats"], c["object"]
        if c["noise"] != "default":
            continue
        fr = a.get("median_frame_over_raw")
        rows.append(
            _row(
                f"frame / raw registration, {oid}, prior {c['offset']}",
                fr,
                f"<= {FRAME_OVER_RAW_LIMIT}",
                None if fr is None else fr <= FRAME_OVER_RAW_LIMIT,
                f"median frame {1e3 * a['median_total_s']:.1f} ms",
            )
        )
        eff = a.get("rms_error_over_crb")
        if eff and c["offset"] != "none":
            worst = max(v for v in eff if v is not None) if any(v is not None for v in eff) else None
            rows.append(
                _row(
                    f"single-shot rms error / rms CRB std, {oid}, prior {c['offset']}",
                    worst,
                    f"<= {CRB_LIMIT} per axis",
                    None if worst is None else worst <= CRB_LIMIT,
                    " ".join("-" if v is None else f"{v:.2f}" for v in eff)
                    + "; frames without a bound per axis "
                    + " ".join(str(n) for n in a.get("crb_unbounded_frames", [])),
                )
            )
    for c in conditions:
        if c["offset"] != "none" or c["noise"] != "default":
            continue
        oid, a = c["object"], c["stats"]
        sym = symmetric.get(oid, False)
        rows.append(
            _row(
                f"global registration success, {oid} ({'symmetric' if sym else 'non-symmetric'})",
                a["success_rate"],
                f">= {GLOBAL_SUCCESS_MIN:.0%} over {a['trials']} poses" + (" (required for non-symmetric)"),
                None if sym else a["success_rate"] >= GLOBAL_SUCCESS_MIN,
                f"{a['successes']}/{a['trials']}",
            )
        )
    return rows


def print_calibration(calibration: dict) -> None:
    print("\ncovariance calibration (default noise, prior 1cm/5deg, repeated noise draws per pose)")
    print(f"{'object':7s} {'frames':>6s} {'ok':>4s}  {'ratio':9s}  rx    ry    rz    tx    ty    tz")
    for oid, cal in calibration.items():
        for label, key in (
            ("spread", "spread_ratio"),
            ("truth", "truth_ratio"),
            ("system.", "systematic_fraction"),
        ):
            vals = cal.get(key)
            s = " ".join(f"{x:5.2f}" for x in vals) if vals else "  -"
            print(f"{oid:7s} {cal['frames']:6d} {cal['accepted']:4d}  {label:9s} {s}")
    print("spread = std of the draws about each pose's mean / predicted std; truth = rms error / predicted")
    print(
        "system. = rms over poses of each pose's mean error / predicted std, its sampling noise removed "
        "(the part a view repeats; front end covariance.systematic_fraction states it)"
    )


def print_targets(rows: list[dict]) -> None:
    print("\ntargets")
    for r in rows:
        m = "-" if r["measured"] is None else f"{r['measured']:.2f}"
        ok = {True: "PASS", False: "FAIL", None: "n/a"}[r["ok"]]
        print(f"  {ok:4s}  {r['target']:58s} {m:>6s}  ({r['limit']})  {r['detail']}")
