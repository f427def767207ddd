"""Graph names of a fleet, and how agents are split into shards (rclpy only to validate).

Every name is relative, so a whole fleet lives under one namespace (`mapf-gpt fleet
--namespace NS`, i.e. `--ros-args -r __ns:=NS` on every node) and two fleets in one ROS
domain never share a topic. Inside the fleet namespace NS:

    NS/simulator, NS/recorder                   nodes
    NS/agent_03                                 agent 3's policy node (per-agent mode)
    NS/agent_03/observation, .../action         its topics, .../reload_weights its service
    NS/shard_1, NS/shard_1/observation, ...     shard mode
    NS/map, NS/fleet/state, NS/fleet/result     fleet-wide topics (qos.py)

A policy node names its topics privately (`~/observation`: under its own name, which is the
agent's or shard's); the simulator names them relative to the fleet namespace
(`agent_03/observation`), which resolves to the same topic.
"""
from __future__ import annotations

import numpy as np

from mapf_gpt_core.errors import MapfGptError


class NamespaceError(MapfGptError, ValueError):
    """A fleet namespace that ROS refuses."""


def id_width(count: int) -> int:
    """Digits of the largest id, so names sort well: 8 agents -> 1, 100 agents -> 2."""
    if count < 1:
        raise ValueError(f"need at least one agent/shard, got {count}")
    return len(str(count - 1))


def agent_name(agent_id: int, num_agents: int) -> str:
    """agent_<id>, id zero-padded to the fleet's width: the policy node's name and the
    agent's namespace inside the fleet's."""
    return f"agent_{agent_id:0{id_width(num_agents)}d}"


def shard_name(shard_id: int, num_shards: int) -> str:
    return f"shard_{shard_id:0{id_width(num_shards)}d}"


def agent_topic(agent_id: int, num_agents: int, kind: str) -> str:
    """agent_<id>/<kind> (kind: observation | action | reload_weights), relative to the
    fleet namespace."""
    return f"{agent_name(agent_id, num_agents)}/{kind}"


def shard_topic(shard_id: int, num_shards: int, kind: str) -> str:
    """shard_<k>/<kind>, relative to the fleet namespace."""
    return f"{shard_name(shard_id, num_shards)}/{kind}"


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
