"""Reading ROS 2 parameter files (``node: ros__parameters: ...``) the way rcl resolves them, without rclpy.

The offline engine and the tools must see exactly the parameters a node started with
``--params-file`` sees: wildcard blocks (``/**``, ``/**/<prefix>*``) first, then the node's own block,
nested mappings flattened to dotted names.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from gpc_msgs_py.errors import ParamFileError


def load_param_file(path: str | Path) -> dict[str, Any]:
    """Parse a parameter file; raise :class:`ParamFileError` naming the file on any problem."""
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise ParamFileError(f"cannot read parameter file {path}: {exc}") from None
    except yaml.YAMLError as exc:
        raise ParamFileError(f"parameter file {path} is not valid YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise ParamFileError(f"parameter file {path} must map node names to blocks, got {type(doc).__name__}")
    return doc


def name_segments(name: str) -> list[str]:
    """The segments of a node name or name pattern: ``"/gpc/*"`` -> ``["gpc", "*"]``."""
    return [part for part in str(name).strip().split("/") if part]


def _match(pattern: list[str], name: list[str]) -> bool:
    """rcl's node-name wildcards: ``*`` is one whole segment, ``**`` any number of segments."""
    if not pattern:
        return not name
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_match(rest, name[i:]) for i in range(len(name) + 1))
    if not name:
        return False
    return (head == "*" or head == name[0]) and _match(rest, name[1:])


def key_matches(key: str, fqn: str) -> bool:
    """Whether a parameter-file key applies to node ``fqn`` (rcl: ``*`` one segment, ``**`` any number).

    A bare key (``puma_sim``) names a node in the root namespace.
    """
    return _match(name_segments(str(key)), name_segments(fqn))


def node_parameters(doc: dict[str, Any], node: str) -> dict[str, Any]:
    """Flattened ``ros__parameters`` that the node with fully qualified name ``node`` receives.

    Blocks whose key matches ``node`` (``/**``, ``/gpc/*``, ``/gpc/joint1``, or a bare name for a
    node in the root namespace) are applied in file order, later keys overriding earlier ones, as
    rcl does. Nested mappings become dotted names (``nr: {s: 1}`` -> ``nr.s``).
    """
    merged: dict[str, Any] = {}

    def flatten(prefix: str, value: Any, where: str) -> None:
        if not isinstance(value, dict):
            raise ParamFileError(f"{where}.ros__parameters must be a mapping, got {value!r}")
        for k, v in value.items():
            if isinstance(v, dict):
                flatten(f"{prefix}{k}.", v, where)
            else:
                merged[f"{prefix}{k}"] = v

    for key, block in doc.items():
        if not key_matches(str(key), node):
            continue
        if not isinstance(block, dict) or "ros__parameters" not in block:
            raise ParamFileError(f"block {key!r} has no 'ros__parameters' mapping")
        flatten("", block["ros__parameters"], str(key))
    return merged
