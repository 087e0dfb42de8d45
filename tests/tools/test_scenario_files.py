"""The shipped scenario files against the node registry and the launcher's effective config."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from robot_sim.scenario import place_objects
from runtime.config import SCENARIOS_DIR, scenario_path
from tools.launcher import effective_config
from tools.nodes import TABLES, load_all, load_node_config

SCENARIO_FILES = sorted(SCENARIOS_DIR.glob("*.toml"))


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: p.stem)
def test_scenario_tables_are_known_and_load(path: Path):
    data = tomllib.loads(path.read_text())
    assert set(data) <= set(TABLES)
    cfgs = load_all(path)  # unknown tables or keys would raise
    assert len({c.scenario for c in cfgs.values()}) == 1
    place_objects(cfgs["sim"])  # and the objects can be placed


def test_a_seeded_launch_keeps_the_scenario_objects(tmp_path):
    p = effective_config(str(scenario_path("clutter5")), seed=9, rtf=2.0, out_dir=tmp_path)
    cfg = load_node_config("sim", p)
    base = load_node_config("sim", scenario_path("clutter5"))
    want = dataclasses.replace(base, real_time_factor=2.0)
    assert cfg == dataclasses.replace(want, scenario=dataclasses.replace(base.scenario, seed=9))
