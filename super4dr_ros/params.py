"""ROS parameters <-> core config dataclasses, in one place (dotted names mirror the config fields).

Each config field is one statically typed parameter with its description (the field's comment), its range
(`super4dr_core.config.bounded`) and its choices (a Literal); the node names the ones that may change while it
runs, the others are read-only. A runtime change is validated like a config file (the whole config with the new
value goes through `from_dict`) and applied in place, so every part of the node that holds the config sees it.
"""

from __future__ import annotations

import difflib
import sys
import textwrap
from collections.abc import Iterable
from fnmatch import fnmatch
from typing import Any, Generic, TypeVar

from super4dr_core.config import (
    ParamSpec,
    describe,
    flatten,
    from_dict,
    range_error,
    range_text,
    to_dict,
    unflatten,
)
from super4dr_core.errors import ConfigError

C = TypeVar("C")

_INT64 = (-(2**63), 2**63 - 1)


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, (list, tuple)) or hasattr(value, "tolist") else value


def _ros_type(kind: str) -> Any:
    from rclpy.parameter import Parameter

    return {"bool": Parameter.Type.BOOL, "int": Parameter.Type.INTEGER, "float": Parameter.Type.DOUBLE,
            "str": Parameter.Type.STRING, "float_list": Parameter.Type.DOUBLE_ARRAY,
            "int_list": Parameter.Type.INTEGER_ARRAY, "str_list": Parameter.Type.STRING_ARRAY}[kind]


def _matches(name: str, patterns: Iterable[str]) -> bool:
    """Whether a parameter is one of the runtime ones (fnmatch patterns)."""
    return any(fnmatch(name, pattern) for pattern in patterns)


def _descriptor(spec: ParamSpec, read_only: bool) -> Any:
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    d = ParameterDescriptor(name=spec.name, type=_ros_type(spec.kind).value, description=spec.description,
                            read_only=read_only)
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    lo, hi = spec.range
    if spec.kind == "float" and (lo is not None or hi is not None):
        d.floating_point_range = [FloatingPointRange(from_value=float("-inf") if lo is None else float(lo),
                                                     to_value=float("inf") if hi is None else float(hi))]
    if spec.kind == "int" and (lo is not None or hi is not None):
        d.integer_range = [IntegerRange(from_value=_INT64[0] if lo is None else int(lo),
                                        to_value=_INT64[1] if hi is None else int(hi))]
    return d


class NodeParameters(Generic[C]):
    """Declare config `cls` on `node`; `runtime`: fnmatch patterns of the names that may change while it runs.

    `config` is the validated config, changed in place by a runtime change. Raises ConfigError for a start value
    of the wrong type, out of range or invalid (the node reports it).
    """

    def __init__(self, node: Any, cls: type[C], runtime: Iterable[str] = ()) -> None:
        from rclpy.exceptions import ParameterException

        self.node = node
        self.cls = cls
        self.specs = {s.name: s for s in describe(cls)}
        self.runtime = tuple(runtime)
        overrides = getattr(node, "_parameter_overrides", {})  # rclpy keeps the start values here
        values: dict[str, Any] = {}
        for name, spec in self.specs.items():
            self._coerce_override(overrides, spec)
            if name in overrides:  # the config's own words for a start value out of range
                error = range_error(name, overrides[name].value, spec.range)
                if error:
                    raise ConfigError(error)
            descriptor = _descriptor(spec, not _matches(name, self.runtime))
            # an empty list has no type of its own: declared by its type (unset until given), default kept
            default = _ros_type(spec.kind) if spec.default == [] else spec.default
            try:
                param = node.declare_parameter(name, default, descriptor)
            except ParameterException as err:
                raise ConfigError(f"parameter {name}: {err}") from None
            values[name] = spec.default if param.value is None else _plain(param.value)
        self.config: C = from_dict(cls, unflatten(values))
        self._warn_unknown(overrides)
        node.add_on_set_parameters_callback(self._on_set)

    @staticmethod
    def _coerce_override(overrides: dict, spec: ParamSpec) -> None:
        """YAML and `-p x:=1` give an integer for a float parameter (and integer lists for float lists): such a
        start value is taken as the float it means instead of failing the parameter's static type."""
        from rclpy.parameter import Parameter

        p = overrides.get(spec.name)
        if p is None:
            return
        if spec.kind == "float" and p.type_ == Parameter.Type.INTEGER:
            overrides[spec.name] = Parameter(spec.name, Parameter.Type.DOUBLE, float(p.value))
        elif spec.kind == "float_list" and p.type_ == Parameter.Type.INTEGER_ARRAY:
            overrides[spec.name] = Parameter(spec.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in p.value])

    def _warn_unknown(self, overrides: dict) -> None:
        known = set(self.node._parameters) if hasattr(self.node, "_parameters") else set(self.specs)
        unknown = sorted(set(overrides) - known)
        if not unknown:
            return
        hints = []
        for name in unknown:
            close = difflib.get_close_matches(name, sorted(known), n=1, cutoff=0.5)
            hints.append(f"{name} (did you mean {close[0]}?)" if close else name)
        self.node.get_logger().warning(f"unknown parameter(s), ignored: {', '.join(hints)}; "
                                       f"`{self.node.get_name()} --help` lists the known ones")

    def _on_set(self, params: list) -> Any:
        from rcl_interfaces.msg import SetParametersResult

        changes = {p.name: _plain(p.value) for p in params if p.name in self.specs}
        if not changes:
            return SetParametersResult(successful=True)
        merged = {**flatten(to_dict(self.config)), **changes}
        try:
            new = from_dict(self.cls, unflatten(merged))
        except ConfigError as err:
            return SetParametersResult(successful=False, reason=str(err))
        for name in changes:
            *path, leaf = name.split(".")
            target, source = self.config, new
            for part in path:
                target, source = getattr(target, part), getattr(source, part)
            setattr(target, leaf, getattr(source, leaf))
        self.node.get_logger().info("parameters set: " + ", ".join(f"{k}={v!r}" for k, v in changes.items()))
        return SetParametersResult(successful=True)


def usage(executable: str, node_name: str, cls: type, runtime: Iterable[str], summary: str) -> str:
    """`--help` text of a node: how to run it and every parameter with type, default, range and meaning."""
    patterns = tuple(runtime)
    lines = [f"usage: ros2 run super4dr_ros {executable} [--ros-args -p NAME:=VALUE ... "
             f"--params-file FILE.yaml]", "", summary, "",
             f"Parameters of node '{node_name}' (* : may be changed while it runs, `ros2 param set`):"]
    for spec in describe(cls):
        extra = ", ".join(x for x in (spec.kind, f"default {spec.default!r}", range_text(spec.range),
                                       ("one of " + "/".join(spec.choices)) if spec.choices else "") if x)
        star = "*" if _matches(spec.name, patterns) else " "
        lines.append(f" {star} {spec.name} ({extra})")
        if spec.description:
            lines += textwrap.wrap(spec.description, 114, initial_indent="      ", subsequent_indent="      ")
    return "\n".join(lines)


def wants_help(args: list[str] | None) -> bool:
    """-h / --help among the node's own arguments (not inside --ros-args)."""
    from rclpy.utilities import remove_ros_args

    own = remove_ros_args(args=list(sys.argv if args is None else args))[1:]
    return any(a in ("-h", "--help") for a in own)

