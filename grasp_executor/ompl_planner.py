"""Joint-space motion planning with OMPL against the executor's :class:`PlanningScene`.

The only grasp_executor module importing OMPL (the ``ompl`` 2.x nanobind wheel: ``ompl.base``,
``ompl.geometric``, ``ompl.util``). The state space is R^7 bounded by the Panda's URDF joint
limits (rad); a state is valid when it is within the limits and ``scene.in_collision`` is
false at the given finger width. OMPL's discrete motion validator checks every edge at
``validity_resolution_rad`` (Euclidean joint-space distance between checked states).

One call to :func:`plan_joint_path`:

1. checks start and goal (joint limits, collisions) and says what is wrong with them;
2. optionally accepts the straight joint-space segment when it is collision-free;
3. up to ``max_attempts`` times: solve with the configured planner for ``time_limit_s``,
   simplify (rounds of ``ropeShortcutPath``, ``reduceVertices``, ``partialShortcutPath``,
   ``collapseCloseVertices`` until a round gains < ``simplify_min_gain`` of the length;
   optional B-spline smoothing), then re-check the simplified path densely
   (``final_check_resolution_rad``, max joint step) with the scene directly -- an
   independent check of what OMPL validated.

Determinism: OMPL draws every random number from RNG objects seeded from one process-wide
seed generator; ``seed >= 1`` re-seeds that generator (``ompl.util.RNG.setSeed``) before each
plan, and the planner, its samplers and the simplifier are created afterwards, so the same
problem, config and seed give the same path -- for planners that stop at their first
solution (``rrtconnect``, ``rrt``, ``kpiece``, ``bkpiece``, ``lbkpiece``) as long as neither
the planning nor the simplification time limit is hit (``prm`` repeated too in our runs, but
it checks for a solution in a second thread while it grows its roadmap, so it may not). The anytime planners
(``rrtstar``, ``informedrrtstar``, ``prmstar``, ``bitstar``) refine until ``time_limit_s``
runs out, so their result depends on the machine's speed. Not thread-safe (one process-wide
OMPL seed generator; PyBullet queries): plan from one thread.

Time parameterisation (:func:`plan_and_time`) uses :func:`motion.time_parameterize`, which
stops at every waypoint; the simplified path has few waypoints, which is why B-spline
smoothing (many short segments) is off by default. Units: rad, s.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import ompl.base as ob
import ompl.geometric as og
import ompl.util as ou

from grasp_executor.config import PLANNER_NAMES, OmplPlannerConfig
from grasp_executor.motion import joint_path_collision_free, time_parameterize
from grasp_executor.planning_scene import PlanningScene
from messages.validate import require as _check

__all__ = [
    "ANYTIME_PLANNERS",
    "PLANNERS",
    "PLAN_STATUSES",
    "OmplPlannerConfig",
    "PlanResult",
    "TimedPlan",
    "path_length_rad",
    "plan_and_time",
    "plan_joint_path",
]

_DOF = 7
# Measured on the pick scene (tests/unit/test_ompl_planner.py: ready pose -> top-down pre-grasp
# over a box with a tall box in between), 10 seeds, one 2 s attempt each, 2 shared cores:
# solved  rrtconnect 10, lbkpiece 10, bitstar 10 (anytime), prm 9, prmstar 9 (anytime),
# bkpiece 8, kpiece 6, rrtstar 1, rrt 0, informedrrtstar 0. The unidirectional RRTs rarely
# reach a goal that sits next to an obstacle; they are here for free-space use and comparison.
PLANNERS: dict[str, Callable[[ob.SpaceInformation], ob.Planner]] = {
    "rrtconnect": og.RRTConnect,
    "rrt": og.RRT,
    "rrtstar": og.RRTstar,
    "informedrrtstar": og.InformedRRTstar,
    "prm": og.PRM,
    "prmstar": og.PRMstar,
    "kpiece": og.KPIECE1,
    "bkpiece": og.BKPIECE1,
    "lbkpiece": og.LBKPIECE1,
    "bitstar": og.BITstar,
}
assert tuple(PLANNERS) == PLANNER_NAMES, "grasp_executor.config.PLANNER_NAMES is out of date"
# Extension step when ``range_rad`` is 0 (else OMPL's default, 0.2 x the space's extent =
# 2.7 rad for the Panda). Measured on the pick scene: the KPIECE planners time out on short
# free-space queries with OMPL's default and solve them with 0.3 rad.
_DEFAULT_RANGE_RAD = {"kpiece": 0.3, "bkpiece": 0.3, "lbkpiece": 0.3}
# Asymptotically optimal planners: they use the whole time limit (not deterministic).
ANYTIME_PLANNERS = frozenset({"rrtstar", "informedrrtstar", "prmstar", "bitstar"})
PLAN_STATUSES = ("ok", "start_invalid", "goal_invalid", "timeout", "no_solution", "path_invalid")

# OMPL logs to stdout at LOG_DEBUG by default; keep its warnings and errors only.
ou.setLogLevel(ou.LOG_WARN)


@dataclass(frozen=True, eq=False)
class PlanResult:
    """Outcome of :func:`plan_joint_path`.

    ``waypoints_q`` (N, 7) rad, row 0 = start, row N-1 = goal, consecutive rows joined by
    straight joint-space segments that passed the dense check; (0, 7) unless ``status`` is
    "ok". ``reason`` says why on failure (and how on success). Times in s.
    """

    status: str  # one of PLAN_STATUSES
    reason: str
    waypoints_q: np.ndarray
    planner: str
    planning_time_s: float  # wall time of the whole call
    solve_time_s: float  # inside OMPL's solve (all attempts)
    simplify_time_s: float
    path_length_rad: float  # sum of Euclidean joint-space segment lengths
    n_states_raw: int  # states of the last planner solution before simplification
    n_validity_checks: int  # collision checks made by OMPL's validity callback
    attempts: int

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass(frozen=True, eq=False)
class TimedPlan:
    """A plan plus its time parameterisation (empty arrays unless ``plan.ok``)."""

    plan: PlanResult
    positions_q: np.ndarray  # (M, 7) rad, sampled at <= 1/rate_hz
    times_s: np.ndarray  # (M,) s, from 0

    @property
    def ok(self) -> bool:
        return self.plan.ok

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1]) if self.times_s.size else 0.0


def path_length_rad(waypoints_q: np.ndarray) -> float:
    """Sum of the Euclidean lengths (rad) of the segments of a (N, n) joint path."""
    W = np.asarray(waypoints_q, dtype=float)
    return float(np.sum(np.linalg.norm(np.diff(W, axis=0), axis=1))) if len(W) > 1 else 0.0


def _check_q(name: str, q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float).reshape(-1)
    _check(q.shape == (_DOF,) and bool(np.all(np.isfinite(q))), f"{name} must be 7 finite joint angles")
    return q


def _fmt_hits(hits: list[tuple[str, str, float]], n: int = 3) -> str:
    more = f" (+{len(hits) - n} more)" if len(hits) > n else ""
    return "; ".join(f"{a}-{b} {d * 1e3:.1f} mm" for a, b, d in hits[:n]) + more


def _endpoint_problem(scene: PlanningScene, q: np.ndarray, width: float, ignore: str | None) -> str:
    """Why ``q`` cannot be a path end ('' if it can)."""
    lo, hi = scene.joint_lower_rad, scene.joint_upper_rad
    bad = [j for j in range(_DOF) if not lo[j] <= q[j] <= hi[j]]
    if bad:
        j = bad[0]
        return f"outside joint limits: joint {j + 1} = {q[j]:.4f} rad not in [{lo[j]:.4f}, {hi[j]:.4f}]"
    hits = scene.collisions(q, width, ignore)
    return f"in collision: {_fmt_hits(hits)}" if hits else ""


def _dense_ok(scene: PlanningScene, W: np.ndarray, res: float, width: float, ignore: str | None) -> bool:
    return all(
        joint_path_collision_free(scene, a, b, res, width, ignore) for a, b in zip(W[:-1], W[1:], strict=True)
    )


def _seed_ompl(seed: int) -> None:
    """Re-seed OMPL's seed generator (it logs an error when RNGs already exist: expected)."""
    if seed <= 0:
        return
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(seed)
    finally:
        ou.setLogLevel(level)


