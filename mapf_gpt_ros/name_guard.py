"""A second fleet on the same namespace is refused, not mixed in.

A node that would serve a name another live node already has (a second `mapf-gpt fleet` on
the same --namespace and domain, a policy node started twice) stops before it creates any
topic: it waits until DISCOVERY_WINDOW_S after its creation, so that DDS discovery has had
time to report the nodes already on the domain, and raises NameTakenError if its fully
qualified name appears twice. The simulator additionally accepts actions only from the
publishers it registered at start-up (action_inbox.py), so a late intruder is counted, not
obeyed.
"""
from __future__ import annotations

import time

DISCOVERY_WINDOW_S = 2.0
NAME_TAKEN = 3  # exit status of a node that refused a taken name


class NameTakenError(RuntimeError):
    """Another live node already has this node's fully qualified name."""


def refuse_taken_name(node, created: float, window_s: float = DISCOVERY_WINDOW_S) -> None:
    """Block until `window_s` after `created` (time.monotonic()); NameTakenError as soon as
    another node with this node's name and namespace is seen."""
    me = (node.get_name(), node.get_namespace())
    while True:
        same = sum(1 for entry in node.get_node_names_and_namespaces() if entry == me)
        if same > 1:
            raise NameTakenError(
                f"node {node.get_fully_qualified_name()} already runs on ROS domain "
                f"{node.context.get_domain_id()}: another fleet uses this namespace "
                f"(choose another --namespace or --domain-id)")
        if time.monotonic() - created >= window_s:
            return
        time.sleep(0.05)
