"""Motion tuning of the grasp executor (``[executor.advanced]`` tables ``ik``, ``collision``,
``selection``, ``planner``): IK, collision margins, grasp selection and OMPL planning.
Units are in the field names (m, rad, s)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from messages.validate import require as _check

__all__ = ["PLANNER_NAMES", "CollisionConfig", "IKConfig", "OmplPlannerConfig", "SelectionConfig"]

# OMPL geometric planners grasp_executor.ompl_planner maps these names to (see its table of
# what each solved on the pick scene).
PLANNER_NAMES = (
    "rrtconnect",
    "rrt",
    "rrtstar",
    "informedrrtstar",
    "prm",
    "prmstar",
    "kpiece",
    "bkpiece",
    "lbkpiece",
    "bitstar",
)


@dataclass(frozen=True)
class IKConfig:
    """PyBullet IK settings; every solution is verified by FK against the tolerances."""

    max_iterations: int = 100
    residual_threshold: float = 1e-5
    refine_iterations: int = 30  # damped Gauss-Newton steps after PyBullet's answer
    refine_damping: float = 1e-3
    refine_max_step_rad: float = 0.2
    restarts: int = 3  # extra seeds: seed + uniform perturbation, the last one is home
    restart_perturbation_rad: float = 0.4
    random_restarts: int = 6  # then uniform seeds within the joint limits (other IK branches)
    position_tol_m: float = 1e-4  # 0.1 mm
    rotation_tol_rad: float = math.radians(0.1)
    seed: int = 0  # restarts draw from numpy.random.default_rng(seed): deterministic

    def __post_init__(self) -> None:
        _check(self.max_iterations > 0, "ik.max_iterations must be > 0")
        _check(self.refine_iterations >= 0, "ik.refine_iterations must be >= 0")
        _check(self.refine_damping > 0 and self.refine_max_step_rad > 0, "ik refine params > 0")
        _check(self.restarts >= 0 and self.random_restarts >= 0, "ik restarts must be >= 0")
        _check(self.position_tol_m > 0 and self.rotation_tol_rad > 0, "ik tolerances must be > 0")


@dataclass(frozen=True)
class CollisionConfig:
    env_margin_m: float = 0.003  # robot vs table/objects: collision if distance < margin
    self_margin_m: float = 0.0  # robot vs itself (non-adjacent links)
    joint_path_resolution_rad: float = 0.02  # max joint step between checked configs

    def __post_init__(self) -> None:
        _check(self.env_margin_m >= 0 and self.self_margin_m >= 0, "margins must be >= 0")
        _check(self.joint_path_resolution_rad > 0, "joint_path_resolution_rad must be > 0")


@dataclass(frozen=True)
class SceneConfig:
    """What else is on the table, in the planning scene (``[executor.advanced.scene]``).

    Every other object the estimator estimates (``neighbours``) stands in the scene with its
    collision model at its estimate, its collision margin grown by ``neighbour_sigma_factor`` x
    its position std along its least certain direction plus its rotation std x its model's half
    diagonal (at most ``neighbour_max_margin_m``), where it was last estimated. The unknown obstacles of
    each camera's newest report (``obstacles``, at most ``obstacle_max_age_s`` old) stand in it as
    boxes, their edges grown by ``obstacle_padding_m`` on every side; a box that reaches into the
    target's own model box (grown by ``target_exclusion_m``) is left out: those points are the
    target's, seen off its estimate."""

    neighbours: bool = True
    neighbour_sigma_factor: float = 2.0
    neighbour_max_margin_m: float = 0.03
    obstacles: bool = True
    obstacle_max_age_s: float = 3.0
    obstacle_padding_m: float = 0.005
    target_exclusion_m: float = 0.01

    def __post_init__(self) -> None:
        _check(
            self.neighbour_sigma_factor >= 0 and self.neighbour_max_margin_m >= 0,
            "scene: neighbour_sigma_factor and neighbour_max_margin_m must be >= 0",
        )
        _check(self.obstacle_max_age_s > 0, "scene: obstacle_max_age_s must be > 0")
        _check(
            self.obstacle_padding_m >= 0 and self.target_exclusion_m >= 0,
            "scene: obstacle_padding_m and target_exclusion_m must be >= 0",
        )


