"""TOML configuration for frozen-dataclass config trees.

A file overrides only what it names; unknown keys are an error; ``dump_toml``
prints the effective config (``--dump-config``).
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

__all__ = [
    "SCENARIOS_DIR",
    "SHARED_TABLES",
    "check_tables",
    "read_toml",
    "ConfigError",
    "load_config",
    "from_dict",
    "to_dict",
    "dump_toml",
    "dumps_toml",
    "list_scenarios",
    "scenario_path",
]

C = TypeVar("C")

#: top-level tables every node reads (its config class has a field of that name)
SHARED_TABLES = ("hardware", "scenario")

#: the scenario files shipped with posegrasp (``<name>.toml``)
SCENARIOS_DIR = Path(__file__).resolve().parents[1] / "scenarios"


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
    if origin in (typing.Union, types.UnionType):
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
        # a node's shared tables are top-level ones in the file: name them so in errors
        sub = k if (not where or k in SHARED_TABLES) else f"{where}.{k}"
        if base is not None:
            kwargs[k] = from_dict(hints[k], _deep_merge(base, v), sub)
        else:
            kwargs[k] = _convert(hints[k], v, sub)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where or cls.__name__}: {e}") from None


def _deep_merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def to_dict(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [to_dict(v) for v in obj]
    return obj


def read_toml(path: str | Path) -> dict:
    """The tables of the TOML file at ``path``; ConfigError (naming the file) if it is missing, a
    directory, unreadable, not UTF-8 text or not valid TOML."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"config file {p} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {p} is a directory, not a TOML file") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config file {p} is not UTF-8 text (a binary file?)") from None
    except OSError as e:
        raise ConfigError(f"config file {p} cannot be read: {e.strerror or e}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: {e}") from None


def check_tables(data: dict, known: tuple[str, ...] | list[str], where: str = "config") -> None:
    """ConfigError if ``data`` has a top-level key that is not one of the ``known`` tables, or a
    known one that is not a table (``sim = 3``)."""
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"{where}: unknown table(s) {unknown}; known tables: {sorted(known)}")
    for k in known:
        if k in data and not isinstance(data[k], dict):
            raise ConfigError(f"{where}: [{k}] must be a table, got {type(data[k]).__name__} {data[k]!r}")


def load_config(
    cls: type[C],
    path: str | Path | None = None,
    section: str | None = None,
    known_tables: tuple[str, ...] | None = None,
) -> C:
    """Defaults of ``cls`` overridden by the TOML file at ``path`` (optionally its table ``section``).

    A node's config class has fields named like the shared tables (:data:`SHARED_TABLES`:
    ``hardware``, ``scenario``); those are filled from the file's top-level tables of that name,
    the rest from ``[section]``, so every node reads the same hardware and scenario.
    ``known_tables``: every top-level table the file may hold (a misspelled ``[simm]`` is an error).
    """
    if path is None:
        return cls()
    data = read_toml(path)
    where = str(path)
    if known_tables is not None:
        check_tables(data, known_tables, where)
    if section is None:
        return from_dict(cls, data)
    table = data.get(section, {})
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: [{section}] must be a table, got {type(table).__name__} {table!r}")
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for k in SHARED_TABLES:
        if k in names and k in table:
            raise ConfigError(f"{where}: [{section}.{k}] is not a table of [{section}]: write it as [{k}]")
        if k in names and k in data:
            table = {**table, k: data[k]}
    return from_dict(cls, table, section)


def _toml_string(v: str) -> str:
    out = []
    for ch in v:
        if ch == "\\":
            out.append("\\\\")
        elif ch == '"':
            out.append('\\"')
        elif ch in "\n\r\t\b\f":
            out.append({"\n": "\\n", "\r": "\\r", "\t": "\\t", "\b": "\\b", "\f": "\\f"}[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, float):
        if v != v:
            return "nan"
        if v in (float("inf"), float("-inf")):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if v is None:
        return '""'
    return str(v)


def _is_table_list(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _dump_table(d: dict, name: str) -> list[str]:
    """Lines of table ``name`` (plain keys first, then sub-tables and arrays of tables)."""
    lines = [
        f"{k} = {_toml_value(v)}" for k, v in d.items() if not (isinstance(v, dict) or _is_table_list(v))
    ]
    for k, v in d.items():
        sub = f"{name}.{k}" if name else k
        if isinstance(v, dict):
            lines += ["", f"[{sub}]", *_dump_table(v, sub)]
        elif _is_table_list(v):
            for item in v:
                lines += ["", f"[[{sub}]]", *_dump_table(item, sub)]
    return lines


def dumps_toml(d: dict, name: str = "") -> str:
    """TOML text of a plain dict (optionally as the table ``name``)."""
    lines = ([f"[{name}]"] if name else []) + _dump_table(d, name)
    return "\n".join(lines).strip() + "\n"


def dump_toml(obj: Any, prefix: str = "") -> str:
    """TOML text of a config dataclass; ``prefix`` ("sim.") names the table it lives in. The
    shared tables of a node's config (``hardware``, ``scenario``) are written as top-level tables,
    so :func:`load_config` of the text gives the same config back."""
    d = to_dict(obj)
    name = prefix.rstrip(".")
    shared = {k: d.pop(k) for k in SHARED_TABLES if name and k in d}
    head = dumps_toml(shared) if shared else ""
    return head + ("\n" if head else "") + dumps_toml(d, name)


def list_scenarios(scenarios_dir: Path = SCENARIOS_DIR) -> list[str]:
    """Names of the scenario files (``<name>.toml``) in ``scenarios_dir``, sorted."""
    return sorted(p.stem for p in Path(scenarios_dir).glob("*.toml"))


def scenario_path(name_or_path: str | Path, scenarios_dir: Path = SCENARIOS_DIR) -> Path:
    """The TOML file of a scenario: an existing path as given, else ``<dir>/<name>.toml``.

    Raises ValueError naming the known scenarios if neither exists.
    """
    p = Path(name_or_path)
    if p.is_file():
        return p
    stem = p.name[: -len(".toml")] if p.name.endswith(".toml") else p.name
    cand = Path(scenarios_dir) / f"{stem}.toml"
    if p.parent == Path(".") and cand.is_file():
        return cand
    raise ValueError(f"no scenario {str(name_or_path)!r}: known are {list_scenarios(scenarios_dir)}")
