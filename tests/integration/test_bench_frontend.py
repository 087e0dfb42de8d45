"""`posegrasp bench frontend --quick` renders real sim frames, runs the front end, writes JSON and a PNG."""

from __future__ import annotations

import json
import math

import pytest

from tests.support.cli_helpers import run_posegrasp

pytestmark = pytest.mark.integration


def test_bench_frontend_quick(tmp_path):
    out, png = tmp_path / "frontend.json", tmp_path / "frontend.png"
    r = run_posegrasp(
        "bench",
        "frontend",
        "--quick",
        "--trials",
        "1",
        "--objects",
        "box_a",
        "--json",
        str(out),
        "--png",
        str(png),
        timeout_s=120,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "succ%" in r.stdout and "frames/s" in r.stdout and "box_a" in r.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    data = json.loads(out.read_text())
    assert data["bench"] == "frontend" and data["machine"]["cpus"] >= 1
    assert data["settings"]["trials_per_object"] == 1 and data["settings"]["objects"] == ["box_a"]
    conds = data["conditions"]
    # one object x 3 noise levels x 3 prior offsets, one frame each
    assert {(c["noise"], c["offset"]) for c in conds} == {
        (n, o) for n in ("perfect", "default", "axial_x2") for o in ("none", "1cm/5deg", "3cm/15deg")
    }
    assert len(data["trials"]) == 9 and data["sustained_fps"] > 0
    for c in conds:
        s = c["stats"]
        assert s["trials"] == 1 and s["fps"] > 0
        assert set(s["median_stage_s"]) == {"back_projection", "segmentation", "global", "icp", "covariance"}
        assert all(v >= 0 for v in s["median_stage_s"].values())
    by = {(c["noise"], c["offset"]): c["stats"] for c in conds}
    # a noise-free frame of a box with a good prior: the front end must succeed, sub-mm / sub-degree
    clean = by[("perfect", "1cm/5deg")]
    assert clean["success_rate"] == 1.0
    assert clean["median_e_t_m"] < 1e-3 and clean["median_e_r_rad"] < math.radians(1.0)
    assert clean["mean_crb_std"] == [0.0] * 6  # no depth noise: no bound
    assert len(clean["calibration_ratio"]) == 6 and all(v >= 0 for v in clean["calibration_ratio"])
    # with noise the bound is positive and (a lower bound) below the predicted std on every axis
    # the surface constrains (None: only the silhouette holds that axis in this frame)
    noisy = by[("default", "1cm/5deg")]
    crb = noisy["mean_crb_std"]
    assert all(v is None or v > 0 for v in crb) and any(v is not None for v in crb)
    if noisy["successes"]:
        assert all(c is None or c < p for c, p in zip(crb, noisy["mean_pred_std"], strict=True))
        assert len(noisy["rms_error_over_crb"]) == 6 and len(noisy["crb_unbounded_frames"]) == 6
    # no prior: the global-registration stage does the work; with a prior it is nearly free
    assert by[("default", "none")]["median_stage_s"]["global"] > noisy["median_stage_s"]["global"]
    # the raw registration on the same cloud is timed for every accepted frame
    assert noisy["median_raw_s"] > 0 and noisy["median_frame_over_raw"] > 0
    # without a prior the raw global registration repeats the frame's RANSAC seed, and is also
    # timed with another one; with a prior there is no RANSAC to repeat
    assert noisy["median_frame_over_raw_other_seed"] is None
    no_prior = by[("default", "none")]
    if no_prior["accepted"]:
        assert no_prior["median_frame_over_raw_other_seed"] > 0
    # calibration: repeated noise draws of one pose (quick: 1 pose x 4 draws)
    cal = data["calibration"]["box_a"]
    assert cal["frames"] == 4 and 0 < cal["accepted"] <= 4
    if cal["accepted"] >= 3:
        assert len(cal["spread_ratio"]) == 6 and all(v > 0 for v in cal["spread_ratio"])
    # every target is listed with its limit and a verdict (None where there is no data)
    names = [t["target"] for t in data["targets"]]
    assert any(n.startswith("covariance spread ratio") for n in names)
    assert any(n.startswith("frame / raw registration") for n in names)
    assert any(n.startswith("global registration success") for n in names)
    assert all(t["ok"] in (True, False, None) and t["limit"] for t in data["targets"])
    assert "targets" in r.stdout and "covariance calibration" in r.stdout