@dataclass(frozen=True)
class SelectionConfig:
    """Grasp candidate filtering and ranking (selection.py).

    IK runs lazily: the candidates that pass the free checks (approach from below, pre-grasp
    height, reach) are ordered by quality x P(success) and taken round-robin across bins of
    their approach direction z_g in b (polar bands of ``approach_bin_deg`` from straight down,
    the first a single cap, the others split into azimuth sectors of the same width), until
    ``ik_feasible_target`` candidates have verified IK or ``max_ik_calls`` IK solves (or
    ``max_ik_wall_s``) are spent (a bin that failed ``demote_bin_after_failures`` times in a row
    waits until only such bins are left); then the paths are checked best first, and the search goes on
    if none passes. With ``max_ik_wall_s = 0`` the result depends only on the inputs.
    """

    max_approach_up_cos: float = 0.1  # reject if z_g . z_b > this (approach from below)
    # the planning scene's fingers (the simulator's shapes and collision margins: a grasp whose
    # pads alone touch first touches ~4 mm wider than its width) must be clear of the object at
    # the grasp's width plus this (m), else "finger_blocked": a part wider than the contacts
    # (beyond the fingertips, beside the pads) would stop the closing outside the success band
    # (success_width_band_m, 8 mm); 0 turns the check off
    closure_clearance_m: float = 0.0075
    # a grasp whose open hand (swept to its pre-grasp) comes within the collision margin of the
    # table at the estimated pose (the estimate a mm low or tilted; the generator put a low
    # object's fingertips 1 mm above that margin) is raised along -z_g by up to this (m), its
    # P(success) that of the raised pose; 0: never
    max_table_lift_m: float = 0.003
    min_pregrasp_height_m: float = 0.02  # pre-grasp TCP height above the table top
    joint_margin_ref: float = 0.15  # normalised joint-limit margin scale of the score
    travel_ref_rad: float = 6.0  # sum |dq| scale of the travel factor
    check_lift: bool = True
    check_paths: bool = True  # approach / lift Cartesian paths and transit joint path
    cartesian_step_m: float = 0.01
    # straight TCP paths keep only the waypoints a joint-space segment cannot skip within this
    # (m; 0.5 deg in rotation): the trajectory stops at every waypoint (0 = keep them all)
    cartesian_merge_tol_m: float = 0.001
    max_joint_step_rad: float = 0.2  # per Cartesian step; larger = IK branch flip
    follow_up_ik_seeds: int = 3  # grasp / lift IK: seeds tried near the previous solution
    approach_bin_deg: float = 45.0  # width of the approach-direction bins of the round robin
    # a bin whose last this many IK stages failed leaves the rotation until only such bins are
    # left (0: never): a direction the arm cannot take stops costing IK
    demote_bin_after_failures: int = 3
    ik_feasible_target: int = 24  # candidates with verified IK to find before checking paths
    # IK solves per selection (pre-grasp, grasp and lift each count one; a solve costs ~3-30 ms)
    max_ik_calls: int = 400
    # a selection that spent its IK budget with candidates left untried and found nothing: the
    # next one (the retry) gets twice the budget, up to this factor (1: never more). Measured: a
    # mug on its side with two live hypotheses (assets, 5b0bf8b) spent 400 solves with 137-157 of
    # its 500 grasps untried in each of its three attempts, the same search each time.
    max_ik_budget_factor: int = 4
    max_ik_wall_s: float = 0.0  # wall-time budget of the IK search, s (0: none)

    def __post_init__(self) -> None:
        _check(-1.0 <= self.max_approach_up_cos <= 1.0, "max_approach_up_cos in [-1, 1]")
        _check(
            math.isfinite(self.closure_clearance_m) and self.closure_clearance_m >= 0.0,
            "closure_clearance_m must be >= 0",
        )
        _check(
            math.isfinite(self.max_table_lift_m) and self.max_table_lift_m >= 0.0,
            "max_table_lift_m must be >= 0",
        )
        _check(self.joint_margin_ref > 0 and self.travel_ref_rad > 0, "score refs must be > 0")
        _check(self.cartesian_step_m > 0, "cartesian_step_m must be > 0")
        _check(self.cartesian_merge_tol_m >= 0, "cartesian_merge_tol_m must be >= 0")
        _check(self.max_joint_step_rad > 0, "max_joint_step_rad must be > 0")
        _check(self.follow_up_ik_seeds >= 1, "follow_up_ik_seeds must be >= 1")
        _check(0.0 < self.approach_bin_deg <= 180.0, "approach_bin_deg must be in (0, 180]")
        _check(self.ik_feasible_target >= 1, "ik_feasible_target must be >= 1")
        _check(self.demote_bin_after_failures >= 0, "demote_bin_after_failures must be >= 0")
        _check(self.max_ik_calls >= 1, "max_ik_calls must be >= 1")
        _check(self.max_ik_budget_factor >= 1, "max_ik_budget_factor must be >= 1")
        _check(
            math.isfinite(self.max_ik_wall_s) and self.max_ik_wall_s >= 0.0,
            "max_ik_wall_s must be >= 0 (0: no wall-time budget)",
        )


