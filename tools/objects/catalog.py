"""``posegrasp objects list`` and ``objects check``: what is on the object search path, whether
each grasp database is current, and how many grasps each resting pose leaves usable.

A database is *current* when ``grasp_executor.grasp_db.load_database`` accepts it (generator
version, mesh, model, configuration and labels hashes match). The resting poses are the model's
(:meth:`messages.objects.ObjectModel.resting_poses`: hull faces of the collision mesh, the centre
of mass at the origin of o, as the simulator has it); the usable grasps from each are the
database's own labels (:func:`tools.objects.stability.usable_from_labels`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from grasp_executor.config import ExecutorConfig
from grasp_executor.grasp_db import GraspDatabase, StaleDatabaseError, grasp_dir_for, load_database
from messages.objects import ObjectModel, find_object_models, load_object_model
from tools.objects.stability import RestingPose, UsableCount, usable_from_labels

__all__ = ["CheckReport", "ObjectEntry", "check_object", "list_entries", "symmetry_summary"]


@dataclass(frozen=True)
class ObjectEntry:
    """One model on the search path (``shadowed``: the same id further down the path)."""

    object_id: str
    toml_path: Path
    extent_m: tuple[float, float, float]
    symmetry: str
    n_grasps: int | None  # from the stored database header; None: no database
    database: str  # "current", or why not
    shadowed: tuple[Path, ...]


@dataclass(frozen=True)
class CheckReport:
    """``objects check``: the entry, its resting poses and the usable grasps from each."""

    entry: ObjectEntry
    resting: list[RestingPose]
    usable: list[UsableCount]

    @property
    def current(self) -> bool:
        return self.entry.database == "current"


def symmetry_summary(model: ObjectModel) -> str:
    """ "none", "discrete (N)" or "continuous [axis] (+N)" in a few characters."""
    if model.symmetry == "none":
        return "none"
    if model.symmetry == "discrete":
        return f"discrete ({len(model.symmetries)})"
    a = np.asarray(model.symmetry_axis, float)
    axis = next((n for n, e in zip("xyz", np.eye(3), strict=True) if abs(a @ e) > 1 - 1e-9), None)
    axis = axis or "[" + " ".join(f"{x + 0.0:.2f}" for x in a) + "]"
    extra = f" + {len(model.symmetries)}" if model.symmetries else ""
    return f"continuous {axis}{extra}"


def _database(
    model: ObjectModel, dirs: Sequence[Path], cfg: ExecutorConfig
) -> tuple[int | None, str, GraspDatabase | None]:
    """(grasp count in the stored header, "current" or why not, the database if current)."""
    header = grasp_dir_for(model) / f"{model.object_id}.json"
    n = json.loads(header.read_text()).get("count") if header.is_file() else None
    try:
        db = load_database(model.object_id, cfg, assets_dir=list(dirs))
    except StaleDatabaseError as e:
        return n, str(e).split(";")[0], None
    return n, "current", db


def _entry(
    object_id: str, dirs: Sequence[Path], cfg: ExecutorConfig
) -> tuple[ObjectEntry, ObjectModel, GraspDatabase | None]:
    model = load_object_model(object_id, list(dirs))
    n, state, db = _database(model, dirs, cfg)
    toml = Path(model.source_dir or ".") / f"{object_id}.toml"
    others = tuple(Path(d) / f"{object_id}.toml" for d in dirs if (Path(d) / f"{object_id}.toml").is_file())
    entry = ObjectEntry(
        object_id, toml, model.extent_m, symmetry_summary(model), n, state,
        tuple(p for p in others if p.resolve() != toml.resolve()),
    )  # fmt: skip
    return entry, model, db


def list_entries(dirs: Sequence[Path], cfg: ExecutorConfig | None = None) -> list[ObjectEntry]:
    """Every model on the path ``dirs`` (first directory wins), sorted by id; a model file that
    does not load is listed with the reason in ``database``."""
    cfg = cfg or ExecutorConfig()
    out = []
    for oid, path in find_object_models(list(dirs)).items():
        try:
            out.append(_entry(oid, dirs, cfg)[0])
        except ValueError as e:
            out.append(ObjectEntry(oid, path, (0.0, 0.0, 0.0), "?", None, f"bad model: {e}", ()))
    return out


def check_object(object_id: str, dirs: Sequence[Path], cfg: ExecutorConfig | None = None) -> CheckReport:
    """The database state and the usable grasps from every stable resting pose of one model
    (unknown id: ``messages.objects.UnknownObjectError``)."""
    cfg = cfg or ExecutorConfig()
    entry, model, db = _entry(object_id, dirs, cfg)
    rest = list(model.resting_poses())
    usable: list[UsableCount] = usable_from_labels(db, cfg) if db is not None else []
    return CheckReport(entry, rest, usable)
