"""Unknown obstacles: clusters no registered model explains come out as boxes on the table, those
an object explains do not; whole-scene registration is the front end's default."""

from __future__ import annotations

import numpy as np
import pytest

from estimator.frontend.config import FrontendConfig, FrontendNodeConfig, ObstacleConfig
from estimator.frontend.multi import MultiFrontEnd
from estimator.frontend.obstacles import unknown_obstacles
from messages.boxes import model_box
from messages.objects import load_object_model
from messages.scenario import ObjectSpawn, ScenarioConfig
from messages.se3 import make_T, rot_z
from tests.support.synthetic_scene import TABLE, box_mesh, camera, render

OC = ObstacleConfig()
KW = dict(max_explained_fraction=OC.max_explained_fraction, min_points=30, max_obstacles=8)


class _Plane:
    normal_b = np.array([0.0, 0.0, 1.0])
    offset_m = 0.0


def _slab(centre, size, yaw, n, rng):
    u = rng.uniform(-0.5, 0.5, size=(n, 3)) * np.asarray(size)
    return u @ rot_z(yaw).T + np.asarray(centre)


def test_an_unexplained_cluster_is_a_box_standing_on_the_table_and_an_explained_one_is_not():
    rng = np.random.default_rng(0)
    known_T = make_T(rot_z(0.3), (0.5, 0.0, 0.03))
    inside = _slab((0.5, 0.0, 0.03), (0.04, 0.03, 0.02), 0.3, 400, rng)  # within the known box
    # an unknown 80 x 30 mm slab turned 40 deg, seen only on its upper 20 mm (10-30 mm high)
    other = _slab((0.6, 0.15, 0.02), (0.08, 0.03, 0.02), np.deg2rad(40.0), 600, rng)
    pts = np.vstack([inside, other])
    labels = np.r_[np.zeros(len(inside), int), np.ones(len(other), int)]
    known = [model_box(known_T, np.array([-0.03, -0.02, -0.015]), np.array([0.03, 0.02, 0.015]), OC.margin_m)]
    obs = unknown_obstacles(pts, labels, _Plane(), known, **KW)
    assert len(obs) == 1
    o = obs[0]
    assert o.n_points == len(other)
    np.testing.assert_allclose(o.T_bx[:2, 3], (0.6, 0.15), atol=0.004)
    yaw = np.arctan2(o.T_bx[1, 0], o.T_bx[0, 0])
    assert min(abs(yaw - np.deg2rad(40.0)), abs(yaw - np.deg2rad(40.0) + np.pi)) < np.deg2rad(4.0)
    np.testing.assert_allclose(o.size_m[:2], (0.08, 0.03), atol=0.004)
    # from the table (z = 0) to its top (30 mm): what is hidden below is taken as filled
    assert o.T_bx[2, 3] - 0.5 * o.size_m[2] == pytest.approx(0.0, abs=1e-9)
    assert o.size_m[2] == pytest.approx(0.03, abs=0.002)
    # without a plane: from its lowest point
    o2 = unknown_obstacles(pts, labels, None, known, **KW)[0]
    assert o2.T_bx[2, 3] - 0.5 * o2.size_m[2] == pytest.approx(other[:, 2].min())
    # nothing known: both clusters, the larger first; noise (-1) never
    both = unknown_obstacles(pts, np.r_[labels[:-5], -np.ones(5, int)], _Plane(), [], **KW)
    assert [b.n_points for b in both] == [len(other) - 5, len(inside)]
    # too few points, or mostly explained: not an obstacle
    assert unknown_obstacles(pts, labels, _Plane(), known, **{**KW, "min_points": 601}) == []
    with pytest.raises(ValueError, match="N x 3 points and N labels"):
        unknown_obstacles(pts, labels[:-1], _Plane(), known, **KW)


def test_the_neighbours_a_front_end_does_not_register_are_obstacles_those_it_does_are_not():
    """Rendered: box_a, a 150 x 50 x 30 mm slab and a 40 mm cube on the table. Registering box_a
    only, the slab and the cube come out as boxes around their true footprints, standing on the
    table; box_a's cluster is explained by its observation."""
    box = load_object_model("box_a")
    T_bc, K = camera()
    T_box = make_T(rot_z(0.3), (0.45, -0.12, 0.055))
    T_slab = make_T(rot_z(-0.4), (0.6, 0.12, 0.015))
    T_cube = make_T(rot_z(0.2), (0.42, 0.14, 0.02))
    meshes = [
        TABLE,
        box_mesh(box.extent_m, T_box),
        box_mesh((0.15, 0.05, 0.03), T_slab),
        box_mesh((0.04,) * 3, T_cube),
    ]
    depth = render(meshes, T_bc, K, seed=2)
    fe = MultiFrontEnd(FrontendConfig(), [box])
    res = fe.process(depth, K, T_bc)
    assert res["box_a"].ok, res["box_a"].reason
    obs, why = fe.obstacles(depth, K, T_bc, {"box_a": res["box_a"].observation.T_bo})
    assert why == "" and len(obs) == 2
    for T_true, top in ((T_slab, 0.03), (T_cube, 0.04)):
        o = min(obs, key=lambda o: np.linalg.norm(o.T_bx[:2, 3] - T_true[:2, 3]))
        p_x = np.linalg.inv(o.T_bx) @ T_true[:, 3]  # the true centre lies in the box
        assert np.all(np.abs(p_x[:2]) <= 0.5 * o.size_m[:2] + 0.005), (p_x, o.size_m)
        assert o.T_bx[2, 3] + 0.5 * o.size_m[2] == pytest.approx(top, abs=0.005)
        assert o.T_bx[2, 3] - 0.5 * o.size_m[2] == pytest.approx(0.0, abs=0.005)
    # box_a not known (no observation, no estimate): its cluster is an obstacle too
    assert len(fe.obstacles(depth, K, T_bc, {})[0]) == 3
    with pytest.raises(ValueError, match="unknown object models"):
        fe.obstacles(depth, K, T_bc, {"duck": T_box})


def test_a_front_end_registers_every_scenario_object_by_default():
    sc = ScenarioConfig(
        objects=(
            ObjectSpawn(object_id="box_a"),
            ObjectSpawn(object_id="duck", name="d2"),
            ObjectSpawn(object_id="mug"),
        ),
        target_object_id="duck",
    )
    assert FrontendNodeConfig(scenario=sc).registered_ids == ("duck", "box_a", "mug")
    assert FrontendNodeConfig(scenario=sc, object_ids=("jenga", "mug")).registered_ids == (
        "duck",
        "box_a",
        "mug",
        "jenga",
    )
    assert FrontendNodeConfig(scenario=sc, scene_objects=False).registered_ids == ("duck",)


def test_obstacle_config_is_validated():
    for bad in (
        dict(every_s=0.0),
        dict(margin_m=-0.01),
        dict(max_explained_fraction=1.5),
        dict(min_points=0),
        dict(max_obstacles=65),
    ):
        with pytest.raises(ValueError, match="obstacles"):
            ObstacleConfig(**bad)
