"""Output of ``posegrasp bench pick``: the progress bar, the table (one row per object plus the
total, the modes side by side) and the PNG, from :mod:`tools.bench.pick_stats` aggregates.

Columns per mode: successes/trials, success rate, Wilson 95 % interval (%), mean attempts, median
sim time from the executor's start to the verified place of the successful runs (s), and the
median error of the estimate the executor committed to at grasp time against truth (mm, deg,
modulo symmetry); then the failure classes of each mode.
"""

from __future__ import annotations

import sys
import typing

import numpy as np

__all__ = ["bar", "format_table", "print_table", "write_png"]

#: one mode's columns: (header, width)
_COLS = (("ok/n", 7), ("rate", 6), ("Wilson 95%", 13), ("att", 4), ("t s", 5), ("err mm", 6), ("err deg", 7))
_OBJ_W = 14


def bar(done: int, total: int, label: str, ok: dict, width: int = 30) -> str:
    """The progress line before each run: ``\\r[###...] done/total label — mode: k ok, ...``."""
    n = int(width * done / max(total, 1))
    oks = ", ".join(f"{m}: {k} ok" for m, k in ok.items())
    return f"\r[{'#' * n}{'.' * (width - n)}] {done}/{total} {label} — {oks}\x1b[K"


def _fmt(v, spec: str, width: int) -> str:
    return f"{'—':>{width}s}" if v is None else format(v, f"{width}{spec}")


def _cells(a: dict) -> str:
    n, ok = a["trials"], a["succeeded"]
    rate = "—" if a["success_rate"] is None else f"{100 * a['success_rate']:.1f}%"
    ci = "—" if not n else f"[{100 * a['wilson95'][0]:.1f}, {100 * a['wilson95'][1]:.1f}]"
    return " ".join(
        [
            f"{f'{ok}/{n}':>7s}",
            f"{rate:>6s}",
            f"{ci:>13s}",
            _fmt(a["attempts_mean"], ".2f", 4),
            _fmt(a["time_to_grasp_median_s"], ".1f", 5),
            _fmt(a["grasp_estimate_error_mm_median"], ".2f", 6),
            _fmt(a["grasp_estimate_error_deg_median"], ".2f", 7),
        ]
    )


def _fails(a: dict) -> str:
    if not a["trials"]:
        return "—"
    return ", ".join(f"{k} x{v}" for k, v in a["failure_classes"].items()) or "none"


def format_table(agg: dict, modes: typing.Sequence[str], per_object: dict | None = None) -> list[str]:
    """Lines of the table: a row per object of ``per_object`` (``{id: aggregate}``), then the total
    (``agg``), each mode's columns side by side, the failure classes last (``|`` between modes)."""
    block = sum(w for _, w in _COLS) + len(_COLS) - 1
    top = " " * _OBJ_W + " | ".join(f"{f' {m} ':-^{block}s}" for m in modes)
    head = f"{'object':<{_OBJ_W}s}" + " | ".join(" ".join(f"{h:>{w}s}" for h, w in _COLS) for _ in modes)
    head += "  failures (" + " | ".join(modes) + ")"
    lines = [top, head, "-" * len(head)]
    rows = [*(per_object or {}).items(), ("total", agg)]
    for k, (name, a) in enumerate(rows):
        if name == "total" and k:
            lines.append("-" * len(head))
        cells = " | ".join(_cells(a[m]) for m in modes)
        lines.append(f"{name[: _OBJ_W - 1]:<{_OBJ_W}s}{cells}  " + " | ".join(_fails(a[m]) for m in modes))
    return lines