@dataclass(frozen=True)
class OmplPlannerConfig:
    """OMPL joint-space planning settings (rad, s). Defaults run with no file."""

    planner: str = "rrtconnect"  # one of PLANNER_NAMES (OMPL geometric planners)
    time_limit_s: float = 2.0  # per attempt (anytime planners use all of it)
    max_attempts: int = 3  # solve + simplify + dense check, repeated on failure
    validity_resolution_rad: float = 0.02  # Euclidean joint distance between checked states
    range_rad: float = 0.0  # planner extension step (RRT, KPIECE families); 0: per-planner default
    try_straight_line: bool = True  # accept the straight segment if it passes the dense check
    simplify: bool = True
    simplify_time_s: float = 1.0  # bound on the simplification rounds of one attempt
    simplify_max_rounds: int = 20
    simplify_min_gain: float = 0.01  # stop when a round shortens the path by less (fraction)
    smooth_bspline: bool = False  # many short segments: slow with a stop-at-waypoint profile
    final_check_resolution_rad: float = 0.01  # max joint step of the dense re-check
    seed: int = 1  # >= 1: OMPL RNG seed set before each plan; 0: leave OMPL unseeded

    def __post_init__(self) -> None:
        _check(self.planner in PLANNER_NAMES, f"planner {self.planner!r} not in {sorted(PLANNER_NAMES)}")
        _check(math.isfinite(self.time_limit_s) and self.time_limit_s > 0, "time_limit_s must be > 0")
        _check(self.max_attempts >= 1, "max_attempts must be >= 1")
        _check(
            math.isfinite(self.validity_resolution_rad) and 0 < self.validity_resolution_rad <= 0.5,
            "validity_resolution_rad must be in (0, 0.5] rad",
        )
        _check(math.isfinite(self.range_rad) and self.range_rad >= 0, "range_rad must be >= 0")
        _check(
            math.isfinite(self.simplify_time_s) and self.simplify_time_s >= 0,
            "simplify_time_s must be >= 0",
        )
        _check(self.simplify_max_rounds >= 1, "simplify_max_rounds must be >= 1")
        _check(0 <= self.simplify_min_gain < 1, "simplify_min_gain must be in [0, 1)")
        _check(
            math.isfinite(self.final_check_resolution_rad) and 0 < self.final_check_resolution_rad <= 0.5,
            "final_check_resolution_rad must be in (0, 0.5] rad",
        )
        _check(0 <= self.seed < 2**32, "seed must be in [0, 2**32) (0 = unseeded)")
