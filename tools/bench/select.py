"""Grasp selection per object at seeded random resting poses: found or not, time, IK, reasons.

For each object and pose: the pose the simulator would spawn (``robot_sim.scenario.place_objects``
with a ``messages.scenario`` spawn: random x, y within ``--xy-m`` of (0.5, 0), random yaw, a
random resting face, on the table), taken as the estimate with a fixed covariance, and the
executor's selection (:meth:`grasp_executor.planner.ScenePlanner.select`, its own planning
scene, from the ready pose). Prints one row per pose, one per object and the total; writes
JSON with ``--json`` (with the machine). Wall and CPU time of each selection are reported, not
asserted. Run ``python -m tools.bench.select --help``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import time
from collections import Counter
from pathlib import Path

import numpy as np

from tools.bench.machine import machine_info

__all__ = ["main", "run_bench_select", "select_rows"]

log = logging.getLogger("tools.bench.select")


def _spawn_pose(object_id: str, k: int, seed: int, xy_m: float, objects_dirs) -> tuple:
    """(scenario, T_bo) of pose ``k``: the simulator's own seeded spawn."""
    from messages.scenario import ObjectSpawn, ScenarioConfig
    from robot_sim.config import SimConfig
    from robot_sim.scenario import place_objects

    spawn = ObjectSpawn(
        object_id=object_id,
        xyz_m=(0.5, 0.0, 0.0),
        randomize_xy_m=xy_m,
        random_yaw=True,
        random_face=True,
        rest_on_table=True,
    )
    rng = np.random.default_rng([seed, k, *object_id.encode()])
    scenario = ScenarioConfig(seed=int(rng.integers(2**31 - 1)), objects=(spawn,))
    return scenario, place_objects(SimConfig(scenario=scenario), objects_dirs)[0].T_bo


def select_rows(
    object_ids: list[str],
    poses: int,
    seed: int = 0,
    xy_m: float = 0.08,
    sigma_r_deg: float = 0.5,
    sigma_t_mm: float = 1.0,
    objects_dirs: tuple[Path, ...] = (),
) -> list[dict]:
    """One dict per (object, pose): found, grasp, score, wall/CPU s, IK solves, reasons."""
    from grasp_executor.config import ExecutorConfig
    from grasp_executor.errors import ExecutionError
    from grasp_executor.planner import NoFeasibleGrasp, ScenePlanner
    from grasp_executor.planning_scene import PlanningScene
    from messages.types import ObjectEstimate

    sr, st = math.radians(sigma_r_deg), 1e-3 * sigma_t_mm
    cov = np.diag([sr * sr] * 3 + [st * st] * 3)  # GTSAM order [rotation, translation]
    rows: list[dict] = []
    with PlanningScene(ExecutorConfig()) as scene:
        for oid in object_ids:
            for k in range(poses):
                scenario, T_bo = _spawn_pose(oid, k, seed, xy_m, objects_dirs or None)
                cfg = ExecutorConfig(scenario=scenario)
                planner = ScenePlanner(cfg, scene=scene)
                est = ObjectEstimate(stamp_s=0.0, object_id=oid, T_bo=T_bo, cov_bo=cov, observations_fused=5)
                row = {"object": oid, "pose": k, "up_o": np.round(T_bo[2, :3], 3).tolist()}
                t0, c0 = time.monotonic(), time.process_time()
                try:
                    sel = planner.select(est, np.asarray(cfg.home_q_rad))
                    row.update(found=True, grasp=sel.chosen.grasp.grasp_id, score=round(sel.chosen.score, 4))
                except NoFeasibleGrasp as e:
                    best = {
                        k: [[r.grasp_id, round(r.score, 4), r.detail] for r in v] for k, v in e.best.items()
                    }
                    row.update(found=False, failure_class=e.failure_class, best_rejected=best)
                except ExecutionError as e:  # any other refusal, reported as is
                    row.update(found=False, failure_class=e.failure_class, reason=e.reason)
                row.update(wall_s=round(time.monotonic() - t0, 3), cpu_s=round(time.process_time() - c0, 3))
                res = planner.last_search
                if res is not None:
                    row.update(ik_calls=res.ik_calls, stopped=res.stopped, reasons=dict(res.counts))
                row["n_grasps"] = len(planner.grasps)
                scene.remove_object(oid)
                rows.append(row)
                log.info("%s", row)
    return rows


def _reasons(counts: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))


def _table(rows: list[dict]) -> str:
    head = ("object", "pose", "found", "score", "wall s", "cpu s", "IK")
    out = ["{:12s} {:>4s} {:>5s} {:>6s} {:>7s} {:>6s} {:>4s}  reasons".format(*head)]
    for r in rows:
        found = "yes" if r["found"] else "NO"
        out.append(
            f"{r['object']:12s} {r['pose']:4d} {found:>5s} {r.get('score', 0.0):6.3f} {r['wall_s']:7.2f} "
            f"{r['cpu_s']:6.2f} {r.get('ik_calls', 0):4d}  {_reasons(r.get('reasons', {}))}"
        )
    out.append("")
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r["object"], []).append(r)
    for name, rs in [*groups.items(), ("total", rows)]:
        fails = Counter(r.get("failure_class", "") for r in rs if not r["found"])
        wall = np.median([r["wall_s"] for r in rs])
        ik = np.median([r.get("ik_calls", 0) for r in rs])
        out.append(
            f"{name:12s} found {sum(r['found'] for r in rs)}/{len(rs)}, median wall {wall:.2f} s, "
            f"median IK solves {ik:.0f}" + (f", not found: {dict(fails)}" if fails else "")
        )
    return "\n".join(out)


def run_bench_select(args: argparse.Namespace) -> int:
    """The bench from parsed arguments (see :func:`main`); 0 when it ran."""
    if args.poses < 1:
        raise ValueError("--poses must be >= 1")
    from messages.objects import list_object_models
    from runtime.cli_args import apply_objects_dirs

    dirs = tuple(Path(d) for d in (args.objects_dir or []))
    apply_objects_dirs(dirs)  # the executor's planner finds models on the search path, as under `up`
    ids = args.objects or list_object_models(dirs or None)
    rows = select_rows(ids, args.poses, args.seed, args.xy_m, args.sigma_r_deg, args.sigma_t_mm, dirs)
    print(_table(rows))
    if args.json:
        data = {
            "machine": machine_info(),
            "args": {k: v for k, v in vars(args).items() if k != "func"},
            "rows": rows,
        }
        Path(args.json).write_text(json.dumps(data, indent=1))
    return 0


def add_select_args(ap: argparse.ArgumentParser) -> None:
    """The bench's options (also ``posegrasp bench select``)."""
    from runtime.cli_args import add_objects_dir_arg

    ap.add_argument("--objects", nargs="*", default=None, help="object ids (default: every object found)")
    add_objects_dir_arg(ap)
    ap.add_argument("--poses", type=int, default=4, help="random resting poses per object")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--xy-m", type=float, default=0.08, help="x, y spread around (0.5, 0) (m)")
    ap.add_argument("--sigma-r-deg", type=float, default=0.5, help="estimate std per rotation axis")
    ap.add_argument("--sigma-t-mm", type=float, default=1.0, help="estimate std per position axis")
    ap.add_argument("--json", default=None, metavar="FILE", help="write the rows as JSON here")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.select", description=__doc__.split("\n\n")[0])
    add_select_args(ap)
    args = ap.parse_args(argv)
    logging.basicConfig(level=os.environ.get("POSEGRASP_LOG", "WARNING"))
    return run_bench_select(args)


if __name__ == "__main__":
    raise SystemExit(main())
