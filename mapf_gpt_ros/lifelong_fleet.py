"""What a lifelong fleet adds (`mapf-gpt fleet --lifelong`, the simulator node's parameters):
the step stream file, and the goal topics' reading.

Goals at run time: `agent_<k>/goals` (mapf_gpt_msgs/AgentGoals, in the agent's namespace) and
`fleet/goals` (any agent, by agent_id) append cells to that agent's queue
(mapf_gpt_core.lifelong.GoalQueue); the agent takes them one per arrival, and the generator
(or the --goals sequences) fill in when its queue is empty. A bad message is rejected with a
log line and counted in FleetState.rejected_messages; the fleet runs on.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapf_gpt_core.config import option
from mapf_gpt_core.lifelong import GoalError

GOALS_TOPIC = "fleet/goals"
AGENT_GOAL_TOPICS_LIMIT = 1024   # agent_<k>/goals exist up to this fleet size (fleet/goals always)
RSS_STEPS = (100, 1000, 10000, 100000)
MAX_TRAIL = 256   # agent_<k>/path of a lifelong fleet: its last 256 poses   # steps at which the simulator notes its resident memory


@dataclass
class LifelongFleetOptions:
    stream: str | None = option(None, "with --lifelong: append every step (positions, current "
                                      "goals, actions, arrivals) to this JSON-lines file as it "
                                      "happens; a lifelong fleet keeps no trajectory in RAM, so "
                                      "this is its trajectory", metavar="FILE", group="lifelong")


def goal_cells(msg) -> np.ndarray:
    """(M, 2) cells of an AgentGoals message, GoalError when they are not pairs."""
    cells = np.asarray(msg.cells, dtype=np.int64)
    if cells.size == 0:
        raise GoalError(f"agent {msg.agent_id}: no goals in the message")
    if cells.size % 2:
        raise GoalError(f"agent {msg.agent_id}: {cells.size} numbers are not (row, col) pairs")
    return cells.reshape(-1, 2)


def offer_goals(queue, msg, topic_agent: int | None) -> str | None:
    """Push an AgentGoals message into the GoalQueue: None, or why it was rejected."""
    if topic_agent is not None and int(msg.agent_id) != topic_agent:
        return f"agent id {msg.agent_id} on the goal topic of agent {topic_agent}"
    try:
        queue.push(int(msg.agent_id), goal_cells(msg))
    except GoalError as exc:
        return f"goals rejected: {exc}"
    return None


def resident_mb() -> float:
    """This process's resident memory now (VmRSS), MiB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")
