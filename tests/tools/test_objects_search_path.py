"""The object search path of every command, in-process: ``--objects-dir`` and the ``[scenario]
objects_dirs`` key reach the search path of the nodes, of ``up`` (and the file its nodes read), of
``grasps generate`` and ``bench frontend``; an unknown object id in a config is a clear error
(exit 2) naming the key, the known ids and the directories searched."""

from __future__ import annotations

import os
import tomllib
from argparse import Namespace
from pathlib import Path

import pytest

from messages.objects import (
    ASSETS_DIR,
    OBJECTS_PATH_ENV,
    list_object_models,
    load_object_model,
    object_search_path,
)
from messages.scenario import ScenarioConfig
from runtime.cli_args import apply_objects_dirs, objects_dirs
from runtime.config import ConfigError
from tools.cli import _apply_search_path, _bench_frontend_objects, _node_config, build_parser, main
from tools.grasps_cli import main as grasps_main
from tools.launcher import effective_config
from tools.nodes import load_node_config

HELDOUT = Path(__file__).resolve().parents[2] / "assets" / "heldout"


@pytest.fixture(autouse=True)
def _plain_search_path(monkeypatch):
    monkeypatch.delenv(OBJECTS_PATH_ENV, raising=False)  # and restored after the test


def _toml(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _rel(target: Path, start: Path) -> str:
    return os.path.relpath(target, start)


def test_objects_dirs_cli_relative_to_cwd_then_scenario_relative_to_its_toml(tmp_path, monkeypatch):
    monkeypatch.chdir(HELDOUT.parent)
    toml = tmp_path / "cfg" / "x.toml"
    got = objects_dirs(["heldout"], [_rel(ASSETS_DIR, toml.parent), _rel(HELDOUT, toml.parent)], toml)
    assert got == (HELDOUT, ASSETS_DIR)  # in order, absolute, the repeat dropped
    assert objects_dirs([], ["heldout"], None) == (HELDOUT,)  # no file: the working directory
    with pytest.raises(ConfigError, match=r"--objects-dir: .*nowhere is not a directory"):
        objects_dirs(["nowhere"], [], None)
    with pytest.raises(ConfigError, match=r"\[scenario\] objects_dirs: .*nowhere is not a directory"):
        objects_dirs([], ["nowhere"], toml)


def test_apply_objects_dirs_puts_them_in_front_of_the_environment_variable():
    env = {OBJECTS_PATH_ENV: os.pathsep.join(["/b", "/a"])}
    apply_objects_dirs([Path("/a"), Path("/c")], env)
    assert env[OBJECTS_PATH_ENV].split(os.pathsep) == ["/a", "/c", "/b"]
    empty: dict = {}
    apply_objects_dirs([], empty)
    assert empty == {}


def test_scenario_key_is_validated():
    with pytest.raises(ValueError, match="objects_dirs"):
        ScenarioConfig(objects_dirs=("",))
    assert ScenarioConfig().objects_dirs == ()


def test_scenario_key_reaches_a_nodes_search_path(tmp_path):
    toml = _toml(
        tmp_path / "s" / "held.toml",
        f'[scenario]\nobjects_dirs = ["{_rel(HELDOUT, tmp_path / "s")}"]\n'
        '[[scenario.objects]]\nobject_id = "bottle"\n',
    )
    args = build_parser().parse_args(["executor", "--config", str(toml)])
    cfg = _node_config("executor", args)
    assert cfg.object_id == "bottle"
    _apply_search_path("executor", cfg, args)
    assert object_search_path()[0] == HELDOUT and object_search_path()[-1] == ASSETS_DIR
    assert load_object_model("bottle").source_dir == HELDOUT  # as the node's modules load it


def test_cli_flag_reaches_a_nodes_search_path_before_the_scenario_key(tmp_path):
    other = tmp_path / "mine"
    other.mkdir()
    toml = _toml(tmp_path / "a.toml", f'[scenario]\nobjects_dirs = ["{HELDOUT}"]\n')
    for name in ("sim", "frontend", "backend", "executor", "up"):  # every node and up take it
        args = build_parser().parse_args([name, "--objects-dir", str(other), "--config", str(toml)])
        assert args.objects_dir == [str(other)]
    args = build_parser().parse_args(["sim", "--objects-dir", str(other), "--config", str(toml)])
    _apply_search_path("sim", _node_config("sim", args), args)
    assert object_search_path()[:2] == (other, HELDOUT)


@pytest.mark.parametrize(
    "text,key",
    [
        ('[[scenario.objects]]\nobject_id = "bottle"\n', "scenario.objects[0].object_id"),
        ('[scenario]\ntarget_object_id = "nope"\n', "scenario.target_object_id"),
        ('[frontend]\nobject_ids = ["nope"]\n', "frontend.object_ids[0]"),
    ],
)
def test_an_unknown_object_id_is_a_clear_error_at_load_time(text, key, tmp_path, capsys):
    toml = _toml(tmp_path / "bad.toml", text)
    node = "frontend" if key.startswith("frontend") else "sim"
    assert main([node, "--config", str(toml)]) == 2  # before any Zenoh session
    err = capsys.readouterr().err
    oid = "bottle" if "bottle" in text else "nope"
    assert f"{key}: unknown object model '{oid}'" in err
    assert "known ids: box_a, cyl_a, duck" in err and str(ASSETS_DIR) in err
    assert main(["up", "--config", str(toml), "--dump-config"]) == 2  # the launcher checks first
    assert f"{key}: unknown object model '{oid}'" in capsys.readouterr().err


def test_up_writes_the_dirs_absolute_into_the_file_its_nodes_read(tmp_path, monkeypatch):
    mine = tmp_path / "mine"
    mine.mkdir()
    user = _toml(
        tmp_path / "conf" / "u.toml",
        f'[scenario]\nobjects_dirs = ["{_rel(HELDOUT, tmp_path / "conf")}"]\n'
        '[[scenario.objects]]\nobject_id = "wedge"\n',
    )
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "run"
    out.mkdir()
    p = effective_config(str(user), None, None, out, ["mine"])
    assert tomllib.loads(p.read_text())["scenario"]["objects_dirs"] == [str(mine), str(HELDOUT)]
    sc = load_node_config("executor", p).scenario
    args = Namespace(objects_dir=[], config=str(p), scenario=None)
    assert objects_dirs(args.objects_dir, sc.objects_dirs, p) == (mine, HELDOUT)  # what each node applies
    with pytest.raises(ConfigError, match="scenario.objects.0..object_id: unknown object model 'wedge'"):
        effective_config(
            str(_toml(tmp_path / "n.toml", '[[scenario.objects]]\nobject_id = "wedge"\n')), None, None, out
        )


def test_grasps_generate_takes_objects_dir(capsys):
    assert grasps_main(["--check", "--objects", "wedge"]) == 2  # not on the search path without it
    assert "known ids: box_a" in capsys.readouterr().err
    assert grasps_main(["--check", "--objects-dir", str(HELDOUT), "--objects", "wedge"]) == 0
    assert "wedge    up to date" in capsys.readouterr().out


def test_bench_frontend_objects_dir_runs_its_models():
    args = build_parser().parse_args(["bench", "frontend", "--quick", "--objects-dir", str(HELDOUT)])
    _bench_frontend_objects(args)
    assert args.objects == list_object_models(HELDOUT)
    assert load_object_model("wedge").source_dir == HELDOUT
    args = build_parser().parse_args(["bench", "frontend", "--objects", "nope"])
    with pytest.raises(ConfigError, match="--objects: unknown object model 'nope'"):
        _bench_frontend_objects(args)
    args = build_parser().parse_args(["bench", "frontend"])
    _bench_frontend_objects(args)
    assert args.objects is None  # the bench's own default (box_a, duck)
