"""Lifelong MAPF against POGEMA 1.4's recorded `on_target="restart"` episodes (positions and
every agent's current goal at every step, throughput), plus the goal sources' rules and their
errors."""
import numpy as np
import pytest

from mapf_gpt_core.lifelong import (GoalError, GoalGenerator, GoalQueue, GoalSequences,
                                    LifelongInstance, LifelongSimulator, replay)

FIXTURE = "pogema_lifelong.jsonl"


def _grid(case):
    return np.array([[ch == "1" for ch in row] for row in case["map"]])


def _cases(load_fixture, source):
    return [c for c in load_fixture(FIXTURE) if c["source"] == source]


def test_fixture_covers_both_sources_components_and_many_arrivals(load_fixture):
    cases = load_fixture(FIXTURE)
    gen = [c for c in cases if c["source"] == "generator"]
    seq = [c for c in cases if c["source"] == "targets_xy"]
    assert len(gen) >= 8 and len(seq) >= 4
    assert len({c["seed"] for c in gen}) == len(gen)
    from mapf_gpt_core.maps import connected_components
    assert sum(connected_components(_grid(c))[1] > 1 for c in cases) >= 6
    arrivals = [sum(sum(s["rewards"]) for s in c["steps"]) for c in cases]
    assert min(arrivals) >= 30 and sum(arrivals) > 2000


def test_replay_reproduces_pogema_generator_episodes(load_fixture):
    for case in _cases(load_fixture, "generator"):
        positions, goals, metrics = replay(_grid(case), case["starts"], case["goals"],
                                           case["seed"], case["max_episode_steps"],
                                           case["actions"])
        for t, step in enumerate(case["steps"]):
            where = (case["case_id"], step["t"])
            assert positions[t].tolist() == step["positions"], where
            assert goals[t].tolist() == step["goals"], where
        assert positions.shape == (len(case["steps"]), case["num_agents"], 2)
        assert metrics["avg_throughput"] == case["final_metrics"]["avg_throughput"], case["case_id"]


def test_goal_sequences_reproduce_pogema_targets_xy_episodes(load_fixture):
    for case in _cases(load_fixture, "targets_xy"):
        inst = LifelongInstance(_grid(case), case["starts"], None,
                                GoalSequences(case["targets_xy"]))
        assert inst.goals.tolist() == case["goals"]
        sim = LifelongSimulator(inst, case["max_episode_steps"])
        for actions, step in zip(case["actions"], case["steps"]):
            sim.step(actions)
            where = (case["case_id"], step["t"])
            assert sim.positions.tolist() == step["positions"], where
            assert sim.goals.tolist() == step["goals"], where
            scored = np.zeros(case["num_agents"])
            scored[sim.arrived] = 1.0
            assert scored.tolist() == step["rewards"], where
        assert sim.done and not sim.terminated
        assert sim.metrics()["avg_throughput"] == case["final_metrics"]["avg_throughput"]


def test_rewards_are_the_arrivals_in_generator_episodes(load_fixture):
    case = _cases(load_fixture, "generator")[3]
    inst = LifelongInstance(_grid(case), case["starts"], case["goals"], GoalGenerator(case["seed"]))
    sim = LifelongSimulator(inst, case["max_episode_steps"], keep_history=False)
    total = 0
    for actions, step in zip(case["actions"], case["steps"]):
        sim.step(actions)
        assert sorted(sim.arrived.tolist()) == [i for i, r in enumerate(step["rewards"]) if r], step["t"]
        total += len(sim.arrived)
    assert sim.goals_reached == total == int(sim.reached.sum())


# ------------------------------------------------------------------------- rules

def _open(h=6, w=6):
    return np.zeros((h, w), dtype=bool)


def test_sequence_cycles_after_its_last_entry():
    grid = _open(1, 4)
    inst = LifelongInstance(grid, [[0, 0]], None, GoalSequences([[[0, 1], [0, 2]]]))
    sim = LifelongSimulator(inst, 10)
    seen = []
    for _ in range(4):
        sim.step([4])   # right, right, (wall at the edge: stays)...
        seen.append(sim.goals[0].tolist())
    # arrives at (0,1) -> goal (0,2); arrives at (0,2) -> cycles back to (0,1)
    assert seen[0] == [0, 2] and seen[1] == [0, 1]
    assert sim.reached[0] == 2


def test_generator_never_picks_the_agents_own_cell_and_stays_in_its_component():
    grid = _open(5, 7)
    grid[:, 3] = True   # two components
    starts = [[0, 0], [0, 4]]
    inst = LifelongInstance(grid, starts, [[0, 0], [0, 4]], GoalGenerator(5))
    sim = LifelongSimulator(inst, 200, keep_history=False)
    for _ in range(200):
        sim.step([0, 0])   # both wait on their goals' cells until a goal equals their cell
        assert tuple(sim.goals[0]) != (0, 0) or sim.arrived.size == 0
        assert sim.goals[0, 1] < 3 and sim.goals[1, 1] > 3
    assert sim.reached.tolist() == [1, 1]   # scored once at step 1, then goals elsewhere


