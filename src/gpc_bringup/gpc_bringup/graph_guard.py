"""Intruders in a run's ROS domain: a second node with one of the run's names, or foreign endpoints.

Two experiments in one domain corrupt each other silently (each simulator takes the other's
commands). Before the start and throughout a run the launcher asks the graph:

- is any of the run's node names (:data:`gpc_bringup.composed.CONTROLLER_NODES`, simulator,
  trajectory publisher, recorder) held by more than one node?
- does a node that is not one of the run's publish, or subscribe to, one of the stack's topics
  (:data:`GUARDED_TOPICS`: the contract topic table but ``/diagnostics``, which any node may publish
  and any monitor may read)?

A node of the run that died without leaving the graph (SIGKILL: its DDS participant stays
"discovered" until its lease runs out, about 20 s with Fast DDS) is tolerated once, for
:data:`GHOST_TOLERANCE_S`, so that a respawned node is not taken for its own intruder.

ROS-free apart from the graph queries on the node passed in.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

from gpc_bringup.composed import SIM_TOPICS, STACK_TOPICS
from gpc_msgs_py.contract import DIAGNOSTICS_TOPIC, node_fqn

GUARDED_TOPICS: tuple[str, ...] = tuple(dict.fromkeys(t for t in (*STACK_TOPICS, *SIM_TOPICS) if t != DIAGNOSTICS_TOPIC))
"""The stack's topics on which a foreign publisher or subscriber is an intruder."""

GHOST_TOLERANCE_S = 25.0
"""How long a duplicate of a node name whose process died uncleanly is taken for that process's ghost
(Fast DDS's default participant lease is 20 s)."""


@dataclass(frozen=True)
class Intrusion:
    """One conflict in the graph, with the numbers.

    Attributes
    ----------
    node : str
        The intruding node (fully qualified).
    topic : str
        The topic it uses (``""`` for a duplicate node name).
    kind : str
        ``"name"``, ``"publisher"`` or ``"subscriber"``.
    count : int
        Endpoints of that kind on ``topic`` (or nodes with that name).
    own : int
        How many of them the run's own nodes make.
    """

    node: str
    topic: str
    kind: str
    count: int
    own: int

    def __str__(self) -> str:
        if self.kind == "name":
            if self.own == 0:
                return f"node {self.node} is already running ({self.count} on the graph, none of them the run's)"
            return f"{self.count} nodes are named {self.node}, only {self.own} of them the run's"
        verb = "publishes" if self.kind == "publisher" else "subscribes to"
        return (f"node {self.node} {verb} {self.topic} ({self.count} {self.kind}s, "
                f"the run's nodes make {self.own})")


UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"
"""The name rmw gives an endpoint discovered before its node's information: not judged."""


def find_intrusions(node: Any, own_nodes: Iterable[str], *, tolerated: Mapping[str, int] | None = None,
                    ignore: Iterable[str] = (), topics: Iterable[str] = GUARDED_TOPICS,
                    own_running: int = 1) -> list[Intrusion]:
    """The conflicts the graph shows now.

    Parameters
    ----------
    node : rclpy.node.Node
        Any node on the run's domain (graph queries only).
    own_nodes : iterable of str
        The run's node names that should exist once each (those not started yet count as 0).
    tolerated : mapping of str to int, optional
        Extra copies allowed of a name (ghosts of processes that died uncleanly).
    ignore : iterable of str
        Nodes that are neither the run's nor intruders (the launcher's own monitor node).
    topics : iterable of str
        Topics whose endpoints are checked.
    own_running : int
        Nodes of each own name the run has running (0 before it starts them).
    """
    own = set(own_nodes)
    skip = set(ignore)
    tolerated = tolerated or {}
    found: list[Intrusion] = []
    names = Counter(node_fqn(ns, n) for n, ns in node.get_node_names_and_namespaces())
    for name in sorted(own):
        if names[name] > own_running + tolerated.get(name, 0):
            found.append(Intrusion(name, "", "name", names[name], min(own_running, names[name])))
    for topic in topics:
        for kind, infos in (("publisher", node.get_publishers_info_by_topic(topic)),
                            ("subscriber", node.get_subscriptions_info_by_topic(topic))):
            by_node = [node_fqn(i.node_namespace, i.node_name) for i in infos if i.node_name != UNKNOWN_NODE]
            own_count = sum(1 for n in by_node if n in own)
            for intruder in sorted({n for n in by_node if n not in own and n not in skip}):
                found.append(Intrusion(intruder, topic, kind, len(by_node), own_count))
    return found


def intrusion_message(domain_id: int, found: list[Intrusion]) -> str:
    """One line naming the intruders of ``domain_id``."""
    more = f" (and {len(found) - 3} more)" if len(found) > 3 else ""
    return f"another node uses the run's ROS domain {domain_id}: " + "; ".join(map(str, found[:3])) + more
