"""The executor's task: parsing, place spots, the clearing order, and the run over several
objects (each object's pick stubbed: the pick itself is tests/unit/test_pick_sequence.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import grasp_executor.task as T
from grasp_executor.config import ExecutorConfig
from grasp_executor.ports import SceneView
from grasp_executor.task_spec import Task, parse_task, place_spots
from messages.scenario import ObjectSpawn, ScenarioConfig
from messages.se3 import make_T
from messages.types import ObjectEstimate

IDS = ("box_a", "cyl_a", "duck")
SCENARIO = ScenarioConfig(
    objects=tuple(ObjectSpawn(object_id=i, xyz_m=(0.4 + 0.1 * k, 0.0, 0.05)) for k, i in enumerate(IDS))
)


def test_a_task_is_the_target_some_objects_in_order_or_clear():
    assert parse_task("", IDS, "box_a") == Task("pick", ("box_a",)) and parse_task("", IDS, "box_a").single
    assert parse_task("pick duck box_a", IDS, "box_a") == Task("pick", ("duck", "box_a"))
    assert parse_task("  clear ", IDS, "box_a") == Task("clear", IDS)
    for text, match in (
        ("pick mug", r"unknown objects \['mug'\]: the scenario has \['box_a', 'cyl_a', 'duck'\]"),
        ("pick", "at least one object id"),
        ("pick duck duck", "names an object twice"),
        ("clear duck", "takes no object ids"),
        ("grab duck", "must be ''"),
    ):
        with pytest.raises(ValueError, match=match):
            parse_task(text, IDS, "box_a")
    # the config refuses a bad task at load, naming the known objects
    with pytest.raises(ValueError, match=r"unknown objects \['mug'\]"):
        ExecutorConfig(scenario=SCENARIO, task="pick mug")
    assert ExecutorConfig(scenario=SCENARIO, task="clear").parsed_task.kind == "clear"


def test_place_spots_start_at_the_place_pose_and_fill_the_region_nearest_first():
    spots = place_spots((0.45, -0.30, 0.055), (0.35, 0.65, -0.45, -0.30), 0.1, 8)
    assert spots[0] == (0.45, -0.30, 0.055) and len(set(spots)) == 8
    # the largest x first (nearest the camera), then nearest the place pose in y
    assert spots[1:4] == [(0.65, -0.3, 0.055), (0.65, -0.4, 0.055), (0.55, -0.3, 0.055)]
    for a in spots:
        assert 0.35 - 1e-9 <= a[0] <= 0.65 + 1e-9 and -0.45 - 1e-9 <= a[1] <= -0.30 + 1e-9
        assert min(np.hypot(a[0] - b[0], a[1] - b[1]) for b in spots if b != a) >= 0.1 - 1e-9
    assert place_spots((0.45, -0.30, 0.055), (0.35, 0.65, -0.45, -0.30), 0.1, 1) == [(0.45, -0.30, 0.055)]
    with pytest.raises(ValueError, match="holds 8 spots 0.1 m apart, the task needs 9"):
        place_spots((0.45, -0.30, 0.055), (0.35, 0.65, -0.45, -0.30), 0.1, 9)


def _est(oid, x, y):
    return ObjectEstimate(1.0, oid, make_T(t=(x, y, 0.05)), None)


def test_clearing_takes_the_least_hemmed_in_object_first_then_the_nearest():
    est = {
        "a": _est("a", 0.5, 0.0),
        "b": _est("b", 0.55, 0.0),
        "c": _est("c", 0.6, 0.3),
        "d": _est("d", 0.4, 0.3),
    }
    # a and b have a neighbour within 0.1 m; c and d none (d nearer the base)
    assert T.clear_order(["a", "b", "c", "d", "e"], est, 0.1) == ["d", "c", "a", "b", "e"]


class _Robot:
    """What run_task asks of the robot, recorded; every object's pick is stubbed."""

    def __init__(self, estimates):
        self.statuses, self.focused, self.est = [], [], estimates

    def wait_for_robot(self):
        return True

    def now(self):
        return 1.0

    def publish(self, st):
        self.statuses.append(st)

    def focus(self, oid):
        self.focused.append(oid)

    def scene(self):
        return SceneView({k: e for k, e in self.est.items() if k != (self.focused or [""])[-1]})

    def estimate(self):
        return self.est.get((self.focused or [""])[-1])


class _Planner:
    def __init__(self, cfg, log):
        self.cfg, self.log = cfg, log

    def clear_scene(self):
        self.log.append(("clear", self.cfg.object_id))


