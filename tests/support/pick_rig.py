"""The real pick sequence on a :class:`FakeRobot` and the real planner (PyBullet DIRECT + OMPL).

One planning scene is shared by every pick in the test process (building it takes ~0.3 s);
each pick gets its own :class:`ScenePlanner` on it. :data:`FAST` is the default executor config
with a smaller IK search for the selection (4 feasible candidates instead of 24 before the paths
are checked: it still picks the box, in a fraction of the time).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
from dataclasses import dataclass

import numpy as np

from grasp_executor.attempts import run_picks
from grasp_executor.config import ExecutorConfig
from grasp_executor.planner import ScenePlanner
from messages.se3 import make_T, rot_z
from tests.support.configs import with_advanced
from tests.support.fake_robot import FakeRobot, Script

__all__ = [
    "BOX_T_BO",
    "FAST",
    "PickRun",
    "assert_implements",
    "big_cov",
    "fast_cfg",
    "planning_scene",
    "run_pick",
]

#: the box on the table in front of the robot (as in tests/integration/test_pick_failures.py)
BOX_T_BO = make_T(rot_z(0.4), (0.5, 0.0, 0.055))
_DEFAULT = ExecutorConfig()
FAST = with_advanced(
    _DEFAULT, selection=dataclasses.replace(_DEFAULT.advanced.selection, ik_feasible_target=4)
)


def fast_cfg(**kw) -> ExecutorConfig:
    """:data:`FAST` with executor fields ``kw`` replaced."""
    return dataclasses.replace(FAST, **kw)


@functools.cache
def planning_scene():
    """The planning scene every pick of the test process shares (FK for the tests' checks too)."""
    from grasp_executor.planning_scene import PlanningScene

    return PlanningScene(_DEFAULT)


@dataclass
class PickRun:
    """A finished run: its exit code, the fake robot (what it saw) and the final status."""

    rc: int
    robot: FakeRobot

    @property
    def states(self) -> list[str]:
        return self.robot.states

    @property
    def final(self):
        return self.robot.statuses[-1]

    def failures(self) -> list[tuple[str, str]]:
        """(class, reason) of every "attempt_failed", in order."""
        return [(s.last_error, s.detail) for s in self.robot.statuses if s.state == "attempt_failed"]


def run_pick(script: Script | None = None, cfg: ExecutorConfig = FAST) -> PickRun:
    """The executor's whole run (:func:`run_picks`) on ``script`` (default: the box at BOX_T_BO)."""
    script = script if script is not None else Script(T_bo=BOX_T_BO)
    planner = ScenePlanner(cfg, scene=planning_scene())
    robot = FakeRobot(
        cfg,
        script,
        {g.grasp_id: g.width_m for g in planner.grasps},
        {g.grasp_id: g.T_og for g in planner.grasps},
        planning_scene().fk,
    )
    try:
        rc = run_picks(cfg, robot, planner)
    finally:
        planner.forget_held()
    return PickRun(rc, robot)


def big_cov(std_t_m: float, std_r_rad: float = 0.05) -> np.ndarray:
    """A diagonal covariance (GTSAM order [rot, trans]) with these standard deviations."""
    return np.diag([std_r_rad**2] * 3 + [std_t_m**2] * 3)


def assert_implements(proto: type, impl: type) -> None:
    """``impl`` has every public method of the Protocol ``proto`` with the same parameter names."""
    methods = {n: f for n, f in vars(proto).items() if not n.startswith("_") and callable(f)}
    assert methods, f"{proto.__name__} declares no methods"
    for name, fn in methods.items():
        got = getattr(impl, name, None)
        assert callable(got), f"{impl.__name__} lacks {name}"
        want = list(inspect.signature(fn).parameters)
        assert list(inspect.signature(got).parameters) == want, f"{impl.__name__}.{name}: parameters {want}"
