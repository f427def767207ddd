"""The per-goal-cell field cache: exact distances, bounded size, least recently used out, and
the same tokens as the per-agent patches when goals keep changing (lifelong)."""
import numpy as np

from mapf_gpt_core.distances import UNREACHABLE, bfs_distance
from mapf_gpt_core.goalfields import GoalFieldCache
from mapf_gpt_core.tokenizer import Tokenizer


def _grid(seed, side=20, density=0.3):
    return np.random.default_rng(seed).random((side, side)) < density


def test_fields_are_exact_bfs_distances_and_the_cache_stays_bounded():
    grid = _grid(1)
    h, w = grid.shape
    cache = GoalFieldCache(grid, budget_bytes=5 * (h + 2) * (w + 2) * 4)
    assert cache.capacity == 5
    rng = np.random.default_rng(2)
    free = np.flatnonzero(~grid.ravel())
    for _ in range(30):
        cells = rng.choice(free, size=int(rng.integers(1, 6)), replace=False)
        cache.ensure(cells)
        assert cache.fields.shape[0] <= 5
        for cell in cells:
            f = cache.fields[cache.slot_of_cell[cell]].reshape(h + 2, w + 2)[1:-1, 1:-1]
            ref = bfs_distance(grid, divmod(int(cell), w))
            assert np.array_equal(np.where(ref == UNREACHABLE, -1, ref)[~grid], f[~grid])
            assert (f[grid] == -2).all()
    assert np.count_nonzero(cache.slot_of_cell >= 0) == 5


def test_a_goal_cell_that_comes_back_is_not_recomputed_until_evicted():
    grid = _grid(3)
    w = grid.shape[1]
    free = np.flatnonzero(~grid.ravel())
    cache = GoalFieldCache(grid, budget_bytes=3 * (grid.shape[0] + 2) * (w + 2) * 4)
    a, b, c, d = free[:4]
    cache.ensure(np.array([a, b]))
    cache.ensure(np.array([a]))          # hit
    assert cache.fields_computed == 2
    cache.ensure(np.array([c]))          # fills the third slot
    cache.ensure(np.array([d]))          # evicts the least recently used: b
    assert cache.slot_of_cell[b] == -1 and cache.slot_of_cell[a] >= 0
    assert cache.fields_computed == 4


def test_lifelong_tokens_are_the_same_with_fields_and_with_patches():
    from mapf_gpt_core.instances import generate_instance
    from mapf_gpt_core.lifelong import GoalGenerator, LifelongSimulator, lifelong_instance

    grid = _grid(4, side=24, density=0.25)
    inst = lifelong_instance(generate_instance(grid, 20, seed=4), GoalGenerator(4))
    sim = LifelongSimulator(inst, 80, keep_history=False)
    with_fields, with_patches = Tokenizer(grid), Tokenizer(grid, memory_budget_bytes=1)
    for tok in (with_fields, with_patches):
        tok.reset(inst.starts, inst.goals)
    assert with_fields._costtogo.fields is not None and with_patches._costtogo.fields is None
    rng = np.random.default_rng(5)
    last = np.full(20, -1)
    changes = 0
    while not sim.done:
        a = with_fields.update(sim.positions, sim.goals, last)
        b = with_patches.update(sim.positions, sim.goals, last)
        assert np.array_equal(a, b), sim.step_count
        bits = a[:, 130].astype(np.int64) - 50
        greedy = np.select([(bits & m) > 0 for m in (8, 4, 2, 1)], [1, 2, 3, 4], 0)
        last = np.where(rng.random(20) < 0.8, greedy, rng.integers(0, 5, 20))
        sim.step(last)
        changes += sim.arrived.size
    assert changes >= 10


def test_a_field_stopped_at_an_agent_is_exact_within_its_radius_and_completes():
    grid = _grid(6, side=30, density=0.2)
    h, w = grid.shape
    cache = GoalFieldCache(grid, budget_bytes=1 << 24)
    free = np.flatnonzero(~grid.ravel())
    goal, agent = free[0], free[40]
    ref = bfs_distance(grid, divmod(int(goal), w))
    cache.ensure(np.array([goal]), np.array([agent]))
    slot = cache.slot_of_cell[goal]
    f = cache.fields[slot].reshape(h + 2, w + 2)[1:-1, 1:-1]
    radius = cache.radius[slot]
    assert radius == ref.ravel()[agent] + 20
    near = (ref <= radius) & (ref != UNREACHABLE)
    assert np.array_equal(f[near], ref[near])
    assert (f[~near & ~grid] < 0).any()          # it did stop early
    cache.complete(np.array([goal]))
    f = cache.fields[slot].reshape(h + 2, w + 2)[1:-1, 1:-1]
    assert np.array_equal(np.where(ref == UNREACHABLE, -1, ref)[~grid], f[~grid])
