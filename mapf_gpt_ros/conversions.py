"""Between NumPy arrays and the fleet's ROS messages, with the checks the wire does not do.

rosidl does not length-check fixed arrays unless ROS_PYTHON_CHECK_FIELDS=1 (and then slowly,
per element), and it reads past the end of a short one; so every builder and reader here
validates lengths and ranges itself and raises MessageError (a ValueError) that says what is
wrong. Large arrays are moved as bytes (array.array from a buffer, np.frombuffer back), never
element by element.
"""
from __future__ import annotations

import array

import numpy as np

from mapf_gpt_core.constants import NUM_ACTIONS, NUM_TOKENS, VOCAB_SIZE  # imports nothing heavy
from mapf_gpt_core.errors import MapfGptError
OCCUPIED, FREE = 100, 0
FRAME_ID = "map"  # the fleet's one frame: NS/map's, every header's, the markers'
CELL_SIZE = 1.0  # metres per grid cell (OccupancyGrid resolution) unless the simulator is told


class MessageError(MapfGptError, ValueError):
    """A fleet message that cannot be used (wrong length, unknown agent, bad action...)."""


def _u8(values) -> array.array:
    return array.array("B", np.ascontiguousarray(values, dtype=np.uint8).tobytes())


def _u32(values) -> array.array:
    return array.array("I", np.ascontiguousarray(values, dtype=np.uint32).tobytes())


def _i32(values) -> array.array:
    return array.array("i", np.ascontiguousarray(values, dtype=np.int32).tobytes())


def _as_np(values, dtype) -> np.ndarray:
    if isinstance(values, np.ndarray):
        return values.astype(dtype, copy=False)
    if isinstance(values, (array.array, bytes, bytearray, memoryview)):
        return np.frombuffer(values, dtype=dtype)
    return np.asarray(values, dtype=dtype)


def check_tokens(tokens: np.ndarray, what: str) -> np.ndarray:
    if tokens.ndim != 2 or tokens.shape[1] != NUM_TOKENS:
        raise MessageError(f"{what}: tokens must have shape (n, {NUM_TOKENS}), got {tokens.shape}")
    return tokens


# ------------------------------------------------------------------------------ map

def _header(msg, stamp):
    msg.header.frame_id = FRAME_ID
    if stamp is not None:
        msg.header.stamp = stamp
    return msg


def grid_to_occupancy(grid: np.ndarray, stamp=None, frame_id: str = FRAME_ID,
                      resolution: float = CELL_SIZE, origin=(0.0, 0.0)):
    """nav_msgs/OccupancyGrid of a (H, W) bool grid (True = obstacle): 100 occupied, 0 free,
    `resolution` m cells, data row-major with cell (row, col) at index row * W + col (so +x
    is +col and +y is +row), the map's corner at `origin` (x, y) metres."""
    from nav_msgs.msg import OccupancyGrid

    grid = np.asarray(grid, dtype=bool)
    if grid.ndim != 2 or grid.size == 0:
        raise MessageError(f"grid must be a non-empty 2-D array, got shape {grid.shape}")
    msg = OccupancyGrid()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.info.resolution = float(resolution)
    msg.info.height, msg.info.width = int(grid.shape[0]), int(grid.shape[1])
    msg.info.origin.position.x, msg.info.origin.position.y = (float(v) for v in origin)
    msg.info.origin.orientation.w = 1.0
    msg.data = array.array("b", np.where(grid, OCCUPIED, FREE).astype(np.int8).tobytes())
    return msg


def occupancy_to_grid(msg) -> np.ndarray:
    """(H, W) bool grid from an OccupancyGrid: cells >= 50 or unknown (-1) are obstacles."""
    h, w = int(msg.info.height), int(msg.info.width)
    data = _as_np(msg.data, np.int8)
    if data.size != h * w:
        raise MessageError(f"OccupancyGrid has {data.size} cells, expected {h}x{w}={h * w}")
    return ((data >= 50) | (data < 0)).reshape(h, w)


# ------------------------------------------------------------------------------ per agent

