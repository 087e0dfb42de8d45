"""The selection bench (tools/bench/select.py) runs on one pose and writes what it measured."""

from __future__ import annotations

import json

from tools.bench.select import main


def test_bench_select_runs_and_writes_json(tmp_path, capsys):
    out = tmp_path / "select.json"
    assert main(["--objects", "box_a", "--poses", "1", "--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert "box_a" in table and "total        found" in table
    data = json.loads(out.read_text())
    assert data["machine"]["cpus"] >= 1 and len(data["rows"]) == 1
    row = data["rows"][0]
    assert row["object"] == "box_a" and row["n_grasps"] > 0 and row["ik_calls"] >= 1
    assert row["found"] == ("grasp" in row) and sum(row["reasons"].values()) <= row["n_grasps"]
