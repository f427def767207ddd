"""One episode record: RolloutResult.to_record(instance), with a schema version, is what
`mapf-gpt run --output` writes (and the fleet and the simulator node, tested in test/ros)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from mapf_gpt_core import cli
from mapf_gpt_core.episode_record import COMMON_KEYS, EPISODE_RECORD_SCHEMA, EPISODE_RECORD_VERSION
from mapf_gpt_core.instances import Instance
from mapf_gpt_core.maps import empty_grid
from mapf_gpt_core.checkpoint import save_checkpoint
from mapf_gpt_core.model import random_model
from mapf_gpt_core.rollout import rollout


class Right:
    def act(self, tokens):
        return np.full(len(tokens), 4, dtype=np.int64)


def test_the_record_of_a_rollout():
    grid = empty_grid(4, 6)
    inst = Instance(grid, starts=[[0, 0], [2, 0]], goals=[[0, 3], [2, 5]])
    result = rollout(inst, Right(), max_steps=4)
    record = result.to_record(inst, map_spec="empty:4x6", seed=7, max_steps=4, shield=None)
    assert set(COMMON_KEYS) <= set(record)
    assert (record["schema"], record["schema_version"]) == (EPISODE_RECORD_SCHEMA, EPISODE_RECORD_VERSION)
    assert record["status"] == "truncated"  # agent 1 needs 5 steps
    assert (record["grid_shape"], record["height"], record["width"]) == ([4, 6], 4, 6)
    assert (record["map"], record["scen"], record["seed"], record["max_steps"]) == ("empty:4x6", "", 7, 4)
    assert record["trajectory"] == result.trajectory.tolist() and record["actions"] == [[4, 4]] * 4
    assert record["shield"] == "none" and "policy_actions" not in record
    assert record["metrics"] == result.metrics
    json.dumps(record)  # plain JSON types only
    done = rollout(Instance(grid, starts=[[0, 0]], goals=[[0, 1]]), Right(), max_steps=4)
    assert done.to_record(Instance(grid, starts=[[0, 0]], goals=[[0, 1]]))["status"] == "success"
    without = rollout(inst, Right(), max_steps=4, keep_trajectory=False)
    with pytest.raises(ValueError, match="keep_trajectory"):
        without.to_record(inst)


def test_run_writes_the_record(tmp_path):
    weights = save_checkpoint(tmp_path / "w.pt", random_model("tiny", seed=0), note="test")
    out = tmp_path / "run.json"
    assert cli.main(["run", "--weights", str(weights), "--map", "empty:8x8", "--agents", "3",
                     "--seed", "1", "--max-steps", "6", "--greedy", "--quiet", "--output", str(out)]) == 0
    record = json.loads(out.read_text())
    assert set(COMMON_KEYS) <= set(record) and record["schema_version"] == EPISODE_RECORD_VERSION
    assert (record["map"], record["seed"], record["max_steps"], record["num_agents"]) == ("empty:8x8", 1, 6, 3)
    assert record["status"] in ("success", "truncated") and record["terminated"] == (record["status"] == "success")
    trajectory = np.asarray(record["trajectory"])
    assert trajectory.shape == (len(record["actions"]) + 1, 3, 2)
