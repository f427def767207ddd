"""Goal-sequence files: the goals each agent is sent to, one after another, in a lifelong
episode (POGEMA's `targets_xy` lists, read from JSON).

Two layouts, both in (row, col) cells of the map:

    [[[r, c], [r, c], ...], ...]                      one sequence per agent, agent k at index k
    {"goals": {"0": [[r, c], ...], "7": [...], ...}}  sequences by agent id

The first entry of an agent's sequence is its first goal; after the last it cycles to the
first. Every agent needs a sequence. Bad content raises GoalError naming the file and the
problem: not JSON, a cell that is not [row, col], an empty sequence, an agent id that does
not exist, an agent without a sequence (the map checks, off the map / obstacle / another
component, come when the lifelong instance is made).
"""
from __future__ import annotations

import json

from mapf_gpt_core.lifelong import GoalError, GoalSequences


def _agent_id(key, path, num_agents: int) -> int:
    try:
        k = int(key)
    except (TypeError, ValueError):
        raise GoalError(f"{path}: agent id {key!r} is not an integer") from None
    if str(k) != str(key).strip() or not 0 <= k < num_agents:
        raise GoalError(f"{path}: agent id {key!r} does not exist (agents are 0..{num_agents - 1})")
    return k


def _cells(seq, path, agent: int):
    if not isinstance(seq, list):
        raise GoalError(f"{path}: agent {agent}: its goals must be a list of [row, col] cells")
    if not seq:
        raise GoalError(f"{path}: agent {agent}: its goal sequence is empty")
    for j, cell in enumerate(seq):
        if (not isinstance(cell, list) or len(cell) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in cell)):
            raise GoalError(f"{path}: agent {agent}: goal {j} is {cell!r}, not a [row, col] "
                            "pair of integers")
    return seq


def parse_goal_sequences(data, num_agents: int, path: str = "goals") -> GoalSequences:
    """GoalSequences for `num_agents` agents from the decoded JSON `data` (see the module)."""
    if isinstance(data, dict):
        if set(data) != {"goals"} or not isinstance(data["goals"], dict):
            raise GoalError(f"{path}: expected {{\"goals\": {{agent id: [[row, col], ...]}}}} "
                            "or a list of sequences")
        by_id = {}
        for key, seq in data["goals"].items():
            k = _agent_id(key, path, num_agents)
            by_id[k] = _cells(seq, path, k)
    elif isinstance(data, list):
        if len(data) > num_agents:
            raise GoalError(f"{path}: a goal sequence for agent {num_agents}, which does not "
                            f"exist (agents are 0..{num_agents - 1})")
        by_id = {k: _cells(seq, path, k) for k, seq in enumerate(data)}
    else:
        raise GoalError(f"{path}: expected a list of goal sequences or {{\"goals\": {{...}}}}")
    missing = [k for k in range(num_agents) if k not in by_id]
    if missing:
        raise GoalError(f"{path}: agent {missing[0]} has no goal sequence "
                        f"({len(missing)} of {num_agents} agents have none)")
    return GoalSequences([by_id[k] for k in range(num_agents)])


def read_goal_sequences(path, num_agents: int) -> GoalSequences:
    """GoalSequences from a JSON file (GoalError for its content, OSError when unreadable)."""
    with open(path) as f:
        text = f.read()
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise GoalError(f"{path}: not JSON ({e.msg}, line {e.lineno})") from None
    return parse_goal_sequences(data, num_agents, str(path))


def write_goal_sequences(path, sources: GoalSequences) -> None:
    """The sequences as the by-id layout (atomically)."""
    from mapf_gpt_core.fileio import atomic_write_json

    atomic_write_json(path, {"goals": {str(k): sources.sequence(k).tolist()
                                       for k in range(sources.num_agents)}})
