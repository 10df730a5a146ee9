"""Declarative ROS parameter definitions, one table per node, without rclpy.

Each node of the stack states every parameter once, as a :class:`ParamSpec` (name, default, type,
range, read-only flag, description), in a ROS-free ``parameters`` module of its package, in the
manner of joint_trajectory_controller's parameter YAML. From that one table:

- the node declares its parameters (:func:`gpc_msgs_py.node_runtime.declare_parameters`);
- the node refuses, at start-up, an override it does not declare
  (:func:`gpc_msgs_py.node_runtime.check_overrides`);
- the launcher refuses a configuration key that no node of the stack declares
  (:func:`check_known`), before anything starts;
- the cores take their defaults (:meth:`ParamTable.defaults`);
- ``docs/parameters.md`` is generated (:meth:`ParamTable.markdown`).
"""
from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import Any, Iterable, Iterator, Mapping, Sequence

from gpc_msgs_py.errors import ParameterError, UnknownParameterError

# Parameters every rclpy node may receive without declaring them itself.
IMPLICIT_PARAMETERS: tuple[str, ...] = ("use_sim_time", "start_type_description_service")
IMPLICIT_PREFIXES: tuple[str, ...] = ("qos_overrides.",)


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter: everything a declaration, a check and a document need.

    Parameters
    ----------
    name : str
        Dotted parameter name (``nr.s``).
    default : Any
        Default value; its Python type is the parameter's ROS type (bool, int, float, str, or a
        list of one of them). Use ``[0.0]`` rather than ``[]`` for a float array.
    description : str
        What the parameter does, with units.
    read_only : bool
        Settable only at start-up.
    float_range, int_range : tuple, optional
        Inclusive bounds, enforced by rclpy through the descriptor.
    choices : tuple of str, optional
        Allowed string values (checked by :meth:`check`, stated in the descriptor's constraints).
    dynamic_typing : bool
        The parameter accepts more than one ROS type (e.g. a scalar or an array).
    ros_type : str, optional
        The ROS type name for the documentation where the default cannot show it (an empty list has
        no element type): ``"string_array"``.
    """

    name: str
    default: Any
    description: str
    read_only: bool = False
    float_range: tuple[float, float] | None = None
    int_range: tuple[int, int] | None = None
    choices: tuple[str, ...] | None = None
    dynamic_typing: bool = False
    ros_type: str | None = None

    @property
    def constraints(self) -> str:
        """The descriptor's ``additional_constraints`` text."""
        if self.choices:
            return "one of " + ", ".join(self.choices)
        return ""

    @property
    def type_name(self) -> str:
        """ROS type name of the default (``double``, ``string_array``, …)."""
        if self.ros_type is not None:
            return self.ros_type
        base = {bool: "bool", int: "integer", float: "double", str: "string"}
        if isinstance(self.default, (list, tuple)):
            elem = type(self.default[0]) if self.default else float
            return base.get(elem, "double") + "_array"
        return base.get(type(self.default), type(self.default).__name__)

    def check(self, value: Any) -> None:
        """Raise :class:`ParameterError` naming the parameter, the value and the limit it breaks."""
        if self.choices is not None and value not in self.choices:
            raise ParameterError(f"{self.name}={value!r} must be one of {list(self.choices)}")
        if isinstance(value, bool):
            return
        if self.float_range is not None and isinstance(value, (int, float)):
            lo, hi = self.float_range
            if not (math.isfinite(float(value)) and lo <= float(value) <= hi):
                raise ParameterError(f"{self.name}={value!r} must be in [{lo:g}, {hi:g}]")
        if self.int_range is not None and isinstance(value, int):
            lo, hi = self.int_range
            if not lo <= value <= hi:
                raise ParameterError(f"{self.name}={value!r} must be in [{lo}, {hi}]")


class ParamTable(Mapping[str, ParamSpec]):
    """The ordered parameter table of one node (``label`` is how messages name the node)."""

    def __init__(self, label: str, specs: Iterable[ParamSpec]) -> None:
        self.label = label
        self._specs: dict[str, ParamSpec] = {}
        for spec in specs:
            if spec.name in self._specs:
                raise ValueError(f"{label}: parameter {spec.name!r} is defined twice")
            self._specs[spec.name] = spec

    def __getitem__(self, name: str) -> ParamSpec:
        return self._specs[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._specs)

    def __len__(self) -> int:
        return len(self._specs)

    def defaults(self) -> dict[str, Any]:
        """Parameter name to default value."""
        return {n: s.default for n, s in self._specs.items()}

    def check_known(self, keys: Iterable[str], where: str | None = None) -> None:
        """Raise :class:`UnknownParameterError` for the first key this node does not declare."""
        check_known(keys, self, where or self.label)

    def markdown(self) -> str:
        """A Markdown table of the parameters (name, type, default, range, read-only, description)."""
        rows = ["| parameter | type | default | range | read-only | description |",
                "|---|---|---|---|---|---|"]
        for s in self._specs.values():
            rng = ""
            if s.float_range is not None:
                rng = f"[{s.float_range[0]:g}, {s.float_range[1]:g}]"
            elif s.int_range is not None:
                rng = f"[{s.int_range[0]}, {s.int_range[1]}]"
            elif s.choices:
                rng = ", ".join(s.choices)
            desc = s.description.replace("|", "\\|")
            rows.append(f"| `{s.name}` | {s.type_name} | `{s.default!r}` | {rng} | {'yes' if s.read_only else ''} | {desc} |")
        return "\n".join(rows) + "\n"


def is_implicit(name: str) -> bool:
    """Whether ``name`` is a parameter rclpy itself declares on every node."""
    return name in IMPLICIT_PARAMETERS or name.startswith(IMPLICIT_PREFIXES)


def closest(name: str, names: Iterable[str]) -> str | None:
    """The declared name nearest to ``name`` (difflib), or ``None`` when nothing is close."""
    match = difflib.get_close_matches(name, list(names), n=1, cutoff=0.5)
    return match[0] if match else None


def unknown_message(key: str, names: Iterable[str], where: str) -> str:
    """``"N22: no such parameter of /gpc/*; did you mean N2?"``."""
    near = closest(key, names)
    hint = f"; did you mean {near}?" if near else ""
    return f"{key}: no such parameter of {where}{hint}"


def check_known(keys: Iterable[str], declared: Iterable[str], where: str) -> None:
    """Raise :class:`UnknownParameterError` for the first of ``keys`` not in ``declared``."""
    names: Sequence[str] = list(declared)
    known = set(names)
    for key in keys:
        if key not in known and not is_implicit(key):
            raise UnknownParameterError(unknown_message(key, names, where))