def make_observation(agent_id: int, step: int, tokens_row: np.ndarray, stamp=None):
    from mapf_gpt_msgs.msg import AgentObservation

    row = np.ascontiguousarray(tokens_row, dtype=np.uint8)
    if row.shape != (NUM_TOKENS,):
        raise MessageError(f"agent {agent_id}: observation must hold {NUM_TOKENS} tokens, got shape {row.shape}")
    msg = _header(AgentObservation(), stamp)
    msg.agent_id, msg.step = int(agent_id), int(step)
    msg.tokens = row
    return msg


def read_observation(msg) -> np.ndarray:
    """(256,) uint8 tokens of an AgentObservation, checked."""
    tokens = _as_np(msg.tokens, np.uint8)
    if tokens.shape != (NUM_TOKENS,):
        raise MessageError(f"agent {msg.agent_id} step {msg.step}: observation holds "
                           f"{tokens.size} tokens, expected {NUM_TOKENS}")
    if tokens.max(initial=0) >= VOCAB_SIZE:
        raise MessageError(f"agent {msg.agent_id} step {msg.step}: token {int(tokens.max())} "
                           f"is outside the vocabulary (0..{VOCAB_SIZE - 1})")
    return tokens


def _f32(values) -> array.array:
    return array.array("f", np.ascontiguousarray(values, dtype=np.float32).tobytes())


def make_action(agent_id: int, step: int, action: int, checkpoint_id: str, decision_ms: float = 0.0,
                probabilities=None, stamp=None):
    """AgentAction; `probabilities` (5,) the policy's distribution (None: sent empty)."""
    from mapf_gpt_msgs.msg import AgentAction

    action = int(action)
    if not 0 <= action < NUM_ACTIONS:
        raise MessageError(f"agent {agent_id}: action {action} is not in 0..{NUM_ACTIONS - 1}")
    msg = _header(AgentAction(), stamp)
    msg.agent_id, msg.step, msg.action = int(agent_id), int(step), action
    msg.checkpoint_id = checkpoint_id
    msg.decision_ms = float(decision_ms)
    if probabilities is not None:
        p = np.asarray(probabilities, dtype=np.float32).reshape(-1)
        if p.size != NUM_ACTIONS:
            raise MessageError(f"agent {agent_id}: {p.size} probabilities, expected {NUM_ACTIONS}")
        msg.probabilities = _f32(p)
    return msg


def read_probabilities(msg, num_agents: int) -> np.ndarray | None:
    """(num_agents, 5) float32 probabilities of an AgentAction (num_agents 1) or ActionArray,
    None when the sender sent none; MessageError for a length that fits neither. Whether the
    rows are distributions is the shield's check (mapf_gpt_core.shield.check_probabilities)."""
    p = _as_np(msg.probabilities, np.float32)
    if p.size == 0:
        return None
    if p.size != num_agents * NUM_ACTIONS:
        raise MessageError(f"step {msg.step}: {p.size} probabilities for {num_agents} agents, "
                           f"expected {num_agents * NUM_ACTIONS} or none")
    return p.reshape(num_agents, NUM_ACTIONS)


# ------------------------------------------------------------------------------ shards

def make_observation_array(shard_id: int, step: int, agent_ids: np.ndarray, tokens: np.ndarray,
                           stamp=None):
    from mapf_gpt_msgs.msg import ObservationArray

    ids = np.ascontiguousarray(agent_ids, dtype=np.uint32).reshape(-1)
    tokens = check_tokens(np.ascontiguousarray(tokens, dtype=np.uint8), f"shard {shard_id}")
    if tokens.shape[0] != ids.size:
        raise MessageError(f"shard {shard_id}: {tokens.shape[0]} token rows for {ids.size} agent ids")
    msg = _header(ObservationArray(), stamp)
    msg.shard_id, msg.step = int(shard_id), int(step)
    msg.agent_ids = _u32(ids)
    msg.tokens = _u8(tokens)
    return msg


