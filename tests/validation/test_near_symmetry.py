"""Near-symmetries of the shipped models and of a generated prism (messages.near_symmetry)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from messages.near_symmetry import (
    NearSymmetryConfig,
    group_distance_rad,
    near_symmetries,
    surface_distances_m,
)
from messages.objects import load_object_model
from messages.se3 import exp_so3, make_T, rot_x, rot_y, rotation_angle_rad
from tests.support.sim_frames import write_box_model

CFG = NearSymmetryConfig()


def _axis_angle(R: np.ndarray) -> tuple[np.ndarray, float]:
    """(unit axis with its largest component positive, angle in [0, pi]) of a rotation."""
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    angle = rotation_angle_rad(R)
    if angle > math.pi - 1e-6:  # a half turn: the axis from R + I
        a = (R + np.eye(3))[:, int(np.argmax(np.diag(R)))]
    else:
        a = w
    a = a / np.linalg.norm(a)
    return (a if a[np.argmax(np.abs(a))] > 0 else -a), angle


def test_box_a_has_none_beyond_its_declared_half_turns():
    assert near_symmetries(load_object_model("box_a")) == ()


@pytest.mark.parametrize("object_id", ["cyl_a", "jenga", "duck"])
def test_declared_or_distinct_models_have_none(object_id):
    """cyl_a's and jenga's turns are declared; the duck's head and tail differ by ~4 mm."""
    assert near_symmetries(load_object_model(object_id)) == ()


def test_lego_flip_is_its_one_near_symmetry():
    """Upside down (studs against the hollow bottom) about x or y, the same modulo the declared
    quarter turns: one near-symmetry, its surface within 1.25 mm at the median."""
    model = load_object_model("lego")
    (ns,) = near_symmetries(model)
    assert ns.kind == "turn" and ns.angle_rad == pytest.approx(math.pi)
    assert abs(ns.axis_o[2]) < 0.05  # a horizontal axis
    assert ns.median_m <= CFG.median_tol_m and ns.high_m <= CFG.high_tol_m
    assert 0.5e-3 < ns.median_m and 3e-3 < ns.high_m  # near, not exact: the studs
    for R in (rot_x(math.pi), rot_y(math.pi)):
        assert group_distance_rad(ns.N[:3, :3].T @ R, model.symmetries) < math.radians(3.0)
    d = surface_distances_m(model, ns.N)
    assert float(np.median(d)) == pytest.approx(ns.median_m)


def test_mug_spins_about_its_axis_and_turns_upside_down():
    """The mug is nearly a surface of revolution about z (all seven 45-degree spins: only the
    handle differs) and nearly the same upside down about y (the handle's plane)."""
    ns = near_symmetries(load_object_model("mug"))
    spins = sorted(round(math.degrees(s.angle_rad)) % 360 for s in ns if abs(abs(s.axis_o[2]) - 1.0) < 0.01)
    assert spins == [45, 90, 135, 180, 225, 270, 315]
    flips = [s for s in ns if abs(abs(s.axis_o[1]) - 1.0) < 0.01]
    assert len(flips) == 1 and flips[0].angle_rad == pytest.approx(math.pi)
    assert len(ns) == 8
    for s in ns:
        assert s.median_m <= CFG.median_tol_m and 5e-3 < s.high_m <= CFG.high_tol_m  # the handle


def test_generated_prism_quarter_turn_about_its_long_axis(tmp_path):
    """A 40 x 41.5 x 90 mm prism (half turns declared): the quarter turn about z moves its side
    faces by 0.75 mm, a near-symmetry; quarter turns about x or y do not."""
    write_box_model(tmp_path, "prism_n", (0.04, 0.0415, 0.09))
    model = load_object_model("prism_n", tmp_path)
    (ns,) = near_symmetries(model)
    axis, angle = _axis_angle(ns.N[:3, :3])
    assert angle == pytest.approx(math.pi / 2) and abs(axis[2]) > 0.999
    assert ns.median_m == pytest.approx(0.75e-3, abs=0.15e-3)
    # a square prism whose quarter turn is not declared: found too, as exact (the lego's declared
    # quarter turns, 0.08 mm, are not reported: test_lego_flip_is_its_one_near_symmetry)
    write_box_model(tmp_path, "prism_sq", (0.04, 0.04, 0.09))
    (sq,) = near_symmetries(load_object_model("prism_sq", tmp_path))
    assert _axis_angle(sq.N[:3, :3])[1] == pytest.approx(math.pi / 2) and sq.median_m < 0.2e-3


def test_results_are_cached_per_model_and_config():
    model = load_object_model("lego")
    assert near_symmetries(model) is near_symmetries(model)
    looser = NearSymmetryConfig(median_tol_m=0.002)
    assert near_symmetries(model, looser) is not near_symmetries(model)
    assert len(near_symmetries(model, looser)) >= 1


def test_group_distance_handles_discrete_and_continuous_groups():
    R = exp_so3(np.array([0.0, 0.0, 0.3]))
    assert group_distance_rad(R, ()) == pytest.approx(0.3)
    assert group_distance_rad(R, (), np.array([0.0, 0.0, 1.0])) < 1e-9  # any spin about z
    assert group_distance_rad(rot_x(math.pi) @ R, (make_T(rot_x(math.pi)),), np.array([0, 0, 1.0])) < 1e-9
    assert group_distance_rad(rot_x(0.2), (), np.array([0.0, 0.0, 1.0])) == pytest.approx(0.2)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"median_tol_m": 0.0}, "median_tol_m must be > 0"),
        ({"median_tol_m": 0.005, "high_tol_m": 0.004}, "high_tol_m >= it"),
        ({"high_percentile": 100.0}, "high_percentile must be in"),
        ({"spin_step_deg": 50.0}, "spin_step_deg must divide 360"),
        ({"screen_points": 5000}, "screen_points <= n_query"),
        ({"cap_m": 0.01}, "cap_m .* must be > high_tol_m"),
        ({"declared_tol_deg": 50.0}, "declared_tol_deg"),
    ],
)
def test_bad_config_is_a_clear_error(kw, match):
    with pytest.raises(ValueError, match=match):
        NearSymmetryConfig(**kw)
