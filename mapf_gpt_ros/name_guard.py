"""A second fleet on the same namespace is refused, not mixed in.

A node that would serve a name another live node already has (a second `mapf-gpt fleet` on
the same --namespace and domain, a policy node started twice) stops before it creates any
topic: NameTakenError when its fully qualified name appears twice in the graph, or when its
`topic` already has a publisher (endpoint discovery, which DDS completes before it matches
any reader, so it does not lag behind the data). It looks for DISCOVERY_WINDOW_S after its
creation, and at least MIN_LOOK_S after the call, so that a slow start-up (a loaded machine)
still gives discovery time. The simulator looks again while it waits for its policy nodes,
before it publishes anything. Actions are moreover accepted only from the publishers the
simulator registered (publisher_registry.py), so an intruder that slips through is counted,
never obeyed.
"""
from __future__ import annotations

import time

from mapf_gpt_core.errors import MapfGptError

DISCOVERY_WINDOW_S = 2.0
MIN_LOOK_S = 0.5
NAME_TAKEN = 3  # exit status of a node that refused a taken name


class NameTakenError(MapfGptError, RuntimeError):
    """Another live node already has this node's fully qualified name (or its topic)."""


def taken(node, topic: str | None = None) -> str | None:
    """Why `node`'s name or `topic` is taken, or None."""
    me = (node.get_name(), node.get_namespace())
    if sum(1 for entry in node.get_node_names_and_namespaces() if entry == me) > 1:
        return f"node {node.get_fully_qualified_name()} already runs"
    if topic is not None:
        resolved = node.resolve_topic_name(topic)
        others = [info for info in node.get_publishers_info_by_topic(resolved)
                  if (info.node_name, info.node_namespace) != me]
        if others:
            who = f"{others[0].node_namespace.rstrip('/')}/{others[0].node_name}"
            return f"{resolved} already has a publisher ({who})"
    return None


def refuse_taken_name(node, created: float, topic: str | None = None,
                      window_s: float = DISCOVERY_WINDOW_S) -> None:
    """Block until `window_s` after `created` (time.monotonic()) and at least MIN_LOOK_S;
    NameTakenError as soon as the name or `topic` is seen taken."""
    until = max(created + window_s, time.monotonic() + MIN_LOOK_S)
    while True:
        check_not_taken(node, topic)
        if time.monotonic() >= until:
            return
        time.sleep(0.05)


def refuse_taken_names(nodes: list, topic: str | None, created: float, idle=None,
                       window_s: float = DISCOVERY_WINDOW_S) -> None:
    """`refuse_taken_name` for several nodes of one process at once: one window from
    `created` (the first node's creation) for all of them, not one window each, so a process
    of 32 agent nodes looks for 2 s, not 64. `idle(seconds)` is called between looks (the
    process's executor: the nodes' parameter services answer meanwhile); default: sleep."""
    until = max(created + window_s, time.monotonic() + MIN_LOOK_S)
    idle = idle or time.sleep
    while True:
        for node in nodes:
            check_not_taken(node, topic)
        if time.monotonic() >= until:
            return
        idle(0.05)


def check_not_taken(node, topic: str | None = None) -> None:
    why = taken(node, topic)
    if why is not None:
        raise NameTakenError(
            f"{why} on ROS domain {node.context.get_domain_id()}: another fleet uses this "
            f"namespace (choose another --namespace or --domain-id)")