def read_observation_array(msg) -> tuple[np.ndarray, np.ndarray]:
    """(agent_ids (n,) int64, tokens (n, 256) uint8) of an ObservationArray, checked."""
    ids = _as_np(msg.agent_ids, np.uint32).astype(np.int64)
    flat = _as_np(msg.tokens, np.uint8)
    if flat.size != ids.size * NUM_TOKENS:
        raise MessageError(f"shard {msg.shard_id} step {msg.step}: {flat.size} tokens for "
                           f"{ids.size} agents, expected {ids.size * NUM_TOKENS}")
    if flat.max(initial=0) >= VOCAB_SIZE:
        raise MessageError(f"shard {msg.shard_id} step {msg.step}: token {int(flat.max())} "
                           f"is outside the vocabulary (0..{VOCAB_SIZE - 1})")
    return ids, flat.reshape(ids.size, NUM_TOKENS)


def make_action_array(shard_id: int, step: int, agent_ids: np.ndarray, actions: np.ndarray,
                      checkpoint_id: str, decision_ms: float = 0.0, probabilities=None,
                      stamp=None):
    """ActionArray (a shard's answer, or fleet/actions with shard_id 0 and every agent);
    `probabilities` (n, 5) the policy's distributions (None: sent empty)."""
    from mapf_gpt_msgs.msg import ActionArray

    ids = np.ascontiguousarray(agent_ids, dtype=np.uint32).reshape(-1)
    actions = np.asarray(actions).reshape(-1)
    if actions.size != ids.size:
        raise MessageError(f"shard {shard_id}: {actions.size} actions for {ids.size} agent ids")
    if actions.size and (actions.min() < 0 or actions.max() >= NUM_ACTIONS):
        raise MessageError(f"shard {shard_id}: actions must be in 0..{NUM_ACTIONS - 1}")
    msg = _header(ActionArray(), stamp)
    msg.shard_id, msg.step = int(shard_id), int(step)
    msg.agent_ids = _u32(ids)
    msg.actions = _u8(actions)
    msg.checkpoint_id = checkpoint_id
    msg.decision_ms = float(decision_ms)
    if probabilities is not None:
        p = np.asarray(probabilities, dtype=np.float32)
        if p.shape != (ids.size, NUM_ACTIONS):
            raise MessageError(f"shard {shard_id}: probabilities of shape {p.shape} for "
                               f"{ids.size} agents, expected ({ids.size}, {NUM_ACTIONS})")
        msg.probabilities = _f32(p)
    return msg


def read_action_array(msg) -> tuple[np.ndarray, np.ndarray]:
    """(agent_ids (n,) int64, actions (n,) int64) of an ActionArray, checked."""
    ids = _as_np(msg.agent_ids, np.uint32).astype(np.int64)
    actions = _as_np(msg.actions, np.uint8).astype(np.int64)
    if actions.size != ids.size:
        raise MessageError(f"shard {msg.shard_id} step {msg.step}: {actions.size} actions "
                           f"for {ids.size} agent ids")
    if actions.size and actions.max() >= NUM_ACTIONS:
        raise MessageError(f"shard {msg.shard_id} step {msg.step}: action {int(actions.max())} "
                           f"is not in 0..{NUM_ACTIONS - 1}")
    return ids, actions


# ------------------------------------------------------------------------------ fleet state

def make_fleet_state(step: int, positions: np.ndarray, goals: np.ndarray, on_goal: np.ndarray,
                     executed_actions: np.ndarray | None, status: int, missed: int = 0,
                     rejected: int = 0, late: int = 0, step_latency_ms: float = 0.0, stamp=None,
                     goals_reached: np.ndarray | None = None):
    """goals_reached: lifelong episodes' goals reached per agent (None: one-shot)."""
    from mapf_gpt_msgs.msg import FleetState

    positions = np.asarray(positions)
    n = positions.shape[0]
    if positions.shape != (n, 2) or np.shape(goals) != (n, 2) or np.shape(on_goal) != (n,):
        raise MessageError(f"fleet state: positions {positions.shape}, goals {np.shape(goals)} "
                           f"and on_goal {np.shape(on_goal)} disagree")
    msg = _header(FleetState(), stamp)
    msg.step, msg.num_agents, msg.status = int(step), int(n), int(status)
    msg.positions = _i32(positions)
    msg.goals = _i32(goals)
    msg.on_goal = np.asarray(on_goal, dtype=bool).tolist()
    msg.executed_actions = _u8(executed_actions if executed_actions is not None else [])
    msg.missed_actions, msg.rejected_messages, msg.late_messages = int(missed), int(rejected), int(late)
    msg.step_latency_ms = float(step_latency_ms)
    if goals_reached is not None:
        reached = np.asarray(goals_reached, dtype=np.int64)
        msg.goals_reached = _u32(reached)
        msg.total_goals_reached = int(reached.sum())
    return msg


