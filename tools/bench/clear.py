"""``posegrasp bench clear``: randomized cluttered tables cleared through the real processes.

Each scene (seeded by ``--seed`` and its index, independent of the number of scenes) draws K
objects, K uniform in [``--min-objects``, ``--max-objects``] (at most the models available), from
the object models (every model on the search path, or ``--objects``), each at a uniform spot of
the clutter region with a uniform yaw and a resting face the simulator draws, and a spawn
clearance: 0 in half the scenes (objects may touch), 3 cm in the others. One run =
``posegrasp up`` with ``[executor] task = "clear"`` (:mod:`tools.bench.pick_run`), its
``up --timeout-s`` ``--timeout-per-object-s`` x K + 60 s.

Per scene: the fraction of its objects placed, each object's result and the sim time its pick
took, and the disturbances: objects other than the one being picked that moved more than 1 cm
meanwhile (``sim/truth``, :func:`tools.evaluation.disturbed`). In total: objects placed, per
object model its success rate (Wilson 95 %), the picks with a disturbance. Units: m, rad, s.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from runtime.config import ConfigError, dumps_toml
from tools.bench.pick import PlacementError, select_objects, validate_config
from tools.bench.pick_report import bar
from tools.bench.pick_run import run_interruptible, run_trial
from tools.bench.pick_stats import wilson_interval

__all__ = ["aggregate_clear", "run_bench_clear", "scene_config", "scene_params"]

#: the clutter region objects are spawned in (x_min, x_max, y_min, y_max; m, frame b): in reach and
#: in the fixed camera's view, clear of the default place region (y <= -0.30)
REGION_XY_M = (0.34, 0.70, -0.18, 0.22)
CLEARANCES_M = (0.0, 0.03)
TIMEOUT_BASE_S = 60.0


def scene_params(index: int, seed: int, objects: tuple[str, ...], k_range: tuple[int, int]) -> dict:
    """The randomized parameters of scene ``index`` (independent of the number of scenes)."""
    rng = np.random.default_rng([int(seed), 7, int(index)])
    lo, hi = min(k_range[0], len(objects)), min(k_range[1], len(objects))
    k = int(rng.integers(lo, hi + 1))
    chosen = [str(objects[i]) for i in rng.permutation(len(objects))[:k]]
    return {
        "scene": int(index),
        "objects": chosen,
        "spawn_clearance_m": float(CLEARANCES_M[int(rng.integers(len(CLEARANCES_M)))]),
        "sim_seed": int(rng.integers(0, 2**31 - 1)),
    }


def scene_config(params: dict, real_time_factor: float, objects_dirs: list[str]) -> dict:
    """TOML data of one scene's run: every object in the clutter region (the first the target),
    the task "clear"."""
    spawns = [
        {"object_id": oid, "region_xy_m": list(REGION_XY_M), "random_yaw": True, "random_face": True}
        for oid in params["objects"]
    ]
    scenario = {
        "seed": params["sim_seed"],
        "spawn_clearance_m": params["spawn_clearance_m"],
        "target_object_id": params["objects"][0],
        "objects": spawns,
    }
    if objects_dirs:
        scenario["objects_dirs"] = list(objects_dirs)
    return {
        "scenario": scenario,
        "sim": {"real_time_factor": real_time_factor},
        "executor": {"task": "clear"},
    }


def aggregate_clear(records: list[dict]) -> dict:
    """Totals and per object model over the scenes run (``records``: {"params", "summary"})."""
    per: dict[str, dict] = {}
    placed = total = picks_disturbed = picks = 0
    for r in records:
        objs = r["summary"].get("objects") or {}
        dist = r["summary"].get("disturbances") or []
        during = {d["during"] for d in dist}
        for oid in r["params"]["objects"]:
            o = objs.get(oid, {"result": "not_reached", "sim_s": None})
            a = per.setdefault(oid, {"scenes": 0, "placed": 0, "sim_s": [], "failures": {}})
            a["scenes"] += 1
            total += 1
            if o.get("result") == "placed":
                a["placed"] += 1
                placed += 1
            else:
                why = (o.get("reason") or o.get("result") or "?").split(":")[0]
                a["failures"][why] = a["failures"].get(why, 0) + 1
            if o.get("sim_s") is not None:
                a["sim_s"].append(o["sim_s"])
            if oid in objs:
                picks += 1
                picks_disturbed += oid in during
    for a in per.values():
        lo, hi = wilson_interval(a["placed"], a["scenes"])
        a["success_rate"] = round(a["placed"] / a["scenes"], 4) if a["scenes"] else None
        a["wilson95"] = [round(lo, 4), round(hi, 4)]
        a["sim_s_median"] = round(float(np.median(a["sim_s"])), 2) if a["sim_s"] else None
    lo, hi = wilson_interval(placed, total)
    return {
        "scenes": len(records),
        "objects": total,
        "placed": placed,
        "placed_fraction": round(placed / total, 4) if total else None,
        "wilson95": [round(lo, 4), round(hi, 4)],
        "picks": picks,
        "picks_with_disturbance": picks_disturbed,
        "disturbance_fraction": round(picks_disturbed / picks, 4) if picks else None,
        "scenes_fully_cleared": sum(
            all(
                (r["summary"].get("objects") or {}).get(o, {}).get("result") == "placed"
                for o in r["params"]["objects"]
            )
            for r in records
        ),
        "per_object": dict(sorted(per.items())),
    }


def _table(records: list[dict], agg: dict, out=None) -> None:
    w = (out or sys.stdout).write
    w(f"\n{'scene':>5} {'objects':>7} {'placed':>6} {'clear':>6} {'disturbed':>9} {'wall s':>7}  result\n")
    for r in records:
        s, p = r["summary"], r["params"]
        objs = s.get("objects") or {}
        n_ok = sum(objs.get(o, {}).get("result") == "placed" for o in p["objects"])
        w(
            f"{p['scene']:>5} {len(p['objects']):>7} {n_ok:>6} {p['spawn_clearance_m']:>6.2f} "
            f"{len(s.get('disturbances') or []):>9} {r.get('wall_s', 0.0):>7.0f}  {s.get('result')}"
            f"{': ' + str(s.get('reason'))[:60] if s.get('result') != 'succeeded' else ''}\n"
        )
    w(f"\n{'object':<14} {'placed':>9} {'rate':>7} {'Wilson 95%':>15} {'sim s':>6}  failures\n")
    for oid, a in agg["per_object"].items():
        rate = "—" if a["success_rate"] is None else f"{100 * a['success_rate']:.1f}%"
        ci = f"[{100 * a['wilson95'][0]:.0f}, {100 * a['wilson95'][1]:.0f}]"
        t = "—" if a["sim_s_median"] is None else f"{a['sim_s_median']:.1f}"
        fails = ", ".join(f"{k} x{v}" for k, v in sorted(a["failures"].items())) or "none"
        w(f"{oid:<14} {a['placed']:>4}/{a['scenes']:<4} {rate:>7} {ci:>15} {t:>6}  {fails}\n")
    frac = "—" if agg["placed_fraction"] is None else f"{100 * agg['placed_fraction']:.1f}%"
    dis = "—" if agg["disturbance_fraction"] is None else f"{100 * agg['disturbance_fraction']:.1f}%"
    w(
        f"\ntotal: {agg['placed']}/{agg['objects']} objects placed ({frac}, Wilson 95% "
        f"[{100 * agg['wilson95'][0]:.1f}, {100 * agg['wilson95'][1]:.1f}]), {agg['scenes_fully_cleared']}/"
        f"{agg['scenes']} scenes cleared; picks that moved a neighbour > 1 cm: "
        f"{agg['picks_with_disturbance']}/{agg['picks']} ({dis})\n"
    )


def _png(path: str, agg: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ids = list(agg["per_object"])
    rates = [100 * (agg["per_object"][o]["success_rate"] or 0.0) for o in ids]
    fig, ax = plt.subplots(figsize=(max(4, 0.8 * len(ids) + 2), 3.5))
    ax.bar(ids, rates, color="tab:blue")
    ax.axhline(95, color="tab:red", lw=1, ls="--", label="95 % target")
    ax.set_ylim(0, 105)
    ax.set_ylabel("placed (%)")
    ax.set_title(f"bench clear: {agg['placed']}/{agg['objects']} objects over {agg['scenes']} scenes")
    ax.legend(loc="lower right")
    plt.setp(ax.get_xticklabels(), rotation=30, ha="right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_bench_clear(args) -> int:
    from messages.objects import object_search_path
    from runtime.cli_args import objects_dirs
    from tools.bench.machine import machine_info

    n = args.scenes if args.scenes is not None else (1 if args.quick else 30)
    k_range = (2, 2) if args.quick else (args.min_objects, args.max_objects)
    if n < 1 or not 1 <= k_range[0] <= k_range[1] or args.timeout_per_object_s <= 0:
        raise ConfigError(
            "bench clear: need --scenes >= 1, 1 <= --min-objects <= --max-objects, a timeout > 0"
        )
    dirs = objects_dirs(getattr(args, "objects_dir", None) or (), (), None)
    objects = select_objects(args.objects, dirs, dirs)
    spots = len(_place_grid())
    if k_range[1] > spots:
        print(f"at most {spots} objects per scene: the executor's place region holds {spots} spots")
        k_range = (min(k_range[0], spots), spots)
    search = [str(Path(d).resolve()) for d in dirs]
    machine = machine_info()
    print(f"posegrasp bench clear — {machine['cpus']} cpus, {machine['cpu']}")
    print(
        f"{n} scenes of {k_range[0]}-{k_range[1]} objects from {list(objects)}, seed {args.seed}, region "
        f"{list(REGION_XY_M)}, spawn clearance {list(CLEARANCES_M)} m, real-time factor "
        f"{args.real_time_factor:g}"
    )
    if search:
        print(f"objects searched first in {', '.join(search)}, then {object_search_path([])}")
    sys.stdout.flush()
    out: dict = {
        "bench": "clear",
        "machine": machine,
        "settings": {
            "scenes": n,
            "objects_range": list(k_range),
            "objects": list(objects),
            "seed": args.seed,
            "region_xy_m": list(REGION_XY_M),
            "clearances_m": list(CLEARANCES_M),
            "real_time_factor": args.real_time_factor,
            "timeout_per_object_s": args.timeout_per_object_s,
        },
        "complete": False,
    }
    records: list[dict] = []

    def dump() -> None:
        out.update(scenes=records, aggregate=aggregate_clear(records))
        if args.json:
            Path(args.json).write_text(json.dumps(out, indent=1) + "\n")

    def scenes(tmp: Path) -> None:
        for i in range(n):
            p = scene_params(i, args.seed, objects, k_range)
            cleared = sum(r["summary"].get("result") == "succeeded" for r in records)
            sys.stderr.write(bar(i, n, f"scene {i}: {len(p['objects'])} objects", {"cleared": cleared}))
            sys.stderr.flush()
            path = tmp / f"scene_{i:04d}.toml"
            path.write_text(dumps_toml(scene_config(p, args.real_time_factor, search)))
            try:
                validate_config(path)
                r = run_trial(path, TIMEOUT_BASE_S + args.timeout_per_object_s * len(p["objects"]))
            except PlacementError as e:
                r = {
                    "summary": {"result": "error", "reason": f"cannot place the objects: {e}"},
                    "wall_s": 0.0,
                }
            records.append({"params": p, **r})
            dump()
        cleared = sum(r["summary"].get("result") == "succeeded" for r in records)
        sys.stderr.write(bar(n, n, "done", {"cleared": cleared}) + "\n")

    with tempfile.TemporaryDirectory(prefix="posegrasp-bench-clear-") as tmp:
        out["complete"] = run_interruptible(lambda: scenes(Path(tmp)), "scene")
    dump()
    _table(records, out["aggregate"])
    if args.json:
        print(f"wrote {args.json}")
    if args.png and records:
        _png(args.png, out["aggregate"])
        print(f"wrote {args.png}")
    return 0 if out["complete"] else 130


def add_clear_args(p) -> None:
    """The ``bench clear`` arguments."""
    from runtime.cli_args import add_objects_dir_arg

    p.add_argument("--json", default=None, metavar="FILE", help="write the results as JSON here")
    p.add_argument("--png", default=None, metavar="FILE", help="plot the success rate per object here")
    p.add_argument("--scenes", type=int, default=None, help="randomized scenes (default 30, quick 1)")
    p.add_argument("--min-objects", type=int, default=5, help="objects per scene at least (default 5)")
    p.add_argument("--max-objects", type=int, default=10, help="objects per scene at most (default 10)")
    p.add_argument("--objects", nargs="*", default=None, help="only these object models (default: every one)")
    add_objects_dir_arg(p)
    p.add_argument("--seed", type=int, default=0, help="seed of the scenes")
    p.add_argument("--real-time-factor", type=float, default=1.0, help="[sim] real_time_factor of every run")
    p.add_argument(
        "--timeout-per-object-s",
        type=float,
        default=90.0,
        help="`up --timeout-s` = this x objects + 60 (wall s)",
    )
    p.add_argument("--quick", action="store_true", help="smallest run (1 scene of 2 objects)")


def _place_grid() -> list:
    """The executor's default place spots (its place region): one object each."""
    from grasp_executor.config import ExecutorConfig
    from grasp_executor.task_spec import grid_spots

    c = ExecutorConfig()
    return grid_spots(c.place_xyz_m, c.place_region_xy_m, c.place_spacing_m)
