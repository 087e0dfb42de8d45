"""``posegrasp bench backend``: accuracy, consistency and speed of the factor-graph back end.

Synthetic observation streams with known truth (seeded): per run a true T_bo (random yaw and
position on the table), observations from three cameras (T_bc looking at the object, each with
its extrinsic covariance cov_bc) made exactly as the back end models them,

    T_co = inv(T_bc Exp(eta)) T_bo Exp(xi),   eta ~ N(0, cov_bc),  xi ~ N(0, cov_co),

with a fresh anisotropic cov_co per observation (per-axis sigma_t 1-2 mm, sigma_r 0.3-1 deg,
rotated at random). A fraction of the observations (0%, 10%, 30%) are gross outliers: T_co moved
2-10 cm and turned 10-90 deg about random axes, reported with an ordinary covariance.

Methods on the same streams: the back end (``FusionCore``) as configured by default and with
other kernels/no gate, a filterpy Kalman filter (error state on SE(3), with and without a
chi2 gate), the naive SE(3) mean, and batch GNC (reference). Errors xi = Log(T_hat^-1 T_true)
([rot, trans], body frame). The Cramer-Rao bound of N independent Gaussian observations is
inv(sum_i inv(Sigma_i)) over the inliers (an oracle that knows them). NEES = xi^T P^-1 xi;
ANEES/6 over M runs is tested against the 99% band of chi2(6M)/(6M).
Per-update time: wall time of the iSAM2 update + marginal (the core's injected timer) and of
the whole ``add_observation`` at 10 ... 10,000 observations of one object, fixed lag vs the
full graph. Times are wall clock on a shared machine.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time

import numpy as np
from scipy.stats import chi2

from estimator.backend.config import BackendConfig
from estimator.backend.core import FusionCore, gnc_fuse, log_map
from estimator.backend.synthetic import Stream, make_stream
from messages.se3 import exp_se3, inv
from tools.bench.machine import machine_info

__all__ = ["run_bench_backend", "METHODS", "object_scaling"]

OUTLIER_LEVELS = (0.0, 0.1, 0.3)
CHECKPOINTS = (1, 2, 3, 5, 10, 20, 50, 100, 200, 500, 1000)
TIMING_NS = (10, 100, 1000, 10000)
GATE_P = 0.999
#: name -> BackendConfig overrides (None: a baseline, not FusionCore)
METHODS: dict[str, dict | None] = {
    "fusion": {},  # the default configuration
    "fusion_cauchy": {"robust_kernel": "cauchy"},
    "isam2_gauss": {"robust_kernel": "none", "gate_enabled": False, "bootstrap_gnc": False},
    "isam2_cauchy": {"robust_kernel": "cauchy", "gate_enabled": False, "bootstrap_gnc": False},
    "isam2_huber": {"robust_kernel": "huber", "gate_enabled": False, "bootstrap_gnc": False},
    "kf": None,
    "kf_gated": None,
    "mean": None,
    "gnc_batch": None,
}


# ---------------------------------------------------------------- baselines
class _KF:
    """filterpy KalmanFilter on the error state xi of T = T_ref Exp(xi) (static pose, Q = 0),
    re-centred after each update (multiplicative/error-state KF). Optional chi2 gate."""

    def __init__(self, gated: bool):
        self.gated, self.T_ref, self.kf = gated, None, None
        self.gate = chi2.ppf(GATE_P, 6)

    def add(self, T: np.ndarray, cov: np.ndarray) -> None:
        from filterpy.kalman import KalmanFilter

        if self.kf is None:
            self.kf = KalmanFilter(dim_x=6, dim_z=6)
            self.kf.x, self.kf.P, self.kf.Q = np.zeros(6), cov.copy(), np.zeros((6, 6))
            self.kf.F, self.kf.H = np.eye(6), np.eye(6)
            self.T_ref = T
            return
        z = log_map(inv(self.T_ref) @ T)
        if self.gated and z @ np.linalg.solve(self.kf.P + cov, z) > self.gate:
            return
        self.kf.predict()
        self.kf.update(z, R=cov)
        self.T_ref = self.T_ref @ exp_se3(self.kf.x)
        self.kf.x = np.zeros(6)

    def estimate(self):
        return self.T_ref, self.kf.P


def _se3_mean(Ts: list[np.ndarray], covs: list[np.ndarray], iters: int = 3):
    """Unweighted mean: average the tangent vectors at the current mean, re-centre, iterate.
    Covariance sum(Sigma_i) / N^2 (independent observations, equal weights)."""
    M = Ts[0]
    for _ in range(iters):
        M = M @ exp_se3(np.mean([log_map(inv(M) @ T) for T in Ts], axis=0))
    return M, np.sum(covs, axis=0) / len(Ts) ** 2


# ---------------------------------------------------------------- Monte Carlo
def _errors(T_hat, P, T_true) -> tuple[float, float, float]:
    e = log_map(inv(T_hat) @ T_true)
    nees = float(e @ np.linalg.solve(P, e)) if P is not None else float("nan")
    return float(np.linalg.norm(e[3:])), float(np.linalg.norm(e[:3])), nees


def _run_one(s: Stream, checkpoints: tuple[int, ...]) -> dict:
    """{method: {N: (e_t m, e_r rad, nees)}} plus the CRB traces at each N."""
    out = {m: {} for m in METHODS}
    cps = set(checkpoints)
    for name, over in METHODS.items():
        if over is None:
            continue
        core = FusionCore(dataclasses.replace(BackendConfig(), **over))
        for k, o in enumerate(s.obs, start=1):
            core.add_observation(o)
            if k in cps:
                e = core.estimate("obj")
                out[name][k] = _errors(e.T_bo, e.cov_bo, s.T_bo)
    for name, gated in (("kf", False), ("kf_gated", True)):
        kf = _KF(gated)
        for k, (T, C) in enumerate(zip(s.T_meas, s.cov_meas, strict=True), start=1):
            kf.add(T, C)
            if k in cps:
                out[name][k] = _errors(*kf.estimate(), s.T_bo)
    crb = {}
    for n in checkpoints:
        out["mean"][n] = _errors(*_se3_mean(s.T_meas[:n], s.cov_meas[:n]), s.T_bo)
        T, P, _ = gnc_fuse(s.T_meas[:n], s.cov_meas[:n], GATE_P)
        out["gnc_batch"][n] = _errors(T, P, s.T_bo)
        infos = [np.linalg.inv(C) for C, ok in zip(s.cov_meas[:n], s.inlier[:n], strict=True) if ok]
        C = np.linalg.inv(np.sum(infos, axis=0)) if infos else np.full((6, 6), np.nan)
        crb[n] = (float(np.trace(C[3:, 3:])), float(np.trace(C[:3, :3])))
    out["crb"] = crb
    return out


def _summarise(runs: list[dict], checkpoints) -> dict:
    res = {}
    for m in METHODS:
        res[m] = {}
        for n in checkpoints:
            a = np.array([r[m][n] for r in runs])
            crb = np.array([r["crb"][n] for r in runs])
            ok = np.isfinite(crb[:, 0])
            nees = a[:, 2][np.isfinite(a[:, 2])]
            M = len(nees)
            rms_t, rms_r = float(np.sqrt(np.mean(a[:, 0] ** 2))), float(np.sqrt(np.mean(a[:, 1] ** 2)))
            crb_t = float(np.sqrt(np.mean(crb[ok, 0]))) if ok.any() else float("nan")
            crb_r = float(np.sqrt(np.mean(crb[ok, 1]))) if ok.any() else float("nan")
            lo, hi = (chi2.ppf(0.005, 6 * M) / (6 * M), chi2.ppf(0.995, 6 * M) / (6 * M)) if M else (0, 0)
            res[m][n] = {
                "rms_t_mm": 1e3 * rms_t,
                "rms_r_deg": math.degrees(rms_r),
                "median_t_mm": 1e3 * float(np.median(a[:, 0])),
                "crb_t_mm": 1e3 * crb_t,
                "crb_r_deg": math.degrees(crb_r),
                "ratio_t": rms_t / crb_t if crb_t > 0 else float("nan"),
                "ratio_r": rms_r / crb_r if crb_r > 0 else float("nan"),
                "anees_over_6": float(np.mean(nees)) / 6 if M else float("nan"),
                "anees_band": [float(lo), float(hi)],
                "anees_in_band": bool(M and lo <= np.mean(nees) / 6 <= hi),
                "coverage95": float(np.mean(nees < chi2.ppf(0.95, 6))) if M else float("nan"),
                "cov_available": M / len(runs),
            }
    return res


def monte_carlo(runs: int, n_max: int, seed: int) -> dict:
    cps = tuple(n for n in CHECKPOINTS if n <= n_max)
    out = {}
    for li, p in enumerate(OUTLIER_LEVELS):
        streams = [make_stream(np.random.default_rng([seed, li, r]), n_max, p) for r in range(runs)]
        out[f"{round(100 * p)}%"] = _summarise([_run_one(s, cps) for s in streams], cps)
    return out


def calibration_consistency(runs: int, n: int, seed: int) -> dict:
    """ANEES/6 and rms error of the fused estimate after ``n`` outlier-free observations when each
    camera's calibration error is one fixed offset, fused with calibration_model "common" (the
    default) and "independent" (every frame's as if drawn anew)."""
    streams = [
        make_stream(np.random.default_rng([seed, 99, r]), n, 0.0, shared_calibration=True)
        for r in range(runs)
    ]
    lo, hi = chi2.ppf(0.005, 6 * runs) / (6 * runs), chi2.ppf(0.995, 6 * runs) / (6 * runs)
    out = {"runs": runs, "n": n, "anees_band": [float(lo), float(hi)]}
    for model in ("common", "independent"):
        errs = []
        for s in streams:
            core = FusionCore(dataclasses.replace(BackendConfig(), calibration_model=model))
            for o in s.obs:
                core.add_observation(o)
            e = core.estimate("obj")
            errs.append(_errors(e.T_bo, e.cov_bo, s.T_bo))
        a = np.array(errs)
        out[model] = {
            "anees_over_6": float(np.nanmean(a[:, 2])) / 6,
            "rms_t_mm": 1e3 * float(np.sqrt(np.mean(a[:, 0] ** 2))),
            "rms_r_deg": math.degrees(float(np.sqrt(np.mean(a[:, 1] ** 2)))),
        }
    return out


# ---------------------------------------------------------------- timing
def timing(ns: tuple[int, ...], repeats: int, seed: int, full_graph_max: int) -> dict:
    """Median per-update time over updates (n/2, n] of outlier-free streams of n observations
    (enough streams for >= 200 samples, at least ``repeats`` below 10,000). The full graph (no
    fixed lag) only up to ``full_graph_max``: its update time grows with n. All streams are
    interleaved in proportion to their length, so a change of machine load hits every n alike."""
    jobs = []
    for label, cfg, n_cap in (
        ("fixed_lag", BackendConfig(), max(ns)),
        ("full_graph", BackendConfig(window_factors=0), full_graph_max),
    ):
        for n in (n for n in ns if n <= n_cap):
            for r in range(max(repeats if n < 10_000 else 1, math.ceil(200 / (n - n // 2)))):
                s = make_stream(np.random.default_rng([seed, 99, n, r]), n, 0.0)
                core = FusionCore(cfg, timer=time.perf_counter)
                jobs.append({"label": label, "n": n, "core": core, "obs": s.obs, "um": [], "add": []})
    for _, i, j in sorted(
        ((j + 1) / len(job["obs"]), i, j) for i, job in enumerate(jobs) for j in range(job["n"])
    ):
        job = jobs[i]
        t0 = time.perf_counter()
        job["core"].add_observation(job["obs"][j])
        job["add"].append(time.perf_counter() - t0)
        t = job["core"].timing  # empty for a gated observation (no update)
        job["um"].append(t["update_s"] + t["marginal_s"] if "update_s" in t else np.nan)
    out = {}
    for label in ("fixed_lag", "full_graph"):
        out[label] = {}
        for n in ns:
            recs = [jb for jb in jobs if jb["label"] == label and jb["n"] == n]
            if not recs:
                continue
            um = np.concatenate([jb["um"][n // 2 :] for jb in recs])
            ad = np.concatenate([jb["add"][n // 2 :] for jb in recs])
            out[label][n] = {
                "update_marginal_median_us": 1e6 * float(np.nanmedian(um)),
                "update_marginal_p90_us": 1e6 * float(np.nanpercentile(um, 90)),
                "add_observation_median_us": 1e6 * float(np.median(ad)),
                "factors_held": recs[0]["core"].graph_size("obj"),
                "core_replay_s": float(np.mean([np.sum(jb["add"]) for jb in recs])),
                "streams": len(recs),
            }
    kf_s = make_stream(np.random.default_rng([seed, 98]), 1000, 0.0)
    kf, t = _KF(True), []
    for T, C in zip(kf_s.T_meas, kf_s.cov_meas, strict=True):
        t0 = time.perf_counter()
        kf.add(T, C)
        t.append(time.perf_counter() - t0)
    out["kf_gated_median_us"] = 1e6 * float(np.median(t[1:]))
    return out


OBJECT_COUNTS = (1, 6, 20)


def _scaling_one(n_objects: int, n_per_object: int, seed: int) -> dict:
    """One core fusing ``n_objects`` objects, their observation streams interleaved round-robin
    (one object's observation after another's, stamps rising): the per-update time (update +
    marginal, updates of the second half of every stream) and the resident memory the process
    grew by (``/proc/self/statm``; run in a fresh process so that nothing else has grown it)."""
    rss0 = _rss_bytes()
    streams = [
        make_stream(np.random.default_rng([seed, 97, n_objects, i]), n_per_object, 0.1)
        for i in range(n_objects)
    ]
    core = FusionCore(BackendConfig(), timer=time.perf_counter)
    um: list[float] = []
    for j in range(n_per_object):
        for i, st in enumerate(streams):
            o = dataclasses.replace(st.obs[j], object_id=f"obj{i}", stamp_s=0.1 * (j * n_objects + i))
            core.add_observation(o)
            t = core.timing
            if j >= n_per_object // 2 and "update_s" in t:
                um.append(t["update_s"] + t["marginal_s"])
    return {
        "objects": n_objects,
        "observations_per_object": n_per_object,
        "update_marginal_median_us": 1e6 * float(np.median(um)),
        "update_marginal_p90_us": 1e6 * float(np.percentile(um, 90)),
        "factors_held_per_object": max(core.graph_size(f"obj{i}") for i in range(n_objects)),
        "rss_growth_mib": (_rss_bytes() - rss0) / 2**20,
    }


def _rss_bytes() -> int:
    """This process's resident set size (bytes; Linux ``/proc/self/statm``)."""
    import os

    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def object_scaling(counts: tuple[int, ...], n_per_object: int, seed: int) -> list[dict]:
    """:func:`_scaling_one` for each object count, each in its own fresh process (spawned, one
    after the other)."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    out = []
    for n in counts:
        with ctx.Pool(1) as pool:
            out.append(pool.apply(_scaling_one, (n, n_per_object, seed)))
    return out


# ---------------------------------------------------------------- targets, output
def targets(mc: dict, tm: dict) -> dict:
    """The issue's targets, each with its numbers and whether it is met."""
    f0 = mc["0%"]["fusion"]
    ns = [n for n in f0 if n >= 10]
    worst = max(max(f0[n]["ratio_t"], f0[n]["ratio_r"]) for n in ns)
    n50 = 50 if 50 in mc["10%"]["fusion"] else max(mc["10%"]["fusion"])
    f10 = mc["10%"]["fusion"][n50]["rms_t_mm"]
    better = {m: mc["10%"][m][n50]["rms_t_mm"] / f10 for m in ("kf", "mean")}
    anees = {lvl: {n: mc[lvl]["fusion"][n]["anees_in_band"] for n in ns} for lvl in mc}
    um = {n: r["update_marginal_median_us"] for n, r in tm["fixed_lag"].items()}
    return {
        "error_vs_crb": {"max_ratio_N>=10": worst, "target": 1.1, "met": bool(worst <= 1.1)},
        "outliers_10pct_vs_baselines": {
            "N": n50,
            "fusion_rms_t_mm": f10,
            "times_better": better,
            "target": 3.0,
            "met": bool(min(better.values()) >= 3.0),
        },
        "anees_in_99pct_band": {
            "per_level_and_N": anees,
            "met": all(all(v.values()) for v in anees.values()),
        },
        "per_update_time": {
            "median_us": um,
            "max_us": max(um.values()),
            "flatness": max(um.values()) / min(um.values()),
            "target_us": 100.0,
            "target_flatness": 1.5,
            "met": bool(max(um.values()) <= 100.0 and max(um.values()) / min(um.values()) <= 1.5),
        },
    }


def _print_tables(mc: dict, tm: dict, tg: dict, out=sys.stdout) -> None:
    w = out.write
    w("\nerror vs CRB (RMS over runs; ratio = RMS / CRB), NEES (ANEES/6 in [lo, hi] = 99% band)\n")
    w(
        f"{'level':>5} {'method':<14} {'N':>4} {'t mm':>8} {'crb':>6} {'ratio':>6} {'r deg':>7} {'ratio':>6} "
        f"{'ANEES/6':>8} {'band':>13} {'cov95':>6}\n"
    )
    for lvl, by_m in mc.items():
        for m, by_n in by_m.items():
            for n in sorted({n for n in (10, 50) if n in by_n} | {max(by_n)}):
                r = by_n[n]
                band = "[{:.2f},{:.2f}]{}".format(*r["anees_band"], "*" if r["anees_in_band"] else " ")
                w(
                    f"{lvl:>5} {m:<14} {n:>4} {r['rms_t_mm']:8.3f} {r['crb_t_mm']:6.3f} {r['ratio_t']:6.2f} "
                    f"{r['rms_r_deg']:7.3f} {r['ratio_r']:6.2f} {r['anees_over_6']:8.2f} {band:>13} "
                    f"{r['coverage95']:6.2f}\n"
                )
    w("\nper-update time, one object (median over updates (N/2, N]; wall clock, shared machine)\n")
    w(
        f"{'graph':<11} {'N':>6} {'upd+marg us':>12} {'p90 us':>8} {'add_obs us':>11} "
        f"{'factors':>8} {'replay s':>9}\n"
    )
    for label in ("fixed_lag", "full_graph"):
        for n, r in tm[label].items():
            w(
                f"{label:<11} {n:>6} {r['update_marginal_median_us']:12.1f} "
                f"{r['update_marginal_p90_us']:8.1f} "
                f"{r['add_observation_median_us']:11.1f} {r['factors_held']:>8} {r['core_replay_s']:9.3f}\n"
            )
    w(f"filterpy KF (gated), median per update: {tm['kf_gated_median_us']:.1f} us\n\ntargets:\n")
    for k, v in tg.items():
        w(f"  {k:<30} {'MET' if v['met'] else 'NOT MET'}\n")


def _write_png(path: str, mc: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(mc), figsize=(5 * len(mc), 8), squeeze=False)
    for j, (lvl, by_m) in enumerate(mc.items()):
        for i, (key, crb_key, unit) in enumerate(
            (("rms_t_mm", "crb_t_mm", "mm"), ("rms_r_deg", "crb_r_deg", "deg"))
        ):
            ax = axes[i][j]
            for m, by_n in by_m.items():
                ns = sorted(by_n)
                ax.loglog(ns, [by_n[n][key] for n in ns], "o-" if m == "fusion" else ".-", label=m, lw=1.2)
            ns = sorted(by_m["fusion"])
            ax.loglog(ns, [by_m["fusion"][n][crb_key] for n in ns], "k--", label="CRB (inliers)", lw=2)
            ax.set_title(f"{lvl} outliers: {'translation' if i == 0 else 'rotation'}")
            ax.set_xlabel("observations N")
            ax.set_ylabel(f"RMS error ({unit})")
            ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


RECOVERY_NS = (100, 1000, 10000)


def recovery(ns, seed: int) -> list[dict]:
    """Time to recover after a kill: a crash-safe log of n observations is replayed by a fresh
    ``posegrasp backend`` process (spawn -> first estimate), and in-process (read + replay)."""
    import tempfile

    from tools.bench.recovery import replay_seconds, time_to_recover, write_synthetic_log

    out = []
    print("\nrecovery after a kill (log of N observations; process: spawn -> first estimate)")
    print(f"{'N':>6s} {'read s':>8s} {'replay s':>9s} {'process s':>10s}")
    for n in ns:
        with tempfile.TemporaryDirectory() as d:
            write_synthetic_log(d, n, seed)
            inproc = replay_seconds(d)
            proc = time_to_recover(d)
        row = {"observations": n, **{k: v for k, v in inproc.items() if k != "observations"}, **proc}
        out.append(row)
        print(f"{n:6d} {row['read_s']:8.3f} {row['replay_s']:9.2f} {row['restart_s']:10.2f}")
    return out


def run_bench_backend(args) -> int:
    quick = bool(getattr(args, "quick", False))
    runs = args.runs or (10 if quick else 100)
    n_max = args.n_max or (20 if quick else 100)
    t0 = time.perf_counter()
    mc = monte_carlo(runs, n_max, args.seed)
    cal = calibration_consistency(runs, n_max, args.seed)
    t_mc = time.perf_counter() - t0
    tm = timing(TIMING_NS[:3] if quick else TIMING_NS, 1 if quick else 3, args.seed, 100 if quick else 1000)
    tg = targets(mc, tm)
    _print_tables(mc, tm, tg)
    print(
        f"\nfixed calibration offsets (drawn once per camera and run), {cal['runs']} runs x {cal['n']} "
        f"observations: ANEES/6 {cal['common']['anees_over_6']:.2f} with calibration_model common, "
        f"{cal['independent']['anees_over_6']:.2f} independent (99% band "
        f"[{cal['anees_band'][0]:.2f}, {cal['anees_band'][1]:.2f}]); rms error "
        f"{cal['common']['rms_t_mm']:.2f} mm / {cal['common']['rms_r_deg']:.3f} deg"
    )
    t_rec = time.perf_counter()
    rec = recovery(RECOVERY_NS[:1] if quick else RECOVERY_NS, args.seed)
    t_sc = time.perf_counter()
    sc = object_scaling(OBJECT_COUNTS[:2] if quick else OBJECT_COUNTS, 50 if quick else 500, args.seed)
    print(
        "\nobjects in one back end (streams interleaved, 10% outliers; median over each stream's second half)"
    )
    head = (("objects", 7), ("obs/object", 10), ("upd+marg us", 12), ("p90 us", 8), ("factors/obj", 11))
    print(" ".join(f"{h:>{w}}" for h, w in head) + f" {'RSS +MiB':>9}")
    for r in sc:
        print(
            f"{r['objects']:>7} {r['observations_per_object']:>10} {r['update_marginal_median_us']:12.1f} "
            f"{r['update_marginal_p90_us']:8.1f} {r['factors_held_per_object']:>11} "
            f"{r['rss_growth_mib']:9.1f}"
        )
    print(
        f"\nwall time: Monte Carlo {t_mc:.1f} s, timing {t_rec - t0 - t_mc:.1f} s, "
        f"recovery {t_sc - t_rec:.1f} s, objects {time.perf_counter() - t_sc:.1f} s"
    )
    data = {
        "bench": "backend",
        "machine": machine_info(),
        "settings": {
            "runs": runs,
            "n_max": n_max,
            "seed": args.seed,
            "quick": quick,
            "outlier_levels": list(OUTLIER_LEVELS),
            "gate_probability": GATE_P,
            "config": dataclasses.asdict(BackendConfig()),
            "methods": {m: v for m, v in METHODS.items()},
        },
        "monte_carlo": mc,
        "calibration_consistency": cal,
        "timing": tm,
        "targets": tg,
        "recovery": rec,
        "object_scaling": sc,
        "wall_s": time.perf_counter() - t0,
    }
    if args.json:
        with open(args.json, "w") as f:
            json.dump(data, f, indent=1, default=_jsonable)
        print(f"wrote {args.json}")
    if args.png:
        _write_png(args.png, mc)
        print(f"wrote {args.png}")
    return 0


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")
