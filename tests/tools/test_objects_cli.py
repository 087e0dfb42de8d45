"""``posegrasp objects add|list|check`` in-process: add a generated mesh into a temporary objects
dir, list and check it, load it through $POSEGRASP_OBJECTS_PATH as the processes do (model and
grasp database), and refuse every bad input with exit 2 and nothing written."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np
import pytest

from grasp_executor.grasp_db import load_database
from messages.objects import OBJECTS_PATH_ENV, load_object_model
from tests.support.meshes import ball
from tools.cli import main as posegrasp
from tools.objects import shapes as S


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*")) if root.exists() else []


@pytest.fixture(scope="module")
def added(tmp_path_factory):
    """A 40 x 60 x 90 mm box (an STL in millimetres) added with the CLI into a fresh objects
    dir: (root, objects dir, the add arguments, exit code, stdout, stderr)."""
    import trimesh  # only to write an STL the way another tool would

    root = tmp_path_factory.mktemp("objects_cli")
    mesh = root / "src" / "crate.stl"
    mesh.parent.mkdir()
    trimesh.Trimesh(*S.box((40.0, 60.0, 90.0))).export(mesh)
    out = root / "objs"
    args = ["objects", "add", str(mesh), "--id", "crate", "--scale", "0.001", "--objects-dir", str(out)]
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        rc = posegrasp([*args, "--mass-kg", "0.2", "--friction", "0.9"])
    return root, out, args, rc, so.getvalue(), se.getvalue()


def test_add_writes_model_meshes_and_grasp_database(added):
    root, out, args, rc, std_out, std_err = added
    assert rc == 0, std_err
    assert "added crate" in std_out and "symmetry (proposed, in the TOML): discrete" in std_out
    assert "100%" in std_err  # the progress bar
    assert _files(out) == [
        "crate.obj", "crate.toml", "crate_collision.obj", "grasps", "grasps/crate.json", "grasps/crate.npz",
    ]  # fmt: skip
    m = load_object_model("crate", out)
    np.testing.assert_allclose(m.extent_m, (0.09, 0.06, 0.04), atol=1e-6)
    assert m.mass_kg == 0.2 and m.friction == 0.9 and len(m.symmetries) == 3
    assert m.collision_path.name == "crate_collision.obj"


def test_list_and_check_report_the_object(added, capsys):
    root, out, args, *_ = added
    assert posegrasp(["objects", "list", "--objects-dir", str(out)]) == 0
    row = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("crate "))
    assert "90x60x40" in row and "discrete (3)" in row and "current" in row and str(out) in row
    assert posegrasp(["objects", "check", "crate", "--objects-dir", str(out)]) == 0
    text = capsys.readouterr().out
    assert "grasp database: current" in text
    assert text.count("resting pose") == 6 and "usable grasps" in text


def test_env_var_puts_the_object_on_every_process_search_path(added, monkeypatch):
    root, out, args, *_ = added
    monkeypatch.setenv(OBJECTS_PATH_ENV, str(out))
    m = load_object_model("crate")  # as the simulator, front end and executor call it
    assert m.source_dir == out.resolve()
    db = load_database("crate")  # as the executor does: found beside the model, and current
    assert len(db) > 0 and db.header["object_id"] == "crate"
    assert posegrasp(["objects", "check", "crate"]) == 0


def test_existing_id_is_refused_without_force(added, capsys):
    root, out, args, *_ = added
    before = [(p, p.stat().st_mtime_ns) for p in sorted(out.rglob("*"))]
    assert posegrasp(args) == 2
    assert "object id 'crate' already exists" in capsys.readouterr().err
    assert [(p, p.stat().st_mtime_ns) for p in sorted(out.rglob("*"))] == before
    assert posegrasp(["objects", "add", str(args[2]), "--id", "box_a", "--objects-dir", str(root / "x")]) == 2
    assert "already exists" in capsys.readouterr().err and not (root / "x").exists()  # in assets/objects


BAD = {
    "open": (lambda: (S.box((0.05, 0.05, 0.05))[0], S.box((0.05, 0.05, 0.05))[1][1:]), "not closed"),
    "zero_volume": (
        lambda: (np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0.0]]), np.array([[0, 1, 2], [0, 2, 1]])),
        "zero volume",
    ),
    "too_large": (lambda: S.box((0.1, 0.12, 0.2)), "too large for the hand"),
    "tiny": (lambda: S.box((0.002, 0.003, 0.004)), "unknown units"),
    "huge": (lambda: S.box((3.0, 0.05, 0.05)), "unknown units"),
    "unstable": (lambda: ball(0.025), "no stable resting pose"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_exits_2_naming_the_problem_and_writes_nothing(tmp_path, capsys, case):
    make, match = BAD[case]
    mesh = tmp_path / f"{case}.obj"
    S.write_obj(mesh, *make())
    out = tmp_path / "objs"
    assert posegrasp(["objects", "add", str(mesh), "--id", case, "--objects-dir", str(out), "--quiet"]) == 2
    assert match in capsys.readouterr().err
    assert _files(out) == []


def test_unreadable_file_and_unknown_id(tmp_path, capsys):
    junk = tmp_path / "junk.ply"
    junk.write_bytes(b"\x00\x01 not a ply file")
    assert posegrasp(["objects", "add", str(junk), "--id", "junk", "--objects-dir", str(tmp_path / "o")]) == 2
    assert "cannot read" in capsys.readouterr().err and not (tmp_path / "o").exists()
    assert posegrasp(["objects", "check", "nope", "--objects-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unknown object model 'nope'" in err and "box_a" in err and str(tmp_path) in err
