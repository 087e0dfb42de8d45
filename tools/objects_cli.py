"""``posegrasp objects add|list|check``: bring a mesh, see what is on the object search path.

    posegrasp objects add MESH --id ID [--scale S] [--mass-kg M] [--friction MU]
                          [--objects-dir DIR] [--force] [--quiet]
    posegrasp objects list [--objects-dir DIR ...]
    posegrasp objects check ID [--objects-dir DIR ...]

``--objects-dir`` (repeatable for list/check) is searched before ``$POSEGRASP_OBJECTS_PATH``
and ``assets/objects/``; ``add`` writes into it (default ``assets/objects/``, whose grasp
databases live in ``assets/grasps/``; elsewhere ``DIR/grasps/``). Exit codes: 0 done, 1 a
database that is not current (``check``), 2 bad input (nothing written).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from messages.objects import ASSETS_DIR, object_search_path
from tools.objects import AddOptions, ObjectInputError, add_object
from tools.objects.catalog import check_object, list_entries
from tools.objects.symmetry import SymmetryConfig

__all__ = ["build_parser", "main"]


class _Bar:
    """A progress bar on stderr: ``[#####.....]  45% id (stage) 12.3 s``."""

    def __init__(self, label: str) -> None:
        self.label, self.t0, self.last = label, time.monotonic(), (-1, "")

    def __call__(self, frac: float, stage: str) -> None:
        pct = int(100 * min(1.0, max(0.0, frac)))
        if (pct, stage) == self.last:
            return
        self.last = (pct, stage)
        bar = "#" * (pct // 5) + "." * (20 - pct // 5)
        dt = time.monotonic() - self.t0
        sys.stderr.write(f"\r[{bar}] {pct:3d}% {self.label} ({stage}) {dt:5.1f} s\x1b[K")
        if pct >= 100:
            sys.stderr.write("\n")
        sys.stderr.flush()


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="posegrasp objects", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="action", required=True)
    add = sub.add_parser("add", help="make an object model (TOML, meshes, grasp database) from a mesh file")
    add.add_argument("mesh", metavar="MESH", help="an OBJ, STL or PLY file")
    add.add_argument("--id", required=True, dest="object_id", help="the new object id (letters, digits, _ -)")
    add.add_argument("--scale", type=float, default=1.0, help="file units -> metres (e.g. 0.001 for mm)")
    add.add_argument("--mass-kg", type=float, default=None, help="mass (default: volume x 600 kg/m^3)")
    add.add_argument("--friction", type=float, default=0.8, help="Coulomb friction coefficient (default 0.8)")
    add.add_argument("--objects-dir", default=str(ASSETS_DIR), metavar="DIR", help="where to write the model")
    add.add_argument("--symmetry-tol-mm", type=float, default=1.0, help="surface tolerance of a symmetry")
    add.add_argument("--force", action="store_true", help="replace an object with the same id")
    add.add_argument("--quiet", action="store_true", help="no progress bar")
    for name, text in (("list", "list the objects on the search path"), ("check", "check one object")):
        p = sub.add_parser(name, help=text)
        if name == "check":
            p.add_argument("object_id", metavar="ID")
        p.add_argument(
            "--objects-dir", action="append", default=[], metavar="DIR", help="searched first (repeatable)"
        )
    return ap


def _add(args) -> int:
    opts = AddOptions(
        scale=args.scale,
        mass_kg=args.mass_kg,
        friction=args.friction,
        symmetry=SymmetryConfig(tol_m=1e-3 * args.symmetry_tol_mm),
    )
    bar = (lambda f, s: None) if args.quiet else _Bar(args.object_id)
    t0 = time.monotonic()
    r = add_object(args.mesh, args.object_id, args.objects_dir, opts, bar, force=args.force)
    p = r.prepared
    out = sys.stdout
    out.write(f"added {p.object_id}: {r.toml_path} ({time.monotonic() - t0:.1f} s)\n")
    out.write(f"  repairs: {p.repair.summary()}\n")
    out.write("  frame o: origin at the centre of mass; z_o up on the most stable face; x_o the long axis\n")
    ext = np.round(1e3 * np.asarray(p.extent_m), 1).tolist()
    out.write(f"  extent {ext} mm, narrowest width {1e3 * p.width_m:.1f} mm, volume "
              f"{1e6 * p.mass.volume_m3:.1f} cm^3, mass {p.mass_kg:.4g} kg\n")  # fmt: skip
    out.write(f"  collision: {len(p.parts)} convex parts\n")
    out.write(f"  symmetry (proposed, in the TOML): {p.symmetry.describe()}\n")
    out.write(f"  grasp database: {r.n_grasps} grasps in {r.database_path}\n")
    for k, (rp, u) in enumerate(zip(p.resting, r.usable, strict=True)):
        out.write(f"  resting pose {k}: face {np.round(rp.normal_o, 3).tolist()} down, tips at "
                  f"{math.degrees(rp.tip_angle_rad):.1f} deg: {u.usable} usable grasps"
                  + (f" ({u.low_contact} low-contact fallback)" if u.low_contact else "") + "\n")  # fmt: skip
    for w in r.warnings:
        sys.stderr.write(f"posegrasp objects add: warning: {w}\n")
    return 0


def _list(args) -> int:
    dirs = object_search_path(args.objects_dir)
    sys.stdout.write(f"search path: {', '.join(map(str, dirs))}\n")
    sys.stdout.write(f"{'id':<16} {'extent mm':<22} {'symmetry':<26} {'grasps':>6}  database  source\n")
    for e in list_entries(dirs):
        ext = "x".join(f"{1e3 * x:.0f}" for x in e.extent_m)
        n = "-" if e.n_grasps is None else str(e.n_grasps)
        db = "current" if e.database == "current" else "NOT current"
        row = f"{e.object_id:<16} {ext:<22} {e.symmetry:<26} {n:>6}  {db:<9} {e.toml_path.parent}"
        sys.stdout.write(row + "\n")
        if e.database != "current":
            sys.stdout.write(f"{'':<16} {e.database}\n")
        for s in e.shadowed:
            sys.stdout.write(f"{'':<16} (hides {s})\n")
    return 0


def _check(args) -> int:
    dirs = object_search_path(args.objects_dir)
    rep = check_object(args.object_id, dirs)
    e = rep.entry
    sys.stdout.write(f"{e.object_id}: {e.toml_path}\n")
    count = f" ({e.n_grasps} grasps)" if e.n_grasps is not None else ""
    sys.stdout.write(f"  grasp database: {e.database}{count}\n")
    for k, p in enumerate(rep.resting):
        head = (f"  resting pose {k}: face {np.round(p.normal_o, 3).tolist()} down, centre of mass "
                f"{1e3 * p.height_m:.1f} mm up, tips at {math.degrees(p.tip_angle_rad):.1f} deg")  # fmt: skip
        if not rep.usable:
            sys.stdout.write(head + "\n")
            continue
        u = rep.usable[k]
        flag = "  WARNING: fewer than 10" if u.usable < 10 else ""
        low = f", {u.low_contact} of them low-contact fallback grasps" if u.low_contact else ""
        why = f"{u.from_below} from below, {u.pregrasp_low} pre-grasp too low"
        why += f", {u.hand_hits_table} hand hits the table"
        sys.stdout.write(f"{head}: {u.usable} usable grasps{low} ({why}){flag}\n")
    if not rep.resting:
        sys.stdout.write("  no stable resting pose\n")
    return 0 if rep.current else 1


def main(argv: list[str] | None = None) -> int:
    """``posegrasp objects ...`` (module docstring); returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        return {"add": _add, "list": _list, "check": _check}[args.action](args)
    except (ObjectInputError, ValueError) as e:  # UnknownObjectError and bad TOMLs are ValueErrors
        lead = "\n" if args.action == "add" and not args.quiet else ""  # end the progress bar's line
        sys.stderr.write(f"{lead}posegrasp objects {args.action}: {e}\n")
        return 2


if __name__ == "__main__":
    sys.exit(main())
