"""``posegrasp objects add`` as a pipeline: a mesh file in, a complete object model out.

:func:`prepare_object` (reads the mesh file, writes nothing) checks and builds everything:

1. read OBJ/STL/PLY, times ``scale``; refuse unknown units (largest extent outside
   ``[min_extent_m, max_extent_m]``) and a flat mesh (zero volume);
2. repair (:mod:`tools.objects.mesh_repair`); refuse what cannot be closed; refuse zero volume;
3. mass properties (uniform density): volume, centre of mass, inertia;
4. resting poses (:mod:`tools.objects.stability`); refuse an object with none;
5. the object frame o (:mod:`tools.objects.frame`); the mesh in o; extent; refuse an object
   whose narrowest width does not fit the open hand (``max_width - width_margin``);
6. symmetry (:mod:`tools.objects.symmetry`), proposed in the TOML;
7. convex decomposition for collision (:mod:`tools.objects.decompose`).

:func:`write_object` then writes ``<dir>/<id>.toml``, ``<id>.obj`` (the repaired mesh in o),
``<id>_collision.obj`` (the convex parts in o) and the grasp database beside them
(``grasp_executor.grasp_db.grasp_dir_for``), generated on those parts; the usable grasps from
every resting pose of the written model (hull faces of the collision parts, as the simulator and
the database have them; ``AddResult.prepared.resting``) come from the database's own labels, and
a pose with fewer than ``min_usable_grasps`` is a warning.
Everything is built in a hidden directory inside ``<dir>`` and moved into place at the end (the
TOML last), so a failure leaves nothing behind. Units m, kg, rad.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import math
import os
import re
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from grasp_executor.grasp_db import generate_database, grasp_dir_for, save_database
from messages.objects import ASSETS_DIR, find_object_models, load_object_model, object_search_path
from tools.objects.decompose import convex_decomposition, parts_obj_text
from tools.objects.errors import ObjectInputError
from tools.objects.frame import choose_frame, narrowest_width
from tools.objects.mesh_repair import MassProperties, mass_properties, read_mesh, repair_mesh
from tools.objects.shapes import write_obj
from tools.objects.stability import MARGIN_M, MIN_TIP_RAD, resting_poses, support_faces, usable_from_labels
from tools.objects.symmetry import detect_symmetry
from tools.objects.toml_text import model_toml
from tools.objects.types import AddOptions, AddResult, PreparedObject

__all__ = ["AddOptions", "AddResult", "PreparedObject", "add_object", "prepare_object", "write_object"]

log = logging.getLogger(__name__)
Progress = Callable[[float, str], None]
_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,30}$")  # grasp ids "<id>/ccc.nnnn" fit 40 chars


def _quiet(_f: float, _s: str) -> None:
    return None


def _check_id(object_id: str) -> None:
    if not _ID_RE.match(object_id):
        raise ObjectInputError(
            f"invalid object id {object_id!r}: use 1-31 letters, digits, '_' or '-', "
            "starting with a letter or digit"
        )


def _units(V: np.ndarray, opts: AddOptions) -> None:
    ext = V.max(axis=0) - V.min(axis=0)
    big = float(ext.max())
    if opts.min_extent_m <= big <= opts.max_extent_m:
        return
    hint = ""
    for s, unit in ((0.001, "millimetres"), (0.01, "centimetres"), (0.0254, "inches")):
        if opts.min_extent_m <= big * s * 10 and big * s <= 0.5:
            hint = f"; if the file is in {unit}, pass --scale {opts.scale * s:g}"
            break
    raise ObjectInputError(
        f"unknown units: the largest extent is {big:.4g} m after --scale {opts.scale:g} (expected "
        f"{1e3 * opts.min_extent_m:g} mm to {opts.max_extent_m:g} m){hint}"
    )


def prepare_object(
    mesh_path: Path | str, object_id: str, opts: AddOptions | None = None, progress: Progress = _quiet
) -> PreparedObject:
    """Steps 1-7 of the module docstring; raises ObjectInputError naming the problem."""
    opts = opts or AddOptions()
    _check_id(object_id)
    if opts.mass_kg is not None and not (math.isfinite(opts.mass_kg) and opts.mass_kg > 0.0):
        raise ObjectInputError(f"--mass-kg must be positive, got {opts.mass_kg}")
    if not (math.isfinite(opts.friction) and opts.friction > 0.0):
        raise ObjectInputError(f"--friction must be positive, got {opts.friction}")
    path = Path(mesh_path)
    progress(0.01, "reading")
    V, F = read_mesh(path, opts.scale)
    _units(V, opts)
    sv = np.linalg.svd(V - V.mean(axis=0), compute_uv=False)
    if sv[2] <= 1e-9 * sv[0]:
        raise ObjectInputError(f"zero volume: {path.name} is flat (all its vertices lie in one plane)")
    progress(0.03, "repairing")
    V, F, rep = repair_mesh(V, F, max_hole_area_frac=opts.max_hole_area_frac)
    mp = mass_properties(V, F)
    if mp.volume_m3 < opts.min_volume_m3:
        raise ObjectInputError(
            f"zero volume: the closed mesh encloses {mp.volume_m3 * 1e9:.3g} mm^3 "
            f"(< {opts.min_volume_m3 * 1e9:g} mm^3)"
        )
    progress(0.06, "resting poses")
    Vc = V - mp.com_m
    rest_c = resting_poses(Vc)
    if not rest_c:
        best = support_faces(Vc)
        tip = ""
        if best:  # the face nearest to stable, and which of the two conditions it fails
            b, fails = best[0], []
            if b.tip_angle_rad < MIN_TIP_RAD:
                fails.append(f"tips over at {math.degrees(b.tip_angle_rad):.1f} deg")
            if b.margin_m < MARGIN_M:
                fails.append(f"holds the centre of mass {1e3 * b.margin_m:.1f} mm inside it")
            tip = f"the best face {' and '.join(fails)}"
        raise ObjectInputError(
            f"no stable resting pose: {tip or 'no hull face holds the centre of mass'} (a face needs the "
            f"centre of mass {1e3 * MARGIN_M:g} mm inside it and a tip angle of "
            f"{math.degrees(MIN_TIP_RAD):.1f} deg; a ball or a rounded object rolls)"
        )
    R = choose_frame(mp.inertia_per_density_m5, rest_c)
    V_o = Vc @ R.T
    width, _ = narrowest_width(V_o)
    if width >= opts.max_width_m:
        raise ObjectInputError(
            f"too large for the hand: the narrowest width is {1e3 * width:.1f} mm; the hand opens "
            f"{1e3 * opts.executor.gripper_open_width_m:.0f} mm and needs "
            f"{1e3 * opts.executor.advanced.grasp_gen.width_margin_m:.0f} mm of margin "
            f"(< {1e3 * opts.max_width_m:.1f} mm)"
        )
    mass = opts.mass_kg if opts.mass_kg is not None else opts.density_kg_m3 * mp.volume_m3
    payload = opts.executor.hardware.arm.payload_kg
    if mass > payload:
        how = (
            "as given"
            if opts.mass_kg is not None
            else f"{opts.density_kg_m3:g} kg/m^3 x {mp.volume_m3 * 1e6:.0f} cm^3"
        )
        raise ObjectInputError(
            f"too heavy for the arm: {mass:.2f} kg ({how}) > its payload {payload:g} kg "
            "(a wrong --scale, or give --mass-kg)"
        )
    resting = [dataclasses.replace(p, normal_o=R @ p.normal_o) for p in rest_c]
    resting.sort(key=lambda p: (-round(p.tip_angle_rad, 6), float(p.normal_o[2])))  # upright first
    mass_o = MassProperties(mp.volume_m3, np.zeros(3), R @ mp.inertia_per_density_m5 @ R.T)
    progress(0.1, "symmetry")
    sym = detect_symmetry(V_o, F, mass_o.inertia_per_density_m5, opts.symmetry)
    progress(0.2, "convex decomposition")
    parts = convex_decomposition(V_o, F, opts.decomposition)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ mp.com_m
    ext = V_o.max(axis=0) - V_o.min(axis=0)
    return PreparedObject(
        object_id=object_id,
        source=path.resolve(),
        source_sha256=hashlib.sha256(path.read_bytes()).hexdigest(),
        scale=opts.scale,
        V_o=V_o,
        F_o=F,
        parts=parts,
        T_o_file=T,
        mass=mass_o,
        mass_kg=float(mass),
        density_kg_m3=None if opts.mass_kg is not None else opts.density_kg_m3,
        friction=opts.friction,
        extent_m=(float(ext[0]), float(ext[1]), float(ext[2])),
        width_m=width,
        resting=resting,
        symmetry=sym,
        repair=rep,
    )


def _refuse_existing(object_id: str, objects_dir: Path, force: bool) -> None:
    """An id already on the search path (``objects_dir`` first) is refused unless ``force``."""
    old = find_object_models(object_search_path([objects_dir])).get(object_id)
    if old is not None and not force:
        raise ObjectInputError(f"object id {object_id!r} already exists ({old}); pass --force to replace it")


def write_object(
    prep: PreparedObject,
    objects_dir: Path | str = ASSETS_DIR,
    opts: AddOptions | None = None,
    progress: Progress = _quiet,
    force: bool = False,
) -> AddResult:
    """Write the model and its grasp database into ``objects_dir`` (module docstring)."""
    opts = opts or AddOptions()
    out = Path(objects_dir).expanduser().resolve()
    _refuse_existing(prep.object_id, out, force)
    made_dir = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{prep.object_id}.", dir=out))
    moved: list[Path] = []
    made_grasp_dir = False
    try:
        oid = prep.object_id
        write_obj(tmp / f"{oid}.obj", prep.V_o, prep.F_o, f"{oid}: repaired mesh in the object frame o (m)")
        header = f"{oid}: {len(prep.parts)} convex collision parts in the object frame o (m)"
        (tmp / f"{oid}_collision.obj").write_text(parts_obj_text(prep.parts, header))
        (tmp / f"{oid}.toml").write_text(model_toml(prep, opts, out))
        model = load_object_model(oid, tmp)
        progress(0.3, "grasp database")
        database = generate_database(
            model, opts.executor, progress=lambda f, s: progress(0.3 + 0.65 * f, f"grasp database: {s}")
        )
        save_database(database, tmp / "grasps")
        # the written model's resting poses (its collision mesh) and the database's labels
        prep = dataclasses.replace(prep, resting=list(database.resting))
        usable = usable_from_labels(database, opts.executor)
        warnings = [
            f"resting pose {k} (face normal {np.round(p.normal_o, 3).tolist()} down): only {u.usable} "
            f"usable grasps (< {opts.min_usable_grasps}; {u.from_below} from below, {u.pregrasp_low} "
            f"pre-grasp too low, {u.hand_hits_table} hand hits the table)"
            for k, (p, u) in enumerate(zip(prep.resting, usable, strict=True))
            if u.usable < opts.min_usable_grasps
        ]
        low = opts.executor.advanced.grasp_db.min_contact_fraction
        warnings += [
            f"resting pose {k}: {u.low_contact} of its {u.usable} usable grasps are fallback grasps "
            f"(pad contact below {low:g} of the pad: a low object, a slope; expect a lower P(success))"
            for k, u in enumerate(usable)
            if u.low_contact
        ]
        if not database.grasps:
            warnings.insert(0, "the grasp database is empty: no antipodal grasp fits the hand")
        progress(0.98, "writing")
        grasp_dir = grasp_dir_for(dataclasses.replace(model, source_dir=out))
        made_grasp_dir = not grasp_dir.exists()
        grasp_dir.mkdir(parents=True, exist_ok=True)
        moves = [(tmp / "grasps" / n, grasp_dir / n) for n in (f"{oid}.npz", f"{oid}.json")]
        moves += [(tmp / n, out / n) for n in (f"{oid}_collision.obj", f"{oid}.obj", f"{oid}.toml")]
        for src, dst in moves:  # the TOML last: until it is there, the object does not exist
            os.replace(src, dst)
            moved.append(dst)
    except BaseException:
        for p in moved:
            p.unlink(missing_ok=True)
        if made_grasp_dir:
            shutil.rmtree(grasp_dir, ignore_errors=True)
        if made_dir:
            shutil.rmtree(out, ignore_errors=True)
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    progress(1.0, "done")
    return AddResult(prep, out / f"{oid}.toml", grasp_dir / f"{oid}.npz", len(database), usable, warnings)


def add_object(
    mesh_path: Path | str,
    object_id: str,
    objects_dir: Path | str = ASSETS_DIR,
    opts: AddOptions | None = None,
    progress: Progress = _quiet,
    force: bool = False,
) -> AddResult:
    """:func:`prepare_object` then :func:`write_object`; refuses an existing id before the work."""
    _check_id(object_id)
    _refuse_existing(object_id, Path(objects_dir).expanduser().resolve(), force)
    prep = prepare_object(mesh_path, object_id, opts, progress)
    return write_object(prep, objects_dir, opts, progress, force)
