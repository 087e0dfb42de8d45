"""The pick sequence stands on its ports only: it imports no node, runtime or Zenoh, and the fake
robot and the real planner offer every method of the ports with the same parameters (the Zenoh
robot's: tests/integration/test_executor_safety.py)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from grasp_executor.planner import ScenePlanner
from grasp_executor.ports import Planner, Robot
from tests.support.fake_robot import FakeRobot
from tests.support.pick_rig import assert_implements

ROOT = Path(__file__).resolve().parents[2]
SEQUENCE = ("attempts", "context", "pick", "planner", "ports", "safety", "task", "task_spec")
FORBIDDEN = ("grasp_executor.node", "runtime", "zenoh")


def _imported(path: Path) -> set[str]:
    names: set[str] = set()
    for n in ast.walk(ast.parse(path.read_text())):
        if isinstance(n, ast.Import):
            names.update(a.name for a in n.names)
        elif isinstance(n, ast.ImportFrom) and n.module:
            names.add(n.module)
            names.update(f"{n.module}.{a.name}" for a in n.names)
    return names


@pytest.mark.parametrize("module", SEQUENCE)
def test_the_sequence_imports_no_node_runtime_or_zenoh(module):
    names = _imported(ROOT / "grasp_executor" / f"{module}.py")
    bad = sorted(n for n in names if any(n == f or n.startswith(f + ".") for f in FORBIDDEN))
    assert not bad, f"grasp_executor.{module} imports {bad}"


@pytest.mark.parametrize(("proto", "impl"), [(Robot, FakeRobot), (Planner, ScenePlanner)])
def test_implementations_offer_every_port_method(proto, impl):
    assert_implements(proto, impl)
