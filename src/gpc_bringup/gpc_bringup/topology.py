"""What the launcher derives from the contract's topology (:data:`gpc_msgs_py.contract.STACK`).

The node names, packages, executables, node classes and parameter tables are stated once, in the
contract; this module resolves the ``"module:attribute"`` references and offers the views the
launcher, the composed layout, the configuration check and the documentation need.
"""
from __future__ import annotations

import functools
import importlib
from typing import Any

from gpc_msgs_py.contract import STACK, StackNode
from gpc_msgs_py.params import ParamTable

STACK_NODES: tuple[str, ...] = tuple(n.fqn for n in STACK)
"""Fully qualified names of every node ``gpc_experiment`` starts."""
NODE_EXECUTABLES: dict[str, tuple[str, str]] = {n.fqn: (n.package, n.executable) for n in STACK}
"""Node name -> (package, executable), as ``ros2 run PACKAGE EXECUTABLE`` takes them."""
NODE_CLASSES: dict[str, str] = {n.fqn: n.node_class for n in STACK}
"""Node name -> ``"module:Class"`` of the node, for the composed layout."""
RESPAWNED_NODES: tuple[str, ...] = tuple(n.fqn for n in STACK if n.respawn)
"""Nodes the launcher respawns when they die (``launch``'s ``respawn=True``)."""


def resolve(reference: str) -> Any:
    """The object a ``"module:attribute"`` reference names."""
    module, _, attribute = reference.partition(":")
    return getattr(importlib.import_module(module), attribute)


def stack_node(fqn: str) -> StackNode:
    """The topology entry of node ``fqn``; ``KeyError`` if it is not a node of the stack."""
    return {n.fqn: n for n in STACK}[fqn]


@functools.lru_cache(maxsize=None)
def parameter_tables() -> dict[str, ParamTable]:
    """Node name -> its parameter table, for every node of the stack."""
    return {n.fqn: resolve(n.parameters) for n in STACK}
