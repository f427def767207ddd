"""The one episode record: the JSON that `mapf-gpt run --output`, `mapf-gpt fleet --output`
and the simulator node's `output` all write for one episode (RolloutResult.to_record).

Every record carries:

    schema, schema_version         "mapf_gpt.episode", EPISODE_RECORD_VERSION
    status                         "success" (every agent on its goal), "truncated" (the step
                                   limit first) or, from a fleet, "aborted"
    map, scen, seed, max_steps     the instance as asked for ("" where not given)
    num_agents, grid_shape         [height, width]; also `height` and `width`
    starts, goals                  [agent][row, col]
    metrics                        POGEMA's ISR, CSR, SoC, makespan, ep_length (plus what the
                                   writer adds: a fleet's message counters and step latencies)
    trajectory                     trajectory[step][agent] = [row, col], steps 0..T
    actions                        actions[step][agent]: the moves passed to the simulator (with
                                   a shield: the executed, shielded ones)
    policy_actions                 with a shield only: the policy's own choices
    shield                         the shield's description ("none" without one)

Writers add their own keys beside these (run: policy, weights, timings; the simulator: mode,
checkpoints, latencies; the fleet: `fleet`, `startup_seconds`) and never rename a common one.
Version 1 is the first shared schema. No heavy imports.
"""
from __future__ import annotations

import numpy as np

EPISODE_RECORD_SCHEMA = "mapf_gpt.episode"
EPISODE_RECORD_VERSION = 1
COMMON_KEYS = ("schema", "schema_version", "status", "map", "scen", "seed", "max_steps",
               "num_agents", "grid_shape", "height", "width", "starts", "goals", "metrics",
               "trajectory", "actions", "shield")


def plain_metrics(metrics: dict) -> dict:
    """Metrics as JSON numbers (floats stay floats, integers ints)."""
    return {k: (float(v) if isinstance(v, (float, np.floating)) else int(v)) for k, v in metrics.items()}


def episode_record(result, instance, *, map_spec: str | None = None, scen: str | None = None,
                   seed: int | None = None, max_steps: int | None = None, shield=None,
                   status: str | None = None) -> dict:
    """The common part of the episode record of `result` (a RolloutResult kept with its
    trajectory) on `instance`. `shield`: a ShieldConfig, its description, or None; `status`:
    None for success/truncated from CSR."""
    if result.trajectory is None or result.actions is None:
        raise ValueError("an episode record needs the trajectory: roll out with keep_trajectory=True")
    metrics = plain_metrics(result.metrics)
    h, w = (int(x) for x in np.shape(instance.grid))
    if status is None:
        status = "success" if metrics.get("CSR") == 1.0 else "truncated"
    describe = shield if isinstance(shield, str) or shield is None else shield.describe()
    record = {
        "schema": EPISODE_RECORD_SCHEMA, "schema_version": EPISODE_RECORD_VERSION,
        "status": status,
        "map": map_spec or "", "scen": scen or "",
        "seed": None if seed is None else int(seed),
        "max_steps": None if max_steps is None else int(max_steps),
        "num_agents": int(instance.num_agents), "grid_shape": [h, w], "height": h, "width": w,
        "starts": np.asarray(instance.starts).tolist(), "goals": np.asarray(instance.goals).tolist(),
        "metrics": metrics,
        "trajectory": np.asarray(result.trajectory).tolist(),
        "actions": np.asarray(result.actions).tolist(),
        "shield": describe or "none",
    }
    if result.policy_actions is not None:
        record["policy_actions"] = np.asarray(result.policy_actions).tolist()
    return record
