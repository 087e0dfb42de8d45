"""``posegrasp bench clear``: the scenes it draws, the runs' configs, the aggregation and the table
(the runs themselves stubbed; a real scene through the processes: tests/integration)."""

from __future__ import annotations

import io
import json
from argparse import Namespace

import pytest

import tools.bench.clear as C
from runtime.config import ConfigError, dumps_toml

OBJ = ("box_a", "cyl_a", "duck", "hex_a", "jenga", "lego", "mug")


def test_scenes_are_seeded_by_index_and_draw_distinct_objects_in_range():
    a = [C.scene_params(i, 3, OBJ, (5, 10)) for i in range(20)]
    assert a == [C.scene_params(i, 3, OBJ, (5, 10)) for i in range(20)]  # the same, scene by scene
    assert a[4] == C.scene_params(4, 3, OBJ, (5, 10)) and a[4] != C.scene_params(4, 4, OBJ, (5, 10))
    for p in a:
        assert 5 <= len(p["objects"]) <= 7 and len(set(p["objects"])) == len(p["objects"])
        assert set(p["objects"]) <= set(OBJ) and p["spawn_clearance_m"] in C.CLEARANCES_M
    assert {p["spawn_clearance_m"] for p in a} == set(C.CLEARANCES_M)


def test_a_scene_config_loads_and_places_every_object(tmp_path):
    p = C.scene_params(0, 1, OBJ, (4, 4))  # the executor's place region holds 4 spots
    path = tmp_path / "scene.toml"
    path.write_text(dumps_toml(C.scene_config(p, 2.0, [])))
    cfg = C.validate_config(path)
    ex = cfg["executor"]
    assert ex.parsed_task.kind == "clear" and set(ex.parsed_task.object_ids) == set(p["objects"])
    assert cfg["sim"].real_time_factor == 2.0 and ex.object_id == p["objects"][0]
    assert [o.object_id for o in cfg["sim"].scenario.objects] == p["objects"]


def _rec(objs, placed, disturb=(), result=None):
    res = {o: {"result": "placed" if o in placed else "failed", "sim_s": 20.0, "attempts": 1,
               "reason": "" if o in placed else "no_feasible_grasp: none"} for o in objs}  # fmt: skip
    summary = {
        "result": result or ("succeeded" if set(placed) == set(objs) else "failed"),
        "objects": res,
        "disturbances": [{"during": d, "object": "x", "moved_mm": 15.0} for d in disturb],
    }
    return {
        "params": {"scene": 0, "objects": list(objs), "spawn_clearance_m": 0.0},
        "summary": summary,
        "wall_s": 60.0,
    }


def test_the_aggregate_counts_objects_per_model_and_the_picks_that_disturbed_a_neighbour():
    recs = [
        _rec(["box_a", "duck"], ["box_a", "duck"]),
        _rec(["box_a", "mug", "duck"], ["box_a"], disturb=["box_a"]),
        {"params": {"scene": 2, "objects": ["mug"], "spawn_clearance_m": 0.03},
         "summary": {"result": "error", "reason": "cannot place the objects"}, "wall_s": 0.0},
    ]  # fmt: skip
    agg = C.aggregate_clear(recs)
    assert (agg["objects"], agg["placed"], agg["scenes_fully_cleared"]) == (6, 3, 1)
    assert agg["placed_fraction"] == 0.5 and agg["picks"] == 5 and agg["picks_with_disturbance"] == 1
    box, mug = agg["per_object"]["box_a"], agg["per_object"]["mug"]
    assert box["placed"] == 2 and box["success_rate"] == 1.0 and box["sim_s_median"] == 20.0
    assert mug["scenes"] == 2 and mug["failures"] == {"no_feasible_grasp": 1, "not_reached": 1}
    out = io.StringIO()
    C._table(recs, agg, out)
    text = out.getvalue()
    assert "3/6 objects placed (50.0%" in text and "1/3 scenes cleared" in text and "1/5 (20.0%)" in text
    assert "no_feasible_grasp x1, not_reached x1" in text


def _args(**kw):
    d = dict(scenes=2, quick=False, min_objects=2, max_objects=3, timeout_per_object_s=90.0, objects=None,
             objects_dir=[], seed=0, real_time_factor=2.0, json=None, png=None)  # fmt: skip
    d.update(kw)
    return Namespace(**d)


def test_the_bench_runs_every_scene_and_writes_json_and_png(tmp_path, monkeypatch, capsys):
    seen = []

    def fake_run(path, timeout_s):
        import tomllib

        objs = [o["object_id"] for o in tomllib.loads(path.read_text())["scenario"]["objects"]]
        seen.append((len(objs), timeout_s))
        placed = {o: {"result": "placed", "sim_s": 9.0} for o in objs}
        return {"summary": {"result": "succeeded", "objects": placed, "disturbances": []}, "wall_s": 5.0}

    monkeypatch.setattr(C, "run_trial", fake_run)
    out, png = tmp_path / "clear.json", tmp_path / "clear.png"
    assert C.run_bench_clear(_args(objects=["box_a", "cyl_a", "duck"], json=str(out), png=str(png))) == 0
    data = json.loads(out.read_text())
    assert data["complete"] and data["aggregate"]["placed_fraction"] == 1.0 and len(data["scenes"]) == 2
    assert all(t == C.TIMEOUT_BASE_S + 90.0 * n for n, t in seen) and "commit" in data["machine"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "objects placed (100.0%" in capsys.readouterr().out
    with pytest.raises(ConfigError, match="min-objects"):
        C.run_bench_clear(_args(min_objects=4, max_objects=3))
