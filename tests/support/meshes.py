"""Generated test meshes for the object pipeline (tools.objects.shapes builds them); metres."""

from __future__ import annotations

import math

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
