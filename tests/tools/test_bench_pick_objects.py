"""``bench pick`` over many objects, in-process: the seeded even spread of the trials over the
objects, which objects a run covers (every model, a held-out ``--objects-dir``, ``--objects``),
the per-object aggregation, the table and the plot, the face flags."""

from __future__ import annotations

import io
import json
import tomllib
from argparse import Namespace
from collections import Counter
from pathlib import Path

import pytest

from messages.objects import ASSETS_DIR, OBJECTS_PATH_ENV, list_object_models
from runtime.config import ConfigError, dumps_toml
from tools.bench.pick import (
    MODES,
    TrialSpace,
    _setup,
    select_objects,
    trial_config,
    trial_object,
    trial_params,
    validate_config,
)
from tools.bench.pick_report import format_table, print_table, write_png
from tools.bench.pick_stats import aggregate, aggregate_per_object, wilson_interval
from tools.cli import build_parser

HELDOUT = Path(__file__).resolve().parents[2] / "assets" / "heldout"
SEVEN = ("box_a", "cyl_a", "duck", "hex_a", "jenga", "lego", "mug")


@pytest.fixture(autouse=True)
def _plain_search_path(monkeypatch):
    monkeypatch.delenv(OBJECTS_PATH_ENV, raising=False)  # and restored after the test


@pytest.mark.parametrize("k", [1, 3, 7, 18])
def test_trials_spread_evenly_over_the_objects_for_any_number_of_trials(k):
    objects = tuple(f"o{i}" for i in range(k))
    seq = [trial_object(i, 5, objects) for i in range(10 * k + 3)]
    for n in range(1, len(seq) + 1):  # any prefix: an interrupted run is balanced too
        counts = Counter(seq[:n])
        lo, hi = n // k, -(-n // k)
        assert all(lo <= counts[o] <= hi for o in objects), (n, counts)
    for b in range(10):  # every block of k trials holds each object once
        assert sorted(seq[b * k : (b + 1) * k]) == sorted(objects)
    assert seq == [trial_object(i, 5, objects) for i in range(len(seq))]  # seeded
    if k > 2:
        assert seq != [trial_object(i, 6, objects) for i in range(len(seq))]
        assert len({tuple(seq[b * k : (b + 1) * k]) for b in range(10)}) > 1  # blocks in their own order


def test_trial_params_take_the_spread_object_and_are_independent_of_the_trial_count():
    sp = TrialSpace(objects=SEVEN)
    ps = [trial_params(i, 0, sp, ["fixed"]) for i in range(14)]
    assert Counter(p["object_id"] for p in ps) == dict.fromkeys(SEVEN, 2)  # 14 trials: 2 per object
    assert [p["object_id"] for p in ps] == [trial_object(i, 0, SEVEN) for i in range(14)]
    assert all(p["random_face"] for p in ps)  # the default: a drawn resting face
    # the other draws do not depend on the object list: the same pose, noise and calibration
    one = trial_params(3, 0, TrialSpace(objects=("box_a",)), ["fixed"])
    assert {k: v for k, v in one.items() if k != "object_id"} == {
        k: v for k, v in ps[3].items() if k != "object_id"
    }
    with pytest.raises(ConfigError, match="twice"):
        TrialSpace(objects=("box_a", "box_a"))


def test_select_objects_every_model_a_held_out_dir_or_the_named_ones():
    everything = select_objects(None, (), ())
    assert everything == tuple(list_object_models()) and set(SEVEN) <= set(everything)
    held = select_objects(None, [HELDOUT], [HELDOUT])
    assert held == tuple(list_object_models(HELDOUT)) and len(held) == 18 and not set(held) & set(SEVEN)
    # --objects says otherwise: from the whole search path, in the given order
    assert select_objects(["mug", "bottle", "mug"], [HELDOUT], [HELDOUT]) == ("mug", "bottle")
    with pytest.raises(ConfigError, match=r"--objects: unknown object model 'bottle'.*known ids: box_a"):
        select_objects(["bottle"], (), ())  # not on the search path without the held-out dir


def _args(**kw) -> Namespace:
    d = dict(
        trials=18,
        quick=False,
        modes=["closed_loop"],
        timeout_s=90.0,
        keep_configs=False,
        json=None,
        scenario=None,
        objects=None,
        objects_dir=[],
        seed=0,
        xy_jitter_m=0.08,
        yaw_range_rad=3.14159,
        calib_sigma_mm=None,
        calib_sigma_deg=None,
        random_face=True,
        real_time_factor=1.0,
    )
    d.update(kw)
    return Namespace(**d)


