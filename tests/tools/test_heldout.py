"""The held-out object sets (assets/heldout/ and assets/heldout_b/ to _e/, each its own objects
dir): at least 10 meshes each that were never in assets/objects/, each a model that loads with a
current grasp database, reproducible from assets/heldout/generate.py, and small."""

from __future__ import annotations

import importlib.util
import itertools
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
#: set -> (directory, ids of the objects ``objects add`` accepted)
SETS = {name: (d, list_object_models(d)) for name, (d, _, _) in GEN.SETS.items()}
CASES = [(name, oid) for name, (_, ids) in SETS.items() for oid in ids]


@pytest.mark.parametrize("name", sorted(GEN.SETS))
def test_each_set_is_at_least_ten_new_objects(name):
    directory, generated, pybullet = GEN.SETS[name]
    ids = SETS[name][1]
    assert len(ids) >= 10 and len(generated) >= 5 and len(pybullet) >= 5
    assert set(ids) <= {*generated, *pybullet}  # nothing else is there (a refused mesh is absent)
    assert not set(ids) & set(list_object_models(ASSETS_DIR))
    used = set()  # no held-out mesh is one that assets/objects uses
    for path in find_object_models(ASSETS_DIR).values():
        d = tomllib.loads(path.read_text())
        used |= {d.get("mesh", ""), d.get("collision_mesh", "")}
    assert not {f"pybullet_data:{rel}" for rel, _, _ in pybullet.values()} & used


@pytest.mark.parametrize(("one", "other"), list(itertools.combinations(sorted(GEN.SETS), 2)))
def test_the_sets_do_not_share_objects_or_meshes(one, other):
    (_, ga, pa), (_, gb, pb) = GEN.SETS[one], GEN.SETS[other]
    assert not ({*ga, *pa} & {*gb, *pb})
    assert not ({rel for rel, _, _ in pa.values()} & {rel for rel, _, _ in pb.values()})


@pytest.mark.parametrize(("name", "object_id"), CASES)
def test_each_object_loads_with_a_current_database(name, object_id):
    directory = SETS[name][0]
    model = load_object_model(object_id, directory)
    assert model.source_dir == directory
    assert min(model.extent_m) < 0.075  # some width the hand takes
    db = load_database(object_id, assets_dir=directory)  # refuses a stale one
    assert db.header["object_id"] == object_id


@pytest.mark.parametrize("name", sorted(GEN.SETS))
def test_generated_sources_are_reproduced_and_files_are_small(name):
    assert GEN.main(["--check", "--set", name]) == 0
    for p in GEN.SETS[name][0].rglob("*"):
        if p.is_file():
            assert p.stat().st_size < 400_000, p
