"""The package layers hold: imports point down, processes never import each other, no circles.

Layers, lowest first (README, "Layout"):

0. ``messages``: the contract (types, codec, keys, SE(3), object models, hardware description);
1. ``runtime``: the node runtime every process stands on (the only zenoh import);
2. the processes ``robot_sim``, ``estimator.frontend``, ``estimator.backend``,
   ``grasp_executor``: each imports only its own package, ``runtime`` and ``messages``;
3. ``tools``: CLI, launcher, evaluation, benchmarks (may import everything below).

Every import counts, also one inside a function or under ``TYPE_CHECKING``: a late import is
still a dependency. Each engine (zenoh, gtsam, open3d, pybullet, ompl) is imported by one
module per process.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("messages", "runtime", "robot_sim", "estimator", "grasp_executor", "tools")
PROCESSES = ("robot_sim", "estimator.frontend", "estimator.backend", "grasp_executor")
#: engine -> the modules allowed to import it (one per process that uses it)
ENGINES = {
    "zenoh": {"runtime.zenoh_io"},
    "gtsam": {"estimator.backend.graph"},
    "open3d": {"estimator.frontend.o3d_engine", "robot_sim.raycast"},
    # the decomposition wrapper runs PyBullet's V-HACD when CoACD's worker dies (objects add)
    "pybullet": {"robot_sim.bullet_world", "grasp_executor.planning_scene", "tools.objects.decompose"},
    "ompl": {"grasp_executor.ompl_planner"},
    "trimesh": {"tools.objects.mesh_repair"},
    "coacd": {"tools.objects.decompose"},
}


def _module_of(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(module: str, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".")[: -node.level] if not module.endswith("__init__") else module.split(".")
    return ".".join(base + ([node.module] if node.module else []))


def _imports() -> dict[str, set[str]]:
    """module -> every module name it imports (absolute, as written)."""
    out: dict[str, set[str]] = defaultdict(set)
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            mod = _module_of(f)
            out[mod]  # noqa: B018 -- a module without imports is still a node of the graph
            for n in ast.walk(ast.parse(f.read_text(), str(f))):
                if isinstance(n, ast.Import):
                    out[mod].update(a.name for a in n.names)
                elif isinstance(n, ast.ImportFrom):
                    base = _resolve(mod, n)
                    out[mod].add(base)
                    # "from pkg import module" imports the module pkg.module
                    out[mod].update(f"{base}.{a.name}" for a in n.names)
    return out


IMPORTS = _imports()
MODULES = set(IMPORTS)


def _project_target(name: str) -> str | None:
    """The project module ``name`` refers to (a package's ``__init__`` for a package), or None."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def _edges() -> dict[str, set[str]]:
    g: dict[str, set[str]] = {}
    for mod, names in IMPORTS.items():
        targets = {_project_target(n) for n in names if n.split(".")[0] in PACKAGES}
        g[mod] = {t for t in targets if t and t != mod and not mod.startswith(t + ".")}
    return g


def _layer(mod: str) -> tuple[int, str]:
    """(layer, room) of a module: room is the process or package it belongs to."""
    if mod.split(".")[0] == "messages":
        return 0, "messages"
    if mod.split(".")[0] == "runtime":
        return 1, "runtime"
    for p in PROCESSES:
        if mod == p or mod.startswith(p + "."):
            return 2, p
    if mod == "estimator":
        return 2, "estimator"
    return 3, "tools"


def test_every_module_is_in_a_layer():
    assert MODULES, "no modules found"
    for mod in MODULES:
        layer, room = _layer(mod)
        if layer == 3:
            assert mod.split(".")[0] == "tools", f"{mod} belongs to no layer"


def _violations(mod: str, targets: set[str]) -> list[str]:
    layer, room = _layer(mod)
    bad = []
    for t in sorted(targets):
        t_layer, t_room = _layer(t)
        if t_layer > layer:
            bad.append(f"{t} (layer {t_layer} above {layer})")
        elif t_layer == layer == 2 and t_room != room and t != "estimator":
            bad.append(f"{t} (another process: {t_room})")
    return bad


def _cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def strongconnect(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(g.get(v, ())):
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            strongconnect(v)
    return cycles


EDGES = _edges()


@pytest.mark.parametrize("mod", sorted(MODULES))
def test_imports_point_down(mod):
    bad = _violations(mod, EDGES[mod])
    assert not bad, f"{mod} imports upward or across: {bad}"


#: circles being removed (none left since the executor's pick went behind a port, issue 12);
#: this list only shrinks
KNOWN_CIRCLES: list[list[str]] = []


def test_no_import_circles():
    found = _cycles(EDGES)
    assert all(c in KNOWN_CIRCLES for c in found), f"import circles: {found}"


@pytest.mark.parametrize("engine", sorted(ENGINES))
def test_each_engine_is_wrapped_once(engine):
    users = sorted(m for m, names in IMPORTS.items() if any(n.split(".")[0] == engine for n in names))
    extra = [m for m in users if m not in ENGINES[engine]]
    assert not extra, f"{engine} is imported outside its wrapper module(s) {sorted(ENGINES[engine])}: {extra}"


def test_the_checker_finds_what_it_should():
    """Not vacuous: an upward import, a cross-process import and a circle are each found."""
    assert _violations("robot_sim.node", {"tools.cli"})
    assert _violations("runtime.node", {"robot_sim.node"})
    assert _violations("estimator.frontend.core", {"estimator.backend.core"})
    assert _violations("grasp_executor.node", {"robot_sim.config"})
    assert not _violations("grasp_executor.node", {"runtime.node", "messages.types", "grasp_executor.pick"})
    assert not _violations("tools.cli", {"robot_sim.node", "estimator.backend.node"})
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


@pytest.mark.parametrize("tier", ["unit", "validation"])
def test_in_process_tiers_start_no_process_and_import_no_benchmark(tier):
    """tests/unit and tests/validation run the cores in-process: no subprocess, no benchmark
    code, no CLI or launcher (the tools they may use are pure helpers such as mesh shapes)."""
    banned = ("subprocess", "multiprocessing", "tools.bench", "tools.cli", "tools.launcher")
    bad = []
    for f in sorted((ROOT / "tests" / tier).rglob("*.py")):
        for n in ast.walk(ast.parse(f.read_text(), str(f))):
            names = [a.name for a in n.names] if isinstance(n, ast.Import) else []
            if isinstance(n, ast.ImportFrom) and n.level == 0:
                names = [n.module or ""]
            bad += [f"{f.name}: {m}" for m in names if any(m == b or m.startswith(b + ".") for b in banned)]
    assert not bad, f"tests/{tier} imports {bad}"
