"""The object catalogue (assets/objects/*.toml): every model loads, its meshes parse, its
declared extent and symmetries match the mesh, it fits the Panda hand; the generated
meshes are what assets/objects/generate.py writes; the extended model schema.

Units m, kg; vertices and transforms in the object frame o.
"""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import numpy as np
import pybullet_data
import pytest
from scipy.spatial import ConvexHull

from messages.objects import (
    ASSETS_DIR,
    list_object_models,
    load_obj_mesh,
    load_object_model,
    resolve_mesh_path,
    sample_surface,
)
from messages.se3 import exp_so3, make_T, rot_x, rot_z

MODELS = list_object_models()
PANDA_MAX_OPENING_M = 0.08
GRASP_MARGIN_M = 0.005  # fingers need this much spare opening around the object
SYMMETRY_TOL_M = 5e-4  # vertex-to-surface distance after applying a declared symmetry


def _generator():
    spec = importlib.util.spec_from_file_location("generate_objects", ASSETS_DIR / "generate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def point_mesh_distance(X: np.ndarray, V: np.ndarray, F: np.ndarray, chunk: int = 128) -> np.ndarray:
    """Exact distance of each point X[i] to the triangle mesh (V, F): min over triangles of
    the distance to the plane (when the projection falls inside) or to the three edges."""
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    N = np.cross(B - A, C - A)
    nn = np.linalg.norm(N, axis=1)
    keep = nn > 1e-18
    A, B, C, N = A[keep], B[keep], C[keep], N[keep] / nn[keep, None]
    out = np.empty(len(X))

    def seg(P, S0, S1):
        D = S1 - S0
        t = np.clip(np.einsum("ptk,tk->pt", P[:, None] - S0, D) / np.einsum("tk,tk->t", D, D), 0.0, 1.0)
        return np.linalg.norm(P[:, None] - (S0 + t[..., None] * D), axis=2)

    for i in range(0, len(X), chunk):
        P = X[i : i + chunk]
        h = np.einsum("ptk,tk->pt", P[:, None] - A, N)
        Q = P[:, None] - h[..., None] * N  # projections on the planes
        inside = np.ones(h.shape, bool)
        for S0, S1 in ((A, B), (B, C), (C, A)):
            inside &= np.einsum("ptk,tk->pt", np.cross(S1 - S0, Q - S0), N) >= 0.0
        d = np.where(inside, np.abs(h), np.inf)
        d = np.minimum(d, np.minimum(seg(P, A, B), np.minimum(seg(P, B, C), seg(P, C, A))))
        out[i : i + chunk] = d.min(axis=1)
    return out


@pytest.fixture(scope="module", params=MODELS)
def model(request):
    return load_object_model(request.param)


# ---------------------------------------------------------------- catalogue
def test_catalogue_has_box_a_pybullet_meshes_and_generated_shapes():
    assert {"box_a", "mug", "duck", "lego", "jenga", "cyl_a", "hex_a"} <= set(MODELS)
    box = load_object_model("box_a")  # unchanged
    assert box.extent_m == (0.05, 0.07, 0.11) and box.mass_kg == 0.15 and len(box.symmetries) == 3
    assert box.mesh_scale == (1.0, 1.0, 1.0) and box.symmetry_axis is None
    np.testing.assert_array_equal(box.T_o_mesh, np.eye(4))
    data = Path(pybullet_data.getDataPath()).resolve()
    for oid in ("mug", "duck", "lego", "jenga"):
        assert load_object_model(oid).mesh_path.is_relative_to(data)


def test_model_meshes_parse_and_are_finite(model):
    for V, F in (model.mesh(), model.collision_mesh()):
        assert V.ndim == 2 and V.shape[1] == 3 and np.all(np.isfinite(V))
        assert F.dtype == np.int64 and F.min() >= 0 and F.max() < len(V)
        assert len(np.unique(F)) == len(V), "unreferenced vertices would distort bounds"
    assert model.mesh_path.is_file() and model.collision_path.is_file()


def test_declared_extent_matches_the_scaled_mesh_and_o_is_its_centre(model):
    V, _ = model.mesh()
    lo, hi = V.min(axis=0), V.max(axis=0)
    np.testing.assert_allclose(hi - lo, model.extent_m, atol=1e-3)
    np.testing.assert_allclose(0.5 * (lo + hi), 0.0, atol=1e-3)  # o at the bounding-box centre
    Vc, _ = model.collision_mesh()  # the collision mesh covers the same volume
    np.testing.assert_allclose(Vc.min(axis=0), lo, atol=1e-3)
    np.testing.assert_allclose(Vc.max(axis=0), hi, atol=1e-3)


def test_model_fits_the_panda_hand_across_some_axis(model):
    assert min(model.extent_m) <= PANDA_MAX_OPENING_M - GRASP_MARGIN_M, model.extent_m
    assert max(model.extent_m) < 0.2  # and is a tabletop object


def test_mass_is_that_of_a_plausible_density(model):
    V, _ = model.collision_mesh()
    density = model.mass_kg / ConvexHull(V).volume  # hull >= the solid: a lower bound
    assert 50.0 < density < 2500.0, density
    assert 0.1 <= model.friction <= 1.5


def test_discrete_symmetries_map_the_mesh_onto_its_surface(model):
    V, F = model.mesh()
    syms = model.symmetries
    assert (len(syms) > 0) == (model.symmetry != "none")
    for S in syms:
        np.testing.assert_allclose(S[:3, :3] @ S[:3, :3].T, np.eye(3), atol=1e-12)
        W = V @ S[:3, :3].T + S[:3, 3]
        assert point_mesh_distance(W, V, F).max() < SYMMETRY_TOL_M
    if syms:  # the check has teeth: a small tilt is no symmetry of any of these shapes
        W = V @ exp_so3(np.array([0.3, 0.2, 0.0])).T
        assert point_mesh_distance(W, V, F).max() > 5 * SYMMETRY_TOL_M


@pytest.mark.parametrize("oid", ["box_a", "jenga", "hex_a"])
def test_exact_shapes_map_their_vertices_onto_themselves(oid):
    m = load_object_model(oid)
    V, _ = m.mesh()
    key = {tuple(np.round(v, 9) + 0.0) for v in V}
    for S in m.symmetries:
        assert {tuple(np.round(w, 9) + 0.0) for w in V @ S[:3, :3].T} == key


def test_hex_prism_symmetry_group_is_d6():
    m = load_object_model("hex_a")
    Rs = [np.eye(3)] + [S[:3, :3] for S in m.symmetries]
    assert len(Rs) == 12
    for R1 in Rs:  # closed under composition and all distinct
        for R2 in Rs:
            assert min(np.abs(R1 @ R2 - R).max() for R in Rs) < 1e-9
    assert all(np.abs(R1 - R2).max() > 1e-6 for i, R1 in enumerate(Rs) for R2 in Rs[i + 1 :])


def test_cylinder_continuous_symmetry_about_its_axis():
    m = load_object_model("cyl_a")
    assert m.symmetry == "continuous"
    np.testing.assert_allclose(m.symmetry_axis, [0.0, 0.0, 1.0])
    V, F = m.mesh()
    P, _ = sample_surface(V, F, 600, np.random.default_rng(3))
    X = np.vstack([V, P])
    rng = np.random.default_rng(4)
    sagitta_m = 0.03 * (1.0 - np.cos(np.pi / 48))  # 48-gon vs circle: 64 um
    for ang in rng.uniform(-np.pi, np.pi, size=8):
        for S in (np.eye(4), *m.symmetries):  # the flip composed with a spin too
            R = (make_T(exp_so3(ang * m.symmetry_axis)) @ S)[:3, :3]
            assert point_mesh_distance(X @ R.T, V, F).max() < 1.01 * sagitta_m
    # a tilt of the axis is not a symmetry
    assert point_mesh_distance(V @ rot_x(0.2).T, V, F).max() > 1e-3


def test_symmetry_transforms_samples_the_continuous_group():
    m = load_object_model("cyl_a")
    Ts = m.symmetry_transforms(n_axis_steps=8)
    assert len(Ts) == 8 * 2 - 1  # 8 spins x {identity, flip}, identity excluded
    assert all(np.abs(T - np.eye(4)).max() > 1e-9 for T in Ts)
    np.testing.assert_allclose(Ts[0], make_T(rot_z(2 * np.pi / 8)), atol=1e-12)
    box = load_object_model("box_a")
    assert box.symmetry_transforms() is box.symmetries
    with pytest.raises(ValueError, match="n_axis_steps"):
        m.symmetry_transforms(0)


# ---------------------------------------------------------------- generated meshes
def test_generated_objs_equal_the_generator_output():
    gen = _generator()
    assert set(gen.GENERATED) == {"cyl_a.obj", "hex_a.obj"}
    for name, make in gen.GENERATED.items():
        text = make()
        assert text == make(), "generator is not deterministic"
        assert (ASSETS_DIR / name).read_text() == text, f"{name} is stale: run assets/objects/generate.py"
    assert gen.main(["--check"]) == 0


def test_generator_check_flags_a_stale_file(tmp_path, monkeypatch):
    gen = _generator()
    monkeypatch.setattr(gen, "HERE", tmp_path)
    assert gen.main([]) == 0 and gen.main(["--check"]) == 0
    (tmp_path / "cyl_a.obj").write_text("# edited\n")
    assert gen.main(["--check"]) == 1


@pytest.mark.parametrize(
    ("oid", "volume_m3"),
    [
        ("cyl_a", 0.5 * 48 * 0.03**2 * np.sin(2 * np.pi / 48) * 0.10),  # the 48-gon prism
        ("hex_a", 1.5 * np.sqrt(3.0) * 0.03**2 * 0.08),
    ],
)
def test_generated_meshes_are_closed_outward_and_exact(oid, volume_m3):
    V, F = load_object_model(oid).mesh()
    edges = [(int(f[i]), int(f[(i + 1) % 3])) for f in F for i in range(3)]
    assert len(set(edges)) == len(edges) and all((b, a) in set(edges) for a, b in edges)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    vol = float(np.sum(np.einsum("ij,ij->i", a, np.cross(b, c))) / 6.0)
    assert abs(vol - volume_m3) < 1e-12
    m = load_object_model(oid)
    assert abs(m.mass_kg - 600.0 * vol) < 1e-3  # mass = volume x the generator's density


# ---------------------------------------------------------------- OBJ reader
def _mesh_files() -> list[Path]:
    files = {load_object_model(o).mesh_path for o in MODELS} | {
        load_object_model(o).collision_path for o in MODELS
    }
    return sorted(files)


@pytest.mark.parametrize("path", _mesh_files(), ids=lambda p: p.name)
def test_obj_reader_counts_every_vertex_and_triangle(path):
    n_v = n_tri = 0
    for line in path.read_text(errors="replace").splitlines():
        parts = line.split()
        if parts and parts[0] == "v":
            n_v += 1
        elif parts and parts[0] == "f":
            n_tri += len(parts) - 3
    V, F = load_obj_mesh(path)
    assert V.shape == (n_v, 3) and F.shape == (n_tri, 3)


def test_obj_reader_handles_the_wavefront_variants(tmp_path):
    p = tmp_path / "variants.obj"
    p.write_text(
        "# comment\nmtllib x.mtl\no part1\ng group\nusemtl red\ns 1\n"
        "v 0 0 0\nv 1 0 0 1.0\nv 1 1 0 0.5 0.5 0.5\nv 0 1 0\n"  # w / colour extras ignored
        "vt 0 0\nvt 1 0\nvn 0 0 1\nvp 0.5\n"
        "f 1/1/1 2/2/1 3/1/1 4/2/1\n"  # quad, v/vt/vn
        "o part2\nv 0 0 1\nv 1 0 1\nv 0 1 1\n"
        "f -3//1 -2//1 -1//1\n"  # negative (relative) indices, v//vn
        "f 5/1 6/2 7/1\n"  # v/vt
        "l 1 2\n"
    )
    V, F = load_obj_mesh(p)
    assert V.shape == (7, 3)
    np.testing.assert_array_equal(V[1], [1, 0, 0])
    np.testing.assert_array_equal(F, [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 5, 6]])


