"""objects add / check report the usable grasps per resting pose from the database's own labels."""

from __future__ import annotations

import pytest

from grasp_executor import grasp_db as gdb
from messages.objects import ASSETS_DIR, list_object_models
from tools.objects import add_object
from tools.objects import shapes as S
from tools.objects.catalog import check_object


@pytest.fixture(scope="module")
def dbs():
    return {oid: gdb.load_database(oid, assets_dir=ASSETS_DIR) for oid in list_object_models(ASSETS_DIR)}


def test_objects_check_counts_from_the_databases_labels(dbs):
    for oid in ("box_a", "mug"):
        rep = check_object(oid, [ASSETS_DIR])
        assert rep.current and len(rep.resting) == len(dbs[oid].resting)
        assert [u.usable for u in rep.usable] == dbs[oid].header["usable_per_pose"]


def test_objects_add_counts_from_the_labels_and_warns_below_ten(tmp_path):
    """A hexagonal prism (52 mm across the flats, 80 mm long) is taken from every resting pose:
    on either end, and lying on a flat from above across its two side corners (the pads on the
    edges). A 5 mm plate lying flat is not: the fingertips stay above the table by the collision
    margin and the pads barely reach its edge. objects add reports the labels and warns."""
    V, F = S.extrude_polygon(S.ngon(6, 0.03), 0.08)
    S.write_obj(tmp_path / "hex.obj", V, F)
    res = add_object(tmp_path / "hex.obj", "hex", tmp_path / "objects")
    db = gdb.load_database("hex", assets_dir=tmp_path / "objects")
    assert [u.usable for u in res.usable] == db.usable.sum(axis=0).tolist() == db.header["usable_per_pose"]
    assert [tuple(p.normal_o) for p in res.prepared.resting] == [tuple(p.normal_o) for p in db.resting]
    flat = [k for k, p in enumerate(db.resting) if p.height_m == pytest.approx(0.026, abs=1e-3)]  # on a flat
    assert len(db.resting) == 8 and len(flat) == 6
    assert min(u.usable for u in res.usable) >= 10 and not res.warnings
    V, F = S.box((0.09, 0.06, 0.005))
    S.write_obj(tmp_path / "plate.obj", V, F)
    res = add_object(tmp_path / "plate.obj", "plate", tmp_path / "objects")
    low = [k for k, u in enumerate(res.usable) if u.usable < 10]
    assert low == [0, 1]  # both flat poses (it stands on no edge)
    assert sum("usable grasps (< 10" in w for w in res.warnings) == len(low)
    assert any("database is empty" in w for w in res.warnings)  # nothing from any pose
