"""The CLI in-process: every subcommand has --help and --dump-config; the dumped TOML is valid,
complete and loads back to the same config; config errors are clear and exit 2."""

from __future__ import annotations

import re
import tomllib
from argparse import Namespace
from pathlib import Path

import pytest

from runtime.config import SHARED_TABLES, scenario_path
from runtime.config_report import config_line, flatten, toml_paths, write_effective_config
from tools.cli import NODES, build_parser, main
from tools.launcher import Launcher, effective_config
from tools.nodes import TABLES, load_all, load_node_config

SUBCOMMANDS = [*NODES, "up"]
ROOT = Path(__file__).resolve().parents[2]


def dump(capsys, *argv: str) -> str:
    assert main([*argv, "--dump-config"]) == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_help(name, capsys):
    with pytest.raises(SystemExit) as e:
        main([name, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "--dump-config" in out and "--config" in out and "--run-dir" in out


@pytest.mark.parametrize("scenario", ["default", "clutter5", "wrist_and_fixed"])
@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_dump_config_is_valid_toml_and_loads_back_to_the_same_config(name, scenario, tmp_path, capsys):
    out = dump(capsys, name, "--scenario", scenario)
    data = tomllib.loads(out)
    expect = set(TABLES) if name == "up" else {*SHARED_TABLES, name}
    assert set(data) == expect
    again_file = tmp_path / "again.toml"
    again_file.write_text(out)
    assert dump(capsys, name, "--config", str(again_file)) == out
    names = list(NODES) if name == "up" else [name]
    for n in names:  # the loaded configs are equal, not only their text
        assert load_node_config(n, again_file) == load_node_config(n, scenario_path(scenario))


def test_dump_config_holds_every_key_with_its_value(capsys):
    """Nothing is left out: ``up --dump-config`` holds every leaf of every node's config."""
    dumped = flatten(tomllib.loads(dump(capsys, "up")))
    for name, cfg in load_all(None).items():
        for key, value in toml_paths(cfg, name).items():
            assert key in dumped and dumped[key] == value, (key, value, dumped.get(key))


def test_up_dump_config_merges_seed_and_real_time_factor(capsys):
    data = tomllib.loads(dump(capsys, "up", "--seed", "7", "--real-time-factor", "3"))
    assert data["scenario"]["seed"] == 7 and data["sim"]["real_time_factor"] == 3.0
    # a seeded run randomises the default objects
    assert data["scenario"]["objects"][0]["randomize_xy_m"] > 0


def test_scenario_flag_resolves_named_scenarios(capsys):
    ids = [
        o["object_id"]
        for o in tomllib.loads(dump(capsys, "sim", "--scenario", "clutter5"))["scenario"]["objects"]
    ]
    assert ids[0] == "box_a" and len(ids) >= 5
    assert main(["sim", "--scenario", "nope", "--dump-config"]) == 2
    assert "clutter5" in capsys.readouterr().err  # names the known scenarios


ALL = tuple(SUBCOMMANDS)


@pytest.mark.parametrize(
    ("text", "match", "who"),
    [
        ("[backend]\nno_such_key = 1\n", "no_such_key", ("backend", "up")),
        ("[simm]\nseed = 1\n", r"unknown table\(s\) \['simm'\]", ALL),
        ("sim = 3\n", r"\[sim\] must be a table", ALL),
        ("[sim.hardware]\n", r"\[sim.hardware\] is not a table of \[sim\]", ("sim", "up")),
        ("[scenario]\nseed = 1.5\n", r"scenario.seed: expected an integer", ALL),
        (
            '[frontend]\ncamera_id = "nope"\n',
            r"camera_id 'nope' is not a scenario camera",
            ("frontend", "up"),
        ),
        ("[hardware.hand]\nmax_width_m = -1\n", "max_width_m must be finite and > 0", ALL),
        ("[sim\n", "Expected", ALL),
    ],
)
def test_config_errors_name_the_key_and_exit_2(text, match, who, tmp_path, capsys):
    """A node checks the shared tables, the list of tables and its own table; ``up`` checks all."""
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    for name in who:
        assert main([name, "--config", str(bad), "--dump-config"]) == 2, name
        err = capsys.readouterr().err
        assert "configuration error" in err and re.search(match, err), (name, err)


def test_a_directory_a_binary_file_and_a_missing_file_are_config_errors(tmp_path, capsys):
    binary = tmp_path / "b.toml"
    binary.write_bytes(b"\xff\xfe\x00\x01garbage")
    for path, match in (
        (tmp_path, "is a directory"),
        (binary, "not UTF-8"),
        (tmp_path / "no.toml", "does not exist"),
    ):
        assert main(["up", "--config", str(path), "--dump-config"]) == 2
        assert match in capsys.readouterr().err


def test_config_line_counts_the_differences():
    cfg = load_node_config("sim", scenario_path("clutter5"))
    line = config_line(cfg, "sim")
    assert line.startswith("config: ") and " keys differ from defaults: " in line
    assert "scenario.seed=3" in line and "scenario.objects: +5 entries" in line and len(line) < 500
    assert int(line.split(" of ")[1].split()[0]) == len(toml_paths(cfg, "sim")) > 50
    assert config_line(load_node_config("backend", None), "backend").startswith("config: all ")


def test_effective_config_file_loads_back(tmp_path):
    cfg = load_node_config("executor", scenario_path("wrist_and_fixed"))
    path = write_effective_config(cfg, "executor", tmp_path)
    assert path == tmp_path / "config" / "executor.toml"
    assert load_node_config("executor", path) == cfg


def test_topics_table_lists_every_topic(capsys):
    assert main(["topics"]) == 0
    out = capsys.readouterr().out
    from messages.keys import TOPICS

    for t in TOPICS:
        assert f"`{t.name}`" in out


def test_parser_zenoh_defaults():
    args = build_parser().parse_args(["frontend"])
    assert args.mode == "peer" and args.connect is None and args.listen is None


def test_launcher_starts_one_front_end_per_camera_and_passes_the_run_folder(tmp_path):
    cfg = effective_config(str(scenario_path("wrist_and_fixed")), None, None, tmp_path)
    la = Launcher(Namespace(log_level="INFO", quiet=True), cfg, 7447, tmp_path)
    assert la.names == ["sim", "backend", "frontend_fixed", "frontend_wrist", "executor"]
    cmd = la._cmd("frontend_wrist", dict(la.names_and_cmds)["frontend_wrist"])
    assert cmd[cmd.index("frontend") + 1 : cmd.index("frontend") + 3] == ["--camera", "wrist"]
    assert cmd[cmd.index("--run-dir") + 1] == str(tmp_path)


def test_readme_topic_table_is_generated_from_the_registry():
    from tools.topics_table import topics_markdown

    readme = (ROOT / "README.md").read_text()
    assert topics_markdown() in readme + "\n", (
        "README topic table is stale: regenerate with `posegrasp topics`"
    )


def test_the_run_summary_reports_every_estimated_object_with_its_rate_and_error():
    from messages.se3 import make_T
    from messages.types import ObjectEstimate, ObjectPoses
    from tools.launcher import estimates_report

    T = make_T(t=(0.5, 0.0, 0.055))
    est = {
        "box_a": ObjectEstimate(4.0, "box_a", make_T(t=(0.503, 0.0, 0.055)), None),
        "duck": ObjectEstimate(2.0, "duck", T, None),
        "ghost": ObjectEstimate(2.0, "ghost", T, None),
    }
    truth = ObjectPoses(4.0, ("box_a", "duck"), (T, T))
    rep = estimates_report(
        est,
        {"box_a": 31, "duck": 1, "ghost": 3},
        {"box_a": (1.0, 4.0), "duck": (2.0, 2.0), "ghost": (1.0, 2.0)},
        truth,
    )
    assert list(rep) == ["box_a", "duck", "ghost"]
    assert rep["box_a"] == {
        "estimates": 31,
        "rate_hz_sim": 10.0,
        "final_error_mm": 3.0,
        "final_error_deg": 0.0,
    }
    assert rep["duck"]["rate_hz_sim"] is None and rep["duck"]["final_error_mm"] == 0.0
    assert rep["ghost"]["rate_hz_sim"] == 2.0 and rep["ghost"]["final_error_mm"] is None  # not in the truth


def test_objects_that_moved_while_another_was_picked_are_disturbances():
    from messages.se3 import make_T
    from messages.types import ObjectPoses
    from tools.evaluation import disturbed

    before = ObjectPoses(
        1.0, ("a", "b", "c"), (make_T(t=(0.5, 0, 0)), make_T(t=(0.6, 0, 0)), make_T(t=(0.7, 0, 0)))
    )
    after = ObjectPoses(
        9.0, ("a", "b", "c"), (make_T(t=(0.2, 0, 0)), make_T(t=(0.6, 0.015, 0)), make_T(t=(0.7, 0.005, 0)))
    )
    assert disturbed(before, after, "a") == [{"during": "a", "object": "b", "moved_mm": 15.0}]
    assert disturbed(None, after, "a") == [] and disturbed(before, after, "b")[0]["object"] == "a"