def test_objects_dir_runs_only_the_held_out_set_and_every_run_finds_it(tmp_path, monkeypatch):
    monkeypatch.chdir(HELDOUT.parent)  # a relative --objects-dir is relative to the working directory
    st = _setup(_args(objects_dir=["heldout"]))
    assert st["space"].objects == tuple(list_object_models(HELDOUT))
    assert st["objects_dirs"] == [str(HELDOUT)]
    assert st["base_tables"]["scenario"]["objects_dirs"] == [str(HELDOUT)]  # absolute, in every run
    objs = [trial_params(i, 0, st["space"], ["fixed"])["object_id"] for i in range(18)]
    assert sorted(objs) == sorted(st["space"].objects)  # 18 trials: one per held-out object
    p = trial_params(0, 0, st["space"], ["fixed"])
    path = tmp_path / "t.toml"  # elsewhere: found through the TOML's [scenario] objects_dirs
    path.write_text(dumps_toml(trial_config(p, MODES["closed_loop"], st["base_tables"])))
    sim = validate_config(path)["sim"]
    assert sim.scenario.objects_dirs == (str(HELDOUT),) and sim.scenario.target == p["object_id"]
    assert tomllib.loads(path.read_text())["scenario"]["objects"][0]["random_face"] is True


def test_default_run_covers_every_object_and_a_base_drops_other_instances_of_the_trial_model():
    st = _setup(_args(scenario="clutter5"))
    assert st["space"].objects == tuple(list_object_models(ASSETS_DIR)) and "objects_dirs" in st
    p = {**trial_params(0, 0, st["space"], ["fixed"]), "object_id": "mug"}  # clutter5 has a mug
    ids = [
        o["object_id"]
        for o in trial_config(p, MODES["closed_loop"], st["base_tables"])["scenario"]["objects"]
    ]
    assert ids[0] == "mug" and ids.count("mug") == 1 and "box_a" not in ids[:1]
    with pytest.raises(ConfigError, match="no object models"):
        _setup(_args(objects_dir=[str(Path(__file__).parent)]))  # a directory without models


def test_face_flags():
    ap = build_parser()
    assert ap.parse_args(["bench", "pick"]).random_face is True
    assert ap.parse_args(["bench", "pick", "--random-face"]).random_face is True
    assert ap.parse_args(["bench", "pick", "--upright"]).random_face is False
    a = ap.parse_args(["bench", "pick", "--objects-dir", "a", "--objects-dir", "b"])
    assert a.objects_dir == ["a", "b"]
    with pytest.raises(SystemExit):
        ap.parse_args(["bench", "pick", "--upright", "--random-face"])


def _rec(trial, mode, oid, result, reason="", t=None, mm=None, deg=None, attempts=1):
    s = {"result": result, "reason": reason, "attempts": attempts, "duration_s": 30.0}
    if t is not None:
        s["executor_detail"] = {"sim_time_to_success_s": t}
    if mm is not None:
        s["grasp_estimate"] = {"error_mm": mm, "error_deg": deg}
    return {"trial": trial, "mode": mode, "params": {"object_id": oid}, "summary": s}


RECORDS = [
    _rec(0, "closed_loop", "box_a", "succeeded", t=20.0, mm=0.5, deg=0.2),
    _rec(0, "open_loop", "box_a", "succeeded", t=18.0, mm=1.5, deg=0.4),
    _rec(1, "closed_loop", "mug", "failed", "no_feasible_grasp", mm=3.0, deg=2.0, attempts=3),
    _rec(1, "open_loop", "mug", "failed", "missed", mm=4.0, deg=3.0),
    _rec(2, "closed_loop", "box_a", "succeeded", t=24.0, mm=1.0, deg=0.6, attempts=2),
    _rec(2, "open_loop", "box_a", "failed", "slipped", mm=2.5, deg=0.8),
    _rec(3, "closed_loop", "mug", "succeeded", t=30.0, mm=2.0, deg=1.0),
    _rec(3, "open_loop", "mug", "timeout", "no result within 90 s"),
]
MODES2 = ["closed_loop", "open_loop"]


