"""Every subcommand has --help and --dump-config, and the dumped config loads back."""

from __future__ import annotations

import subprocess
import sys
import tomllib

import pytest

from tools.cli import NODES, build_parser, main

SUBCOMMANDS = [*NODES, "up"]


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_help(name, capsys):
    with pytest.raises(SystemExit) as e:
        main([name, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "--dump-config" in out and "--config" in out


@pytest.mark.parametrize("name", list(NODES))
def test_dump_config_round_trips(name, tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "tools.cli", name, "--dump-config"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    data = tomllib.loads(out)
    assert name in data
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text(out)
    again = subprocess.run(
        [sys.executable, "-m", "tools.cli", name, "--config", str(cfg_file), "--dump-config"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert again.stdout == out


def test_unknown_config_key_is_a_clear_error(tmp_path):
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text("[backend]\nno_such_key = 1\n")
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "backend", "--config", str(cfg_file), "--dump-config"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert "no_such_key" in r.stderr


def test_up_dump_config_merges_seed(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "up", "--seed", "7", "--dump-config"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    data = tomllib.loads(r.stdout)
    assert data["sim"]["seed"] == 7


def test_topics_table_lists_every_topic(capsys):
    assert main(["topics"]) == 0
    out = capsys.readouterr().out
    from messages.keys import TOPICS

    for t in TOPICS:
        assert f"`{t.name}`" in out


def test_parser_zenoh_defaults():
    args = build_parser().parse_args(["frontend"])
    assert args.mode == "peer" and args.connect is None and args.listen is None


def test_scenario_flag_resolves_named_scenarios():
    out = subprocess.run(
        [sys.executable, "-m", "tools.cli", "sim", "--scenario", "clutter5", "--dump-config"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    ids = [o["object_id"] for o in tomllib.loads(out)["sim"]["objects"]]
    assert ids[0] == "box_a" and len(ids) >= 5
    bad = subprocess.run(
        [sys.executable, "-m", "tools.cli", "sim", "--scenario", "nope", "--dump-config"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "clutter5" in bad.stderr  # names the known scenarios


def test_launcher_starts_one_front_end_per_camera(tmp_path):
    from argparse import Namespace

    from runtime.config import scenario_path
    from tools.launcher import Launcher, effective_config

    cfg = effective_config(str(scenario_path("wrist_and_fixed")), None, None, tmp_path)
    la = Launcher(Namespace(log_level="INFO", quiet=True), cfg, 7447)
    assert la.names == ["sim", "backend", "frontend_fixed", "frontend_wrist", "executor"]
    cmd = la._cmd("frontend_wrist", dict(la.names_and_cmds)["frontend_wrist"])
    assert cmd[cmd.index("frontend") + 1 : cmd.index("frontend") + 3] == ["--camera", "wrist"]


def test_readme_topic_table_is_generated_from_the_registry():
    from pathlib import Path

    from tools.topics_table import topics_markdown

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    assert topics_markdown() in readme + "\n", (
        "README topic table is stale: regenerate with `posegrasp topics`"
    )
