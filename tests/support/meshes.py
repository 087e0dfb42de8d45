"""Generated test meshes for the object pipeline (tools.objects.shapes builds them); metres."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from tools.objects import shapes as S

#: a U in the xy-plane, 60 x 50 mm, open towards +y: the slot x in [15, 45] mm, y > 12 mm
U_XY = [
    [0, 0],
    [0.06, 0],
    [0.06, 0.05],
    [0.045, 0.05],
    [0.045, 0.012],
    [0.015, 0.012],
    [0.015, 0.05],
    [0, 0.05],
]
#: an L in the xy-plane: arms 60 and 50 mm, 15 mm thick
L_XY = [[0, 0], [0.06, 0], [0.06, 0.015], [0.015, 0.015], [0.015, 0.05], [0, 0.05]]


def ball(radius_m: float, rings: int = 24, segments: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere centred on the origin (it rolls: no stable resting pose)."""
    a = np.linspace(0.0, math.pi, rings + 1)[1:-1]
    ring = zip(radius_m * np.sin(a), -radius_m * np.cos(a), strict=True)
    return S.revolve([(0.0, -radius_m), *ring, (0.0, radius_m)], segments)


def write_model(
    directory: Path,
    object_id: str,
    V: np.ndarray,
    F: np.ndarray,
    mass_kg: float,
    rotvecs: tuple = (),
    axis: tuple | None = None,
) -> Path:
    """A model TOML + OBJ for mesh ``V, F`` (m, already in the object frame: origin at the centre
    of mass) in ``directory``; ``rotvecs`` its discrete symmetries (none if empty), ``axis`` a
    continuous symmetry axis (unit, frame o; with ``rotvecs`` as its extra discrete symmetries)."""
    directory.mkdir(parents=True, exist_ok=True)
    S.write_obj(directory / f"{object_id}.obj", V, F)
    ext = ", ".join(f"{x:.9g}" for x in V.max(axis=0) - V.min(axis=0))
    sym = ""
    if rotvecs:
        sym = f'symmetry = "discrete"\nsymmetry_rotvecs = {[list(map(float, r)) for r in rotvecs]}\n'
    if axis is not None:
        sym = sym.replace('"discrete"', '"continuous"') or 'symmetry = "continuous"\n'
        sym += f"symmetry_axis = {list(map(float, axis))}\n"

    toml = f'id = "{object_id}"\nmesh = "{object_id}.obj"\nextent_m = [{ext}]\nmass_kg = {mass_kg}\n{sym}'
    path = directory / f"{object_id}.toml"
    path.write_text(toml)
    return path