def test_per_object_aggregates_split_the_records_by_object():
    per = aggregate_per_object(RECORDS, MODES2, ("mug", "box_a", "duck"))
    assert list(per) == ["mug", "box_a", "duck"]  # the run's order; objects without trials yet too
    box, mug = per["box_a"], per["mug"]
    assert (box["closed_loop"]["succeeded"], box["closed_loop"]["trials"]) == (2, 2)
    assert (box["open_loop"]["succeeded"], mug["closed_loop"]["succeeded"]) == (1, 1)
    assert box["closed_loop"]["wilson95"] == pytest.approx(wilson_interval(2, 2), abs=1e-4)
    assert box["closed_loop"]["attempts_mean"] == pytest.approx(1.5)
    assert box["closed_loop"]["time_to_grasp_median_s"] == pytest.approx(22.0)
    assert box["closed_loop"]["grasp_estimate_error_mm"] == [0.5, 1.0]
    assert box["closed_loop"]["grasp_estimate_error_mm_median"] == pytest.approx(0.75)
    assert box["closed_loop"]["grasp_estimate_error_deg_median"] == pytest.approx(0.4)
    assert mug["closed_loop"]["grasp_estimate_error_mm_max"] == 3.0
    assert mug["closed_loop"]["failure_classes"] == {"no_feasible_grasp": 1}
    assert mug["open_loop"]["failure_classes"] == {"missed": 1, "timeout: up timeout": 1}
    assert box["paired"] == {
        "pairs": 2,
        "both_ok": 1,
        "only_closed_loop": 1,
        "only_open_loop": 0,
        "both_failed": 0,
    }
    assert per["duck"]["closed_loop"]["trials"] == 0 and per["duck"]["closed_loop"]["success_rate"] is None
    total = aggregate(RECORDS, MODES2)
    assert total["closed_loop"]["succeeded"] == sum(per[o]["closed_loop"]["succeeded"] for o in per) == 3
    assert aggregate_per_object(RECORDS, MODES2)["box_a"] == box  # no order given: sorted ids


def test_table_has_a_row_per_object_and_the_total_with_the_modes_side_by_side(tmp_path):
    per = aggregate_per_object(RECORDS, MODES2, ("box_a", "mug", "duck"))
    total = aggregate(RECORDS, MODES2)
    lines = format_table(total, MODES2, per)
    assert (
        "closed_loop" in lines[0]
        and "open_loop" in lines[0]
        and lines[0].index("closed_loop") < lines[0].index("open_loop")
    )
    assert "Wilson 95%" in lines[1] and "err mm" in lines[1] and "failures" in lines[1]
    rows = {ln.split()[0]: ln for ln in lines[3:] if not ln.startswith("-")}
    assert list(rows) == ["box_a", "mug", "duck", "total"]
    box = rows["box_a"].split("|")
    assert "2/2" in box[0] and "100.0%" in box[0] and "22.0" in box[0] and "0.75" in box[0]
    assert "1/2" in box[1] and "50.0%" in box[1]
    assert rows["box_a"].endswith("none | slipped x1")
    assert rows["mug"].endswith("no_feasible_grasp x1 | missed x1, timeout: up timeout x1")
    assert "0/0" in rows["duck"] and rows["duck"].endswith("— | —")
    assert "3/4" in rows["total"].split("|")[0] and "1/4" in rows["total"].split("|")[1]
    out = io.StringIO()
    print_table(total, MODES2, per, out=out)
    assert out.getvalue().startswith("\n".join(lines)) and "paired: pairs 4" in out.getvalue()
    png = tmp_path / "p.png"
    write_png(str(png), total, MODES2, per)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_keep_failed_copies_the_failed_runs_logs_beside_the_json(tmp_path, monkeypatch):
    """The trials themselves stubbed (run_trial: the real one is the integration test): the failed
    trial's TOML and run folder are kept in <json stem>_failed/, the successful one's are not."""
    import tools.bench.pick as P

    def fake_run(path, timeout_s):
        run = path.with_suffix(".run")
        (run / "logs").mkdir(parents=True)
        (run / "logs" / "executor.log").write_text("log\n")
        ok = "trial_0000" in path.name
        return {"summary": {"result": "succeeded" if ok else "failed", "reason": "missed"}, "exit_code": 0}

    monkeypatch.setattr(P, "run_trial", fake_run)
    out = tmp_path / "pick.json"
    st = _setup(_args(trials=2, modes=["closed_loop"], json=str(out), keep_failed=True))
    assert st["keep_failed_dir"] == str(tmp_path / "pick_failed")
    records = []
    P._run_trials(st, tmp_path, records, lambda: None)
    kept = sorted(p.name for p in (tmp_path / "pick_failed").iterdir())
    assert kept == ["trial_0001_closed_loop.run", "trial_0001_closed_loop.toml"]
    assert (tmp_path / "pick_failed" / "trial_0001_closed_loop.run" / "logs" / "executor.log").exists()
    with pytest.raises(ConfigError, match="--keep-failed"):
        _setup(_args(keep_failed=True))


