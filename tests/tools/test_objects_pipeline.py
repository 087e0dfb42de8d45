"""The ``objects add`` pipeline up to the files (tools.objects.prepare_object) on generated meshes:
repairs, the object frame, mass properties, resting poses, symmetry, the convex collision parts,
and every bad input refused with the problem named. Units m, kg; frame o unless noted."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from grasp_executor.grasps import symmetry_group
from messages.se3 import exp_so3, make_T
from tests.support.meshes import U_XY, ball
from tools.objects import AddOptions, ObjectInputError, prepare_object
from tools.objects import shapes as S
from tools.objects.decompose import is_convex


def _write(tmp_path: Path, name: str, V: np.ndarray, F: np.ndarray) -> Path:
    path = tmp_path / name
    if path.suffix == ".obj":
        S.write_obj(path, V, F)
    else:
        trimesh.Trimesh(V, F, process=False).export(path)
    return path


def _cylinder(r: float, h: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    return S.revolve([(0.0, 0.0), (r, 0.0), (r, h), (0.0, h)], n)


def _prepare(tmp_path: Path, V, F, name: str = "m.obj", **opts):
    return prepare_object(_write(tmp_path, name, V, F), "m", AddOptions(**opts))


# ---------------------------------------------------------------- good meshes
def test_box_frame_mass_resting_poses_and_symmetry(tmp_path):
    V, F = S.box((0.05, 0.07, 0.11))
    p = _prepare(tmp_path, V + [0.2, -0.1, 0.3], F)  # anywhere in the file
    np.testing.assert_allclose(p.extent_m, (0.11, 0.07, 0.05), atol=1e-9)  # x long, z up: lying flat
    np.testing.assert_allclose(p.V_o.max(axis=0), -p.V_o.min(axis=0), atol=1e-9)  # origin at the centre
    assert p.mass.volume_m3 == pytest.approx(0.05 * 0.07 * 0.11)
    assert p.mass_kg == pytest.approx(600.0 * 0.05 * 0.07 * 0.11) and p.density_kg_m3 == 600.0
    assert p.width_m == pytest.approx(0.05)
    assert len(p.resting) == 6
    np.testing.assert_allclose(p.resting[0].normal_o, [0, 0, -1], atol=1e-9)  # upright = most stable
    assert p.resting[0].tip_angle_rad == pytest.approx(math.atan2(0.035, 0.025))
    assert p.resting[0].height_m == pytest.approx(0.025)
    assert p.symmetry.kind == "discrete" and len(p.symmetry.rotvecs) == 3
    assert len(p.parts) == 1 and is_convex(*p.parts[0])  # a convex mesh is its own hull
    Vf = V + [0.2, -0.1, 0.3]  # T_o_file maps the file onto the written mesh
    np.testing.assert_allclose(Vf @ p.T_o_file[:3, :3].T + p.T_o_file[:3, 3], p.V_o, atol=1e-12)


def test_given_mass_and_scale_from_millimetres(tmp_path):
    V, F = S.box((50.0, 70.0, 110.0))
    p = _prepare(tmp_path, V, F, scale=0.001, mass_kg=0.15, friction=1.0)
    np.testing.assert_allclose(sorted(p.extent_m), (0.05, 0.07, 0.11), atol=1e-9)
    assert p.mass_kg == 0.15 and p.density_kg_m3 is None and p.friction == 1.0


def test_cylinder_is_continuous_about_its_axis_with_the_flip(tmp_path):
    p = _prepare(tmp_path, *_cylinder(0.03, 0.10, 48))
    assert p.symmetry.kind == "continuous"
    np.testing.assert_allclose(np.abs(p.symmetry.axis), [0, 0, 1], atol=1e-6)  # standing: z is the axis
    (flip,) = p.symmetry.rotvecs
    assert np.linalg.norm(flip) == pytest.approx(math.pi) and abs(flip[2]) < 1e-9  # end over end
    assert len(p.resting) == 2  # on either end; lying on a 48-gon's facet tips at 3.75 deg
    assert p.width_m == pytest.approx(0.06, abs=1e-3)


@pytest.mark.parametrize(
    ("sides", "n_rot"), [(3, 5), (4, 7), (6, 11)], ids=["triangle_D3", "square_D4", "hexagon_D6"]
)
def test_regular_prisms_have_their_dihedral_group(tmp_path, sides, n_rot):
    p = _prepare(tmp_path, *S.extrude_polygon(S.ngon(sides, 0.03), 0.045 if sides != 4 else 0.1))
    assert p.symmetry.kind == "discrete" and len(p.symmetry.rotvecs) == n_rot
    # what the grasp generator does with them: an exactly closed group, identity added
    assert len(symmetry_group(tuple(make_T(exp_so3(r)) for r in p.symmetry.rotvecs))) == n_rot + 1


def test_concave_u_bracket_collision_parts_are_convex_and_keep_the_slot_open(tmp_path):
    p = _prepare(tmp_path, *S.extrude_polygon(U_XY, 0.03))
    assert len(p.parts) >= 3
    assert all(is_convex(*part) for part in p.parts)
    # the slot's centre (file (0.03, 0.03, 0.015)) is outside every part
    slot_o = p.T_o_file[:3, :3] @ [0.03, 0.03, 0.015] + p.T_o_file[:3, 3]
    for Vp, _ in p.parts:
        eq = ConvexHull(Vp).equations
        assert np.max(eq[:, :3] @ slot_o + eq[:, 3]) > 0.003
    # the parts cover the solid: points inside the U (file frame) are inside some part
    X = np.random.default_rng(0).uniform([0, 0, 0], [0.06, 0.05, 0.03], (2000, 3))
    X = X[~((X[:, 0] > 0.015) & (X[:, 0] < 0.045) & (X[:, 1] > 0.012))]
    inside = X @ p.T_o_file[:3, :3].T + p.T_o_file[:3, 3]
    covered = np.zeros(len(inside), bool)
    for Vp, _ in p.parts:
        eq = ConvexHull(Vp).equations
        covered |= np.max(inside @ eq[:, :3].T + eq[:, 3], axis=1) <= 0.002
    assert covered.mean() > 0.97
    assert p.symmetry.kind == "discrete" and len(p.symmetry.rotvecs) == 1  # the half turn about its axis


def test_l_bracket_frame_origin_is_the_centre_of_mass_and_in_plane_axes_are_principal(tmp_path):
    V, F = S.extrude_polygon(
        [[0, 0], [0.06, 0], [0.06, 0.015], [0.015, 0.015], [0.015, 0.05], [0, 0.05]], 0.04
    )
    R = exp_so3([0.3, -0.7, 1.1])
    p = _prepare(tmp_path, V @ R.T + [0.1, 0.2, 0.3], F)  # any pose in the file
    m = trimesh.Trimesh(p.V_o, p.F_o)
    np.testing.assert_allclose(m.center_mass, 0.0, atol=1e-9)
    assert abs(p.mass.inertia_per_density_m5[0, 1]) < 1e-12  # x_o, y_o principal in the plane
    assert p.mass.inertia_per_density_m5[0, 0] < p.mass.inertia_per_density_m5[1, 1]  # x_o the long one
    np.testing.assert_allclose(p.resting[0].normal_o, [0, 0, -1], atol=1e-9)
    assert p.V_o[:, 2].min() == pytest.approx(-p.resting[0].height_m)
    assert p.symmetry.kind == "none" and len(p.parts) >= 2


def test_repairs_seams_winding_and_a_small_hole(tmp_path):
    V, F = _cylinder(0.03, 0.10, 48)
    F = F.copy()
    F[5] = F[5][::-1]  # one triangle wound the wrong way
    F = np.delete(F, 60, axis=0)  # a small hole in the side wall
    Vs, Fs = V[F.ravel()], np.arange(3 * len(F)).reshape(-1, 3)  # every triangle with its own vertices
    p = _prepare(tmp_path, Vs, Fs)
    assert p.repair.merged_vertices > 0 and p.repair.filled_holes == 1 and p.repair.flipped_triangles >= 1
    assert trimesh.Trimesh(p.V_o, p.F_o).is_watertight
    assert p.mass.volume_m3 == pytest.approx(math.pi * 0.03**2 * 0.1, rel=0.01)


def test_inside_out_mesh_and_stl_ply_files(tmp_path):
    V, F = S.box((0.04, 0.05, 0.06))
    for name in ("m.stl", "m.ply"):
        p = _prepare(tmp_path, V, F[:, ::-1], name=name)
        assert p.mass.volume_m3 == pytest.approx(0.04 * 0.05 * 0.06)


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("mesh", "match"),
    [
        (lambda: (S.box((0.05, 0.07, 0.11))[0], S.box((0.05, 0.07, 0.11))[1][2:]), "not closed"),
        (
            lambda: (
                np.array([[0, 0, 0], [0.05, 0, 0], [0.05, 0.05, 0], [0, 0.05, 0.0]]),
                np.array([[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]]),
            ),
            "zero volume",
        ),  # fmt: skip
        (lambda: S.box((0.2, 0.2, 0.2)), "too large for the hand: the narrowest width is 200.0 mm"),
        (
            lambda: S.box((0.05, 0.4, 0.4)),
            r"too heavy for the arm: 4.80 kg \(600 kg/m\^3 x 8000 cm\^3\) > its payload 3 kg",
        ),
        (lambda: S.box((0.003, 0.003, 0.004)), "unknown units"),
        (lambda: S.box((50.0, 70.0, 110.0)), r"unknown units.*millimetres, pass --scale 0.001"),
        (lambda: ball(0.03), "no stable resting pose"),
        # a 3 mm square rod: its best face tips at 45 deg, but holds the centre of mass 1.5 mm in
        (
            lambda: S.box((0.003, 0.003, 0.02)),
            r"no stable resting pose: the best face holds the centre of mass 1\.5 mm inside it \(",
        ),
    ],
    ids=["open", "zero_volume", "too_large", "too_heavy", "tiny", "millimetres", "ball", "thin_rod"],
)
def test_bad_meshes_are_refused_naming_the_problem(tmp_path, mesh, match):
    V, F = mesh()
    with pytest.raises(ObjectInputError, match=match):
        _prepare(tmp_path, V, F)


def test_unreadable_files_and_bad_options_are_refused(tmp_path):
    with pytest.raises(ObjectInputError, match="no such file"):
        prepare_object(tmp_path / "missing.obj", "m")
    (tmp_path / "m.step").write_text("solid")
    with pytest.raises(ObjectInputError, match="unsupported format '.step'"):
        prepare_object(tmp_path / "m.step", "m")
    (tmp_path / "junk.obj").write_text("this is not a mesh\n")
    with pytest.raises(ObjectInputError, match="cannot read"):
        prepare_object(tmp_path / "junk.obj", "m")
    good = _write(tmp_path, "b.obj", *S.box((0.05, 0.05, 0.05)))
    for opts, match in ((AddOptions(scale=-1.0), "--scale"), (AddOptions(mass_kg=0.0), "--mass-kg"),
                        (AddOptions(friction=float("nan")), "--friction")):  # fmt: skip
        with pytest.raises(ObjectInputError, match=match):
            prepare_object(good, "m", opts)
    with pytest.raises(ObjectInputError, match="invalid object id"):
        prepare_object(good, "bad id/..")
