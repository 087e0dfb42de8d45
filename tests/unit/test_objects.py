"""messages/objects.py: object models (TOML + OBJ), mesh sanity, surface sampling.

Units m, kg; points and normals in the object frame o (box origin at its centre).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from messages.objects import ASSETS_DIR, load_obj_mesh, load_object_model, sample_surface
from messages.se3 import make_T, rot_x, rot_y, rot_z

BOX_EXTENT_M = np.array([0.050, 0.070, 0.110])

GOOD_TOML = """\
id = "{oid}"
mesh = "box_a.obj"
extent_m = [0.050, 0.070, 0.110]
mass_kg = 0.15
friction = 1.0
symmetry = "discrete"
symmetry_rotvecs = [[3.141592653589793, 0.0, 0.0]]
"""


@pytest.fixture(scope="module")
def box():
    return load_object_model("box_a")


@pytest.fixture
def assets(tmp_path: Path) -> Path:
    """A private assets dir with a copy of the box mesh; tests write their own TOML there."""
    shutil.copy(ASSETS_DIR / "box_a.obj", tmp_path / "box_a.obj")
    return tmp_path


def write(assets: Path, oid: str, text: str) -> None:
    (assets / f"{oid}.toml").write_text(text)


# ---------------------------------------------------------------- box_a
def test_load_box_a(box):
    assert box.object_id == "box_a"
    assert box.extent_m == (0.05, 0.07, 0.11)
    assert box.mass_kg == 0.15
    assert box.friction == 1.0
    assert box.symmetry == "discrete"
    assert box.mesh_path.is_file()
    assert box.mesh_path.is_absolute()
    assert len(box.symmetries) == 3
    for S, R in zip(box.symmetries, (rot_x(np.pi), rot_y(np.pi), rot_z(np.pi)), strict=True):
        np.testing.assert_allclose(S, make_T(R), rtol=0, atol=1e-12)


def test_box_mesh_is_a_closed_outward_box_centred_on_the_origin(box):
    V, F = box.mesh()
    assert V.shape == (8, 3)
    assert F.shape == (12, 3)
    assert F.dtype == np.int64
    np.testing.assert_allclose(V.max(axis=0), BOX_EXTENT_M / 2, atol=1e-12)
    np.testing.assert_allclose(V.min(axis=0), -BOX_EXTENT_M / 2, atol=1e-12)
    # closed and consistently oriented: every directed edge appears once, its reverse once
    edges = [(int(f[i]), int(f[(i + 1) % 3])) for f in F for i in range(3)]
    assert len(set(edges)) == len(edges) == 36
    assert all((b, a) in set(edges) for a, b in edges)
    # divergence theorem: signed volume is +extent product only if normals point outward
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    vol = float(np.sum(np.einsum("ij,ij->i", a, np.cross(b, c))) / 6.0)
    assert abs(vol - np.prod(BOX_EXTENT_M)) < 1e-12


def test_box_symmetries_map_the_mesh_onto_itself(box):
    V, _ = box.mesh()
    key = {tuple(np.round(v, 9)) for v in V}
    for S in box.symmetries:
        W = (S[:3, :3] @ V.T).T + S[:3, 3]
        assert {tuple(np.round(w, 9)) for w in W} == key


def test_a_90_degree_yaw_is_not_a_box_symmetry(box):
    V, _ = box.mesh()
    key = {tuple(np.round(v, 9)) for v in V}
    W = (rot_z(np.pi / 2) @ V.T).T
    assert {tuple(np.round(w, 9)) for w in W} != key


# ---------------------------------------------------------------- bad model files
def test_unknown_object_id_rejected():
    with pytest.raises(ValueError, match="unknown object model 'mug_z'"):
        load_object_model("mug_z")


def test_unknown_key_rejected(assets):
    write(assets, "box_x", GOOD_TOML.format(oid="box_x") + 'colour = "red"\nmass = 1.0\n')
    with pytest.raises(ValueError, match=r"unknown keys \['colour', 'mass'\]"):
        load_object_model("box_x", assets_dir=assets)


def test_valid_custom_model_loads_from_its_own_dir(assets):
    write(assets, "box_x", GOOD_TOML.format(oid="box_x"))
    mdl = load_object_model("box_x", assets_dir=assets)
    assert mdl.mesh_path == (assets / "box_a.obj").resolve()
    assert len(mdl.symmetries) == 1
    assert mdl.mesh()[0].shape == (8, 3)


def test_friction_and_symmetry_have_defaults(assets):
    text = 'id = "plain"\nmesh = "box_a.obj"\nextent_m = [0.05, 0.07, 0.11]\nmass_kg = 0.1\n'
    write(assets, "plain", text)
    mdl = load_object_model("plain", assets_dir=assets)
    assert mdl.friction == 0.8
    assert mdl.symmetry == "none"
    assert mdl.symmetries == ()


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda t: t.replace('id = "box_x"', 'id = "box_y"'), r"id 'box_y' does not match"),
        (
            lambda t: t.replace('"discrete"', '"continuous"'),
            r"symmetry must be 'none' or 'discrete', got 'continuous'",
        ),
        (
            lambda t: t.replace("[0.050, 0.070, 0.110]", "[0.050, -0.070, 0.110]"),
            r"extent_m must be three positive lengths",
        ),
        (
            lambda t: t.replace("[0.050, 0.070, 0.110]", "[0.050, 0.070]"),
            r"extent_m must be three positive lengths",
        ),
        (lambda t: t.replace("mass_kg = 0.15", "mass_kg = = 0.15"), r"(?i)invalid|expected"),
    ],
    ids=["id_mismatch", "bad_symmetry", "negative_extent", "two_extents", "toml_syntax"],
)
def test_malformed_model_rejected(assets, edit, match):
    write(assets, "box_x", edit(GOOD_TOML.format(oid="box_x")))
    with pytest.raises(ValueError, match=match):
        load_object_model("box_x", assets_dir=assets)


@pytest.mark.parametrize("key", ["mesh", "extent_m", "mass_kg"])
def test_missing_required_key_is_value_error(assets, key):
    text = "\n".join(ln for ln in GOOD_TOML.format(oid="box_x").splitlines() if not ln.startswith(key + " "))
    write(assets, "box_x", text)
    with pytest.raises(ValueError, match=key):
        load_object_model("box_x", assets_dir=assets)


# ---------------------------------------------------------------- OBJ reader
def test_obj_reader_fan_triangulates_and_ignores_other_lines(tmp_path):
    p = tmp_path / "quad.obj"
    p.write_text(
        "# a unit square\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nvt 0 0\n"
        "s off\nf 1/1/1 2/1/1 3/1/1 4/1/1\n"
    )
    V, F = load_obj_mesh(p)
    assert V.shape == (4, 3)
    np.testing.assert_array_equal(F, [[0, 1, 2], [0, 2, 3]])


@pytest.mark.parametrize(
    "text",
    [
        "v 0 0 0\nv 1 0 0\nv 0 1 0\n",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n",
        "f 1 2 3\n",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n",
    ],
    ids=["no_faces", "index_out_of_range", "no_vertices", "zero_index"],
)
def test_obj_reader_rejects_invalid_meshes(tmp_path, text):
    p = tmp_path / "bad.obj"
    p.write_text(text)
    with pytest.raises(ValueError, match="not a valid triangle mesh"):
        load_obj_mesh(p)


# ---------------------------------------------------------------- surface sampling
def _face_axis(p: np.ndarray) -> np.ndarray:
    """Index of the box face each point lies on (the axis where |p_k| == extent_k / 2)."""
    return np.argmax(np.abs(p) / (BOX_EXTENT_M / 2), axis=1)


def test_sample_surface_points_on_box_with_outward_normals(box):
    V, F = box.mesh()
    P, N = sample_surface(V, F, 20000, np.random.default_rng(0))
    assert P.shape == N.shape == (20000, 3)
    half = BOX_EXTENT_M / 2
    assert np.all(np.abs(P) <= half + 1e-12), "point outside the box"
    k = _face_axis(P)
    on_face = np.abs(P[np.arange(len(P)), k]) - half[k]
    assert np.max(np.abs(on_face)) < 1e-12, "point not on the surface"
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0, atol=1e-12)
    expected = np.zeros_like(N)
    expected[np.arange(len(P)), k] = np.sign(P[np.arange(len(P)), k])
    np.testing.assert_allclose(N, expected, atol=1e-12)  # exact outward face normals
    assert np.all(np.einsum("ij,ij->i", N, P) > 0)


def test_sample_surface_is_area_weighted_and_uniform(box):
    V, F = box.mesh()
    n = 40000
    P, N = sample_surface(V, F, n, np.random.default_rng(1))
    ex, ey, ez = BOX_EXTENT_M
    areas = np.array([2 * ey * ez, 2 * ex * ez, 2 * ex * ey])  # faces normal to x, y, z
    frac = areas / areas.sum()
    counts = np.bincount(_face_axis(P), minlength=3)
    sd = np.sqrt(n * frac * (1 - frac))
    assert np.all(np.abs(counts - n * frac) < 5 * sd), (counts, n * frac)
    # uniform within a face: the +z face's samples have mean (0, 0, ez/2), uniform spread
    top = P[(N[:, 2] > 0.5)]
    m = len(top)
    np.testing.assert_allclose(top[:, :2].mean(axis=0), 0.0, atol=5 * ey / np.sqrt(12 * m))
    np.testing.assert_allclose(top[:, 2], ez / 2, atol=1e-12)
    np.testing.assert_allclose(top[:, :2].std(axis=0), [ex / np.sqrt(12), ey / np.sqrt(12)], rtol=0.03)


def test_sample_surface_is_reproducible_with_a_seeded_generator(box):
    V, F = box.mesh()
    a = sample_surface(V, F, 500, np.random.default_rng(42))
    b = sample_surface(V, F, 500, np.random.default_rng(42))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
