"""Instances: validation, vectorized sampling (masks, letters, distance limit), .scen I/O."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from mapf_gpt_core.distances import bfs_distance
from mapf_gpt_core.instances import (Instance, generate_instance, make_instance, pair_distances,
                                     read_scen, write_scen)
from mapf_gpt_core.maps import connected_components, load_map, parse_pogema_map, write_movingai_map


def _check_valid(inst, md=None):
    g = inst.grid
    s, t = inst.starts, inst.goals
    assert s.dtype == np.int64 and s.shape == t.shape
    assert len({tuple(p) for p in s.tolist()}) == len(s)
    assert len({tuple(p) for p in t.tolist()}) == len(t)
    assert not g[s[:, 0], s[:, 1]].any() and not g[t[:, 0], t[:, 1]].any()
    labels, _ = connected_components(g)
    assert (labels[s[:, 0], s[:, 1]] == labels[t[:, 0], t[:, 1]]).all()
    if md is not None:
        fixed = len(md.fixed_starts)
        assert md.start_mask[s[fixed:, 0], s[fixed:, 1]].all()
        assert md.goal_mask[t[fixed:, 0], t[fixed:, 1]].all()


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(["random:16x16:0.3", "random:9x23:0.1", "maze:15x15", "warehouse", "empty:6x6"]),
       st.integers(1, 30), st.integers(0, 10**6), st.sampled_from([None, 1, 3, 10]))
def test_generated_instances_are_valid(spec, n, seed, max_distance):
    md = load_map(spec, seed)
    try:
        inst = generate_instance(md, n, seed, max_distance=max_distance)
    except ValueError as e:
        assert "cannot place" in str(e)
        return
    _check_valid(inst, md)
    assert inst.num_agents == n
    assert not (inst.starts == inst.goals).all(1).any()
    if max_distance is not None:
        d = pair_distances(inst.grid, inst.starts, inst.goals)
        assert ((d >= 1) & (d <= max_distance)).all()
    again = generate_instance(md, n, seed, max_distance=max_distance)
    np.testing.assert_array_equal(again.starts, inst.starts)
    np.testing.assert_array_equal(again.goals, inst.goals)


def test_unmasked_instances_are_pogemas(load_fixture):
    # The B cases' starts and goals are POGEMA's own placement for (size, density, agents, seed).
    for case in load_fixture("pogema_soft_steps.jsonl"):
        if case["group"] != "random":
            continue
        cfg = case["pogema_grid_config"]
        inst = make_instance(f"random:{cfg['height']}x{cfg['width']}:{cfg['density']}", case["num_agents"], cfg["seed"])
        assert inst.starts.tolist() == case["starts"], case["case_id"]
        assert inst.goals.tolist() == case["goals"], case["case_id"]


@pytest.mark.parametrize("spec", ["random:20x20:0.3", "maze:31x31:1:1:0.1", "warehouse"])
def test_pair_distances_are_bfs_distances(spec):
    inst = make_instance(spec, 40, 4)
    d = pair_distances(inst.grid, inst.starts, inst.goals)
    for i in range(40):
        assert d[i] == bfs_distance(inst.grid, inst.goals[i])[tuple(inst.starts[i])]
    limited = pair_distances(inst.grid, inst.starts, inst.goals, limit=12)
    np.testing.assert_array_equal(limited, np.where(d <= 12, d, -1))
    # Unreachable pairs are -1.
    walled = np.zeros((3, 3), bool)
    walled[:, 1] = True
    assert pair_distances(walled, [[0, 0], [0, 0]], [[0, 2], [2, 0]]).tolist() == [-1, 2]


def test_distance_limit_on_obstacle_maps_uses_bfs_not_manhattan():
    # A wall with one gap: cells just across the wall are 2 apart by Manhattan but far by BFS.
    md = parse_pogema_map("\n".join(["." * 9] + ["####.####"] + ["." * 9] * 2))
    for seed in range(10):
        inst = generate_instance(md, 6, seed, max_distance=3)
        d = pair_distances(inst.grid, inst.starts, inst.goals)
        assert (d <= 3).all() and (d >= 1).all()


def test_fixed_letters_come_first_and_masks_hold():
    md = parse_pogema_map("""
        a..$$
        .#.$$
        @@.B.
        @@.bA
    """)
    inst = generate_instance(md, 5, seed=3)
    assert inst.starts[:2].tolist() == [[0, 0], [3, 3]]
    assert inst.goals[:2].tolist() == [[3, 4], [2, 3]]
    _check_valid(inst, md)
    # Random agents avoid the letters' cells.
    fixed = {(0, 0), (3, 3), (3, 4), (2, 3)}
    assert not fixed & {tuple(p) for p in inst.starts[2:].tolist() + inst.goals[2:].tolist()}


def test_warehouse_starts_on_edges_goals_at_shelves():
    md = load_map("warehouse")
    inst = generate_instance(md, 128, seed=1)
    _check_valid(inst, md)
    cols = inst.starts[:, 1]
    assert ((cols < 5) | (cols >= 41)).all()


def test_too_many_agents_is_a_clear_error():
    with pytest.raises(ValueError, match="cannot place 10 agents"):
        generate_instance(load_map("empty:3x3"), 10, 0)
    with pytest.raises(ValueError, match="num_agents must be a positive integer"):
        generate_instance(load_map("empty:3x3"), 0, 0)
    with pytest.raises(ValueError, match="max_distance must be >= 1"):
        generate_instance(load_map("empty:3x3"), 1, 0, max_distance=0)


def test_million_agents_on_empty_2048():
    inst = make_instance("empty:2048x2048", 1_000_000, seed=0, max_distance=64)
    s, g = inst.starts, inst.goals
    assert s.shape == (1_000_000, 2)
    manhattan = np.abs(s - g).sum(1)
    assert manhattan.min() >= 1 and manhattan.max() <= 64
    flat_s = s[:, 0] * 2048 + s[:, 1]
    flat_g = g[:, 0] * 2048 + g[:, 1]
    assert np.bincount(flat_s).max() == 1 and np.bincount(flat_g).max() == 1


@pytest.mark.parametrize("starts, goals, message", [
    ([[0, 0], [0, 0]], [[2, 2], [2, 0]], r"agents 0 and 1 share the start \(0, 0\)"),
    ([[0, 0], [2, 0]], [[2, 2], [2, 2]], "share the goal"),
    ([[0, 0], [1, 1]], [[2, 2], [2, 0]], r"agent 1: start \(1, 1\) is an obstacle"),
    ([[0, 0]], [[3, 0]], r"agent 0: goal \(3, 0\) is off the 3x3 map"),
    ([[0, 0]], [[0, 2]], r"agent 0: goal \(0, 2\) is not reachable from start \(0, 0\)"),
])
def test_instance_validation(starts, goals, message):
    grid = np.array([[0, 1, 0], [0, 1, 1], [0, 0, 0]], bool)
    grid[0, 2] = False
    with pytest.raises(ValueError, match=message):
        Instance(grid, starts, goals)


def test_scen_round_trip_and_first_n(tmp_path):
    inst = make_instance("random:24x31:0.2", 20, 7)
    write_movingai_map(tmp_path / "m.map", inst.grid)
    write_scen(tmp_path / "m.scen", inst, "m.map")
    text = (tmp_path / "m.scen").read_text().splitlines()
    assert text[0] == "version 1"
    # Columns: bucket, map, width, height, start_x (col), start_y (row), goal_x, goal_y, optimal.
    first = text[1].split("\t")
    assert first[1:4] == ["m.map", "31", "24"]
    assert [int(v) for v in first[4:8]] == [inst.starts[0, 1], inst.starts[0, 0], inst.goals[0, 1], inst.goals[0, 0]]
    data = read_scen(tmp_path / "m.scen")
    np.testing.assert_array_equal(data.starts, inst.starts)
    np.testing.assert_array_equal(data.goals, inst.goals)
    np.testing.assert_array_equal(data.optimal, pair_distances(inst.grid, inst.starts, inst.goals))
    assert data.map_file == "m.map" and (data.map_width, data.map_height) == (31, 24)
    first5 = make_instance(None, 5, 0, scen=tmp_path / "m.scen")
    np.testing.assert_array_equal(first5.starts, inst.starts[:5])
    np.testing.assert_array_equal(first5.grid, inst.grid)
    explicit = make_instance(str(tmp_path / "m.map"), 20, 0, scen=tmp_path / "m.scen")
    np.testing.assert_array_equal(explicit.goals, inst.goals)


def test_bad_scens(tmp_path):
    path = tmp_path / "s.scen"
    path.write_text("version 1\n0\tm.map\t4\t4\t0\t0\t1\t1\t2\n")
    with pytest.raises(ValueError, match="only 1"):
        read_scen(path, 2)
    path.write_text("version 1\n0\tm.map\t4\t4\t0\t0\t1\n")
    with pytest.raises(ValueError, match=r"s.scen:2: expected 9 columns"):
        read_scen(path)
    path.write_text("version 1\n0\tm.map\t4\t4\t0\tx\t1\t1\t2\n")
    with pytest.raises(ValueError, match="non-numeric"):
        read_scen(path)
    path.write_text("version 1\n0\tm.map\t4\t4\t0\t0\t1\t1\t2\n")
    with pytest.raises(ValueError, match=r"for a 4x4 .* map but the map is 5x5"):
        make_instance("empty:5x5", 1, 0, scen=path)
    with pytest.raises(ValueError, match="cannot read scen"):
        read_scen(tmp_path / "missing.scen")
    with pytest.raises(ValueError, match="names map 'm.map', not found beside it"):
        make_instance(None, 1, 0, scen=path)
