"""`posegrasp bench backend --quick` runs the Monte Carlo and the timing, writes JSON and a PNG."""

from __future__ import annotations

import json
import math

import pytest

from tests.support.cli_helpers import run_posegrasp

pytestmark = pytest.mark.integration


def test_bench_backend_quick(tmp_path):
    out, png = tmp_path / "backend.json", tmp_path / "backend.png"
    r = run_posegrasp(
        "bench",
        "backend",
        "--quick",
        "--json",
        str(out),
        "--png",
        str(png),
        timeout_s=180,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    for text in ("ANEES/6", "upd+marg us", "fixed_lag", "full_graph", "targets:", "kf_gated", "gnc_batch"):
        assert text in r.stdout, text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    data = json.loads(out.read_text())
    assert data["bench"] == "backend" and data["machine"]["cpus"] >= 1
    assert data["settings"]["quick"] and data["settings"]["runs"] == 10
    mc = data["monte_carlo"]
    assert set(mc) == {"0%", "10%", "30%"}
    methods = {"fusion", "fusion_cauchy", "isam2_gauss", "isam2_cauchy", "isam2_huber", "kf", "kf_gated"}
    for lvl in mc.values():
        assert methods | {"mean", "gnc_batch"} == set(lvl)
        for by_n in lvl.values():
            assert {int(n) for n in by_n} == {1, 2, 3, 5, 10, 20}
            for row in by_n.values():
                assert row["crb_t_mm"] > 0 and row["rms_t_mm"] > 0 and 0 <= row["coverage95"] <= 1
                lo, hi = row["anees_band"]
                assert 0 < lo < 1 < hi
    # No outliers: the fused error is near the Cramer-Rao bound (10 runs: a loose band).
    f0 = mc["0%"]["fusion"]["20"]
    assert 0.6 < f0["ratio_t"] < 1.6 and 0.6 < f0["ratio_r"] < 1.6
    # 10 % gross outliers: the fused error stays near the bound, the ungated Gaussian ones do not.
    f10 = mc["10%"]
    assert f10["fusion"]["20"]["ratio_t"] < 1.6
    assert f10["isam2_gauss"]["20"]["rms_t_mm"] > 3 * f10["fusion"]["20"]["rms_t_mm"]
    assert f10["mean"]["20"]["rms_t_mm"] > 3 * f10["fusion"]["20"]["rms_t_mm"]
    tm = data["timing"]
    assert set(tm["fixed_lag"]) == {"10", "100", "1000"} and set(tm["full_graph"]) == {"10", "100"}
    for row in tm["fixed_lag"].values():
        assert row["update_marginal_median_us"] > 0 and row["add_observation_median_us"] > 0
    cfg = data["settings"]["config"]
    assert tm["fixed_lag"]["1000"]["factors_held"] <= cfg["window_factors"] + cfg["condense_batch"] + 1
    assert tm["full_graph"]["100"]["factors_held"] == 100
    assert set(data["targets"]) == {
        "error_vs_crb",
        "outliers_10pct_vs_baselines",
        "anees_in_99pct_band",
        "per_update_time",
    }
    assert all(isinstance(t["met"], bool) for t in data["targets"].values())
    assert math.isfinite(data["wall_s"])
    # recovery after a kill: a fresh back-end process replays a crash-safe log (quick: 100)
    (rec,) = data["recovery"]
    assert rec["observations"] == 100 and rec["restart_s"] > 0 and rec["replay_s"] > 0
