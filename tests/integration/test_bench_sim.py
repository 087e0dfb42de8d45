"""`posegrasp bench sim` runs the real simulator process, prints a table and writes JSON."""

from __future__ import annotations

import json

import pytest

from tests.support.cli_helpers import run_posegrasp

pytestmark = pytest.mark.integration


def test_bench_sim_smoke(tmp_path):
    out = tmp_path / "sim.json"
    r = run_posegrasp(
        "bench",
        "sim",
        "--seconds",
        "2",
        "--warmup",
        "0.5",
        "--rate-hz",
        "10",
        "--cases",
        "320x240 fixed",
        "--json",
        str(out),
        timeout_s=180,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "fps (wall)" in r.stdout and "320x240 fixed" in r.stdout
    data = json.loads(out.read_text())
    assert data["bench"] == "sim" and data["machine"]["cpus"] >= 1
    (res,) = data["results"]
    assert res["cameras"] == ["fixed"] and res["width_px"] == 320
    assert res["fps_wall"]["fixed"] > 0 and res["rtf_achieved"] > 0
    # frames are stamped in sim time at the requested rate: never more than requested
    assert res["fps_sim"]["fixed"] <= 10.0 * 1.2
