"""LaCAM with the policy as configuration generator: valid plans, completeness (proves an
impossible swap impossible), determinism, and observations equal to an episode's."""
import numpy as np

from mapf_gpt_core.episode import Episode
from mapf_gpt_core.expert import validate_plan
from mapf_gpt_core.expert.grid import to_cells
from mapf_gpt_core.instances import Instance, make_instance
from mapf_gpt_core.lacam_policy import PolicyPreferences, _Node, solve_with_policy
from mapf_gpt_core.model import random_model
from mapf_gpt_core.policy import Policy
from mapf_gpt_core.shield import NaiveShield, ShieldConfig


class Recording:
    """A policy that prefers waiting and remembers every observation it was shown."""

    def __init__(self):
        self.seen = []

    def decide(self, tokens):
        self.seen.append(tokens.copy())
        p = np.full((len(tokens), 5), 0.1)
        p[:, 0] = 0.6
        return np.zeros(len(tokens), np.int64), p


def test_plans_are_valid_and_reach_the_goals():
    policy = Policy(random_model("tiny", 0), device="cpu", seed=0)
    for spec, n in (("maze:21x21", 16), ("random:12x12:0.2", 20)):
        for seed in range(2):
            inst = make_instance(spec, n, seed)
            sol = solve_with_policy(inst, policy, time_limit=60, seed=seed)
            assert sol.status == "solved"
            validate_plan(inst.grid, inst.starts, inst.goals, sol.paths)
            assert sol.soc >= sol.lower_bound and sol.time_to_first_solution is not None
            assert sol.stats["policy_calls"] >= 1


def test_an_impossible_swap_is_proven_impossible():
    grid = np.ones((3, 4), bool)
    grid[1] = False
    inst = Instance(grid, [[1, 0], [1, 3]], [[1, 3], [1, 0]])
    sol = solve_with_policy(inst, Recording(), time_limit=30)
    assert sol.status == "infeasible" and "no plan exists" in sol.stats["reason"]


def test_same_seed_same_plan_and_rankings_are_named():
    inst = make_instance("maze:21x21", 12, 3)
    policy = Policy(random_model("tiny", 1), device="cpu", seed=0)
    a = solve_with_policy(inst, policy, time_limit=60, seed=4)
    policy.reset()
    b = solve_with_policy(inst, policy, time_limit=60, seed=4)
    assert np.array_equal(a.paths, b.paths)
    assert a.stats["ranking"] == ShieldConfig("cs-pibt").describe()
    c = solve_with_policy(inst, Recording(), time_limit=60,
                          ranking=ShieldConfig("cs-pibt", "distance"))
    assert c.status == "solved" and c.stats["ranking"] == "cs-pibt (distance, auto distances)"


def test_a_configuration_is_observed_as_the_episode_that_reached_it_would_be():
    inst = make_instance("random:10x10:0.1", 6, 2)
    w = inst.grid.shape[1]
    rng = np.random.default_rng(0)
    moves = NaiveShield(inst.grid)
    episode = Episode(inst, max_steps=20)
    episode_tokens = [episode.observe().copy()]
    node = _Node(to_cells(inst.starts, w), None, np.zeros(6), 0)
    nodes = [node]
    for _ in range(8):
        # conflict-free moves, so that what the episode was asked is what happened
        actions = moves.step(episode.positions, rng.integers(0, 5, 6))
        assert np.array_equal(episode.step(actions), actions)
        node = _Node(to_cells(episode.positions, w), node, np.zeros(6), node.depth + 1)
        nodes.append(node)
        episode_tokens.append(episode.observe().copy())
    assert len({t.tobytes() for t in episode_tokens}) > 5  # the agents did move
    recording = Recording()
    prefs = PolicyPreferences(inst, recording, w)
    for m in nodes:
        prefs(m)
    assert len(recording.seen) == len(episode_tokens)
    for ours, theirs in zip(recording.seen, episode_tokens):
        assert np.array_equal(ours, theirs)


def test_solve_command_runs_lacam_policy(tmp_path, capsys):
    import json

    from mapf_gpt_core import cli
    from mapf_gpt_core.checkpoint import save_checkpoint

    weights = save_checkpoint(tmp_path / "w.pt", random_model("tiny", 2))
    common = ["solve", "--algorithm", "lacam-policy", "--map", "random:10x10:0.1", "--agents",
              "8", "--weights", str(weights), "--time-limit", "60"]
    assert cli.main(common + ["--output", str(tmp_path / "p.json")]) == 0
    record = json.loads((tmp_path / "p.json").read_text())
    assert record["status"] == "solved" and record["algorithm"] == "lacam-policy"
    assert record["stats"]["ranking"].startswith("cs-pibt (blend")
    capsys.readouterr()
    assert cli.main(common + ["--shield-ranking", "learnt"]) == 2
    assert capsys.readouterr().err.startswith("error: unknown shield ranking 'learnt'")
    assert cli.main(common[:-4] + ["--weights", str(tmp_path / "missing.pt")]) == 2
