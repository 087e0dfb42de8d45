"""What a run's configuration is, readably: one log line of what differs from the defaults, and
the whole effective config written into the run folder (as kiss-icp writes its results folder).
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

from runtime.config import SHARED_TABLES, dump_toml, to_dict

__all__ = ["config_differences", "config_line", "flatten", "toml_paths", "write_effective_config"]

_MISSING = object()
#: a key inside an entry of an array of tables: (array path, index)
_ARRAY_ITEM = re.compile(r"^(.*)\[(\d+)\]\.")


def flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Leaf keys of a config (dataclass or dict) as dotted paths -> values; arrays of tables are
    indexed (``scenario.objects[1].object_id``), arrays of plain values are one leaf."""
    d = to_dict(obj) if not isinstance(obj, dict) else obj
    out: dict[str, Any] = {}
    for k, v in d.items():
        path = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(flatten(v, path))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for i, item in enumerate(v):
                out.update(flatten(item, f"{path}[{i}]"))
        else:
            out[path] = v
    return out


def toml_paths(cfg: Any, section: str) -> dict[str, Any]:
    """flatten() of a node's config with its TOML paths: the shared tables at the top level
    (``hardware.arm.home_q_rad``), the node's own keys under ``section`` (``sim.real_time_factor``)."""
    d = to_dict(cfg) if not isinstance(cfg, dict) else dict(cfg)
    shared = {k: d.pop(k) for k in SHARED_TABLES if section and k in d}
    return {**flatten(shared), **flatten(d, section)}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def config_differences(cfg: Any, default: Any | None = None, section: str = "") -> list[tuple[str, Any]]:
    """(TOML path, value) of every leaf of ``cfg`` that differs from ``default`` (its class's
    defaults), in the order of the config; a leaf the defaults lack (an extra array entry) counts."""
    base = toml_paths(type(cfg)() if default is None else default, section)
    return [(k, v) for k, v in toml_paths(cfg, section).items() if not _same(v, base.get(k, _MISSING))]


def _short(v: Any, limit: int = 40) -> str:
    s = repr(v) if not isinstance(v, str) else f'"{v}"'
    return s if len(s) <= limit else s[: limit - 3] + "..."


def config_line(cfg: Any, section: str = "", max_items: int = 8) -> str:
    """One readable line: ``config: 3 of 212 keys differ from defaults: scenario.seed=3, ...``.

    Entries of an array of tables that the defaults do not have are shown once, as
    ``scenario.objects: +5 entries`` (their keys still count as differing)."""
    n = len(toml_paths(cfg, section))
    diff = config_differences(cfg, section=section)
    if not diff:
        return f"config: all {n} keys at their defaults"
    base = toml_paths(type(cfg)(), section)
    items: list[str] = []
    added: dict[str, set[str]] = {}
    for k, v in diff:
        m = _ARRAY_ITEM.match(k)
        if m and k not in base:
            if m.group(1) not in added:
                added[m.group(1)] = set()
                items.append(m.group(1))
            added[m.group(1)].add(m.group(2))
        else:
            items.append(f"{k}={_short(v)}")
    shown = [f"{i}: +{len(added[i])} entries" if i in added else i for i in items]
    more = f", and {len(shown) - max_items} more" if len(shown) > max_items else ""
    return f"config: {len(diff)} of {n} keys differ from defaults: {', '.join(shown[:max_items])}{more}"


def write_effective_config(cfg: Any, section: str, run_dir: str | Path, name: str | None = None) -> Path:
    """Write the whole effective config of node ``section`` (every key, as TOML that loads back to
    the same config) to ``<run_dir>/config/<name>.toml``; returns the path."""
    out = Path(run_dir) / "config" / f"{name or section}.toml"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(dump_toml(cfg, prefix=f"{section}."))
    return out
