"""Build the held-out object sets (``assets/heldout/``, ``assets/heldout_b/``: each its own objects
dir) with ``objects add``.

    .venv/bin/python assets/heldout/generate.py                # (re)build every object of set a
    .venv/bin/python assets/heldout/generate.py --set b        # ... of set b (assets/heldout_b/)
    .venv/bin/python assets/heldout/generate.py --set c        # ... of set c (assets/heldout_c/)
    .venv/bin/python assets/heldout/generate.py --set d        # ... of set d (assets/heldout_d/)
    .venv/bin/python assets/heldout/generate.py --set e        # ... of set e (assets/heldout_e/)
    .venv/bin/python assets/heldout/generate.py --set f        # ... of set f (assets/heldout_f/)
    .venv/bin/python assets/heldout/generate.py --only bottle  # some of them
    .venv/bin/python assets/heldout/generate.py --check        # exit 1 if a source mesh differs
    .venv/bin/python assets/heldout/generate.py --list         # ids and sources

Set a (this directory) was built first; its failures were read while the grasp generator was
improved (sessions 20-21), so it is no longer unseen. Set b was chosen by rule before any of its
objects was looked at (``random_urdfs`` 100, 200, ..., 900; the toys' concave box; the teddy; seven
generated shapes written down once) and was only benchmarked; its failures were read in session 23,
so it is no longer unseen either. Set c was written down by the same kind of rule in session 23
(``random_urdfs`` 050, 150, ..., 950; six generated shapes) and only benchmarked; the lines of its
failures were read in sessions 24-26 (its cone's and rnd_350's empty databases led to the
generator's fallback pass, developed on cones and plates of our own), so it is no longer fully
unseen. Set d was written down in session 26 (``random_urdfs`` 025, 125, ..., 925; five generated
shapes) before any of it was built and only benchmarked; its failures were read in sessions 26-27,
so it is no longer unseen. Set e was written down in session 27 (``random_urdfs`` 075, 175, ...,
975; five generated shapes) before any of it was built and only benchmarked; its failure lines
were read in session 28, so it is no longer unseen. Set f was written down in session 28
(``random_urdfs`` 010, 110, ..., 910; five generated shapes) before any of it was built, and is
only benchmarked.

No mesh here was ever in ``assets/objects/`` and nothing in the code was tuned on them: they are
what a new user would bring. Two kinds:

* **generated shapes** (:mod:`tools.objects.shapes`, deterministic): their source meshes are
  written to ``sources/`` (``--check`` compares them), then added;
* **meshes of the ``pybullet_data`` package** that ``assets/`` does not use (zlib licence, the
  package's own; the Stanford bunny is left out, its licence is not the package's), each at a
  scale that makes some width fit the hand, chosen once from the file's size.

Each object is added with the default options (mass from 600 kg/m^3, friction 0.8) and
``--force``; the TOML, meshes and grasp database (``grasps/``) are what ``objects add`` writes.
Then ``posegrasp objects check ID --objects-dir assets/heldout`` reports each one.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pybullet_data

from tools.objects import AddOptions, add_object
from tools.objects import shapes as S

HERE = Path(__file__).resolve().parent
Mesh = tuple[np.ndarray, np.ndarray]


def _bottle() -> Mesh:
    body = [(0.03, 0.0), (0.03, 0.11)]
    shoulder = [(0.012 + 0.018 * math.cos(0.5 * math.pi * k / 6), 0.11 + 0.04 * k / 6) for k in range(1, 7)]
    return S.revolve([(0.0, 0.0), *body, *shoulder, (0.012, 0.19), (0.0, 0.19)], 48)


L_BRACKET_XY = [[0, 0], [0.06, 0], [0.06, 0.015], [0.015, 0.015], [0.015, 0.05], [0, 0.05]]

#: id -> (builder, what it is); metres
GENERATED: dict[str, tuple[Callable[[], Mesh], str]] = {
    "tri_prism": (
        lambda: S.extrude_polygon(S.ngon(3, 0.035), 0.10),
        "equilateral triangular prism, side 61 mm, 100 mm long",
    ),
    "l_bracket": (
        lambda: S.extrude_polygon(L_BRACKET_XY, 0.04),
        "L-shaped bracket, arms 60 and 50 mm, 15 mm thick, 40 mm deep",
    ),
    "bottle": (_bottle, "bottle (solid of revolution, 48 sides), 60 mm across, neck 24 mm, 190 mm tall"),
    "torus_seg": (
        lambda: S.torus_segment(0.035, 0.011, math.radians(240.0), 40, 16),
        "240 deg segment of a torus, ring radius 35 mm, tube 22 mm thick",
    ),
    "wedge": (
        lambda: S.extrude_polygon([[0, 0], [0.08, 0], [0, 0.04]], 0.05),
        "wedge: right-triangle prism 80 x 40 mm, 50 mm wide",
    ),
    "capsule16": (lambda: S.capsule(0.02, 0.06, 16, 4), "capsule (16 sides), 40 mm across, 100 mm long"),
    "star5": (
        lambda: S.extrude_polygon(S.star(5, 0.035, 0.016), 0.03),
        "five-point star prism, 70 mm across the tips, 30 mm thick",
    ),
}

#: id -> (file in pybullet_data, scale, what it is)
PYBULLET: dict[str, tuple[str, float, str]] = {
    "rnd_001": ("random_urdfs/001/001.obj", 0.01, "procedural random object 001 (5 overlapping pieces)"),
    "rnd_003": ("random_urdfs/003/003.obj", 0.01, "procedural random object 003 (4 pieces)"),
    "rnd_004": ("random_urdfs/004/004.obj", 0.01, "procedural random object 004 (6 pieces)"),
    "rnd_006": ("random_urdfs/006/006.obj", 0.01, "procedural random object 006 (3 pieces)"),
    "rnd_008": ("random_urdfs/008/008.obj", 0.01, "procedural random object 008 (8 pieces)"),
    "toy_prism": ("toys/prism.obj", 1.0, "the toys' triangular prism"),
    "toy_cylinder": ("toys/cylinder.obj", 1.0, "the toys' (oval) cylinder"),
    "shape_sorter": ("toys/shape_sorter.obj", 0.15, "the toys' shape-sorter cube with its holes, 60 mm"),
    "torus_ring": ("torus/torus_textured.obj", 0.05, "a full torus ring, 75 mm across, 25 mm tube"),
    "stone": ("stone.obj", 0.12, "a flat faceted stone, 60 x 60 x 21 mm"),
    "domino": ("domino/domino.obj", 1.5, "a domino at 1.5x, 76 x 38 x 10 mm"),
}


def _frame_profile(half_w: float, arm: float) -> list[list[float]]:
    """A plus-shaped outline: two bars ``2 * arm`` long and ``2 * half_w`` wide, crossed."""
    a, w = arm, half_w
    return [[w, -a], [w, -w], [a, -w], [a, w], [w, w], [w, a], [-w, a], [-w, w], [-a, w], [-a, -w],
            [-w, -w], [-w, -a]]  # fmt: skip


def _egg() -> Mesh:
    prof = [(0.0, 0.0)]
    for k in range(1, 12):
        th = math.pi * k / 12
        prof.append((0.026 * math.sin(th) * (1.0 - 0.15 * math.cos(th)), 0.035 * (1.0 - math.cos(th))))
    return S.revolve([*prof, (0.0, 0.07)], 24)


#: set b, generated shapes (written down before any was built)
GENERATED_B: dict[str, tuple[Callable[[], Mesh], str]] = {
    "oct_prism": (lambda: S.extrude_polygon(S.ngon(8, 0.032), 0.06), "octagonal prism, 59 mm across, 60 mm"),
    "pent_prism": (lambda: S.extrude_polygon(S.ngon(5, 0.03), 0.07), "pentagonal prism, r 30 mm, 70 mm"),
    "frustum": (
        lambda: S.revolve([(0.0, 0.0), (0.035, 0.0), (0.022, 0.06), (0.0, 0.06)], 32),
        "truncated cone (32 sides), 70 mm base, 44 mm top, 60 mm tall",
    ),
    "cross_prism": (
        lambda: S.extrude_polygon(_frame_profile(0.01, 0.035), 0.025),
        "plus-shaped prism, arms 70 mm across, 20 mm wide, 25 mm thick",
    ),
    "trapezoid": (
        lambda: S.extrude_polygon([[0, 0], [0.07, 0], [0.05, 0.035], [0.02, 0.035]], 0.045),
        "trapezoidal prism 70/30 x 35 mm, 45 mm deep",
    ),
    "egg": (_egg, "egg-like solid of revolution (24 sides), 50 mm across, 70 mm tall"),
    "thin_plate": (lambda: S.box((0.08, 0.05, 0.008)), "plate 80 x 50 x 8 mm"),
}

#: set b, from pybullet_data (by rule: every hundredth random object at 0.01 as in set a, the
#: concave box, the teddy)
PYBULLET_B: dict[str, tuple[str, float, str]] = {
    **{
        f"rnd_{k:03d}": (f"random_urdfs/{k:03d}/{k:03d}.obj", 0.01, f"procedural random object {k:03d}")
        for k in range(100, 1000, 100)
    },  # fmt: skip
    # at 1.0 both were refused as too large (narrowest 200 and 568 mm): scaled to 50 mm narrowest;
    # the concave box at 0.25 is a 500 x 500 x 50 mm tray of 7.3 kg, refused since as too heavy
    # for the arm (its 3 kg payload)
    "concave_box": ("toys/concave_box.obj", 0.25, "the toys' concave box at 0.25"),
    "teddy": ("teddy2_VHACD_CHs.obj", 0.088, "the teddy bear (convex hulls) at 0.088"),
}

T_PROFILE = [[-0.03, 0.0], [0.03, 0.0], [0.03, 0.015], [0.009, 0.015], [0.009, 0.055], [-0.009, 0.055],
             [-0.009, 0.015], [-0.03, 0.015]]  # fmt: skip

#: set c, generated shapes (written down in session 23 before any was built, after sets a and b
#: had been read while tuning; only benchmarked)
GENERATED_C: dict[str, tuple[Callable[[], Mesh], str]] = {
    "hex_tall": (lambda: S.extrude_polygon(S.ngon(6, 0.025), 0.09), "hexagonal prism, r 25 mm, 90 mm tall"),
    "t_prism": (lambda: S.extrude_polygon(T_PROFILE, 0.03), "T-shaped prism 60 x 55 mm, 30 mm thick"),
    "cone": (
        lambda: S.revolve([(0.0, 0.0), (0.03, 0.0), (0.0, 0.045)], 32),
        "cone (32 sides), 60 mm base, 45 mm tall",
    ),
    "star6": (
        lambda: S.extrude_polygon(S.star(6, 0.035, 0.02), 0.03),
        "six-pointed star prism, 70 mm, 30 mm",
    ),
    "capsule_s": (lambda: S.capsule(0.02, 0.06, 24, 6), "capsule r 20 mm, 60 mm cylinder part"),
    "box_flat": (lambda: S.box((0.07, 0.045, 0.025)), "box 70 x 45 x 25 mm"),
}

#: set c, from pybullet_data (by rule: random objects 050, 150, ..., 950 at 0.01, as sets a and b)
PYBULLET_C: dict[str, tuple[str, float, str]] = {
    f"rnd_{k:03d}": (f"random_urdfs/{k:03d}/{k:03d}.obj", 0.01, f"procedural random object {k:03d}")
    for k in range(50, 1000, 100)
}

#: set d, generated shapes (written down in session 26 before any was built, after sets a-c had
#: been read; only benchmarked)
GENERATED_D: dict[str, tuple[Callable[[], Mesh], str]] = {
    "can_d": (
        lambda: S.revolve([(0.0, 0.0), (0.024, 0.0), (0.024, 0.08), (0.0, 0.08)], 32),
        "cylinder (32 sides), 48 mm across, 80 mm tall",
    ),
    "plank_d": (lambda: S.box((0.10, 0.03, 0.015)), "plank 100 x 30 x 15 mm"),
    "pyramid_d": (
        lambda: S.revolve([(0.0, 0.0), (0.035, 0.0), (0.0, 0.04)], 4),
        "square pyramid, 50 mm base, 40 mm tall",
    ),
    "ellipsoid_d": (
        lambda: S.revolve(
            [
                (0.0, 0.0),
                *(
                    (0.022 * math.sin(math.pi * k / 10), 0.032 * (1 - math.cos(math.pi * k / 10)))
                    for k in range(1, 10)
                ),
                (0.0, 0.064),
            ],
            16,
        ),
        "ellipsoid of revolution (16 sides), 44 mm across, 64 mm tall",
    ),
    "l_beam_d": (
        lambda: S.extrude_polygon(
            [[0, 0], [0.05, 0], [0.05, 0.012], [0.012, 0.012], [0.012, 0.04], [0, 0.04]], 0.045
        ),
        "L-profile 50 x 40 mm, 12 mm thick, 45 mm deep",
    ),
}

#: set d, from pybullet_data (by rule: random objects 025, 125, ..., 925 at 0.01)
PYBULLET_D: dict[str, tuple[str, float, str]] = {
    f"rnd_{k:03d}": (f"random_urdfs/{k:03d}/{k:03d}.obj", 0.01, f"procedural random object {k:03d}")
    for k in range(25, 1000, 100)
}

#: set e, generated shapes (written down in session 27 before any was built, after sets a-d had
#: been read; only benchmarked)
GENERATED_E: dict[str, tuple[Callable[[], Mesh], str]] = {
    "bottle_e": (
        lambda: S.revolve(
            [(0.0, 0.0), (0.025, 0.0), (0.025, 0.07), (0.012, 0.085), (0.012, 0.105), (0.0, 0.105)], 24
        ),
        "bottle (24 sides), 50 mm body, 24 mm neck, 105 mm tall",
    ),
    "puck_e": (
        lambda: S.revolve([(0.0, 0.0), (0.035, 0.0), (0.035, 0.02), (0.0, 0.02)], 32),
        "puck (32 sides), 70 mm across, 20 mm tall",
    ),
    "tri_bar_e": (
        lambda: S.extrude_polygon(S.ngon(3, 0.02), 0.09),
        "triangular bar, 35 mm sides, 90 mm long",
    ),
    "dumbbell_e": (
        lambda: S.revolve(
            [
                (0.0, 0.0),
                (0.022, 0.0),
                (0.022, 0.025),
                (0.01, 0.025),
                (0.01, 0.075),
                (0.022, 0.075),
                (0.022, 0.1),
                (0.0, 0.1),
            ],
            20,
        ),  # fmt: skip
        "dumbbell (20 sides): two 44 mm discs 25 mm thick on a 20 mm bar, 100 mm long",
    ),
    "box_tall_e": (lambda: S.box((0.04, 0.045, 0.1)), "box 40 x 45 x 100 mm"),
}

#: set e, from pybullet_data (by rule: random objects 075, 175, ..., 975 at 0.01)
PYBULLET_E: dict[str, tuple[str, float, str]] = {
    f"rnd_{k:03d}": (f"random_urdfs/{k:03d}/{k:03d}.obj", 0.01, f"procedural random object {k:03d}")
    for k in range(75, 1000, 100)
}

H_BEAM_PROFILE = [[-0.025, 0.0], [0.025, 0.0], [0.025, 0.008], [0.004, 0.008], [0.004, 0.042],
                  [0.025, 0.042], [0.025, 0.05], [-0.025, 0.05], [-0.025, 0.042], [-0.004, 0.042],
                  [-0.004, 0.008], [-0.025, 0.008]]  # fmt: skip


def _hourglass() -> Mesh:
    """Solid of revolution, radius 30 mm at both ends narrowing smoothly to 15 mm at mid-height."""
    zs = [0.08 * k / 16 for k in range(17)]
    return S.revolve([(0.0, 0.0), *((0.015 + 0.015 * (z / 0.04 - 1.0) ** 2, z) for z in zs), (0.0, 0.08)], 24)


#: set f, generated shapes (written down in session 28 before any was built, after sets a-e had
#: been read; only benchmarked)
GENERATED_F: dict[str, tuple[Callable[[], Mesh], str]] = {
    "h_beam_f": (
        lambda: S.extrude_polygon(H_BEAM_PROFILE, 0.07),
        "H-beam profile 50 x 50 mm (8 mm flanges, 8 mm web), 70 mm long",
    ),
    "cup_f": (
        lambda: S.revolve(
            [(0.0, 0.0), (0.03, 0.0), (0.03, 0.06), (0.026, 0.06), (0.026, 0.006), (0.0, 0.006)], 32
        ),
        "open cup (32 sides), 60 mm across, 60 mm tall, 4 mm wall, 6 mm floor",
    ),
    "bicone_f": (
        lambda: S.revolve([(0.0, 0.0), (0.025, 0.045), (0.0, 0.09)], 24),
        "double cone (24 sides), 50 mm across the middle, 90 mm tip to tip",
    ),
    "half_round_f": (
        lambda: S.extrude_polygon(
            [[0.03 * math.cos(math.pi * k / 16), 0.03 * math.sin(math.pi * k / 16)] for k in range(17)], 0.08
        ),
        "half-round bar (D profile, 16 facets), 60 x 30 mm, 80 mm long",
    ),
    "hourglass_f": (_hourglass, "hourglass (24 sides), 60 mm ends, 30 mm waist, 80 mm tall, smoothly curved"),
}

#: set f, from pybullet_data (by rule: random objects 010, 110, ..., 910 at 0.01)
PYBULLET_F: dict[str, tuple[str, float, str]] = {
    f"rnd_{k:03d}": (f"random_urdfs/{k:03d}/{k:03d}.obj", 0.01, f"procedural random object {k:03d}")
    for k in range(10, 1000, 100)
}

#: set name -> (directory, generated, pybullet_data)
SETS = {
    "a": (HERE, GENERATED, PYBULLET),
    "b": (HERE.parent / "heldout_b", GENERATED_B, PYBULLET_B),
    "c": (HERE.parent / "heldout_c", GENERATED_C, PYBULLET_C),
    "d": (HERE.parent / "heldout_d", GENERATED_D, PYBULLET_D),
    "e": (HERE.parent / "heldout_e", GENERATED_E, PYBULLET_E),
    "f": (HERE.parent / "heldout_f", GENERATED_F, PYBULLET_F),
}


def source_text(object_id: str, generated: dict | None = None) -> str:
    """The OBJ text of a generated shape's source mesh."""
    make, what = (generated or GENERATED)[object_id]
    V, F = make()
    with tempfile.TemporaryDirectory() as d:
        S.write_obj(Path(d) / "m.obj", V, F, f"{object_id}: {what}\ngenerated by assets/heldout/generate.py")
        return (Path(d) / "m.obj").read_text()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", choices=sorted(SETS), default="a", help="which held-out set (default a)")
    ap.add_argument("--only", nargs="*", default=None, help="these ids only")
    ap.add_argument("--check", action="store_true", help="compare the generated source meshes, write nothing")
    ap.add_argument("--list", action="store_true", help="print the set")
    args = ap.parse_args(argv)
    out, generated, pybullet = SETS[args.set]
    sources = out / "sources"
    ids = args.only or [*generated, *pybullet]
    unknown = sorted(set(ids) - set(generated) - set(pybullet))
    if unknown:
        print(f"unknown held-out ids {unknown}", file=sys.stderr)
        return 2
    if args.list:
        for oid in ids:
            src = (
                f"generated: {generated[oid][1]}" if oid in generated else f"pybullet_data:{pybullet[oid][0]}"
            )
            print(f"{oid:<14} {src}")
        return 0
    if args.check:
        stale = [
            o
            for o in ids
            if o in generated and (sources / f"{o}.obj").read_text() != source_text(o, generated)
        ]
        print("stale: " + ", ".join(stale) if stale else "up to date")
        return 1 if stale else 0
    sources.mkdir(parents=True, exist_ok=True)
    failed = []
    for oid in ids:
        if oid in generated:
            path, scale = sources / f"{oid}.obj", 1.0
            path.write_text(source_text(oid, generated))
        else:
            rel, scale, _ = pybullet[oid]
            path = Path(pybullet_data.getDataPath()) / rel
        try:
            r = add_object(path, oid, out, AddOptions(scale=scale), force=True)
        except ValueError as e:  # refused (the reason says why): reported, the others still built
            print(f"{oid:<14} REFUSED: {e}", flush=True)
            failed.append(oid)
            continue
        usable = ", ".join(str(u.usable) for u in r.usable)
        print(f"{oid:<14} {r.n_grasps:>4} grasps, usable per resting pose: {usable}", flush=True)
        for w in r.warnings:
            print(f"  warning: {w}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
