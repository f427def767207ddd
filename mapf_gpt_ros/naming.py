"""Graph names of a fleet, and how agents are split into shards (rclpy only to validate).

Every name is relative, so a whole fleet lives under one namespace (`mapf-gpt fleet
--namespace NS`, i.e. `--ros-args -r __ns:=NS` on every node) and two fleets in one ROS
domain never share a topic. Inside the fleet namespace NS:

    NS/simulator, NS/recorder                   nodes
    NS/agent_3                                  agent 3's policy node (per-agent mode)
    NS/agent_3/observation, .../action          its topics, .../reload_weights its service
    NS/agent_3/action                           in shard mode too (the shard node publishes it)
    NS/shard_1, NS/shard_1/observation, ...     shard mode
    NS/map, NS/fleet/state, NS/fleet/actions    fleet-wide topics (qos.py)

Ids are never zero-padded, so a name does not move with the fleet's size.

A policy node names its topics privately (`~/observation`: under its own name, which is the
agent's or shard's); the simulator names them relative to the fleet namespace
(`agent_3/observation`), which resolves to the same topic.
"""
from __future__ import annotations

import numpy as np

from mapf_gpt_core.errors import MapfGptError


class NamespaceError(MapfGptError, ValueError):
    """A fleet namespace that ROS refuses."""


def agent_name(agent_id: int, num_agents: int | None = None) -> str:
    """agent_<id>, never padded (agent_3 in a fleet of 8 and of 1,000): the per-agent policy
    node's name and the agent's namespace inside the fleet's. `num_agents` is accepted for
    callers of the padded names of old and ignored."""
    agent_id = int(agent_id)
    if agent_id < 0:
        raise ValueError(f"agent ids start at 0, got {agent_id}")
    return f"agent_{agent_id}"


def shard_name(shard_id: int, num_shards: int | None = None) -> str:
    """shard_<k>, never padded."""
    shard_id = int(shard_id)
    if shard_id < 0:
        raise ValueError(f"shard ids start at 0, got {shard_id}")
    return f"shard_{shard_id}"


def agent_topic(agent_id: int, num_agents: int | None = None, kind: str = "action") -> str:
    """agent_<id>/<kind> (kind: observation | action | pose | path | plan | reload_weights),
    relative to the fleet namespace."""
    return f"{agent_name(agent_id)}/{kind}"


def shard_topic(shard_id: int, num_shards: int | None = None, kind: str = "action") -> str:
    """shard_<k>/<kind>, relative to the fleet namespace."""
    return f"{shard_name(shard_id)}/{kind}"


def fleet_namespace(namespace: str | None) -> str:
    """'/robots/a' from 'robots/a', '/robots/a/' or '/robots/a'; '/' for None or ''. A name
    that ROS refuses raises NamespaceError with ROS's reason."""
    ns = "/" + (namespace or "").strip("/")
    if ns != "/":
        from rclpy.exceptions import InvalidNamespaceException
        from rclpy.validate_namespace import validate_namespace

        try:
            validate_namespace(ns)
        except InvalidNamespaceException as exc:
            raise NamespaceError(f"invalid namespace {namespace!r}: {str(exc).splitlines()[0]}") from None
    return ns


def in_namespace(namespace: str, relative: str) -> str:
    """The absolute name of `relative` inside the fleet namespace."""
    ns = fleet_namespace(namespace)
    return ("" if ns == "/" else ns) + "/" + relative


def shard_bounds(num_agents: int, num_shards: int) -> np.ndarray:
    """(K+1,) boundaries: shard k serves agents bounds[k]:bounds[k+1] (contiguous, balanced)."""
    if num_agents < 1:
        raise ValueError(f"need at least one agent, got {num_agents}")
    if not 1 <= num_shards <= num_agents:
        raise ValueError(f"shards must be in 1..{num_agents} (the number of agents), got {num_shards}")
    return np.linspace(0, num_agents, num_shards + 1).round().astype(np.int64)