class _Validity:
    """OMPL validity callback: within limits and collision-free; counts calls, keeps errors."""

    def __init__(self, scene: PlanningScene, width: float, ignore: str | None) -> None:
        self.scene, self.width, self.ignore = scene, width, ignore
        self.calls = 0
        self.error: BaseException | None = None

    def __call__(self, state: ob.State) -> bool:
        if self.error is not None:
            return False
        self.calls += 1
        try:
            q = np.array([state[i] for i in range(_DOF)])
            return self.scene.within_limits(q) and not self.scene.in_collision(q, self.width, self.ignore)
        except Exception as e:  # surfaced after solve(): never raise through C++
            self.error = e
            return False


def _space_info(scene: PlanningScene, cfg: OmplPlannerConfig, valid: _Validity) -> ob.SpaceInformation:
    space = ob.RealVectorStateSpace(_DOF)
    bounds = ob.RealVectorBounds(_DOF)
    for j in range(_DOF):
        bounds.setLow(j, float(scene.joint_lower_rad[j]))
        bounds.setHigh(j, float(scene.joint_upper_rad[j]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(valid)
    # OMPL's resolution is a fraction of the space's maximum extent (its diagonal, rad).
    si.setStateValidityCheckingResolution(cfg.validity_resolution_rad / space.getMaximumExtent())
    si.setup()
    return si


def _state(si: ob.SpaceInformation, q: np.ndarray) -> ob.State:
    # Owned by Python (nanobind); never pass to si.freeState (double free).
    s = si.getStateSpace().allocState()
    for i in range(_DOF):
        s[i] = float(q[i])
    return s


def _to_array(path: og.PathGeometric) -> np.ndarray:
    return np.array([[s[i] for i in range(_DOF)] for s in path.getStates()], dtype=float)


def _simplify(si: ob.SpaceInformation, path: og.PathGeometric, cfg: OmplPlannerConfig) -> None:
    """Shortcut rounds until one gains < ``simplify_min_gain`` of the length (or time/rounds)."""
    ps = og.PathSimplifier(si)
    deadline = time.perf_counter() + cfg.simplify_time_s
    for _ in range(cfg.simplify_max_rounds):
        before = path.length()
        # rope shortcuts matter most: median simplified length 4.6 rad without, 2.3 with (pick scene)
        ps.ropeShortcutPath(path)
        ps.reduceVertices(path)
        ps.partialShortcutPath(path)
        ps.collapseCloseVertices(path)
        if before - path.length() < cfg.simplify_min_gain * before or time.perf_counter() > deadline:
            break
    if cfg.smooth_bspline:
        ps.smoothBSpline(path, 3, path.length() / 100.0)


def _solve_once(
    si: ob.SpaceInformation, q_start: np.ndarray, q_goal: np.ndarray, cfg: OmplPlannerConfig
) -> tuple[ob.PlannerStatus, og.PathGeometric | None, float]:
    """One planner run: (OMPL status, solution path if exact, solve time s)."""
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(_state(si, q_start), _state(si, q_goal))
    planner = PLANNERS[cfg.planner](si)
    step = cfg.range_rad or _DEFAULT_RANGE_RAD.get(cfg.planner, 0.0)
    if step > 0 and hasattr(planner, "setRange"):
        planner.setRange(step)
    planner.setProblemDefinition(pdef)
    planner.setup()
    t0 = time.perf_counter()
    status = planner.solve(ob.timedPlannerTerminationCondition(cfg.time_limit_s))
    dt = time.perf_counter() - t0
    if status.getStatus() != ob.PlannerStatus.EXACT_SOLUTION or not pdef.hasExactSolution():
        return status, None, dt
    return status, og.PathGeometric(pdef.getSolutionPath()), dt


def plan_joint_path(
    scene: PlanningScene,
    q_start: np.ndarray,
    q_goal: np.ndarray,
    finger_width_m: float,
    cfg: OmplPlannerConfig | None = None,
    ignore_object: str | None = None,
) -> PlanResult:
    """A collision-free joint-space path ``q_start -> q_goal`` (rad) in ``scene``.

    The gripper is held at ``finger_width_m`` (m) along the path; ``ignore_object`` allows
    finger contacts with that object (as :meth:`PlanningScene.collisions`). Bad arguments
    (shapes, non-finite values, a width outside the gripper's range, an unknown object)
    raise ValueError; an infeasible problem returns a :class:`PlanResult` whose ``status``
    and ``reason`` say why (start/goal outside the limits or in collision -- with the
    colliding pairs --, planner timeout or no exact solution, or a path that failed the
    dense re-check on every attempt).
    """
    cfg = cfg or OmplPlannerConfig()
    q_start, q_goal = _check_q("q_start", q_start), _check_q("q_goal", q_goal)
    width = float(finger_width_m)
    _check(
        math.isfinite(width) and 0.0 <= width <= scene.cfg.hardware.hand.max_width_m,
        f"finger_width_m {finger_width_m} outside [0, {scene.cfg.hardware.hand.max_width_m}] m",
    )
    _check(
        ignore_object is None or ignore_object in scene.object_ids,
        f"ignore_object: unknown object {ignore_object!r}",
    )
    t_call = time.perf_counter()
    valid = _Validity(scene, width, ignore_object)
    stats = {"solve": 0.0, "simplify": 0.0, "raw": 0, "attempts": 0}

    def result(status: str, reason: str, W: np.ndarray | None = None) -> PlanResult:
        W = np.empty((0, _DOF)) if W is None else W
        return PlanResult(
            status,
            reason,
            W,
            cfg.planner,
            time.perf_counter() - t_call,
            stats["solve"],
            stats["simplify"],
            path_length_rad(W),
            int(stats["raw"]),
            valid.calls,
            int(stats["attempts"]),
        )

    # a measured joint at its limit may read a hair past it (assets jenga: -2.96710 rad after a
    # lift, the limit -2.9671): within LIMIT_SLACK_RAD it is the limit (PlanningScene.onto_limits)
    q_start, q_goal = scene.onto_limits(q_start), scene.onto_limits(q_goal)
    for name, q, status in (("start", q_start, "start_invalid"), ("goal", q_goal, "goal_invalid")):
        problem = _endpoint_problem(scene, q, valid.width, ignore_object)
        if problem:
            return result(status, f"{name} {problem}")
    res = cfg.final_check_resolution_rad
    line = np.stack([q_start, q_goal])
    if cfg.try_straight_line and _dense_ok(scene, line, res, valid.width, ignore_object):
        return result("ok", "straight joint-space segment is collision-free", line)

    _seed_ompl(cfg.seed)
    si = _space_info(scene, cfg, valid)
    last_status, last_reason = "no_solution", ""
    for attempt in range(1, cfg.max_attempts + 1):
        stats["attempts"] = attempt
        status, path, dt = _solve_once(si, q_start, q_goal, cfg)
        stats["solve"] += dt
        if valid.error is not None:
            raise RuntimeError(f"state validity check failed: {valid.error}") from valid.error
        if path is None:
            # ran to the time limit (OMPL may still offer an approximate path): a timeout
            st = status.getStatus()
            ran_out = st in (ob.PlannerStatus.TIMEOUT, ob.PlannerStatus.APPROXIMATE_SOLUTION)
            last_status = "timeout" if ran_out else "no_solution"
            last_reason = f"{cfg.planner}: {status.asString()} after {dt:.2f} s (limit {cfg.time_limit_s} s)"
            continue
        stats["raw"] = path.getStateCount()
        if cfg.simplify:
            t0 = time.perf_counter()
            _simplify(si, path, cfg)
            stats["simplify"] += time.perf_counter() - t0
        W = _to_array(path)
        if np.max(np.abs(W[0] - q_start)) > 1e-9 or np.max(np.abs(W[-1] - q_goal)) > 1e-9:
            last_status, last_reason = "no_solution", "solution does not join start and goal"
            continue
        W[0], W[-1] = q_start, q_goal
        if not _dense_ok(scene, W, res, valid.width, ignore_object):
            last_status = "path_invalid"
            last_reason = f"path collides when re-checked at {res} rad"
            continue
        return result("ok", f"{cfg.planner}: solved in attempt {attempt}", W)
    return result(last_status, f"{last_reason} ({cfg.max_attempts} attempts)")


def plan_and_time(
    scene: PlanningScene,
    q_start: np.ndarray,
    q_goal: np.ndarray,
    finger_width_m: float,
    cfg: OmplPlannerConfig | None = None,
    ignore_object: str | None = None,
    *,
    vmax_rad_s: np.ndarray | None = None,
    amax_rad_s2: np.ndarray | None = None,
    rate_hz: float | None = None,
) -> TimedPlan:
    """:func:`plan_joint_path`, then :func:`motion.time_parameterize` of its waypoints.

    Limits default to ``scene.cfg.vmax_rad_s()`` (rad/s) and ``scene.cfg.amax_rad_s2()``
    (rad/s^2) -- the configured fractions of the Panda datasheet limits -- and the sampling
    rate to ``scene.cfg.advanced.trajectory_rate_hz``. Every joint stays within its limits; the arm
    comes to rest at every waypoint.
    """
    plan = plan_joint_path(scene, q_start, q_goal, finger_width_m, cfg, ignore_object)
    if not plan.ok:
        return TimedPlan(plan, np.empty((0, _DOF)), np.empty(0))
    vmax = scene.cfg.vmax_rad_s() if vmax_rad_s is None else np.asarray(vmax_rad_s, float)
    amax = scene.cfg.amax_rad_s2() if amax_rad_s2 is None else np.asarray(amax_rad_s2, float)
    rate = scene.cfg.advanced.trajectory_rate_hz if rate_hz is None else float(rate_hz)
    pos, t = time_parameterize(plan.waypoints_q, vmax, amax, rate)
    return TimedPlan(plan, pos, t)