def test_obj_reader_rejects_garbage_with_the_line(tmp_path):
    p = tmp_path / "bad.obj"
    p.write_text("v 0 0 0\nv 1 0 zero\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(ValueError, match="not a valid triangle mesh.*zero"):
        load_obj_mesh(p)
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 -4\n")  # relative index before the first vertex
    with pytest.raises(ValueError, match="not a valid triangle mesh"):
        load_obj_mesh(p)
    with pytest.raises(ValueError, match="does not exist"):
        load_obj_mesh(tmp_path / "missing.obj")


def test_obj_reader_sees_a_rewritten_file(tmp_path):
    p = tmp_path / "t.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert load_obj_mesh(p)[0].shape == (3, 3)
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n")
    assert load_obj_mesh(p)[1].shape == (2, 3)
    V, _ = load_obj_mesh(p)
    V[0] = 99.0  # callers get their own copy
    assert load_obj_mesh(p)[0][0, 0] == 0.0


# ---------------------------------------------------------------- schema
BASE = 'id = "{oid}"\nmesh = "box_a.obj"\nextent_m = [0.05, 0.07, 0.11]\nmass_kg = 0.1\n'


@pytest.fixture
def assets(tmp_path: Path) -> Path:
    shutil.copy(ASSETS_DIR / "box_a.obj", tmp_path / "box_a.obj")
    return tmp_path


def _write(assets: Path, extra: str, oid: str = "x") -> None:
    (assets / f"{oid}.toml").write_text(BASE.format(oid=oid) + extra)


def test_mesh_scale_rotation_and_offset_define_the_object_frame(assets):
    extra = (
        "mesh_scale = [2.0, 1.0, 0.5]\n"
        "origin_rotvec_rad = [0.0, 0.0, 1.5707963267948966]\n"
        "origin_offset_m = [0.1, 0.0, -0.2]\n"
    )
    _write(assets, extra)
    m = load_object_model("x", assets)
    V0, F0 = load_obj_mesh(assets / "box_a.obj")
    V, F = m.mesh()
    expected = (V0 * [2.0, 1.0, 0.5]) @ rot_z(np.pi / 2).T + [0.1, 0.0, -0.2]
    np.testing.assert_allclose(V, expected, atol=1e-12)
    np.testing.assert_array_equal(F, F0)
    np.testing.assert_allclose(m.T_o_mesh, make_T(rot_z(np.pi / 2), [0.1, 0.0, -0.2]), atol=1e-12)
    np.testing.assert_allclose(m.collision_mesh()[0], V)  # no collision_mesh: the same file


def test_scalar_mesh_scale_and_collision_mesh(assets):
    shutil.copy(ASSETS_DIR / "cyl_a.obj", assets / "cyl_a.obj")
    _write(assets, 'mesh_scale = 0.5\ncollision_mesh = "cyl_a.obj"\n')
    m = load_object_model("x", assets)
    assert m.mesh_scale == (0.5, 0.5, 0.5)
    assert m.collision_path == (assets / "cyl_a.obj").resolve()
    np.testing.assert_allclose(np.ptp(m.collision_mesh()[0], axis=0), [0.03, 0.03, 0.05], atol=1e-9)


def test_pybullet_data_prefix_resolves_into_the_package():
    p = resolve_mesh_path("pybullet_data:objects/mug.obj", Path("/nowhere"))
    assert p == (Path(pybullet_data.getDataPath()) / "objects" / "mug.obj").resolve() and p.is_file()
    assert resolve_mesh_path("a/b.obj", Path("/base")) == Path("/base/a/b.obj")


def test_continuous_symmetry_needs_a_unit_axis(assets):
    _write(assets, 'symmetry = "continuous"\nsymmetry_axis = [0.0, 0.0, 1.0]\n')
    assert load_object_model("x", assets).symmetries == ()
    _write(assets, 'symmetry = "continuous"\n')
    with pytest.raises(ValueError, match="needs symmetry_axis"):
        load_object_model("x", assets)
    _write(assets, 'symmetry = "continuous"\nsymmetry_axis = [0.0, 0.0, 2.0]\n')
    with pytest.raises(ValueError, match="unit vector"):
        load_object_model("x", assets)


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (
            'symmetry = "discrete"\nsymmetry_axis = [0.0, 0.0, 1.0]\n',
            "only allowed with symmetry = 'continuous'",
        ),
        ('symmetry = "spherical"\n', "symmetry must be one of"),
        ("symmetry_rotvecs = [[3.14, 0.0, 0.0]]\n", "symmetry = 'none'"),
        ('symmetry = "discrete"\nsymmetry_rotvecs = [[3.14, 0.0]]\n', "three"),
        ("mesh_scale = -1.0\n", "mesh_scale must be positive"),
        ("mesh_scale = [1.0, 2.0]\n", "mesh_scale must be three"),
        ('origin_offset_m = [0.0, "a", 0.0]\n', "origin_offset_m must be three numbers"),
        ("origin_rotvec_rad = [0.0, nan, 0.0]\n", "origin_rotvec_rad must be three finite"),
        ("friction = -0.5\n", "friction must be >= 0"),
        ("density_kg_m3 = 500.0\n", r"unknown keys \['density_kg_m3'\]"),
    ],
)
def test_bad_schema_values_are_rejected(assets, extra, match):
    text = BASE.format(oid="x").replace("mass_kg = 0.1\n", "mass_kg = 0.1\n" + extra)
    (assets / "x.toml").write_text(text)
    with pytest.raises(ValueError, match=match):
        load_object_model("x", assets)


def test_missing_mesh_file_is_a_value_error_when_loaded(assets):
    (assets / "x.toml").write_text(BASE.format(oid="x").replace("box_a.obj", "pybullet_data:nope.obj"))
    m = load_object_model("x", assets)
    with pytest.raises(ValueError, match="does not exist"):
        m.mesh()
