"""``posegrasp grasps generate``: (re)generate and store the offline grasp databases.

Objects come from the object search path (``--objects-dir DIR``, repeatable, first, then
``$POSEGRASP_OBJECTS_PATH``, then ``assets/objects/``); without ``--objects`` every object in
the ``--objects-dir`` directories is generated, or without those every object on the path.
The table shows per object the grasps, symmetry classes, the best and median quality, the
fewest and most grasps usable from one resting pose (the database's labels), the time and the
file size."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from grasp_executor.config import ExecutorConfig
from grasp_executor.grasp_db import (
    StaleDatabaseError,
    generate_database,
    grasp_dir_for,
    load_database,
    save_database,
)
from messages.objects import list_object_models, load_object_model
from runtime.cli_args import add_objects_dir_arg, apply_objects_dirs, check_object_ids, objects_dirs
from runtime.config import load_config

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """``posegrasp grasps generate [--objects ...]``: (re)generate and store grasp databases."""
    ap = argparse.ArgumentParser(prog="posegrasp grasps generate", description=__doc__.splitlines()[0])
    ap.add_argument(
        "--objects",
        nargs="*",
        default=None,
        help="object ids (default: every model on the search path, or in --objects-dir)",
    )
    add_objects_dir_arg(ap)
    ap.add_argument("--config", default=None, metavar="FILE", help="TOML with an [executor] table")
    ap.add_argument(
        "--out-dir",
        default=None,
        help="where to write <id>.npz / <id>.json (default: beside the object, assets/grasps/ "
        "for assets/objects/, DIR/grasps/ for an object in DIR)",
    )
    ap.add_argument("--check", action="store_true", help="only check the stored files; exit 1 if stale")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    try:
        cfg = ExecutorConfig()
        if args.config:
            cfg = load_config(ExecutorConfig, args.config, section="executor")
        cli_dirs = objects_dirs(args.objects_dir, (), None)
        ids = args.objects or list_object_models(cli_dirs or None)
        check_object_ids(ids, cli_dirs, where="--objects")
        apply_objects_dirs(cli_dirs)  # load_database finds each model (and its database) on the path
        if not args.check:
            print("object   grasps classes best q median q usable/pose  time s     KB")
        bad = 0
        out_dir = Path(args.out_dir) if args.out_dir else None
        for oid in ids:
            if args.check:
                try:
                    load_database(oid, cfg, grasp_dir=out_dir)
                    print(f"{oid:<8} up to date")
                except StaleDatabaseError as e:
                    print(f"{oid:<8} {e}")
                    bad += 1
                continue
            t0 = time.perf_counter()
            model = load_object_model(oid)
            database = generate_database(model, cfg, progress=not args.quiet)
            dt = time.perf_counter() - t0
            npz, _ = save_database(database, out_dir or grasp_dir_for(model))
            q = [g.quality for g in database.grasps] or [0.0]
            per_pose = database.header["usable_per_pose"] or [len(database)]
            usable = f"{min(per_pose)}-{max(per_pose)}"
            print(
                f"{oid:<8} {len(database):>6} {database.header['n_classes']:>7} {max(q):>6.3f} "
                f"{float(np.median(q)):>8.3f} {usable:>11} {dt:>7.2f} {npz.stat().st_size / 1024:>6.0f}"
            )
        return 1 if bad else 0
    except ValueError as e:
        print(f"posegrasp grasps generate: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