def read_fleet_state(msg) -> dict:
    """positions (N,2), goals (N,2) int64, on_goal (N,) bool, executed_actions, step, status."""
    n = int(msg.num_agents)
    positions = _as_np(msg.positions, np.int32)
    goals = _as_np(msg.goals, np.int32)
    on_goal = np.asarray(msg.on_goal, dtype=bool)
    if positions.size != 2 * n or goals.size != 2 * n or on_goal.size != n:
        raise MessageError(f"fleet state step {msg.step}: array lengths "
                           f"({positions.size}, {goals.size}, {on_goal.size}) do not fit "
                           f"{n} agents")
    executed = _as_np(msg.executed_actions, np.uint8).astype(np.int64)
    return {
        "step": int(msg.step), "status": int(msg.status),
        "stamp": (int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)),
        "frame_id": msg.header.frame_id,
        "positions": positions.reshape(n, 2).astype(np.int64),
        "goals": goals.reshape(n, 2).astype(np.int64),
        "on_goal": on_goal, "executed_actions": executed,
        "missed_actions": int(msg.missed_actions), "rejected_messages": int(msg.rejected_messages),
        "late_messages": int(msg.late_messages), "step_latency_ms": float(msg.step_latency_ms),
        "goals_reached": _as_np(msg.goals_reached, np.uint32).astype(np.int64),
        "total_goals_reached": int(msg.total_goals_reached),
    }


# ------------------------------------------------------------------------------ episode result

def make_episode_result(status: int, metrics: dict, stamp=None):
    """EpisodeResult of a FleetState STATUS_* code and the simulator's metrics (POGEMA's
    ISR, CSR, SoC, makespan, ep_length plus the ROS counters and step latencies)."""
    from mapf_gpt_msgs.msg import EpisodeResult

    msg = _header(EpisodeResult(), stamp)
    msg.status = int(status)
    msg.isr, msg.csr = float(metrics.get("ISR", 0.0)), float(metrics.get("CSR", 0.0))
    msg.soc, msg.makespan = int(metrics.get("SoC", 0)), int(metrics.get("makespan", 0))
    msg.episode_length = int(metrics.get("ep_length", 0))
    msg.missed_actions = int(metrics["missed_actions"])
    msg.rejected_messages = int(metrics["rejected_messages"])
    msg.late_messages = int(metrics["late_messages"])
    msg.mean_step_latency_ms = float(metrics["mean_step_latency_ms"])
    msg.max_step_latency_ms = float(metrics["max_step_latency_ms"])
    if "avg_throughput" in metrics:
        msg.lifelong = True
        msg.goals_reached = int(metrics["goals_reached"])
        msg.throughput = float(metrics["avg_throughput"])
    return msg


def read_episode_result(msg) -> dict:
    """status and the metrics of an EpisodeResult, under the names the simulator's JSON uses."""
    return {
        "status": int(msg.status), "ISR": float(msg.isr), "CSR": float(msg.csr),
        "SoC": int(msg.soc), "makespan": int(msg.makespan), "ep_length": int(msg.episode_length),
        "missed_actions": int(msg.missed_actions), "rejected_messages": int(msg.rejected_messages),
        "late_messages": int(msg.late_messages),
        "mean_step_latency_ms": float(msg.mean_step_latency_ms),
        "max_step_latency_ms": float(msg.max_step_latency_ms),
        **({"goals_reached": int(msg.goals_reached), "avg_throughput": float(msg.throughput)}
           if msg.lifelong else {}),
    }
