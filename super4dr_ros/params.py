"""ROS parameters <-> core config dataclasses, in one place (dotted names mirror the config fields)."""

from __future__ import annotations

from typing import Any, TypeVar

from super4dr_core.config import flatten, from_dict, to_dict, unflatten

C = TypeVar("C")


def declare_config(node: Any, cls: type[C]) -> C:
    """Declare one parameter per config field (defaults from `cls()`), read them back and validate.

    Raises super4dr_core.errors.ConfigError for invalid values (the caller reports it).
    """
    from rcl_interfaces.msg import ParameterDescriptor

    defaults = flatten(to_dict(cls()))
    values: dict[str, Any] = {}
    for name, default in defaults.items():
        # dynamic typing: YAML `100` for a float parameter must not be refused; from_dict checks the types
        param = node.declare_parameter(name, default, ParameterDescriptor(dynamic_typing=True))
        value = param.value
        values[name] = list(value) if isinstance(value, (list, tuple)) or hasattr(value, "tolist") else value
    return from_dict(cls, unflatten(values))