def _run(task, outcomes, monkeypatch, estimates=None):
    picked = []

    def pick(ex):
        picked.append((ex.object_id, tuple(ex.cfg.place_xyz_m)))
        out = outcomes[ex.object_id]
        return ("succeeded", {"report": ex.object_id}) if out == "ok" else ("failed", out)

    monkeypatch.setattr(T, "pick_object", pick)
    log: list = []
    robot = _Robot(estimates or {})
    cfg = ExecutorConfig(scenario=SCENARIO, task=task)
    rc = T.run_task(cfg, robot, lambda c: (log.append(("new", c.object_id)), _Planner(c, log))[1])
    return rc, robot, picked, log


def test_a_task_picks_each_object_at_its_own_spot_and_goes_on_after_a_failure(monkeypatch):
    fail = {"class": "no_feasible_grasp", "reason": "no feasible grasp of 40", "attempts": 3}
    rc, robot, picked, log = _run(
        "pick duck box_a cyl_a", {"duck": "ok", "box_a": fail, "cyl_a": "ok"}, monkeypatch
    )
    assert rc == 1
    assert [p[0] for p in picked] == ["duck", "box_a", "cyl_a"]
    # the failed object's spot is given to the next: two spots used
    assert picked[0][1] == (0.45, -0.30, 0.055) and picked[1][1] == picked[2][1] == (0.65, -0.3, 0.055)
    assert log == [("new", "duck"), ("clear", "duck"), ("new", "box_a"), ("clear", "box_a"), ("new", "cyl_a")]
    states = [(s.state, s.object_id) for s in robot.statuses]
    assert states[0][0] == "starting"
    assert ("object_placed", "duck") in states and ("object_failed", "box_a") in states
    final = robot.statuses[-1]
    assert final.state == "failed" and final.last_error == "no_feasible_grasp"
    rep = json.loads(final.detail)
    assert rep["order"] == ["duck", "box_a", "cyl_a"]
    assert rep["objects"]["box_a"] == {
        "result": "failed",
        "attempts": 3,
        "reason": "no_feasible_grasp: no feasible grasp of 40",
        "sim_s": 0.0,
    }
    assert rep["objects"]["duck"]["result"] == rep["objects"]["cyl_a"]["result"] == "placed"
    assert rep["place_spots"] == {"duck": [0.45, -0.3, 0.055], "cyl_a": [0.65, -0.3, 0.055]}


def test_clear_succeeds_only_when_every_object_is_placed_in_the_order_it_chose(monkeypatch):
    est = {
        "box_a": _est("box_a", 0.5, 0.0),
        "cyl_a": _est("cyl_a", 0.55, 0.0),
        "duck": _est("duck", 0.4, 0.3),
    }
    rc, robot, picked, _ = _run("clear", dict.fromkeys(IDS, "ok"), monkeypatch, est)
    assert rc == 0 and robot.statuses[-1].state == "succeeded"
    assert [p[0] for p in picked] == ["duck", "box_a", "cyl_a"]
    assert json.loads(robot.statuses[-1].detail)["order"] == ["duck", "box_a", "cyl_a"]
    assert "" in robot.focused  # every estimate seen as a neighbour while choosing


def test_a_long_report_is_cut_to_fit_a_status():
    rep = {"objects": {f"o{i}": {"result": "failed", "attempts": 3, "reason": "x" * 300} for i in range(30)}}
    assert len(json.dumps(T._fitting(rep))) <= T.DETAIL_MAX_CHARS


def test_an_object_the_back_end_reports_lost_is_skipped_and_the_task_goes_on(monkeypatch):
    import dataclasses

    lost = dataclasses.replace(_est("duck", 0.4, 0.3), status_reason="lost: no observation for 12.0 s")
    rc, robot, picked, _ = _run("pick duck box_a", {"box_a": "ok"}, monkeypatch, {"duck": lost})
    assert rc == 1 and [p[0] for p in picked] == ["box_a"]
    assert ("object_failed", "duck", "lost") in [(s.state, s.object_id, s.last_error) for s in robot.statuses]
    rep = json.loads(robot.statuses[-1].detail)
    assert rep["objects"]["duck"]["result"] == "skipped" and rep["objects"]["duck"]["reason"].startswith(
        "lost"
    )
    assert robot.statuses[-1].last_error == "lost" and rep["place_spots"] == {"box_a": [0.45, -0.3, 0.055]}
