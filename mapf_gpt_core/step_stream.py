"""A lifelong episode's steps, streamed to a JSON-lines file as they happen, so that a run of
any length keeps no trajectory in RAM (the ROS fleet's `--stream`).

Line 0 is a header `{"schema": "mapf_gpt.steps", "num_agents": N, "starts": ..., "goals":
...}`; then one line per step t = 1, 2, ...: `{"step": t, "positions": [[r, c], ...], "goals":
[[r, c], ...], "actions": [...], "arrived": [agent, ...]}` (the state after the step: every
agent's current goal, the actions the simulator was given (with a shield the shielded ones),
the agents that reached their goals in it).
`read_steps(path)` gives the arrays back. Each line is flushed when written; a run that is
killed leaves every finished step readable.
"""
from __future__ import annotations

import json

import numpy as np

SCHEMA = "mapf_gpt.steps"


class StepStream:
    """`StepStream(path, starts, goals)`; `write(step, positions, goals, actions, arrived)`;
    `close()`. OSError when the file cannot be written."""

    def __init__(self, path, starts, goals):
        self._f = open(path, "w", buffering=1)
        self._line({"schema": SCHEMA, "num_agents": int(len(starts)),
                    "starts": np.asarray(starts).tolist(), "goals": np.asarray(goals).tolist()})

    def _line(self, obj) -> None:
        self._f.write(json.dumps(obj, separators=(",", ":")) + "\n")

    def write(self, step: int, positions, goals, actions, arrived) -> None:
        self._line({"step": int(step), "positions": np.asarray(positions).tolist(),
                    "goals": np.asarray(goals).tolist(), "actions": np.asarray(actions).tolist(),
                    "arrived": np.asarray(arrived).tolist()})

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


def read_steps(path) -> dict:
    """{"starts", "goals" (first), "positions" (T+1, N, 2) from the starts on, "goal_history"
    (T+1, N, 2), "actions" (T, N), "arrived": [list per step]} of a stream file."""
    with open(path) as f:
        lines = [json.loads(line) for line in f if line.strip()]
    if not lines or lines[0].get("schema") != SCHEMA:
        raise ValueError(f"{path}: not a step stream (no {SCHEMA} header)")
    head, steps = lines[0], lines[1:]
    n = head["num_agents"]
    positions = np.array([head["starts"]] + [s["positions"] for s in steps], np.int64).reshape(-1, n, 2)
    goals = np.array([head["goals"]] + [s["goals"] for s in steps], np.int64).reshape(-1, n, 2)
    actions = np.array([s["actions"] for s in steps], np.int64).reshape(-1, n)
    return {"starts": np.asarray(head["starts"]), "goals": np.asarray(head["goals"]),
            "positions": positions, "goal_history": goals, "actions": actions,
            "arrived": [s["arrived"] for s in steps]}
