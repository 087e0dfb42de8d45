"""TOML configuration for frozen-dataclass config trees.

A file overrides only what it names; unknown keys are an error; ``dump_toml``
prints the effective config (``--dump-config``).
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from pathlib import Path
from typing import Any, TypeVar

__all__ = ["ConfigError", "load_config", "from_dict", "to_dict", "dump_toml"]

C = TypeVar("C")


class ConfigError(ValueError):
    """Bad configuration: unknown key, wrong type or a failed check."""


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if dataclasses.is_dataclass(value):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {type(value).__name__}")
        return from_dict(tp, value, where)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected an array, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(
            _convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(args[0], value, where)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def from_dict(cls: type[C], data: dict, where: str = "") -> C:
    """Build ``cls`` from a (partial) dict; missing fields keep their defaults."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{where or cls.__name__}: unknown key(s) {unknown}; known: {sorted(names)}")
    kwargs = {}
    for k, v in data.items():
        base = None
        if dataclasses.is_dataclass(hints[k]) and isinstance(v, dict):
            f = next(f for f in dataclasses.fields(cls) if f.name == k)
            if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
                base = to_dict(f.default_factory())  # type: ignore[misc]
            elif f.default is not dataclasses.MISSING:
                base = to_dict(f.default)
        if base is not None:
            merged = {**base, **v}
            kwargs[k] = from_dict(hints[k], merged, f"{where}.{k}" if where else k)
        else:
            kwargs[k] = _convert(hints[k], v, f"{where}.{k}" if where else k)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where or cls.__name__}: {e}") from None


def to_dict(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [to_dict(v) for v in obj]
    return obj


def load_config(cls: type[C], path: str | Path | None = None, section: str | None = None) -> C:
    """Defaults of ``cls`` overridden by the TOML file at ``path`` (optionally one table of it)."""
    if path is None:
        return cls()
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {p} does not exist") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: {e}") from None
    if section is not None:
        data = data.get(section, {})
    return from_dict(cls, data)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if v is None:
        return '""'
    return str(v)


def dump_toml(obj: Any, prefix: str = "") -> str:
    """TOML text of a config dataclass (tables for nested configs, arrays of tables for lists)."""
    d = to_dict(obj)
    lines: list[str] = []
    tables: list[tuple[str, Any]] = []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((k, v))
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    out = "\n".join(lines)
    for k, v in tables:
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out += f"\n\n[{name}]\n" + _dump_plain(v, name)
        else:
            for item in v:
                out += f"\n\n[[{name}]]\n" + _dump_plain(item, name)
    return out.strip() + "\n"


def _dump_plain(d: dict, name: str) -> str:
    simple = "\n".join(f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, (dict,)))
    nested = "".join(
        f"\n\n[{name}.{k}]\n" + _dump_plain(v, f"{name}.{k}") for k, v in d.items() if isinstance(v, dict)
    )
    return simple + nested
