"""The shipped scenario files against the node registry and the launcher's effective config."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from robot_sim.config import SimConfig
from robot_sim.scenario import place_objects
from runtime.config import SCENARIOS_DIR, load_config, scenario_path
from tools.launcher import effective_config
from tools.nodes import NODES, load_spec

SCENARIO_FILES = sorted(SCENARIOS_DIR.glob("*.toml"))


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.stem)
def test_scenario_tables_are_known_nodes_and_load(path: Path):
    data = tomllib.loads(path.read_text())
    assert "sim" in data and set(data) <= set(NODES)
    for name in data:
        load_config(load_spec(NODES[name][0]), path, section=name)  # unknown keys would raise
    place_objects(load_config(SimConfig, path, section="sim"))  # and the objects can be placed


def test_a_seeded_launch_keeps_the_scenario_objects(tmp_path):
    p = effective_config(str(scenario_path("clutter5")), seed=9, rtf=2.0, out_dir=tmp_path)
    cfg = load_config(SimConfig, p, section="sim")
    base = load_config(SimConfig, scenario_path("clutter5"), section="sim")
    assert cfg == dataclasses.replace(base, seed=9, real_time_factor=2.0)
