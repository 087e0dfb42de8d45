"""``posegrasp bench frontend``: accuracy, covariance calibration and speed of the ICP front end.

Frames come from the real simulator renderer (:class:`robot_sim.bullet_world.SimWorld`, raycast,
320x240 fixed camera): one world per random resting pose (seeded), rendered noise-free once,
then the simulator's own depth-noise model (:func:`robot_sim.depth_noise.apply_depth_noise`)
is applied per noise level. Each frame is processed by :class:`estimator.frontend.core.FrontEnd`
with no prior (global registration) and with priors ``T_bo_ref = T_bo_true @ exp_se3(xi)``
offset by a fixed size in a random direction.

Errors are ``xi = log_se3(inv(T_co_true) @ T_co_est S)`` ([rot rad, trans m], body frame of
the object, GTSAM order, the same as ``cov_co``), with S the object symmetry closest to the
truth (the covariance is moved to that representative too). The Cramer-Rao bound per axis is
:func:`tools.bench.frontend_crb.crb_std` of each frame (at the front end's ``pixel_stride``):
the surface's information at the TRUE pose under the configured axial + quantisation noise,
``inf`` on an axis only the silhouette constrains. The efficiency per axis is
``sqrt(mean xi^2) / sqrt(mean crb^2)`` over the successful frames with a finite bound on that
axis (1 = efficient); the frames without one are counted. The benchmark reads the ground truth;
the front end never does.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from estimator.frontend.config import FrontendConfig
from estimator.frontend.core import FrontEnd
from messages.camera_model import DepthNoiseConfig
from messages.objects import load_object_model
from messages.se3 import adjoint, exp_se3, inv, log_se3, pose_error
from robot_sim.depth_noise import apply_depth_noise
from tools.bench.frontend_calib import (
    print_calibration,
    print_targets,
    raw_registration_s,
    run_calibration,
    targets,
)
from tools.bench.frontend_common import Pose, nearest_symmetry, random_offset, render_pose
from tools.bench.frontend_crb import crb_std, dense_model
from tools.bench.machine import machine_info

__all__ = ["NOISE_LEVELS", "OFFSETS", "STAGES", "run_bench_frontend"]

_DEFAULT_NOISE = DepthNoiseConfig()
#: label -> depth noise of the simulated camera
NOISE_LEVELS: dict[str, DepthNoiseConfig] = {
    "perfect": DepthNoiseConfig.perfect(),
    "default": _DEFAULT_NOISE,
    "axial_x2": replace(
        _DEFAULT_NOISE,
        axial_sigma0_m=2.0 * _DEFAULT_NOISE.axial_sigma0_m,
        axial_k_per_m2=2.0 * _DEFAULT_NOISE.axial_k_per_m2,
    ),
}
#: (label, translation offset m, rotation offset rad); None = no prior (global registration)
OFFSETS: tuple[tuple[str, float | None, float | None], ...] = (
    ("none", None, None),
    ("1cm/5deg", 0.01, math.radians(5.0)),
    ("3cm/15deg", 0.03, math.radians(15.0)),
)
#: reported stage -> front-end timing keys summed into it
STAGES: dict[str, tuple[str, ...]] = {
    "back_projection": ("back_projection",),
    "segmentation": ("crop", "self_filter", "plane", "cluster"),
    "global": ("init", "init_resting"),
    "icp": ("icp", "icp_resting"),
    "covariance": ("covariance", "symmetry"),
}
SUCCESS_T_M = 0.005
SUCCESS_R_RAD = math.radians(5.0)
AXES = ("rx", "ry", "rz", "tx", "ty", "tz")


def _stage_times(timings: dict[str, float]) -> dict[str, float]:
    return {k: float(sum(timings.get(s, 0.0) for s in keys)) for k, keys in STAGES.items()}


def _run_frame(fe: FrontEnd, pose: Pose, depth: np.ndarray, T_bo_ref: np.ndarray | None) -> dict:
    """Process one frame; the error and predicted std when an observation came out."""
    t0 = time.perf_counter()
    r = fe.process(depth, pose.K, pose.T_bc, pose.arm_q, pose.gripper_width_m, T_bo_ref)
    total = time.perf_counter() - t0
    rec = {"ok": r.ok, "reason": r.reason_code, "total_s": total, "stages_s": _stage_times(r.timings_s)}
    if not r.ok:
        return rec
    T_init = None if T_bo_ref is None else inv(pose.T_bc) @ T_bo_ref
    raw_other = float("nan")
    try:
        raw = raw_registration_s(fe, r.cluster_points_c, T_init, r.global_seed)
        if T_init is None:  # the same cloud, another RANSAC seed (see bench_frontend_calib)
            raw_other = raw_registration_s(fe, r.cluster_points_c, None, (r.global_seed or 0) + 7919)
    except ValueError:  # too few points for global features: no raw figure
        raw = float("nan")
    rec.update(
        raw_s=raw,
        frame_over_raw=total / raw if raw > 0 else None,
        frame_over_raw_other_seed=total / raw_other if raw_other > 0 else None,
        used_roi=r.used_roi,
    )
    o = r.observation
    T_co_true = inv(pose.T_bc_true) @ pose.T_bo_true
    syms = tuple(fe.model.symmetries)
    S = nearest_symmetry(T_co_true, o.T_co, syms)
    A = adjoint(inv(S))
    cov = A @ o.cov_co @ A.T
    xi = log_se3(inv(T_co_true) @ o.T_co @ S)
    e_t, e_r = pose_error(pose.T_bo_true, pose.T_bc @ o.T_co, list(syms))
    rec.update(
        e_t_m=e_t,
        e_r_rad=e_r,
        success=bool(e_t <= SUCCESS_T_M and e_r <= SUCCESS_R_RAD),
        xi=xi.tolist(),
        pred_std=np.sqrt(np.clip(np.diag(cov), 0.0, None)).tolist(),
    )
    return rec


def _nanmed(x) -> float | None:
    x = np.asarray([v for v in x if v is not None and np.isfinite(v)], dtype=float)
    return float(np.median(x)) if len(x) else None


def _aggregate(recs: list[dict]) -> dict:
    """Per-condition figures (see the module docstring); None where undefined."""
    n = len(recs)
    good = [r for r in recs if r.get("success")]
    out: dict = {
        "trials": n,
        "accepted": sum(r["ok"] for r in recs),
        "successes": len(good),
        "success_rate": len(good) / n if n else 0.0,
        "rejections": {},
        "median_e_t_m": _nanmed(r["e_t_m"] for r in recs if r["ok"]),
        "median_e_r_rad": _nanmed(r["e_r_rad"] for r in recs if r["ok"]),
    }
    for r in recs:
        if not r["ok"]:
            out["rejections"][r["reason"]] = out["rejections"].get(r["reason"], 0) + 1
    crb = np.array([r["crb_std"] for r in recs], dtype=float)  # NaN: no bound on that axis
    out["mean_crb_std"] = (
        [None if not np.isfinite(v) else float(v) for v in np.nanmean(crb, axis=0)]
        if np.isfinite(crb).any()
        else None
    )
    if good:
        xi = np.array([r["xi"] for r in good])
        pred = np.array([r["pred_std"] for r in good])
        rms = np.sqrt(np.mean(xi**2, axis=0))
        mean_pred = pred.mean(axis=0)
        out["rms_error"] = rms.tolist()
        out["mean_error"] = xi.mean(axis=0).tolist()
        out["mean_pred_std"] = mean_pred.tolist()
        # per frame error over its own predicted std, rms over frames: 1 = calibrated, > 1
        # overconfident (rms error / mean std would mix frames whose std differs 10x: a box axis
        # only the silhouette holds against one its faces fix)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = xi / np.where(pred > 0, pred, np.nan)
        out["calibration_ratio"] = [
            float(np.sqrt(np.nanmean(z[:, k] ** 2))) if np.isfinite(z[:, k]).any() else 0.0 for k in range(6)
        ]
        c = np.array([r["crb_std"] for r in good], dtype=float)
        c_t, c_r = np.sqrt((c[:, 3:] ** 2).sum(1)), np.sqrt((c[:, :3] ** 2).sum(1))
        e_t = np.array([r["e_t_m"] for r in good])
        e_r = np.array([r["e_r_rad"] for r in good])
        bounded = np.isfinite(c) & (c > 0)  # per frame and axis
        with np.errstate(divide="ignore", invalid="ignore"):
            out["median_e_t_over_crb"] = _nanmed(e_t / np.where(np.isfinite(c_t) & (c_t > 0), c_t, np.nan))
            out["median_e_r_over_crb"] = _nanmed(e_r / np.where(np.isfinite(c_r) & (c_r > 0), c_r, np.nan))
        eff = []
        for k in range(6):
            m = bounded[:, k]
            eff.append(float(np.sqrt(np.mean(xi[m, k] ** 2) / np.mean(c[m, k] ** 2))) if m.any() else None)
        out["rms_error_over_crb"] = eff  # sqrt(mean xi^2 / mean crb^2) over the bounded frames
        out["crb_unbounded_frames"] = [int(np.sum(np.isnan(c[:, k]))) for k in range(6)]
    out["median_raw_s"] = _nanmed(r.get("raw_s") for r in recs if r["ok"])
    out["median_frame_over_raw"] = _nanmed(r.get("frame_over_raw") for r in recs if r["ok"])
    out["median_frame_over_raw_other_seed"] = _nanmed(
        r.get("frame_over_raw_other_seed") for r in recs if r["ok"]
    )
    out["median_stage_s"] = {k: float(np.median([r["stages_s"][k] for r in recs])) for k in STAGES}
    med_total = float(np.median([r["total_s"] for r in recs]))
    out["median_total_s"] = med_total
    out["fps"] = 1.0 / med_total if med_total > 0 else None
    return out


def _fmt(v: float | None, scale: float = 1.0, spec: str = "7.2f") -> str:
    return f"{v * scale:{spec}}" if v is not None and np.isfinite(v) else f"{'-':>{spec.split('.')[0]}}"


def _print_tables(conditions: list[dict]) -> None:
    h1 = (
        f"{'object':7s} {'noise':9s} {'prior':10s} {'n':>3s} {'succ%':>6s} {'e_t mm':>7s} {'e_r deg':>7s} "
        f"{'t/CRB':>7s} {'r/CRB':>7s}  calibration rms/pred  rx    ry    rz    tx    ty    tz"
    )
    print(h1)
    print("-" * len(h1))
    for c in conditions:
        a = c["stats"]
        cal = a.get("calibration_ratio")
        cal_s = " ".join(f"{x:5.2f}" for x in cal) if cal else "     -"
        print(
            f"{c['object']:7s} {c['noise']:9s} {c['offset']:10s} {a['trials']:3d} "
            f"{100 * a['success_rate']:6.1f} {_fmt(a['median_e_t_m'], 1e3)} "
            f"{_fmt(a['median_e_r_rad'], 180 / math.pi)} {_fmt(a.get('median_e_t_over_crb'))} "
            f"{_fmt(a.get('median_e_r_over_crb'))}  {'':21s}{cal_s}"
        )
    print()
    h2 = f"{'object':7s} {'noise':9s} {'prior':10s} " + " ".join(f"{s[:10]:>10s}" for s in STAGES)
    h2 += f" {'total ms':>9s} {'raw ms':>7s} {'frame/raw':>9s} {'seed 2':>6s} {'frames/s':>8s}"
    print(h2 + "   (median ms per stage; seed 2: frame/raw with another RANSAC seed for raw)")
    print("-" * len(h2))
    for c in conditions:
        a = c["stats"]
        st = " ".join(f"{1e3 * a['median_stage_s'][s]:10.1f}" for s in STAGES)
        print(
            f"{c['object']:7s} {c['noise']:9s} {c['offset']:10s} {st} "
            f"{1e3 * a['median_total_s']:9.1f} {_fmt(a.get('median_raw_s'), 1e3, '7.1f')} "
            f"{_fmt(a.get('median_frame_over_raw'), 1.0, '9.2f')} "
            f"{_fmt(a.get('median_frame_over_raw_other_seed'), 1.0, '6.2f')} {_fmt(a['fps'], 1.0, '8.2f')}"
        )


def _write_png(path: str, trials: list[dict]) -> None:
    """Scatter of |error| per axis against the predicted std (log-log), one panel for rotation and
    one for translation, coloured by noise level, with the lines |e| = std and |e| = 3 std."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8))
    colours = dict(zip(NOISE_LEVELS, ("tab:green", "tab:blue", "tab:red"), strict=True))
    panels = ((axes[0], slice(0, 3), 180 / math.pi, "deg"), (axes[1], slice(3, 6), 1e3, "mm"))
    for ax, sl, scale, unit in panels:
        lo, hi = np.inf, 0.0
        for noise, col in colours.items():
            rs = [r for r in trials if r.get("success") and r["noise"] == noise]
            if not rs:
                continue
            e = np.abs(np.array([r["xi"] for r in rs]))[:, sl].ravel() * scale
            s = np.array([r["pred_std"] for r in rs])[:, sl].ravel() * scale
            e = np.maximum(e, 1e-6 * scale)
            ax.scatter(s, e, s=10, alpha=0.6, color=col, label=noise)
            lo, hi = min(lo, s.min(), e.min()), max(hi, s.max(), e.max())
        if hi > 0:
            xs = np.array([lo, hi])
            ax.plot(xs, xs, "k-", lw=1, label="|error| = std")
            ax.plot(xs, 3 * xs, "k--", lw=1, label="|error| = 3 std")
            ax.set_xscale("log")
            ax.set_yscale("log")
        ax.set_xlabel(f"predicted std ({unit})")
        ax.set_ylabel(f"|error| per axis ({unit})")
        ax.set_title(("rotation" if sl.start == 0 else "translation") + " (successful trials, all axes)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("posegrasp bench frontend: error against predicted std (body frame of the object)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_bench_frontend(args) -> int:
    trials_n = args.trials if args.trials is not None else (2 if args.quick else 50)
    calib_poses = args.calib_poses if args.calib_poses is not None else (1 if args.quick else 8)
    calib_draws = args.calib_draws if args.calib_draws is not None else (4 if args.quick else 20)
    objects = list(args.objects or ["box_a", "duck"])
    seed = int(getattr(args, "seed", 0) or 0)
    fcfg = FrontendConfig()
    info = machine_info()
    print(f"posegrasp bench frontend — {info['cpus']} cpus, {info['cpu']}")
    print(
        f"{trials_n} random resting poses per object, 320x240 raycast depth, noise levels "
        f"{', '.join(NOISE_LEVELS)}, priors {', '.join(o[0] for o in OFFSETS)}; success = within "
        f"{1e3 * SUCCESS_T_M:.0f} mm / {math.degrees(SUCCESS_R_RAD):.0f} deg modulo symmetry"
    )
    sys.stdout.flush()
    trials: list[dict] = []
    t_run = time.perf_counter()
    frame_time = 0.0
    for oi, oid in enumerate(objects):
        fe = FrontEnd(fcfg, load_object_model(oid))
        dense = dense_model(fe.model)
        for k in range(trials_n):
            pose_seed = seed * 100003 + 1000 * oi + k
            pose = render_pose(oid, pose_seed, xy_m=0.05)
            rng = np.random.default_rng(pose_seed)
            T_co_true = inv(pose.T_bc_true) @ pose.T_bo_true
            if k == 0:  # warm-up (global features of the model are built on first use): not measured
                fe.process(pose.depth_m, pose.K, pose.T_bc, pose.arm_q, pose.gripper_width_m, None)
            for noise_name, ncfg in NOISE_LEVELS.items():
                depth = apply_depth_noise(pose.depth_m, pose.cos_incidence, pose.K, ncfg, rng)
                crb, n_px = crb_std(
                    pose.depth_m,
                    depth,
                    pose.cos_incidence,
                    pose.K,
                    T_co_true,
                    dense,
                    ncfg,
                    fcfg.pixel_stride,
                )
                for off_name, t_m, r_rad in OFFSETS:
                    ref = None
                    if t_m is not None:
                        ref = pose.T_bo_true @ exp_se3(random_offset(t_m, r_rad, rng))
                    rec = _run_frame(fe, pose, depth, ref)
                    frame_time += rec["total_s"]
                    rec.update(
                        object=oid,
                        noise=noise_name,
                        offset=off_name,
                        pose_seed=pose_seed,
                        crb_std=[float(x) if np.isfinite(x) else None for x in crb],  # None: unbounded
                        crb_pixels=n_px,
                    )
                    trials.append(rec)
        print(f"  {oid}: {trials_n} poses done ({time.perf_counter() - t_run:.0f} s)")
        sys.stdout.flush()
    conditions = []
    for oid in objects:
        for noise_name in NOISE_LEVELS:
            for off_name, _, _ in OFFSETS:
                recs = [
                    r for r in trials if (r["object"], r["noise"], r["offset"]) == (oid, noise_name, off_name)
                ]
                conditions.append(
                    {"object": oid, "noise": noise_name, "offset": off_name, "stats": _aggregate(recs)}
                )
    print(f"  calibration: {calib_poses} poses x {calib_draws} noise draws per object ...")
    sys.stdout.flush()
    calibration = run_calibration(objects, calib_poses, calib_draws, seed, fcfg)
    symmetric = {o: load_object_model(o).symmetry != "none" for o in objects}
    target_rows = targets(conditions, calibration, symmetric)
    print()
    _print_tables(conditions)
    print_calibration(calibration)
    print_targets(target_rows)
    sustained = len(trials) / frame_time if frame_time > 0 else 0.0
    print(
        f"\nsustained: {len(trials)} frames in {frame_time:.1f} s of front-end time "
        f"= {sustained:.2f} frames/s"
    )
    print(
        "calibration ratio = rms over frames of error / that frame's predicted std per body axis (1 = "
        "calibrated, < 1 conservative); t/CRB, r/CRB = median error norm / Cramer-Rao std norm (perfect: "
        "no bound)"
    )
    out = {
        "bench": "frontend",
        "machine": info,
        "settings": {
            "trials_per_object": trials_n,
            "objects": objects,
            "seed": seed,
            "noise_levels": list(NOISE_LEVELS),
            "offsets": [{"label": a, "t_m": b, "r_rad": c} for a, b, c in OFFSETS],
            "success_t_m": SUCCESS_T_M,
            "success_r_rad": SUCCESS_R_RAD,
            "axes": list(AXES),
            "stages": {k: list(v) for k, v in STAGES.items()},
            "calibration_poses": calib_poses,
            "calibration_draws": calib_draws,
        },
        "sustained_fps": sustained,
        "wall_s": time.perf_counter() - t_run,
        "conditions": conditions,
        "calibration": calibration,
        "targets": target_rows,
        "trials": trials,
    }
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {args.json}")
    if args.png:
        _write_png(args.png, trials)
        print(f"wrote {args.png}")
    return 0
