"""Observations of a static box as the front end sends them, for back-end and log tests.

The box (box_a, its 3 discrete symmetries declared) stands at ``T_BO``; the camera ``T_BC``
at (1.05, 0, 0.55) m looks at (0.5, 0, 0.05) m; each observation draws its error from
``COV_CO`` (0.01 rad / 2 mm per axis, GTSAM order) and publishes ``COV_BC``.
:func:`observation_with_flip` makes the lego brick's, with its upside-down alternative scored.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from messages.objects import load_object_model
from messages.se3 import exp_se3, inv, look_at, make_T, rot_x, rot_z
from messages.types import AlternativePose, PoseObservation, Symmetry

OBJ = "box_a"
BOX_SYMMETRY = Symmetry.of_model(load_object_model(OBJ))
SIGMA_CO = np.array([0.01, 0.01, 0.01, 0.002, 0.002, 0.002])  # rad x3, m x3
COV_CO = np.diag(SIGMA_CO**2)
COV_BC = np.diag(np.full(6, 1e-4**2))
T_BO = make_T(rot_z(0.3), (0.5, 0.0, 0.055))
T_BC = look_at((1.05, 0.0, 0.55), (0.5, 0.0, 0.05))


def observation(
    rng: np.random.Generator,
    stamp_s: float,
    T_bo: np.ndarray = T_BO,
    object_id: str = OBJ,
    symmetry: Symmetry | None = None,
) -> PoseObservation:
    """One noisy observation of ``T_bo``; the box's symmetry for box_a, none otherwise."""
    if symmetry is None:
        symmetry = BOX_SYMMETRY if object_id == OBJ else Symmetry()
    xi = np.linalg.cholesky(COV_CO) @ rng.standard_normal(6)
    return PoseObservation(
        stamp_s=stamp_s,
        object_id=object_id,
        camera_id="front",
        T_co=inv(T_BC) @ T_bo @ exp_se3(xi),
        cov_co=COV_CO,
        T_bc=T_BC,
        cov_bc=COV_BC,
        fitness=0.9,
        inlier_rmse_m=0.002,
        correspondences=900,
        points_used=1000,
        symmetry=symmetry,
    )


LEGO = "lego"
LEGO_SYMMETRY = Symmetry.of_model(load_object_model(LEGO))
#: the lego brick upside down (about its x axis, 4 mm up: the studs), frame o
LEGO_FLIP = make_T(rot_x(np.pi), (0.0, 0.0, 0.004))


def observation_with_flip(rng: np.random.Generator, stamp_s: float, d: float, T_bo: np.ndarray = T_BO):
    """A noisy observation of the lego brick at ``T_bo`` with its flip as the alternative, scored
    ``d`` nats from the primary (both noisy; the primary is the truth)."""
    o = observation(rng, stamp_s, T_bo, LEGO, LEGO_SYMMETRY)
    xi = np.linalg.cholesky(COV_CO) @ rng.standard_normal(6)
    T_alt = inv(T_BC) @ T_bo @ LEGO_FLIP @ exp_se3(xi)
    s = float(rng.uniform(-40.0, -10.0))
    return dataclasses.replace(o, score=s, alternatives=(AlternativePose(T_alt, s + d),))