def test_a_trial_whose_objects_cannot_be_placed_fails_and_the_others_run(tmp_path, monkeypatch):
    import tools.bench.pick as P
    from tools.bench.pick_stats import failure_class

    real = P.validate_config

    def validate(path):
        if "trial_0000" in path.name:
            raise P.PlacementError(f"{path.name}: cannot place 'big' in 2000 draws")
        return real(path)

    monkeypatch.setattr(P, "validate_config", validate)
    monkeypatch.setattr(P, "run_trial", lambda path, t: {"summary": {"result": "succeeded"}, "exit_code": 0})
    st = _setup(_args(trials=2, modes=["closed_loop"]))
    records = []
    P._run_trials(st, tmp_path, records, lambda: None)
    assert [r["summary"]["result"] for r in records] == ["error", "succeeded"]
    assert failure_class(records[0]["summary"]) == "error: cannot place the objects"


def test_an_interrupted_bench_resumes_where_it_stopped_on_the_same_commit_only(tmp_path, monkeypatch, capsys):
    """run_trial stubbed: a first run is interrupted in trial 1 between its two modes; --resume
    keeps trial 0 (both modes), runs trial 1 whole and trial 2, and the JSON is complete. Another
    seed, another commit, or a modified tree is refused naming it."""
    import tools.bench.machine as M
    import tools.bench.pick as P

    clean = {
        "cpus": 2,
        "cpu": "x",
        "python": "3.11",
        "platform": "p",
        "commit": "a" * 40,
        "tree_dirty": False,
    }
    monkeypatch.setattr(M, "machine_info", lambda: dict(clean))
    calls = []

    def fake_run(path, timeout_s):
        calls.append(path.name)
        if len(calls) == 4 and not getattr(fake_run, "resumed", False):
            raise KeyboardInterrupt  # stopped in trial 1, its first mode done
        return {"summary": {"result": "succeeded", "attempts": 1}, "exit_code": 0, "wall_s": 1.0}

    monkeypatch.setattr(P, "run_trial", fake_run)
    out = tmp_path / "pick.json"
    args = _args(trials=3, modes=["closed_loop", "open_loop"], json=str(out), png=None, keep_failed=False)
    assert P.run_bench_pick(args) == 130
    first = json.loads(out.read_text())
    assert not first["complete"] and first["machine"]["commit"] == "a" * 40
    assert [(r["trial"], r["mode"]) for r in first["trials"]] == [
        (0, "closed_loop"),
        (0, "open_loop"),
        (1, "open_loop"),
    ]

    fake_run.resumed = True
    calls.clear()
    args.resume = True
    assert P.run_bench_pick(args) == 0
    assert calls == [
        "trial_0001_open_loop.toml",
        "trial_0001_closed_loop.toml",
        "trial_0002_closed_loop.toml",
        "trial_0002_open_loop.toml",
    ]
    done = json.loads(out.read_text())
    assert done["complete"] and sorted((r["trial"], r["mode"]) for r in done["trials"]) == [
        (i, m) for i in range(3) for m in ("closed_loop", "open_loop")
    ]
    assert (
        done["aggregates"]["closed_loop"]["trials"] == 3
        and done["aggregates"]["closed_loop"]["succeeded"] == 3
    )
    assert "1 of 3 trials kept" in capsys.readouterr().out  # trial 1, cut between its modes, ran again

    out.write_text(json.dumps(first))
    with pytest.raises(ConfigError, match=r"settings differ .*'seed'"):
        P.run_bench_pick(_args(**{**vars(args), "seed": 5}))
    for changed in ({"commit": "b" * 40}, {"tree_dirty": True}):
        monkeypatch.setattr(M, "machine_info", lambda c=changed: {**clean, **c})
        with pytest.raises(ConfigError, match="resume only on the same unmodified commit"):
            P.run_bench_pick(args)
    out.write_text('{"bench": "frontend"}')
    monkeypatch.setattr(M, "machine_info", lambda: dict(clean))
    with pytest.raises(ConfigError, match="not a bench pick result"):
        P.run_bench_pick(args)
    with pytest.raises(ConfigError, match="give --json"):
        P.run_bench_pick(_args(**{**vars(args), "json": None}))
