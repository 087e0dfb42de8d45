"""Grasp tuning of the executor (``[executor.advanced]`` tables ``grasp_gen``, ``uncertainty``,
``grasp_db``): box-grasp generation, the P(success) model and the offline grasp database. The
hand's geometry these use is ``messages.hardware.HandDescription`` (``[hardware.hand]``).
Units are in the field names (m, rad, N)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from messages.validate import require as _check

__all__ = ["GraspDBConfig", "GraspGenConfig", "UncertaintyConfig"]


@dataclass(frozen=True)
class GraspGenConfig:
    """Antipodal box-grasp generation (see grasps.py for the quality criterion)."""

    width_margin_m: float = 0.005  # object width must be < max_width - margin
    depths_m: tuple[float, ...] = (0.015, 0.025, 0.034)  # TCP depth below the entry face
    lateral_offsets_m: tuple[float, ...] = (-0.015, 0.0, 0.015)  # along the face, from centre
    palm_clearance_m: float = 0.004  # depth <= tcp_to_palm - clearance
    min_contact_fraction: float = 0.5  # of the pad area that must lie on the face
    slack_ref_m: float = 0.010  # per-side opening slack that earns the full slack score
    gravity_m_s2: float = 9.81

    def __post_init__(self) -> None:
        _check(len(self.depths_m) > 0, "grasp_gen.depths_m must not be empty")
        _check(min(self.depths_m) > 0.0, "grasp_gen.depths_m must be > 0")
        _check(len(self.lateral_offsets_m) > 0, "grasp_gen.lateral_offsets_m must not be empty")
        _check(0.0 < self.min_contact_fraction <= 1.0, "grasp_gen.min_contact_fraction in (0,1]")
        _check(self.slack_ref_m > 0.0, "grasp_gen.slack_ref_m must be > 0")


UNCERTAINTY_METHODS = ("polytope", "closed_form", "monte_carlo")


@dataclass(frozen=True)
class UncertaintyConfig:
    """P(success) under the pose covariance (grasp_executor/uncertainty.py)."""

    min_p_success: float = 0.9  # candidates below are refused with REFUSAL_REASON
    # the last attempt after a "too_uncertain" one (the estimate did not get certain enough in
    # more observations: its floor is the cameras' calibration) takes the best grasp down to this
    # P(success) rather than none; = min_p_success: never
    last_resort_min_p_success: float = 0.5
    rotation_share: float = 0.5  # of each translation constraint's room the rotations may use
    finger_clearance_m: float = 0.0  # kept free between open finger and object (per side)
    max_rotation_rad: float = 0.3  # validity range of the first-order region
    # "polytope": sampled over the first-order constraints (mc_samples); "closed_form": the
    # inscribed box's Gaussian CDF (conservative); "monte_carlo": the box, exact SE(3) errors
    method: str = "polytope"
    mc_samples: int = 20000
    seed: int = 0  # Monte-Carlo samples and the scipy box-CDF integration

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_p_success <= 1.0:
            raise ValueError(f"min_p_success must be in [0, 1], got {self.min_p_success}")
        if not 0.0 <= self.last_resort_min_p_success <= self.min_p_success:
            raise ValueError(
                "last_resort_min_p_success must be in [0, min_p_success], got "
                f"{self.last_resort_min_p_success} (min_p_success {self.min_p_success})"
            )
        if not 0.0 < self.rotation_share < 1.0:
            raise ValueError(f"rotation_share must be in (0, 1), got {self.rotation_share}")
        if self.finger_clearance_m < 0.0 or not self.max_rotation_rad > 0.0:
            raise ValueError("finger_clearance_m must be >= 0 and max_rotation_rad > 0")
        if self.method not in UNCERTAINTY_METHODS:
            raise ValueError(f"method must be one of {UNCERTAINTY_METHODS}, got {self.method!r}")
        if self.mc_samples < 100:
            raise ValueError("mc_samples must be >= 100")


@dataclass(frozen=True)
class GraspDBConfig:
    """Grasp-database generation (grasp_executor/grasp_db.py)."""

    mesh_source: str = "collision"  # "collision": what the pads touch in physics; or "visual"
    friction_mu: float = 0.0  # 0: the model's friction coefficient
    n_seeds: int = 1500
    n_approach: int = 12
    min_width_m: float = 0.005
    pad_samples: tuple[int, int] = (10, 4)  # along z_g, x_g
    contact_tol_m: float = 0.0015
    # of a pad's samples on the object (box grasps: grasp_gen.min_contact_fraction); 0.25 lets a
    # 10 mm high object lying on the table be taken from above with the fingertips
    # table_clearance_m above the collision margin (5.8 of the pad's 20 mm on the object)
    min_contact_fraction: float = 0.25
    # A resting pose left with fewer than fallback_min_usable usable grasps (a plate lying flat,
    # 8 mm high, whose pads the table keeps to 4 of their 20 mm; a cone, whose pads touch its
    # slope on a 2 mm strip) is filled again from its remaining candidates with these lower
    # bounds: the best grasps there are, stored with their (low) quality and contact factor,
    # instead of none. 0 = no second pass.
    fallback_min_usable: int = 10
    fallback_contact_fraction: float = 0.08
    fallback_min_quality: float = 0.005
    # resting poses: approaches defined in each pose, turned about the closing line from the
    # downward vertical (0: from above, pi/2: from the side), for lines at most
    # rest_max_line_tilt_rad from the table plane; a frame whose open hand reaches into the table
    # also backed off until its lowest point is table_clearance_m above the collision margin
    rest_approach_tilts_rad: tuple[float, ...] = (0.0, -math.pi / 4, math.pi / 4, -math.pi / 2, math.pi / 2)
    rest_max_line_tilt_rad: float = math.radians(60.0)
    # per resting pose, closing lines along sample normals turned level (across the corners of
    # a prism on its side): at most rest_level_lines, faces within rest_level_max_deg of the line
    rest_level_lines: int = 500
    rest_level_max_deg: float = 70.0
    table_clearance_m: float = 0.001
    finger_clearance_m: float = 0.002
    pregrasp_offset_m: float = 0.0  # 0: ExecutorConfig.pregrasp_offset_m
    n_body_points: int = 8000
    dedupe_dist_m: float = 0.006
    dedupe_angle_rad: float = math.radians(20.0)
    max_grasps: int = 500
    min_quality: float = 0.05
    min_shift_room_m: float = 0.001  # a kept grasp tolerates this shift along x_g and z_g
    quality_resolution: float = 0.02  # qualities closer than this rank as equal
    evals_per_turn: int = 40  # evaluations a bin may spend per round-robin turn
    # after this many evaluations a turn that spent its budget takes the best grasp evaluated
    # so far instead of evaluating on until no pending bound is higher (bounds the time)
    exact_greedy_evals: int = 6000
    n_axis_steps: int = 12
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mesh_source not in ("collision", "visual"):
            raise ValueError(
                f"grasp_db.mesh_source must be 'collision' or 'visual', got {self.mesh_source!r}"
            )
        if not self.friction_mu >= 0.0 or not self.pregrasp_offset_m >= 0.0:
            raise ValueError("grasp_db.friction_mu and pregrasp_offset_m must be >= 0 (0: the default)")
        for name in (
            "n_seeds",
            "n_approach",
            "n_body_points",
            "max_grasps",
            "n_axis_steps",
            "evals_per_turn",
            "exact_greedy_evals",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"grasp_db.{name} must be >= 1")
        if len(self.pad_samples) != 2 or min(self.pad_samples) < 1:
            raise ValueError("grasp_db.pad_samples needs two counts >= 1")
        for name in (
            "min_width_m",
            "contact_tol_m",
            "dedupe_dist_m",
            "dedupe_angle_rad",
            "quality_resolution",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"grasp_db.{name} must be > 0")
        if not 0.0 < self.min_quality <= 1.0:
            raise ValueError("grasp_db.min_quality must be in (0, 1]")
        if not 0.0 < self.min_contact_fraction <= 1.0:
            raise ValueError("grasp_db.min_contact_fraction must be in (0, 1]")
        if self.fallback_min_usable < 0:
            raise ValueError("grasp_db.fallback_min_usable must be >= 0 (0: no fallback pass)")
        if not 0.0 < self.fallback_contact_fraction <= self.min_contact_fraction:
            raise ValueError("grasp_db.fallback_contact_fraction must be in (0, min_contact_fraction]")
        if not 0.0 < self.fallback_min_quality <= self.min_quality:
            raise ValueError("grasp_db.fallback_min_quality must be in (0, min_quality]")
        if not all(math.isfinite(t) and abs(t) <= math.pi / 2 for t in self.rest_approach_tilts_rad):
            raise ValueError("grasp_db.rest_approach_tilts_rad must be finite angles in [-pi/2, pi/2]")
        if self.rest_level_lines < 0 or not 0.0 < self.rest_level_max_deg < 90.0:
            raise ValueError("grasp_db.rest_level_lines must be >= 0 and rest_level_max_deg in (0, 90)")
        if not 0.0 <= self.rest_max_line_tilt_rad <= math.pi / 2:
            raise ValueError("grasp_db.rest_max_line_tilt_rad must be in [0, pi/2]")
        if not (math.isfinite(self.table_clearance_m) and self.table_clearance_m >= 0.0):
            raise ValueError("grasp_db.table_clearance_m must be >= 0")
