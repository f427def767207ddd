"""MAPF-GPT tokenizer: exact replay of the reference fixtures, plus properties and errors."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mapf_gpt_core.costtogo import CostToGo
from mapf_gpt_core.distances import UNREACHABLE, bfs_distance
from mapf_gpt_core.tokenizer import NUM_TOKENS, VOCAB_SIZE, Tokenizer, decode

FIXTURE = "mapfgpt_tokenizer_golden.jsonl"
PAD = 5


def _unpadded_grid(case) -> np.ndarray:
    grid = np.array([[ch == "1" for ch in row] for row in case["grid"]], dtype=bool)
    return grid[PAD:-PAD, PAD:-PAD]


def _replay(case, **kwargs):
    tok = Tokenizer(_unpadded_grid(case), **kwargs)
    first = case["steps"][0]
    tok.reset(np.array(first["positions"]) - PAD, np.array(first["goals"]) - PAD)
    for step in case["steps"]:
        tokens = tok.update(np.array(step["positions"]) - PAD, np.array(step["goals"]) - PAD,
                            np.array(step["actions"]))
        yield step, tokens


def _case_ids(load):
    return [c["case_id"] for c in load(FIXTURE)]


@pytest.mark.parametrize("group", ["small_random", "large_random", "at_goal", "unreachable",
                                   "goal_change", "neighbour_ties", "agents_radius"])
def test_fixture_replay_is_exact(load_fixture, group):
    cases = [c for c in load_fixture(FIXTURE) if c["group"] == group]
    assert cases, f"no fixture cases in group {group}"
    for case in cases:
        for step, tokens in _replay(case):
            expected = np.array(step["tokens"], dtype=np.uint8)
            assert tokens.dtype == np.uint8 and tokens.shape == (case["num_agents"], NUM_TOKENS)
            if not np.array_equal(tokens, expected):
                agent, pos = np.argwhere(tokens != expected)[0]
                pytest.fail(f"{case['case_id']} t={step['t']} agent {agent} token {pos}: "
                            f"got {tokens[agent, pos]}, expected {expected[agent, pos]}")


@pytest.mark.parametrize("budget, groups", [
    (1, ("goal_change", "unreachable", "at_goal")),
    (60_000, ("large_random", "goal_change", "unreachable")),
])
def test_fixture_tokens_do_not_depend_on_memory_budget(load_fixture, budget, groups):
    # 1 or 5 patch slots: agents take turns, patches are evicted and recomputed every step
    for case in load_fixture(FIXTURE):
        if case["group"] not in groups:
            continue
        for step, tokens in _replay(case, memory_budget_bytes=budget):
            assert np.array_equal(tokens, np.array(step["tokens"], dtype=np.uint8)), \
                f"{case['case_id']} t={step['t']} differs with a one-slot memory budget"


# --- an independent, slow re-derivation of the observation from the stated rules ----------

def _reference_window(grid, pos, goal):
    """Window tokens and greedy bits of one agent from a full-map BFS field."""
    field = np.pad(bfs_distance(grid, goal).astype(np.int64), 6, constant_values=UNREACHABLE)
    r, c = pos[0] + 6, pos[1] + 6
    win = field[r - 5:r + 6, c - 5:c + 6]
    defined = win != UNREACHABLE
    m = field[r, c]
    if m == UNREACHABLE:
        values = np.where(defined, 42, 41)
        return list(values.ravel()), 0
    v = win - m
    values = np.where(v > 20, 43, np.where(v < -20, 42, v + 20))
    values = np.where(defined, values, 41)
    bits = 0
    for bit, (dr, dc) in zip((8, 4, 2, 1), ((-1, 0), (1, 0), (0, -1), (0, 1))):
        if field[r + dr, c + dc] < m:  # UNREACHABLE is never smaller
            bits |= bit
    return list(values.ravel()), bits


def _reference_tokens(grid, positions, goals, history, rows=None):
    """Observations of the agents in `rows` (default all) by the stated rules."""
    n = len(positions)
    rows = range(n) if rows is None else rows
    cache = {}

    def window(j):
        if j not in cache:
            cache[j] = _reference_window(grid, positions[j], goals[j])
        return cache[j]

    out = np.full((len(rows), NUM_TOKENS), 66, dtype=np.uint8)
    for row, i in enumerate(rows):
        out[row, :121] = window(i)[0]
        rel = positions - positions[i]
        near = np.flatnonzero(np.abs(rel).max(axis=1) <= 5)
        near = sorted(near, key=lambda j: (np.abs(rel[j]).sum(), j))[:13]
        for b, j in enumerate(near):
            goal_rel = np.clip(goals[j] - positions[i], -20, 20)
            block = [rel[j][0] + 20, rel[j][1] + 20, goal_rel[0] + 20, goal_rel[1] + 20]
            out[row, 121 + 10 * b:131 + 10 * b] = block + list(history[j]) + [50 + window(j)[1]]
    return out


def _random_walk_episode(grid, n, steps, rng):
    """Positions on distinct free cells moving like POGEMA agents (no two on one cell)."""
    free = np.argwhere(~grid)
    n = min(n, len(free))
    pos = free[rng.choice(len(free), n, replace=False)]
    goals = free[rng.integers(0, len(free), n)]
    yield pos.copy(), goals.copy(), np.full(n, -1)
    moves = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]])
    for _ in range(steps):
        actions = rng.integers(0, 5, n)
        occupied = {tuple(p) for p in pos}
        for i in rng.permutation(n):
            target = pos[i] + moves[actions[i]]
            if (0 <= target[0] < grid.shape[0] and 0 <= target[1] < grid.shape[1]
                    and not grid[tuple(target)] and tuple(target) not in occupied):
                occupied.discard(tuple(pos[i]))
                occupied.add(tuple(target))
                pos[i] = target
        if rng.random() < 0.3:  # goals may change between steps
            k = rng.integers(0, n)
            goals[k] = free[rng.integers(0, len(free))]
        yield pos.copy(), goals.copy(), actions


def _walled_grid(rng, h, w, density):
    if rng.random() < 0.3 and h > 6 and w > 6:
        return _corridor_maze(rng, h, w)
    grid = rng.random((h, w)) < density
    if rng.random() < 0.5:  # a wall with a few gaps forces detours and unreachable regions
        col = int(rng.integers(0, w))
        grid[:, col] = True
        grid[rng.integers(0, h, 2), col] = rng.random() < 0.5
    return grid


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31), h=st.integers(1, 70), w=st.integers(1, 70),
       density=st.floats(0.0, 0.45), n=st.integers(1, 40),
       budget=st.sampled_from([None, 1, 200_000]))
def test_matches_reference_rules_on_random_episodes(seed, h, w, density, n, budget):
    rng = np.random.default_rng(seed)
    grid = _walled_grid(rng, h, w, density)
    if grid.all():
        grid[0, 0] = False
    tok = Tokenizer(grid, memory_budget_bytes=budget)
    history = None
    for t, (pos, goals, actions) in enumerate(_random_walk_episode(grid, n, 4, rng)):
        if t == 0:
            tok.reset(pos, goals)
            history = np.full((len(pos), 5), 44)
        history = np.concatenate([history[:, 1:], (actions + 45)[:, None]], axis=1)
        tokens = tok.update(pos, goals, actions)
        expected = _reference_tokens(grid, pos, goals, history)
        assert np.array_equal(tokens, expected), f"step {t}: first diff at " \
            f"{np.argwhere(tokens != expected)[0]}"
        assert tokens.max() < VOCAB_SIZE
        assert np.all(tokens[:, 251:] == 66)
        # the observer is always block 0, at (0, 0) relative position
        assert np.all(tokens[:, 121:123] == 20)
        for i in range(len(pos)):
            rows = tokens[i, 121:251].reshape(13, 10)
            used = ~np.all(rows == 66, axis=1)
            count = int(used.sum())
            assert np.all(used[:count]), "padding blocks only after the used ones"
            rel = rows[:count, :2].astype(int) - 20
            manhattan = np.abs(rel).sum(axis=1)
            assert np.all(np.diff(manhattan) >= 0), "neighbours sorted by Manhattan distance"
            in_square = int((np.abs(pos - pos[i]).max(axis=1) <= 5).sum())
            assert count == min(13, in_square)


def _corridor_maze(rng, h, w):
    """Long walls with few gaps: distances far above Manhattan, many detours leave any box."""
    grid = rng.random((h, w)) < 0.15
    for r in range(3, h, 6):
        grid[r, :] = rng.random(w) < 0.9
    for c in range(3, w, 6):
        grid[:, c] |= rng.random(h) < 0.5
    return grid


@pytest.mark.parametrize("seed", range(40))
def test_costtogo_patches_exact_with_tiny_patches_on_mazes(seed):
    # tiny patches and margins force uncertified cells, box growth and recomputation; without
    # the exit-path certificate several of these seeds give wrong distances
    rng = np.random.default_rng(seed)
    grid = _corridor_maze(rng, 48, 56)
    ctg = CostToGo(grid, memory_budget_bytes=int(rng.choice([1, 10**6])),
                   patch_slack=int(rng.integers(0, 7)), first_margin=int(rng.integers(1, 5)))
    ctg.reset(12)
    for pos, goals, _ in _random_walk_episode(grid, 12, 5, rng):
        out = np.zeros((len(pos), NUM_TOKENS), dtype=np.uint8)
        bits = np.zeros(len(pos), dtype=np.uint8)
        ctg.fill(pos, goals, out, bits)
        for i in range(len(pos)):
            window, expected_bits = _reference_window(grid, pos[i], goals[i])
            assert list(out[i, :121]) == window, f"agent {i} at {pos[i]} goal {goals[i]}"
            assert bits[i] == expected_bits


def test_manhattan_mode_on_empty_map_matches_bfs():
    grid = np.zeros((40, 33), dtype=bool)
    rng = np.random.default_rng(3)
    pos = np.stack([rng.integers(0, 40, 30), rng.integers(0, 33, 30)], axis=1)
    pos = np.unique(pos, axis=0)
    goals = np.stack([rng.integers(0, 40, len(pos)), rng.integers(0, 33, len(pos))], axis=1)
    tok = Tokenizer(grid)
    tok.reset(pos, goals)
    tokens = tok.update(pos, goals, np.full(len(pos), -1))
    history = np.full((len(pos), 5), 44)
    assert np.array_equal(tokens, _reference_tokens(grid, pos, goals, history))


# --- errors and decode -----------------------------------------------------------------------

def _small():
    grid = np.zeros((6, 7), dtype=bool)
    grid[2, 3] = True
    tok = Tokenizer(grid)
    tok.reset([[0, 0], [5, 6]], [[5, 6], [0, 0]])
    return tok


@pytest.mark.parametrize("positions, goals, actions, message", [
    ([[0, 0], [6, 0]], [[5, 6], [0, 0]], [-1, -1], "off the"),
    ([[0, 0], [2, 3]], [[5, 6], [0, 0]], [-1, -1], "obstacle"),
    ([[0, 0], [0, 0]], [[5, 6], [0, 0]], [-1, -1], "shared"),
    ([[0, 0], [0, -1]], [[5, 6], [0, 0]], [-1, -1], "off the"),
    ([[0, 0]], [[5, 6], [0, 0]], [-1, -1], "rows"),
    ([[0, 0], [5, 6]], [[5, 6]], [-1, -1], "rows"),
    ([[0, 0], [5, 6]], [[5, 6], [0, 0]], [-1], "actions"),
    ([[0, 0], [5, 6]], [[5, 6], [0, 0]], [0, 5], "action code"),
    ([[0, 0], [5, 6]], [[5, 6], [0, 0]], [-2, 0], "action code"),
    ([[0, 0], [5, 6]], [[2, 3], [0, 0]], [0, 0], "goals"),
    ([[0, 0], [5, 6]], [[5, 7], [0, 0]], [0, 0], "goals"),
])
def test_bad_input_raises_value_error_naming_the_problem(positions, goals, actions, message):
    tok = _small()
    with pytest.raises(ValueError, match=message):
        tok.update(np.array(positions), np.array(goals), np.array(actions))
    # a failed call leaves the tokenizer usable
    tokens = tok.update(np.array([[0, 0], [5, 6]]), np.array([[5, 6], [0, 0]]), np.array([0, 0]))
    assert tokens.shape == (2, NUM_TOKENS)


def test_update_before_reset_and_bad_reset():
    tok = Tokenizer(np.zeros((3, 3), dtype=bool))
    with pytest.raises(ValueError, match="reset"):
        tok.update(np.zeros((1, 2), int), np.zeros((1, 2), int), np.array([-1]))
    with pytest.raises(ValueError, match="shape"):
        tok.reset(np.zeros((2, 3), int), np.zeros((2, 2), int))
    with pytest.raises(ValueError, match="grid"):
        Tokenizer(np.zeros((0, 3), dtype=bool))


def test_history_and_decode_roundtrip():
    tok = _small()
    pos, goals = np.array([[0, 0], [5, 6]]), np.array([[5, 6], [0, 0]])
    tok.update(pos, goals, np.array([-1, -1]))
    for a in ([2, 0], [4, 1], [0, 3]):
        tokens = tok.update(pos, goals, np.array(a))
    obs = decode(tokens[0])
    assert obs["cost_to_go"].shape == (11, 11) and obs["cost_to_go"][5, 5] == 0
    assert obs["cost_to_go"][0, 0] == -80  # off the map
    me = obs["agents"][0]
    assert (me["dr"], me["dc"], me["goal_dr"], me["goal_dc"]) == (0, 0, 5, 6)
    assert me["history"] == "nndrw"
    assert me["next"] == {"up": False, "down": True, "left": False, "right": True}
    assert len(obs["agents"]) == 1  # the other agent is 5+6 cells away, outside the square
    assert decode(tokens[1])["agents"][0]["history"] == "nnwul"
    with pytest.raises(ValueError):
        decode(tokens[0][:10])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reset_with_history_resumes_an_episode_bit_for_bit(seed):
    # a resumed tokenizer (reset with the actions already given) sees what one that made every
    # update sees, at any step, with any memory budget: DDG and DAgger rely on this
    rng = np.random.default_rng(seed)
    grid = _walled_grid(rng, 14, 17, 0.2)
    episode = list(_random_walk_episode(grid, 9, 12, rng))
    full = Tokenizer(grid)
    full.reset(episode[0][0], episode[0][1])
    resumed = Tokenizer(grid, memory_budget_bytes=1 << 16)
    given = []
    for t, (pos, goals, actions) in enumerate(episode):
        expected = full.update(pos, goals, actions)
        resumed.reset(episode[0][0], episode[0][1],
                      history=np.array(given, np.int64).T.reshape(len(pos), t))
        np.testing.assert_array_equal(resumed.update(pos, goals, actions), expected, err_msg=f"step {t}")
        given.append(actions)


def test_reset_history_bad_input_names_the_problem():
    tok = _small()
    pos, goals = np.array([[0, 0], [5, 6]]), np.array([[5, 6], [0, 0]])
    with pytest.raises(ValueError, match="history must have shape"):
        tok.reset(pos, goals, history=np.zeros((3, 2), int))
    with pytest.raises(ValueError, match="action codes"):
        tok.reset(pos, goals, history=np.full((2, 2), 7))


def test_parallel_kernels_match_serial_kernels(monkeypatch):
    # many agents take the parallel (prange) kernels; the same episode forced serial must agree
    rng = np.random.default_rng(11)
    grid = rng.random((90, 100)) < 0.2
    episode = list(_random_walk_episode(grid, 5000, 2, rng))

    def run():
        tok = Tokenizer(grid)
        tok.reset(episode[0][0], episode[0][1])
        return [tok.update(p, g, a) for p, g, a in episode]

    parallel = run()
    import mapf_gpt_core.costtogo as costtogo_module
    import mapf_gpt_core.tokenizer as tokenizer_module
    monkeypatch.setattr(costtogo_module, "PARALLEL_MIN_AGENTS", 10**9)
    monkeypatch.setattr(tokenizer_module, "PARALLEL_MIN_AGENTS", 10**9)
    serial = run()
    for t, (a, b) in enumerate(zip(parallel, serial)):
        assert np.array_equal(a, b), f"step {t}"
    pos, goals, _ = episode[-1]
    history = np.full((len(pos), 5), 44)
    for _, _, actions in episode:
        history = np.concatenate([history[:, 1:], (actions + 45)[:, None]], axis=1)
    sample = rng.choice(len(pos), 40, replace=False)
    expected = _reference_tokens(grid, pos, goals, history, rows=sample)
    assert np.array_equal(parallel[-1][sample], expected)
