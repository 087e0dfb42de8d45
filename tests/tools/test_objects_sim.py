"""An object made by ``objects add`` works where the processes use it: it spawns in the real
SimWorld (PyBullet DIRECT) with one convex collision shape per part and rests on its most stable
face, and the front end registers it on a depth frame of that pose."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from estimator.frontend.config import FrontendConfig
from estimator.frontend.core import FrontEnd
from grasp_executor.config import ExecutorAdvanced, ExecutorConfig, GraspDBConfig
from messages.camera_model import CameraConfig, DepthNoiseConfig
from messages.objects import load_obj_mesh, load_object_model
from messages.scenario import ObjectSpawn
from messages.se3 import inv, log_se3
from robot_sim.bullet_world import SimWorld
from tests.support.asserts import assert_pose_close
from tests.support.configs import sim_config
from tests.support.meshes import U_XY
from tests.support.synthetic_scene import TABLE, camera, render
from tools.objects import AddOptions, add_object
from tools.objects import shapes as S

FAST = AddOptions(
    executor=ExecutorConfig(advanced=ExecutorAdvanced(grasp_db=GraspDBConfig(n_seeds=200, max_grasps=64)))
)


@pytest.fixture(scope="module")
def ubracket(tmp_path_factory):
    """A U-bracket (concave: several convex parts), 60 x 50 x 30 mm, added into a temporary dir."""
    root = tmp_path_factory.mktemp("objects_sim")
    S.write_obj(root / "u.obj", *S.extrude_polygon(U_XY, 0.03))
    result = add_object(root / "u.obj", "ubracket", root / "objs", FAST)
    return result, root / "objs"


def _parts(path) -> list[np.ndarray]:
    """Vertices of each ``o`` object of an OBJ file."""
    parts: list[list[list[float]]] = []
    for line in path.read_text().splitlines():
        if line.startswith("o "):
            parts.append([])
        elif line.startswith("v "):
            parts[-1].append([float(x) for x in line.split()[1:4]])
    return [np.array(p) for p in parts]


def test_collision_parts_are_convex_and_cover_the_mesh(ubracket):
    result, objs = ubracket
    model = load_object_model("ubracket", objs)
    parts = _parts(model.collision_path)
    assert len(parts) == len(result.prepared.parts) >= 3
    V_all, _ = model.collision_mesh()
    assert sum(len(p) for p in parts) == len(V_all)
    for P in parts:  # convex: every vertex on its own hull
        eq = ConvexHull(P).equations
        assert np.max(P @ eq[:, :3].T + eq[:, 3]) < 2e-6
    V_vis, _ = load_obj_mesh(model.mesh_path)  # the collision parts reach the visual surface
    np.testing.assert_allclose(V_all.min(axis=0), V_vis.min(axis=0), atol=2e-3)
    np.testing.assert_allclose(V_all.max(axis=0), V_vis.max(axis=0), atol=2e-3)


def test_spawns_in_the_simulator_and_rests(ubracket):
    result, objs = ubracket
    rest = result.prepared.resting[0]
    cam = CameraConfig(noise=DepthNoiseConfig.perfect())
    spawn = ObjectSpawn(object_id="ubracket", xyz_m=(0.5, 0.05, 0.0), rpy_rad=(0.0, 0.0, 0.3))
    with SimWorld(sim_config(objects=(spawn,), cameras=(cam,)), assets_dir=objs) as world:
        _, collision, _ = world.scene_shapes()
        slot = max(s.slot for s in collision)  # the object: the body spawned last
        shapes = [s for s in collision if s.slot == slot]
        assert len(shapes) == len(result.prepared.parts) and {s.kind for s in shapes} == {"mesh"}
        T0 = world.object_poses()["ubracket"]
        assert T0[2, 3] == pytest.approx(rest.height_m, abs=0.002)  # on its most stable face
        assert T0[2, 2] > np.cos(np.deg2rad(1.0))  # upright: z_o up
        world.step(240)
        T1 = world.object_poses()["ubracket"]
        xi = log_se3(inv(T0) @ T1)
        assert np.abs(xi[:3]).max() < 3e-3 and np.abs(xi[3:]).max() < 5e-4  # at rest


def test_front_end_registers_it(ubracket):
    _, objs = ubracket
    model = load_object_model("ubracket", objs)
    T_bo = np.eye(4)
    T_bo[:3, 3] = (0.5, 0.02, -model.mesh()[0][:, 2].min())
    c, s = np.cos(0.5), np.sin(0.5)
    T_bo[:2, :2] = [[c, -s], [s, c]]
    T_bc, K = camera()
    V, F = model.mesh()
    depth = render([TABLE, (V @ T_bo[:3, :3].T + T_bo[:3, 3], F)], T_bc, K)
    res = FrontEnd(FrontendConfig(), model).process(depth, K, T_bc)
    assert res.ok, res.reason
    assert_pose_close(res.observation.T_bo, T_bo, model.symmetries, pos_tol_m=0.003, rot_tol_rad=0.05)
