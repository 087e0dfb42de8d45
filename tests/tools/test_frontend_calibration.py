"""The observation covariance against the spread of repeated draws of the simulator's own depth
noise (lateral edge noise, quantisation, dropouts) on seeded frames from its renderer."""

from __future__ import annotations

import numpy as np

from estimator.frontend.config import FrontendConfig
from tools.bench.frontend_calib import run_calibration


def test_predicted_std_matches_the_spread_of_noise_draws():
    # 3 resting poses x 15 draws per object: the pooled spread ratio per axis is within 1.5x
    # (the benchmark's 8 x 20 draws are held to 1.3x; fewer draws leave a wider sampling error)
    cal = run_calibration(["box_a", "duck"], n_poses=3, n_draws=15, seed=7, fcfg=FrontendConfig())
    for oid, c in cal.items():
        assert c["accepted"] >= 0.9 * c["frames"], (oid, c["accepted"], c["frames"])
        r = np.asarray(c["spread_ratio"])
        assert np.all((r > 1 / 1.5) & (r < 1.5)), f"{oid}: spread ratio per axis {np.round(r, 2)}"