def test_unbounded_episode_reports_throughput_so_far():
    grid = _open(1, 3)
    inst = LifelongInstance(grid, [[0, 0]], None, GoalSequences([[[0, 1], [0, 0]]]))
    sim = LifelongSimulator(inst, None, keep_history=False)
    for a in [4, 3, 4, 3, 0, 0]:
        sim.step([a])
    assert not sim.done
    assert sim.metrics()["goals_reached"] == 4
    assert sim.metrics()["avg_throughput"] == 4 / 6
    with pytest.raises(ValueError, match="without end"):
        LifelongSimulator(inst, None, keep_history=True)


@pytest.mark.parametrize("seqs, match", [
    ([[[0, 1]], []], "agent 1: its goal sequence is empty"),
    ([[[0, 1]], [[9, 9]]], r"agent 1: goal 0 of its sequence \(9, 9\) is off the 3x5 map"),
    ([[[0, 1]], [[0, 4], [1, 2]]], r"agent 1: goal 1 of its sequence \(1, 2\) is an obstacle"),
    ([[[0, 1]], [[0, 4], [0, 0]]], r"agent 1: goal 1 of its sequence \(0, 0\) is not reachable .*another connected component"),
    ([[[0, 1]]], "1 goal sequences for 2 agents"),
])
def test_bad_goal_sequences_are_named(seqs, match):
    grid = _open(3, 5)
    grid[:, 2] = True
    with pytest.raises(GoalError, match=match):
        LifelongInstance(grid, [[0, 0], [0, 3]], None, GoalSequences(seqs))


def test_goal_queue_serves_pushed_goals_then_the_fallback_and_rejects_bad_ones():
    grid = _open(3, 5)
    grid[:, 2] = True
    queue = GoalQueue(GoalSequences([[[0, 1], [1, 1]], [[0, 4], [1, 4]]]))
    inst = LifelongInstance(grid, [[0, 0], [0, 3]], None, queue)
    sim = LifelongSimulator(inst, 20)
    assert queue.push(0, [[2, 0]]) == 1
    with pytest.raises(GoalError, match="agent 5 does not exist"):
        queue.push(5, [[0, 0]])
    with pytest.raises(GoalError, match="another connected component"):
        queue.push(0, [[0, 4]])
    with pytest.raises(GoalError, match="is an obstacle"):
        queue.push(1, [[0, 2]])
    sim.step([4, 4])        # both arrive
    assert sim.goals.tolist() == [[2, 0], [1, 4]]   # queued goal, then the sequence's next
    assert queue.queued(0) == 0


# ------------------------------------------------------------------------- episodes

def _random_lifelong(seed=3, n=24, size=16, density=0.25):
    from mapf_gpt_core.instances import generate_instance
    from mapf_gpt_core.lifelong import lifelong_instance
    rng = np.random.default_rng(seed)
    grid = rng.random((size, size)) < density
    inst = generate_instance(grid, n, seed=seed)
    return lifelong_instance(inst, GoalGenerator(seed))


@pytest.mark.parametrize("shield", ["none", "naive", "cs-pibt"])
def test_lifelong_rollout_matches_a_replay_of_its_actions(shield):
    from mapf_gpt_core.rollout import rollout

    inst = _random_lifelong()
    h, w = inst.grid.shape

    class Greedyish:
        """Moves by the observation's greedy bits (token 121 + 9 of the own block)."""
        def act(self, tokens):
            bits = tokens[:, 130].astype(np.int64) - 50
            return np.select([(bits & m) > 0 for m in (8, 4, 2, 1)], [1, 2, 3, 4], 0)

    result = rollout(inst, Greedyish(), max_steps=64, shield=shield)
    assert result.metrics["goals_reached"] >= 5   # goals did change during the episode
    sim = LifelongSimulator(inst, 64)
    for actions in result.actions:
        sim.step(actions)
    assert np.array_equal(sim.history, result.trajectory)
    assert sim.metrics()["avg_throughput"] == result.metrics["avg_throughput"]
    assert sim.metrics()["goals_reached"] == result.metrics["goals_reached"]


def test_cs_pibt_shield_follows_the_new_goals():
    from mapf_gpt_core.episode import Episode
    from mapf_gpt_core.expert.grid import goal_distance_table, to_cells

    inst = _random_lifelong(seed=4, n=16, size=12)
    from mapf_gpt_core.shield import ShieldConfig

    ep = Episode(inst, 48, keep_trajectory=False,
                 shield=ShieldConfig("cs-pibt", shield_ranking="distance"))
    changed = 0
    while not ep.done:
        ep.step(np.zeros(inst.num_agents, dtype=np.int64))
        changed += ep.sim.arrived.size
        w = inst.grid.shape[1]
        assert np.array_equal(ep.shield.goals, to_cells(ep.goals, w))
    assert changed > 10
    assert np.array_equal(ep.shield.dist, goal_distance_table(inst.grid, ep.goals))


def test_unbounded_episode_runs_without_a_trajectory():
    from mapf_gpt_core.episode import Episode

    inst = _random_lifelong(seed=5, n=8, size=10)
    ep = Episode(inst, None, keep_trajectory=False)
    for _ in range(300):
        ep.observe()
        ep.step(np.zeros(inst.num_agents, dtype=np.int64))
    assert not ep.done and ep.step_count == 300
    with pytest.raises(ValueError, match="without end"):
        Episode(inst, None, keep_trajectory=True)
