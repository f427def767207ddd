"""Per-agent and shard topic names, and how agents are split into shards (no ROS imports)."""
from __future__ import annotations

import numpy as np


def id_width(count: int) -> int:
    """Digits of the largest id, so topics sort well: 8 agents -> 1, 100 agents -> 2."""
    if count < 1:
        raise ValueError(f"need at least one agent/shard, got {count}")
    return len(str(count - 1))


def agent_topic(agent_id: int, num_agents: int, kind: str) -> str:
    """/agent_<id>/<kind>, id zero-padded to the fleet's width (kind: observation | action)."""
    return f"/agent_{agent_id:0{id_width(num_agents)}d}/{kind}"


def shard_topic(shard_id: int, num_shards: int, kind: str) -> str:
    """/shard_<k>/<kind>, k zero-padded to the number of shards' width."""
    return f"/shard_{shard_id:0{id_width(num_shards)}d}/{kind}"


def shard_bounds(num_agents: int, num_shards: int) -> np.ndarray:
    """(K+1,) boundaries: shard k serves agents bounds[k]:bounds[k+1] (contiguous, balanced)."""
    if num_agents < 1:
        raise ValueError(f"need at least one agent, got {num_agents}")
    if not 1 <= num_shards <= num_agents:
        raise ValueError(f"shards must be in 1..{num_agents} (the number of agents), got {num_shards}")
    return np.linspace(0, num_agents, num_shards + 1).round().astype(np.int64)
