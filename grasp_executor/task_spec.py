"""What the executor is asked to do (``[executor] task``) and where the objects go (pure).

A task is ``""`` (the scenario's target: ``pick <target>``), ``"pick ID [ID ...]"`` (these objects,
in this order) or ``"clear"`` (every object the scenario names, the order chosen while clearing:
:mod:`grasp_executor.task`). :func:`place_spots` gives each object its own place position.
Units: m; positions in the robot base frame b.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Task", "grid_spots", "parse_task", "place_spots"]

#: at most this many objects in one task
MAX_TASK_OBJECTS = 32


@dataclass(frozen=True)
class Task:
    """``kind`` "pick" (``object_ids`` in this order) or "clear" (``object_ids``: every object
    the scenario names, in its order; the task orders them as it goes)."""

    kind: str
    object_ids: tuple[str, ...]

    @property
    def single(self) -> bool:
        """One object picked: the executor's run is one pick, as before tasks existed."""
        return self.kind == "pick" and len(self.object_ids) == 1


def parse_task(text: str, known: Sequence[str], target: str) -> Task:
    """The task ``text`` names, over the scenario's objects ``known`` (model ids) and its
    ``target``; ValueError naming the problem (an unknown id lists the known ones)."""
    if not isinstance(text, str):
        raise ValueError(f"executor.task must be a string, got {type(text).__name__}")
    words = text.split()
    known_ids = tuple(dict.fromkeys(known))
    if not words:
        return Task("pick", (target,))
    if words[0] == "clear":
        if len(words) > 1:
            raise ValueError(f"executor.task 'clear' takes no object ids, got {text!r}")
        return Task("clear", known_ids)
    if words[0] != "pick":
        raise ValueError(f"executor.task must be '', 'pick ID [ID ...]' or 'clear', got {text!r}")
    ids = tuple(words[1:])
    if not ids:
        raise ValueError("executor.task 'pick' needs at least one object id")
    if len(ids) > MAX_TASK_OBJECTS:
        raise ValueError(f"executor.task names {len(ids)} objects, at most {MAX_TASK_OBJECTS}")
    unknown = [i for i in ids if i not in known_ids]
    if unknown:
        raise ValueError(f"executor.task names unknown objects {unknown}: the scenario has {list(known_ids)}")
    if len(set(ids)) != len(ids):
        raise ValueError(f"executor.task names an object twice: {list(ids)}")
    return Task("pick", ids)


def grid_spots(
    place_xyz_m: Sequence[float], region_xy_m: Sequence[float], spacing_m: float
) -> list[tuple[float, float, float]]:
    """Every place position: ``place_xyz_m`` first, then the points of a grid of ``spacing_m``
    through it that lie in ``region_xy_m`` = (x_min, x_max, y_min, y_max), the largest x first
    (nearest the fixed camera, which looks along -x: an object set down later is not hidden
    behind one set down before it when its place is checked), then nearest the place pose in y.
    The height is the place pose's: each object is set down at its own resting height anyway.
    Measured at the first version (nearest the place pose first): cyl_a set down 10 cm behind
    box_a, as the camera sees it, was not registered there again (high RMSE), its place unverified."""
    x0, y0, z0 = (float(v) for v in place_xyz_m)
    xa, xb, ya, yb = (float(v) for v in region_xy_m)
    if not (spacing_m > 0 and xa <= xb and ya <= yb):
        raise ValueError(f"place region {list(region_xy_m)} / spacing {spacing_m} m is not a region")
    i = np.arange(math.floor((xa - x0) / spacing_m), math.ceil((xb - x0) / spacing_m) + 1)
    j = np.arange(math.floor((ya - y0) / spacing_m), math.ceil((yb - y0) / spacing_m) + 1)
    pts = [
        (x0 + a * spacing_m, y0 + b * spacing_m)
        for a in i
        for b in j
        if (a, b) != (0, 0)
        and xa - 1e-9 <= x0 + a * spacing_m <= xb + 1e-9
        and ya - 1e-9 <= y0 + b * spacing_m <= yb + 1e-9
    ]
    pts.sort(key=lambda p: (-round(p[0], 6), abs(p[1] - y0), p[1]))
    return [(x0, y0, z0)] + [(round(x, 6), round(y, 6), z0) for x, y in pts]


def place_spots(
    place_xyz_m: Sequence[float], region_xy_m: Sequence[float], spacing_m: float, n: int
) -> list[tuple[float, float, float]]:
    """The first ``n`` of :func:`grid_spots`; ValueError when the region holds fewer."""
    if n <= 1:
        x0, y0, z0 = (float(v) for v in place_xyz_m)
        return [(x0, y0, z0)][:n]
    spots = grid_spots(place_xyz_m, region_xy_m, spacing_m)
    if len(spots) < n:
        raise ValueError(
            f"the place region {list(region_xy_m)} holds {len(spots)} spots {spacing_m} m apart, "
            f"the task needs {n}"
        )
    return spots[:n]
