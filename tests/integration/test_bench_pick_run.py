"""`posegrasp bench pick --quick --trials 1`: one randomized trial per mode through the real processes."""

from __future__ import annotations

import json

import pytest

from tests.support.cli_helpers import run_posegrasp

pytestmark = pytest.mark.integration


def test_bench_pick_one_trial_per_mode(tmp_path):
    out, png = tmp_path / "pick.json", tmp_path / "pick.png"
    r = run_posegrasp(
        "bench",
        "pick",
        "--quick",
        "--trials",
        "1",
        "--seed",
        "0",
        # the box upright near the default spot of the default scenario (the executor's tested
        # range; by default the bench spreads its trials over every object, on a drawn face)
        "--objects",
        "box_a",
        "--upright",
        "--xy-jitter-m",
        "0.03",
        "--yaw-range-rad",
        "0.5",
        "--timeout-s",
        "90",
        "--json",
        str(out),
        "--png",
        str(png),
        timeout_s=240,
    )
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    assert "closed_loop" in r.stdout and "Wilson 95%" in r.stdout
    data = json.loads(out.read_text())
    assert data["bench"] == "pick" and data["complete"] and data["machine"]["cpus"] >= 1
    assert data["settings"]["trials"] == 1 and data["settings"]["modes"] == ["closed_loop", "open_loop"]
    trials = data["trials"]
    assert sorted(t["mode"] for t in trials) == ["closed_loop", "open_loop"]
    p0, p1 = (t["params"] for t in trials)
    assert p0 == p1  # paired: the same trial parameters in both modes
    for key in ("object_id", "xy_m", "yaw_rad", "sim_seed", "noise_scale", "calib_error"):
        assert key in p0
    agg = data["aggregates"]
    for m in ("closed_loop", "open_loop"):
        a = agg[m]
        assert a["trials"] == 1 and 0.0 <= a["wilson95"][0] <= a["wilson95"][1] <= 1.0
        assert "failure_classes" in a and "time_to_grasp_median_s" in a
    closed = next(t for t in trials if t["mode"] == "closed_loop")["summary"]
    assert closed["result"] == "succeeded", closed
    # the sim spawned the box where the trial put it
    assert closed["object_start_xy_yaw"][:2] == pytest.approx(p0["xy_m"], abs=0.01)
    assert agg["closed_loop"]["succeeded"] == 1 and agg["closed_loop"]["time_to_grasp_median_s"] > 0
    assert agg["paired"]["pairs"] == 1
    assert list(data["per_object"]) == ["box_a"]  # one row per object, the same numbers here
    assert data["per_object"]["box_a"]["closed_loop"]["succeeded"] == 1
    assert "box_a" in r.stdout and "total" in r.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
