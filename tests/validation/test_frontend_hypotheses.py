"""Near-symmetric hypotheses in the front end, on frames from the simulator's renderer with its
depth noise (tests.support.sim_frames): every alternative refined, scored and reported; the best
becomes the primary; "close" = within the noise margin (hypotheses.close_margin_nats)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimator.frontend.config import FrontendConfig
from estimator.frontend.core import FrontEnd
from messages.near_symmetry import group_distance_rad
from messages.objects import load_object_model
from messages.se3 import inv, make_T, rot_x, rotation_angle_rad
from tests.support.sim_frames import TOP_EYE, TOP_TARGET, render_object, write_box_model
from tests.support.synthetic_scene import TABLE, box_mesh, camera, render

CFG = FrontendConfig()
MARGIN = CFG.hypotheses.close_margin_nats
SIDE = {"eye_m": (0.5, -0.5, 0.12), "target_m": (0.5, 0.0, 0.04)}  # low, from -y


def _frames(frame, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return [frame.noisy(rng) for _ in range(n)]


def _observe(fe: FrontEnd, frame, depth, prior: np.ndarray | None):
    r = fe.process(depth, frame.K, frame.T_bc, frame.arm_q, frame.gripper_width_m, prior)
    assert r.ok, r.reason
    return r


def _error_rad(fe: FrontEnd, frame, T_co: np.ndarray) -> float:
    """Rotation error of T_co against the truth, modulo the declared symmetry."""
    T_co_true = inv(frame.T_bc) @ frame.T_bo
    R = T_co_true[:3, :3].T @ T_co[:3, :3]
    return group_distance_rad(R, fe.target.symmetries, fe.target.symmetry_axis)


@pytest.fixture(scope="module")
def lego():
    return FrontEnd(CFG, load_object_model("lego"))


@pytest.fixture(scope="module")
def lego_top():
    return render_object("lego", yaw_rad=0.4, eye_m=TOP_EYE, target_m=TOP_TARGET, up=(1.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def mug():
    return FrontEnd(CFG, load_object_model("mug"))


def test_model_without_near_symmetries_costs_nothing():
    """box_a: no alternatives, score 0, no hypothesis stage timed."""
    fe = FrontEnd(CFG, load_object_model("box_a"))
    assert fe.near_symmetries == ()
    T_bc, K = camera()
    T_bo = make_T(t=(0.5, 0.0, 0.055))
    depth = render([TABLE, box_mesh((0.05, 0.07, 0.11), T_bo)], T_bc, K, seed=1)
    r = fe.process(depth, K, T_bc, T_bo_ref=T_bo)
    assert r.ok, r.reason
    assert (r.observation.score, r.observation.alternatives) == (0.0, ())
    assert not any(k.startswith("hypotheses") for k in r.timings_s)


def test_lego_seen_from_above_resolves_the_flip(lego, lego_top):
    """From above the camera sees the top face: studs, against the flip's hollow bottom a cm lower
    over the whole face. The flip is reported, far outside the noise: resolved, not close."""
    for depth in _frames(lego_top, 3):
        o = _observe(lego, lego_top, depth, lego_top.T_bo).observation
        assert _error_rad(lego, lego_top, o.T_co) < math.radians(3.0)
        (alt,) = o.alternatives
        assert _error_rad(lego, lego_top, alt.T_co) > math.radians(150.0)  # the flip (refined)
        assert alt.score - o.score < -5.0 * MARGIN and not alt.close
        assert o.close_alternatives == ()


def test_lego_tracked_upside_down_is_turned_back_by_the_score(lego, lego_top):
    """Tracking from a flipped prior (as a wrong estimate would seed it): ICP stays in the flip's
    basin, its alternative (the truth) scores far better and passes the gates, so the truth is the
    primary and the flip its alternative."""
    flipped = lego_top.T_bo @ make_T(rot_x(math.pi))
    for depth in _frames(lego_top, 2, seed=1):
        o = _observe(lego, lego_top, depth, flipped).observation
        assert _error_rad(lego, lego_top, o.T_co) < math.radians(3.0)
        assert o.alternatives[0].score < o.score - MARGIN


def test_mug_with_its_handle_hidden_reports_close_spins(mug):
    """Seen low from the side with the handle pointing away, the mug is a cup: the spins that
    keep the handle behind it (+-45 deg) fit within the noise. Every alternative is reported."""
    frame = render_object("mug", yaw_rad=0.0, **SIDE)
    for depth in _frames(frame, 3):
        o = _observe(mug, frame, depth, frame.T_bo).observation
        assert len(o.alternatives) == len(mug.near_symmetries) == 8
        close = o.close_alternatives
        assert close, [round(a.score - o.score, 2) for a in o.alternatives]
        for a in close:  # spins about the mug's axis (z of o), not the upside-down turn
            R = o.T_co[:3, :3].T @ a.T_co[:3, :3]
            assert abs((R @ np.array([0.0, 0.0, 1.0]))[2]) > math.cos(math.radians(10.0))
            assert rotation_angle_rad(R) > math.radians(30.0)


def test_mug_with_its_handle_in_view_calls_no_spin_close(mug):
    """The fixed camera sees the handle (sideways): every spin puts it where the depth shows
    table or nothing, so none is within the noise; the primary is the truth."""
    frame = render_object("mug", yaw_rad=0.0)
    for depth in _frames(frame, 3):
        o = _observe(mug, frame, depth, frame.T_bo).observation
        assert _error_rad(mug, frame, o.T_co) < math.radians(5.0)
        assert len(o.alternatives) == 8 and o.close_alternatives == ()
        assert max(a.score for a in o.alternatives) < o.score - MARGIN


def test_nearly_square_prism_turn_is_within_the_noise(tmp_path):
    """40 x 41.5 mm across: the quarter turn changes the visible widths by 1.5 mm, which the
    depth noise hides; the two hypotheses score within the margin of each other."""
    write_box_model(tmp_path, "prism_n", (0.04, 0.0415, 0.09))
    fe = FrontEnd(CFG, load_object_model("prism_n", tmp_path))
    frame = render_object("prism_n", yaw_rad=math.radians(30.0), objects_dir=tmp_path)
    n_close = 0
    for depth in _frames(frame, 4):
        o = _observe(fe, frame, depth, frame.T_bo).observation
        (alt,) = o.alternatives
        n_close += alt.close
        assert abs(alt.score - o.score) < 2.0 * MARGIN
    assert n_close >= 3
