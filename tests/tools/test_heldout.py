"""The held-out object set (assets/heldout/, its own objects dir): at least 10 meshes that were
never in assets/objects/, each a model that loads with a current grasp database, reproducible
from assets/heldout/generate.py, and small."""

from __future__ import annotations

import importlib.util
import tomllib

import pytest

from grasp_executor.grasp_db import load_database
from messages.objects import ASSETS_DIR, find_object_models, list_object_models, load_object_model

HELDOUT = ASSETS_DIR.parent / "heldout"


def _generator():
    spec = importlib.util.spec_from_file_location("generate_heldout", HELDOUT / "generate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


GEN = _generator()
IDS = [*GEN.GENERATED, *GEN.PYBULLET]


def test_the_set_is_at_least_ten_new_objects():
    assert len(IDS) >= 10 and len(GEN.GENERATED) >= 5 and len(GEN.PYBULLET) >= 5
    assert sorted(IDS) == list_object_models(HELDOUT)  # every one was added, nothing else is there
    assert not set(IDS) & set(list_object_models(ASSETS_DIR))
    used = set()  # no held-out mesh is one that assets/objects uses
    for path in find_object_models(ASSETS_DIR).values():
        d = tomllib.loads(path.read_text())
        used |= {d.get("mesh", ""), d.get("collision_mesh", "")}
    assert not {f"pybullet_data:{rel}" for rel, _, _ in GEN.PYBULLET.values()} & used


@pytest.mark.parametrize("object_id", IDS)
def test_each_object_loads_with_a_current_database(object_id):
    model = load_object_model(object_id, HELDOUT)
    assert model.source_dir == HELDOUT
    assert min(model.extent_m) < 0.075  # some width the hand takes
    db = load_database(object_id, assets_dir=HELDOUT)  # refuses a stale one
    assert db.header["object_id"] == object_id


def test_generated_sources_are_reproduced_and_files_are_small():
    assert GEN.main(["--check"]) == 0
    for p in HELDOUT.rglob("*"):
        if p.is_file():
            assert p.stat().st_size < 400_000, p
