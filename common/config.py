"""Typed, validated configuration: YAML mappings -> frozen dataclasses, key for key.

One loader serves every config of the project (vehicle, scenario, formation). A missing or
unknown key, or a value of the wrong type, raises :class:`~common.errors.ConfigError` naming the
file and the dotted key, so the command line can print one line and exit with code 2.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from common.errors import ConfigError

T = TypeVar("T")

#: The repository's ``configs/`` folder (the package is installed editable, see README).
CONFIG_ROOT = Path(__file__).resolve().parents[1] / "configs"


def resolve_config_path(name: str | Path, folder: str) -> Path:
    """Find a config: a path as given, else ``configs/<folder>/<name>[.yaml]``."""
    path = Path(name)
    try:
        for candidate in (path, CONFIG_ROOT / folder / path, CONFIG_ROOT / folder / f"{path}.yaml"):
            if candidate.is_file():
                return candidate
    except OSError as exc:  # a name too long for a path
        raise ConfigError(str(name), "(file)", exc.strerror or str(exc)) from None
    raise ConfigError(
        str(name), "(file)", f"no such config file (looked in {CONFIG_ROOT / folder})"
    )


#: the largest config file read [bytes]: every config of the project is a few kB
MAX_CONFIG_BYTES = 1 << 20


#: the longest integer a config may write [characters]: far past any count or seed, and
#: every such integer converts to a float (a longer one may not, or may take seconds to read)
MAX_INT_CHARS = 100


class _LongInteger:
    """An integer written with more than :data:`MAX_INT_CHARS` characters, left unconverted:
    :func:`build` names its key."""

    def __init__(self, chars: int) -> None:
        self.chars = chars

    def __repr__(self) -> str:
        return f"an integer of {self.chars} characters (at most {MAX_INT_CHARS})"


class _PlainLoader(yaml.SafeLoader):
    """YAML's safe loader without aliases (``*name``): a config is plain data, and an alias
    can expand a few bytes into gigabytes. An integer longer than :data:`MAX_INT_CHARS` is a
    :class:`_LongInteger`."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            raise yaml.composer.ComposerError(
                None, None, "aliases (*name) are not allowed in a config",
                self.peek_event().start_mark)
        return super().compose_node(parent, index)

    def construct_yaml_int(self, node: Any) -> Any:
        if len(node.value) > MAX_INT_CHARS:
            return _LongInteger(len(node.value))
        return super().construct_yaml_int(node)


_PlainLoader.add_constructor("tag:yaml.org,2002:int", _PlainLoader.construct_yaml_int)


def parse_yaml(text: str) -> Any:
    """One YAML document as plain data, without aliases (:class:`_PlainLoader`)."""
    return yaml.load(text, Loader=_PlainLoader)


def read_yaml(path: Path) -> dict[str, Any]:
    """Read one YAML mapping; a syntax error names the file and line."""
    try:
        if path.stat().st_size > MAX_CONFIG_BYTES:
            raise ConfigError(str(path), "(file)", f"larger than the {MAX_CONFIG_BYTES >> 20} "
                              "MiB a config may be")
        data = parse_yaml(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else "(syntax)"
        raise ConfigError(
            str(path), where, f"invalid YAML: {getattr(exc, 'problem', exc)}"
        ) from None
    except OSError as exc:
        raise ConfigError(str(path), "(file)", exc.strerror or str(exc)) from None
    if not isinstance(data, dict):
        raise ConfigError(str(path), "(top level)", "expected a mapping of keys to values")
    return data


def build(cls: type[T], data: Any, source: str, prefix: str = "") -> T:
    """Build dataclass ``cls`` from mapping ``data``, checking every key and type."""
    if not isinstance(data, Mapping):
        raise ConfigError(source, prefix or "(top level)", f"expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for key in data:
        if key not in fields:
            raise ConfigError(
                source, _join(prefix, key), f"unknown key (known: {', '.join(fields)})"
            )
    values = {}
    for name, field in fields.items():
        key = _join(prefix, name)
        if name not in data:
            if field.default is not dataclasses.MISSING:
                values[name] = field.default
                continue
            if field.default_factory is not dataclasses.MISSING:
                values[name] = field.default_factory()
                continue
            raise ConfigError(source, key, "missing required key")
        values[name] = _convert(hints[name], data[name], source, key)
    try:
        return cls(**values)
    except ValueError as exc:  # __post_init__ range checks
        raise ConfigError(source, prefix or "(top level)", str(exc)) from None


def _join(prefix: str, key: Any) -> str:
    return f"{prefix}.{key}" if prefix else str(key)


def _convert(hint: Any, value: Any, source: str, key: str) -> Any:
    if isinstance(value, _LongInteger):
        raise ConfigError(source, key, repr(value))
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return build(hint, value, source, key)
    if origin in (types.UnionType, typing.Union):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(inner[0], value, source, key)
    if origin is typing.Literal:
        if value not in typing.get_args(hint):
            allowed = ", ".join(map(str, typing.get_args(hint)))
            raise ConfigError(source, key, f"must be one of {allowed}, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            raise ConfigError(source, key, f"expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, source, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(source, key, f"expected {len(args)} values, got {len(value)}")
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(_convert(a, v, source, f"{key}[{i}]") for i, (a, v) in pairs)
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(source, key, f"expected a mapping, got {value!r}")
        kt, vt = typing.get_args(hint)
        return {
            _convert(kt, k, source, key): _convert(vt, v, source, f"{key}.{k}")
            for k, v in value.items()
        }
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(source, key, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(source, key, f"must be a finite number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, f"expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, f"expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, f"expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config type {hint!r} at {key}")  # a programming error


def load(cls: type[T], name: str | Path, folder: str) -> T:
    """Load ``configs/<folder>/<name>.yaml`` (or a path) into dataclass ``cls``."""
    path = resolve_config_path(name, folder)
    return build(cls, read_yaml(path), str(path))


def to_dict(obj: Any) -> Any:
    """A dataclass tree as plain YAML/JSON-ready data (tuples become lists)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def with_overrides(data: dict[str, Any], overrides: list[str], source: str) -> dict[str, Any]:
    """Apply ``key.path=value`` overrides (value parsed as YAML) to a raw config mapping."""
    out = copy.deepcopy(data)
    for item in overrides:
        path, sep, raw = item.partition("=")
        if not sep or not path:
            raise ConfigError(source, item, "an override is written key.path=value")
        node = out
        parts = path.split(".")
        for part in parts[:-1]:
            if not isinstance(node, dict) or part not in node:
                raise ConfigError(source, path, f"unknown key {part!r} in override")
            node = node[part]
        if not isinstance(node, dict):
            raise ConfigError(source, path, "override path does not lead to a mapping key")
        try:
            node[parts[-1]] = parse_yaml(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(source, path, f"invalid YAML value {raw!r}: "
                              f"{getattr(exc, 'problem', exc)}") from None
    return out
