"""The object TOML that ``objects add`` writes, in the format ``messages.objects`` reads.

The keys are the existing ones (no format extension); what the loader does not need (where the
mesh came from, the frame, the mass properties, the resting poses, the symmetry found) is said
in comments, so a person can check and edit the proposal.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from messages.objects import PYBULLET_DATA_PREFIX
from messages.se3 import log_so3
from tools.objects.types import AddOptions, PreparedObject

__all__ = ["model_toml", "source_label"]


def _vec(v, digits: int = 6) -> str:
    return "[" + ", ".join(f"{round(float(x), digits) + 0.0:.{digits}f}" for x in v) + "]"


def _rotvecs(rotvecs) -> str:
    if len(rotvecs) <= 3:
        return "[" + ", ".join("[" + ", ".join(repr(float(x) + 0.0) for x in r) + "]" for r in rotvecs) + "]"
    rows = ",\n".join("    [" + ", ".join(repr(float(x) + 0.0) for x in r) + "]" for r in rotvecs)
    return "[\n" + rows + ",\n]"


def source_label(source: Path, objects_dir: Path) -> str:
    """How the TOML names the mesh file it was made from: ``pybullet_data:<path>`` for a file
    of that package, a path relative to ``objects_dir`` for a file below it, else absolute."""
    import pybullet_data  # a plain data package: only its directory is used

    src = Path(source).resolve()
    for base, prefix in ((Path(pybullet_data.getDataPath()).resolve(), PYBULLET_DATA_PREFIX),
                         (Path(objects_dir).resolve(), "")):  # fmt: skip
        if src.is_relative_to(base):
            return prefix + src.relative_to(base).as_posix()
    return str(src)


def model_toml(prep: PreparedObject, opts: AddOptions, objects_dir: Path) -> str:
    """The TOML text of a prepared object (see :mod:`tools.objects.pipeline`) that will live in
    ``objects_dir``."""
    p, oid = prep, prep.object_id
    R, t = p.T_o_file[:3, :3], p.T_o_file[:3, 3]
    I_kgm2 = p.mass.inertia_per_density_m5 * p.mass_kg / p.mass.volume_m3
    density = (
        f"{p.density_kg_m3:g} kg/m^3, the stated default density"
        if p.density_kg_m3 is not None
        else f"given; {p.mass_kg / p.mass.volume_m3:.0f} kg/m^3 on average"
    )
    lines = [
        f"# Object model written by `posegrasp objects add` from {source_label(p.source, objects_dir)}",
        f"# (sha256 {p.source_sha256[:16]}), scale {p.scale:g} (file units -> m). Units: metres, kilograms.",
        f"# Repairs: {p.repair.summary()}.",
        "# Object frame o: origin at the centre of mass (uniform density); z_o up when the object",
        f"# rests on its most stable face (tips over at {math.degrees(p.resting[0].tip_angle_rad):.1f} deg);",
        "# x_o, y_o the principal axes of inertia in that plane (x_o the long one). The meshes below",
        "# are in o; from the file:",
        f"#   x_o = R (scale x_file) + t, R = exp({_vec(log_so3(R))} rad), t = {_vec(t)} m",
        f"# Volume {p.mass.volume_m3 * 1e6:.2f} cm^3, mass {p.mass_kg:.4g} kg ({density}); inertia about the",
        "# centre of mass (kg m^2, frame o): " + str(np.round(I_kgm2, 9).tolist()),
        f"# Narrowest width {1e3 * p.width_m:.1f} mm (the hand takes up to {1e3 * opts.max_width_m:.1f} mm).",
        f"# Stable resting poses ({len(p.resting)}; face normal in o, centre-of-mass height, tip angle):",
    ]
    lines += [
        f"#   {k}: {_vec(r.normal_o, 3)} {1e3 * r.height_m:.1f} mm {math.degrees(r.tip_angle_rad):.1f} deg"
        for k, r in enumerate(p.resting[:12])
    ]
    if len(p.resting) > 12:
        lines.append(f"#   ... and {len(p.resting) - 12} more")
    lines += [
        f'id = "{oid}"',
        f'mesh = "{oid}.obj"',
        f'collision_mesh = "{oid}_collision.obj"   # {len(p.parts)} convex parts'
        + (" (CoACD)" if len(p.parts) > 1 else " (its convex hull)"),
        f"extent_m = {_vec(p.extent_m)}  # axis-aligned size in o",
        f"mass_kg = {p.mass_kg:.6g}",
        f"friction = {p.friction:g}",
        f"# Symmetry proposed by objects add (surface tolerance {1e3 * opts.symmetry.tol_m:g} mm): "
        f"{p.symmetry.describe()}",
        f'symmetry = "{p.symmetry.kind}"',
    ]
    if p.symmetry.kind == "continuous":
        lines.append(f"symmetry_axis = {[float(x) + 0.0 for x in p.symmetry.axis]!r}")
    if p.symmetry.rotvecs:
        lines.append(f"symmetry_rotvecs = {_rotvecs(p.symmetry.rotvecs)}")
    return "\n".join(lines) + "\n"
