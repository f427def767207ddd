"""`--planner search` (windowed PIBT + LNS) drives one-shot and lifelong episodes in `run`."""
import numpy as np

from mapf_gpt_core.instances import generate_instance
from mapf_gpt_core.lifelong import GoalGenerator, lifelong_instance
from mapf_gpt_core.maps import load_map
from mapf_gpt_core.planners import PlannerOptions, run_planner


def _no_conflicts(trajectory: np.ndarray) -> None:
    for t in range(1, len(trajectory)):
        now, before = trajectory[t], trajectory[t - 1]
        assert len({tuple(p) for p in now}) == len(now), f"vertex conflict at step {t}"
        for i in range(len(now)):
            for j in range(i + 1, len(now)):
                assert not ((now[i] == before[j]).all() and (now[j] == before[i]).all()
                            and (now[i] != now[j]).any()), f"swap of {i} and {j} at step {t}"


def test_search_solves_a_one_shot_instance_without_conflicts():
    inst = generate_instance(load_map("random:16x16:0.2", seed=5).grid, 12, seed=5)
    result = run_planner("search", inst, 96, seed=0)
    assert result.metrics["CSR"] == 1.0
    _no_conflicts(result.trajectory)


def test_search_runs_lifelong_and_scores_goals():
    inst = generate_instance(load_map("random:16x16:0.2", seed=6).grid, 12, seed=6)
    result = run_planner("search", lifelong_instance(inst, GoalGenerator(6)), 64, seed=0)
    assert result.metrics["avg_throughput"] > 0
    _no_conflicts(result.trajectory)


def test_search_is_a_planner_option():
    assert PlannerOptions("search").needs_policy is False
