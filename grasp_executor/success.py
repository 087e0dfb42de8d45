"""Grasp outcome classification from gripper width and the object's height (pure, no I/O).

Inputs are what the executor measures itself: the finger opening (m) reported by the robot
after closing (and optionally after lifting), and the *estimated* object centre height z (m,
frame b) before and after the lift from re-perception, never from the simulator.

Classes (``failure_class``):

* ``"ok"``         -- width within ``expected +- band`` and the object rose by at least
  ``min_rise_fraction * lift_height_m``.
* ``"missed"``     -- width below ``expected - band``: the fingers closed on nothing (or on
  a corner) at closure.
* ``"blocked"``    -- width above ``expected + band``: the fingers stopped on something wider
  (another face, an edge, a neighbour) -- the object is not held as planned.
* ``"dropped"``    -- width was right at closure but fell below the band after the lift:
  the object slipped out of the fingers during the lift.
* ``"slipped"``    -- width right, but the object did not rise enough (it slid in the fingers
  or stayed on the table while the fingers squeezed it).
* ``"unverified"`` -- width right but no valid height after the lift (object not observed),
  with ``require_observation``: the grasp cannot be confirmed by perception. Without it (the
  executor's default: a small object in the hand is hidden by it), a width still in the band
  after the lift is the evidence that the object is held (a slipped object leaves the fingers
  free to close: "dropped"), and the place check re-perceives the object afterwards.
"""

from __future__ import annotations

import math
from typing import NamedTuple

__all__ = ["FAILURE_CLASSES", "GraspOutcome", "assess_closure", "assess_grasp"]

FAILURE_CLASSES = ("ok", "missed", "blocked", "dropped", "slipped", "unverified")


class GraspOutcome(NamedTuple):
    """``(success, failure_class, reason)``; unpacks like a 3-tuple."""

    success: bool
    failure_class: str  # one of FAILURE_CLASSES
    reason: str


def _finite(name: str, v: float) -> float:
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


def assess_closure(width_m: float, expected_width_m: float, band_m: float) -> GraspOutcome:
    """Check the finger opening right after closing, before lifting.

    ``ok`` if ``|width - expected| <= band``; ``missed`` if narrower, ``blocked`` if wider.
    """
    w = _finite("width_m", width_m)
    we = _finite("expected_width_m", expected_width_m)
    band = _finite("band_m", band_m)
    if w < 0.0 or we <= 0.0 or band <= 0.0:
        raise ValueError(f"need width_m >= 0, expected_width_m > 0, band_m > 0 (got {w}, {we}, {band})")
    if w < we - band:
        return GraspOutcome(
            False, "missed", f"closed to {w * 1e3:.1f} mm < {we * 1e3:.1f} - {band * 1e3:.1f} mm"
        )
    if w > we + band:
        return GraspOutcome(
            False, "blocked", f"stopped at {w * 1e3:.1f} mm > {we * 1e3:.1f} + {band * 1e3:.1f} mm"
        )
    return GraspOutcome(True, "ok", f"width {w * 1e3:.1f} mm within {we * 1e3:.1f} +- {band * 1e3:.1f} mm")


def assess_grasp(
    width_m: float,
    expected_width_m: float,
    band_m: float,
    object_z_before_m: float,
    object_z_after_m: float | None,
    lift_height_m: float,
    *,
    width_after_lift_m: float | None = None,
    min_rise_fraction: float = 0.5,
    require_observation: bool = True,
) -> GraspOutcome:
    """Classify a finished grasp-and-lift (see the module docstring for the classes).

    ``width_m`` is the opening at closure; ``width_after_lift_m`` (optional) after the lift.
    ``object_z_after_m`` may be None or NaN when the object was not observed after the lift.
    """
    closure = assess_closure(width_m, expected_width_m, band_m)
    if not closure.success:
        return closure
    z0 = _finite("object_z_before_m", object_z_before_m)
    lift = _finite("lift_height_m", lift_height_m)
    if lift <= 0.0 or not 0.0 < min_rise_fraction <= 1.0:
        raise ValueError("lift_height_m must be > 0 and min_rise_fraction in (0, 1]")
    if width_after_lift_m is not None:
        w1 = _finite("width_after_lift_m", width_after_lift_m)
        if w1 < expected_width_m - band_m:
            return GraspOutcome(False, "dropped", f"width fell to {w1 * 1e3:.1f} mm during the lift")
    if object_z_after_m is None or not math.isfinite(float(object_z_after_m)):
        if require_observation or width_after_lift_m is None:
            return GraspOutcome(False, "unverified", "object not observed after the lift")
        return GraspOutcome(
            True,
            "ok",
            f"held at {w1 * 1e3:.1f} mm after the lift; not re-perceived (hidden by the hand)",
        )
    rise = float(object_z_after_m) - z0
    need = min_rise_fraction * lift
    if rise < need:
        return GraspOutcome(
            False, "slipped", f"object rose {rise * 1e3:.1f} mm < {need * 1e3:.1f} mm required"
        )
    return GraspOutcome(True, "ok", f"held at {width_m * 1e3:.1f} mm, rose {rise * 1e3:.1f} mm")
