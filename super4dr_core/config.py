"""Nested dataclass configs: from/to dicts, YAML and dotted names (the ROS parameter names)."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import io
import os
import textwrap
import tokenize
import types
import typing
from functools import cache
from pathlib import Path
from typing import Any, TypeVar

import yaml

from super4dr_core.errors import ConfigError

C = TypeVar("C")


def bounded(default: float, lo: float | None = None, hi: float | None = None) -> Any:
    """A numeric config field with an inclusive range [lo, hi] (None: open): checked by `from_dict` and given to
    the ROS parameter descriptors (`ros2 param describe`, `ros2 param set` refuses a value outside)."""
    return dataclasses.field(default=default, metadata={"range": (lo, hi)})


def expand_path(path: str | Path) -> Path:
    """An output location as an absolute path: `$ROS_HOME` (ROS's convention, default ~/.ros), other
    environment variables and `~` expanded; a relative path is relative to the working directory."""
    text = str(path).replace("$ROS_HOME", os.environ.get("ROS_HOME") or "~/.ros")
    return Path(os.path.expanduser(os.path.expandvars(text))).absolute()


def range_text(bounds: tuple[float | None, float | None]) -> str:
    """"[lo, hi]" of a `bounded` field's range, an open end as -inf / inf ("" when both are open)."""
    lo, hi = bounds
    if lo is None and hi is None:
        return ""
    return f"[{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"


def range_error(name: str, value: Any, bounds: tuple[float | None, float | None]) -> str | None:
    """Why `value` is outside the inclusive `bounds` of a `bounded` field (None: inside, or not a number)."""
    lo, hi = bounds
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return None
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        return f"{name} must be in {range_text(bounds)}, got {value!r}"
    return None


def _is_config(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _coerce(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(value, inner[0], where)
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where} must be one of {list(args)}, got {value!r}")
        return value
    if _is_config(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be a mapping, got {value!r}")
        return from_dict(tp, value, prefix=where + ".")
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {value!r}")
        elem = args[0] if args else Any
        items = [_coerce(v, elem, where) for v in value]
        return tuple(items) if origin is tuple else items
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    return value


def from_dict(cls: type[C], data: dict[str, Any] | None, *, prefix: str = "", base: C | None = None) -> C:
    """Build config `cls` from a nested dict; unknown keys and wrong types raise ConfigError. The keys left out keep
    `base`'s values (default `cls()`), at every level: a section's own defaults (a field's default_factory, e.g.
    the map node's optimizer) hold for the keys a partial mapping does not name."""
    data = dict(data or {})
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"unknown config key(s) {[prefix + u for u in unknown]}; known: {sorted(names)}")
    base = cls() if base is None else base
    kwargs = {k: from_dict(hints[k], v, prefix=prefix + k + ".", base=getattr(base, k))
              if _is_config(hints[k]) and isinstance(v, dict) else _coerce(v, hints[k], prefix + k)
              for k, v in data.items()}
    for f in dataclasses.fields(cls):
        error = range_error(prefix + f.name, kwargs.get(f.name), f.metadata.get("range", (None, None)))
        if error:
            raise ConfigError(error)
    obj = dataclasses.replace(base, **kwargs)
    validate = getattr(obj, "validate", None)
    if validate is not None:
        validate()
    return obj


def to_dict(obj: Any) -> dict[str, Any]:
    """Nested plain dict (tuples become lists) for YAML output."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            v = to_dict(v)
        elif isinstance(v, tuple):
            v = list(v)
        out[f.name] = v
    return out


def flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{'a': {'b': 1}} -> {'a.b': 1}."""
    flat: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(v, dict):
            flat.update(flatten(v, prefix + k + "."))
        else:
            flat[prefix + k] = v
    return flat


def unflatten(flat: dict[str, Any]) -> dict[str, Any]:
    """{'a.b': 1} -> {'a': {'b': 1}}."""
    out: dict[str, Any] = {}
    for key, v in flat.items():
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = v
    return out


def load_yaml(cls: type[C], path: str | Path, *, section: str | None = None) -> C:
    """Config from a YAML file; `section` selects a top-level key. A ROS params file
    (`node: {ros__parameters: {...}}`) is accepted too, with dotted or nested keys."""
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"cannot read config {path}: {err}") from err
    if section:
        data = data.get(section, {})
    if len(data) == 1:
        only = next(iter(data.values()))
        if isinstance(only, dict) and "ros__parameters" in only:
            data = only["ros__parameters"]
    return from_dict(cls, unflatten(flatten(data)))


def dump_yaml(obj: Any, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(to_dict(obj), sort_keys=False))


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """One leaf of a config, by its dotted name: what a ROS parameter descriptor and a usage text need."""

    name: str
    default: Any
    kind: str  # bool, int, float, str, float_list, int_list, str_list
    description: str
    choices: tuple[str, ...] = ()  # a Literal's values
    range: tuple[float | None, float | None] = (None, None)


@cache
def field_docs(cls: type) -> dict[str, str]:
    """The comment that documents each field of dataclass `cls` (and its dataclass bases): the one at the end of
    its line, else the block of comment lines right above it (the source is the documentation)."""
    docs: dict[str, str] = {}
    for klass in reversed([k for k in cls.__mro__ if dataclasses.is_dataclass(k)]):
        try:
            src = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        lines = src.splitlines()
        comments, whole_line = {}, set()
        for tok in tokenize.generate_tokens(io.StringIO(src).readline):
            if tok.type == tokenize.COMMENT:
                comments[tok.start[0]] = tok.string.lstrip("#").strip()
                if not lines[tok.start[0] - 1][:tok.start[1]].strip():
                    whole_line.add(tok.start[0])
        body = ast.parse(src).body[0]
        for node in getattr(body, "body", []):
            if not isinstance(node, ast.AnnAssign) or not isinstance(node.target, ast.Name):
                continue
            text = comments.get(node.end_lineno) or comments.get(node.lineno)
            if text is None:
                above, line = [], node.lineno - 1
                while line in whole_line:
                    above.insert(0, comments[line])
                    line -= 1
                text = " ".join(above)
            docs[node.target.id] = text
    return docs


def _kind(tp: Any) -> tuple[str, tuple[str, ...]]:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return _kind(next(a for a in args if a is not type(None)))
    if origin is typing.Literal:
        return "str", tuple(str(a) for a in args)
    if origin in (tuple, list):
        return f"{_kind(args[0] if args else str)[0]}_list", ()
    return {bool: "bool", int: "int", float: "float"}.get(tp, "str"), ()


def describe(cls: type, prefix: str = "", default: Any = None) -> list[ParamSpec]:
    """Every leaf field of config `cls` as a ParamSpec, dotted names, defaults from `default` (`cls()`; a section's
    from its parent's, so a field's default_factory holds)."""
    hints = typing.get_type_hints(cls)
    default = cls() if default is None else default
    docs = field_docs(cls)
    specs: list[ParamSpec] = []
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if _is_config(tp):
            specs += describe(tp, prefix + f.name + ".", getattr(default, f.name))
            continue
        if typing.get_origin(tp) is dict or tp is dict:
            continue  # free-form (e.g. a strategy's overrides): YAML only, not a parameter
        kind, choices = _kind(tp)
        value = getattr(default, f.name)
        specs.append(ParamSpec(prefix + f.name, list(value) if isinstance(value, tuple) else value, kind,
                               docs.get(f.name, ""), choices, f.metadata.get("range", (None, None))))
    return specs
