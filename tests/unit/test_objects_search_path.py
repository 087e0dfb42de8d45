"""The object search path (messages.objects): --objects-dir directories, then
$POSEGRASP_OBJECTS_PATH, then assets/objects/; first match wins; an unknown id names the known
ids and the directories searched; a model's grasp database lives beside it."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from grasp_executor.grasp_db import GRASP_DIR, grasp_dir_for
from messages.objects import (
    ASSETS_DIR,
    OBJECTS_PATH_ENV,
    UnknownObjectError,
    find_object_models,
    list_object_models,
    load_object_model,
    object_search_path,
)

TOML = 'id = "{oid}"\nmesh = "box_a.obj"\nextent_m = [0.05, 0.07, 0.11]\nmass_kg = {mass}\n'


def _model_dir(root: Path, name: str, ids: dict[str, float]) -> Path:
    d = root / name
    d.mkdir()
    shutil.copy(ASSETS_DIR / "box_a.obj", d / "box_a.obj")
    for oid, mass in ids.items():
        (d / f"{oid}.toml").write_text(TOML.format(oid=oid, mass=mass))
    return d


@pytest.fixture
def dirs(tmp_path, monkeypatch):
    monkeypatch.delenv(OBJECTS_PATH_ENV, raising=False)
    a = _model_dir(tmp_path, "a", {"thing": 0.1, "only_a": 0.2})
    b = _model_dir(tmp_path, "b", {"thing": 0.3, "only_b": 0.4})
    return a, b


def test_search_path_order_is_dirs_then_env_then_assets(dirs, monkeypatch):
    a, b = dirs
    assert object_search_path() == (ASSETS_DIR,)
    monkeypatch.setenv(OBJECTS_PATH_ENV, os.pathsep.join([str(b), "", str(a)]))
    assert object_search_path() == (b.resolve(), a.resolve(), ASSETS_DIR)
    assert object_search_path([a]) == (a.resolve(), b.resolve(), ASSETS_DIR)  # duplicates dropped


def test_first_directory_with_the_id_wins(dirs, monkeypatch):
    a, b = dirs
    assert load_object_model("thing", [a, b]).mass_kg == 0.1
    assert load_object_model("thing", [b, a]).mass_kg == 0.3
    assert load_object_model("only_b", [a, b]).source_dir == b.resolve()
    found = find_object_models([a, b, ASSETS_DIR])
    assert found["thing"] == a / "thing.toml" and {"box_a", "only_a", "only_b"} <= set(found)
    monkeypatch.setenv(OBJECTS_PATH_ENV, str(b))  # the default path (None) reads the variable
    assert load_object_model("thing").mass_kg == 0.3
    assert {"thing", "only_b", "box_a"} <= set(list_object_models())
    assert load_object_model("box_a").source_dir == ASSETS_DIR  # assets/objects stays on the path


def test_one_directory_means_only_that_directory(dirs):
    a, _ = dirs
    assert list_object_models(a) == ["only_a", "thing"]
    with pytest.raises(UnknownObjectError):
        load_object_model("box_a", a)


def test_unknown_id_lists_known_ids_and_directories(dirs):
    a, b = dirs
    with pytest.raises(ValueError, match="unknown object model 'nope'") as e:
        load_object_model("nope", [a, b])
    msg = str(e.value)
    assert str(a) in msg and str(b) in msg and "only_a, only_b, thing" in msg
    assert isinstance(e.value, UnknownObjectError)


def test_grasp_database_lives_beside_its_object(dirs):
    a, _ = dirs
    assert grasp_dir_for(load_object_model("box_a")) == GRASP_DIR
    assert grasp_dir_for(load_object_model("thing", a)) == a.resolve() / "grasps"