def _detail_lines(agg: dict, modes: typing.Sequence[str]) -> list[str]:
    """Below the table, over all objects: paired counts, retries, the approach and the command's
    error against its prediction and the calibration split."""
    out = []
    if "paired" in agg:
        out.append("paired: " + ", ".join(f"{k} {v}" for k, v in agg["paired"].items()))
    src = sorted({s for m in modes for s in agg[m]["time_to_grasp_source"]})
    out.append(
        f"t s: median time to the verified place of the successful trials, from {', '.join(src) or 'n/a'}; "
        "err: median error of the estimate at grasp time (modulo symmetry); Wilson 95% in %"
    )
    for m in modes:
        rec = agg[m].get("recovered_attempt_failures")
        if rec:
            out.append(
                f"{m}: failed attempts the retry recovered: " + ", ".join(f"{k} x{v}" for k, v in rec.items())
            )
        r = agg[m].get("approach_measured_over_predicted_std")
        if r:
            out.append(f"{m}: approach error std measured / predicted [rx ry rz tx ty tz]: {r}")
        ce = agg[m].get("command_error_vs_truth")
        if ce:
            out.append(
                f"{m}: grasp command vs truth over {ce['n']} trials, std measured / predicted "
                f"[rx ry rz tx ty tz]: {ce['ratio']} (measured {ce['measured_std_mrad_mm']} mrad/mm), "
                f"ANEES/6 {ce['anees_over_6']}"
            )
            if ce.get("n_far_rotation"):
                out.append(
                    f"{m}: of those, {ce['n_far_rotation']} commands more than 0.5 rad off in rotation "
                    f"(the estimate on a near-symmetric pose of the object); without them measured "
                    f"{ce['measured_std_without_far_mrad_mm']} mrad/mm"
                )
        pc = agg[m].get("p_success_calibration")
        if pc:
            bins = "; ".join(
                f"[{lo:.2f}, {hi:.2f}]: {b['held']}/{b['n']} held, mean P {b['mean_p']:.3f}"
                for b in pc["bins"]
                for lo, hi in [b["p_range"]]
            )
            out.append(
                f"{m}: P(success) of {pc['n']} committed grasps, mean {pc['mean_p']:.3f}, held "
                f"{pc['held_fraction']:.3f}, Brier {pc['brier']:.4f} ({bins})"
            )
        sp = agg[m].get("command_error_calibration_split")
        if sp:
            out.append(
                f"{m}: of it (rms mrad/mm), the drawn calibration error explains "
                f"{sp['calibration_part_rms_mrad_mm']}, the rest (front end + fusion) is "
                f"{sp['rest_rms_mrad_mm']}"
            )
    return out


def print_table(agg: dict, modes: typing.Sequence[str], per_object: dict | None = None, out=None) -> None:
    """Print :func:`format_table` and the details over all objects to ``out`` (stdout)."""
    out = out or sys.stdout
    out.write("\n".join([*format_table(agg, modes, per_object), *_detail_lines(agg, modes)]) + "\n")


def _all_sim(agg: dict, modes: typing.Sequence[str]) -> bool:
    return all(src.startswith("executor") for m in modes for src in agg[m]["time_to_grasp_source"])


def write_png(path: str, agg: dict, modes: typing.Sequence[str], per_object: dict | None = None) -> None:
    """Success rate per object and in total, per mode, with Wilson 95% error bars; and a histogram
    of the time to the verified place."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [*(per_object or {}).items(), ("total", agg)]
    fig, (ax0, ax1) = plt.subplots(
        1, 2, figsize=(max(10.0, 4.0 + 0.55 * len(rows) * len(modes)), 4.4), width_ratios=[2, 1]
    )
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:red"]
    x = np.arange(len(rows))
    w = 0.8 / max(len(modes), 1)
    for j, (m, c) in enumerate(zip(modes, colours, strict=False)):
        rates = np.array([100 * (a[m]["success_rate"] or 0.0) for _, a in rows])
        lo = rates - np.array([100 * a[m]["wilson95"][0] for _, a in rows])
        hi = np.array([100 * a[m]["wilson95"][1] for _, a in rows]) - rates
        xs = x - 0.4 + w * (j + 0.5)
        ax0.bar(xs, rates, w, yerr=[np.maximum(lo, 0), np.maximum(hi, 0)], capsize=3, color=c, label=m)
        for xi, (_, a) in zip(xs, rows, strict=True):
            ax0.text(xi, 2, f"{a[m]['succeeded']}/{a[m]['trials']}", ha="center", fontsize=7, rotation=90)
    ax0.set_xticks(x, [name for name, _ in rows], rotation=45, ha="right")
    ax0.set_ylim(0, 105)
    ax0.set_ylabel("success rate (%), Wilson 95% interval")
    ax0.set_title("pick success per object and mode")
    ax0.legend(loc="lower right")
    allt = [t for m in modes for t in agg[m]["time_to_grasp_s"]]
    bins = np.linspace(min(allt), max(allt) + 1e-6, 21) if allt else 10
    for m, c in zip(modes, colours, strict=False):
        if agg[m]["time_to_grasp_s"]:
            ax1.hist(agg[m]["time_to_grasp_s"], bins=bins, alpha=0.55, color=c, label=m)
    ax1.set_xlabel("time to the verified place (sim s)" if _all_sim(agg, modes) else "time to place (s)")
    ax1.set_ylabel("successful trials")
    ax1.set_title("time to place, all objects")
    if allt:
        ax1.legend()
    fig.suptitle("posegrasp bench pick")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
