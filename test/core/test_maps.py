"""Map formats, generators, specs and connected components."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from mapf_gpt_core.distances import UNREACHABLE, bfs_distance
from mapf_gpt_core.maps import (POGEMA_MAZE_COMPONENTS, POGEMA_MAZE_GO_STRAIGHT, MapData,
                                connected_components, empty_grid, load_map, maze_grid,
                                parse_pogema_map, pogema_maze_grid, random_grid, read_movingai_map,
                                sample_pogema_maze_params, to_pogema_string, warehouse_map,
                                write_movingai_map, write_pogema_map)


def test_random_grid_is_pogemas_random_map(load_fixture):
    # The B cases are POGEMA random maps; the same (size, density, seed) must give the same grid.
    for case in load_fixture("pogema_soft_steps.jsonl"):
        cfg = case["pogema_grid_config"]
        if case["group"] != "random":
            continue
        expected = np.array([[ch == "1" for ch in row] for row in case["map"]])
        got = random_grid(cfg["height"], cfg["width"], cfg["density"], cfg["seed"])
        np.testing.assert_array_equal(got, expected, err_msg=case["case_id"])
        spec = f"random:{cfg['height']}x{cfg['width']}:{cfg['density']}"
        np.testing.assert_array_equal(load_map(spec, seed=cfg["seed"]).grid, expected)


def test_pogema_file_round_trip(tmp_path):
    md = load_map("warehouse:2x2")
    write_pogema_map(tmp_path / "w.txt", md)
    again = load_map(str(tmp_path / "w.txt"))
    for name in ("grid", "start_mask", "goal_mask"):
        np.testing.assert_array_equal(getattr(again, name), getattr(md, name))


def test_parse_pogema_map_masks_and_letters():
    md = parse_pogema_map("""
        .#@a
        $!.A
        b..B
    """)
    assert md.grid.tolist() == [[False, True, False, False], [False] * 4, [False] * 4]
    assert md.fixed_starts == {"a": (0, 3), "b": (2, 0)}
    assert md.fixed_goals == {"a": (1, 3), "b": (2, 3)}
    assert md.start_mask.tolist() == [[True, False, True, False], [False, False, True, False],
                                      [False, True, True, False]]
    assert md.goal_mask.tolist() == [[True, False, False, False], [True, False, True, False],
                                     [False, True, True, False]]
    # Round trip through the string form and a file, masks and letters included.
    again = parse_pogema_map(to_pogema_string(md))
    for name in ("grid", "start_mask", "goal_mask"):
        np.testing.assert_array_equal(getattr(again, name), getattr(md, name))
    for name in ("grid", "start_mask", "goal_mask"):
        np.testing.assert_array_equal(getattr(again, name), getattr(md, name))
    assert again.fixed_starts == md.fixed_starts and again.fixed_goals == md.fixed_goals


@pytest.mark.parametrize("text, message", [
    ("..\n...", "ragged map, row 1 has 3 cells"),
    ("..\n\n..", "blank line 1"),
    ("", "empty"),
    (".x\n..", "has a start .* but no goal 'X'"),
    (".X\n..", "has a goal .* but no start 'x'"),
    ("a.\naA", "second start"),
    (".?\n..", r"unknown character '\?' at row 0, col 1"),
])
def test_bad_pogema_maps(text, message):
    with pytest.raises(ValueError, match=message):
        parse_pogema_map(text)


def test_movingai_round_trip_and_characters(tmp_path):
    path = tmp_path / "m.map"
    path.write_text("type octile\nheight 3\nwidth 4\nmap\n.@OT\nWGS.\n....\n")
    md = read_movingai_map(path)
    assert md.grid.tolist() == [[False, True, True, True], [True, False, False, False], [False] * 4]
    out = tmp_path / "out.map"
    write_movingai_map(out, md.grid)
    np.testing.assert_array_equal(read_movingai_map(out).grid, md.grid)
    np.testing.assert_array_equal(load_map(str(out)).grid, md.grid)


@pytest.mark.parametrize("text, message", [
    ("type octile\nheight 2\nwidth 2\nmap\n..\n.\n", "ragged map, row 1 has 1 cells"),
    ("type octile\nheight 3\nwidth 2\nmap\n..\n..\n", "height 3 but the map has 2 rows"),
    ("type octile\nwidth 2\nmap\n..\n", "lacks its 'height'"),
    ("type octile\nheight 1\nwidth 2\nmap\n.x\n", "unknown MovingAI character 'x' at row 0, col 1"),
    ("type octile\nheight 1\nwidth 2\n..\n", "no 'map' line"),
])
def test_bad_movingai_maps(tmp_path, text, message):
    path = tmp_path / "bad.map"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        load_map(str(path))


def test_format_decided_by_header_not_characters(tmp_path):
    # '@' is a start-only free cell in POGEMA and an obstacle in MovingAI.
    pogema = tmp_path / "p.txt"
    pogema.write_text("@.\n.#\n")
    md = load_map(str(pogema))
    assert md.grid.tolist() == [[False, False], [False, True]]
    assert md.start_mask[0, 0] and not md.goal_mask[0, 0]
    movingai = tmp_path / "m.txt"
    movingai.write_text("type octile\nheight 2\nwidth 2\nmap\n@.\n..\n")
    assert load_map(str(movingai)).grid.tolist() == [[True, False], [False, False]]
    headerless = tmp_path / "h.map"
    headerless.write_text("@.\n..\n")
    with pytest.raises(ValueError, match="header"):
        load_map(str(headerless))


def test_unreadable_file(tmp_path):
    binary = tmp_path / "b.txt"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(ValueError, match="cannot read"):
        load_map(str(binary))
    with pytest.raises(ValueError, match="neither a generator"):
        load_map(str(tmp_path / "missing.map"))


def test_specs_and_defaults():
    assert load_map("empty:64x64").grid.shape == (64, 64) and not load_map("empty").grid.any()
    assert load_map("empty:5").grid.shape == (5, 5)
    assert load_map("random").grid.shape == (20, 20)
    r = load_map("random:40x30:0.3", seed=2).grid
    assert r.shape == (40, 30) and 0.2 < r.mean() < 0.4
    np.testing.assert_array_equal(r, load_map("random:40x30:0.3", seed=2).grid)
    assert not np.array_equal(r, load_map("random:40x30:0.3", seed=3).grid)
    assert load_map("maze:21x21").grid.shape == (21, 21)
    assert load_map("maze").grid.shape == (21, 21)
    assert load_map("warehouse").grid.shape == (33, 46)
    assert load_map("WAREHOUSE:2x3").grid.shape == (3 * 3 + 2 * 2, 12 + 18 + 2)


@pytest.mark.parametrize("spec, message", [
    ("random:20y20", "bad size '20y20'"),
    ("random:20x20:lots", "bad density 'lots'"),
    ("random:20x20:1.5", "density '1.5' must be in"),
    ("random:0x5", "must be positive"),
    ("maze:21x21:a", "bad density 'a'"),
    ("maze:21x21:1.5", "density must be in"),
    ("maze:21x21:0.5:0", "wall components must be a positive integer"),
    ("maze:21x21:0.5:2.5", "bad wall components '2.5'"),
    ("maze:21x21:0.5:2:x", "bad go_straight 'x'"),
    ("maze:21x21:0.5:2:1.2", "go_straight must be in"),
    ("maze:21x21:0.5:2:0.8:1", "too many fields"),
    ("perfect-maze:21x21:a", "bad corridor width 'a'"),
    ("perfect-maze:2x2:3:1", "too small"),
    ("maze:2x2:3:1", "too small"),   # the older corridor form still names its problem
    ("empty:4x4:9", "too many fields"),
    ("warehouse:axb", "bad shelf layout 'axb'"),
    ("", "non-empty"),
])
def test_bad_specs_name_the_bad_part(spec, message):
    with pytest.raises(ValueError, match=message):
        load_map(spec)


@settings(max_examples=30, deadline=None)
@given(st.integers(3, 40), st.integers(3, 40), st.integers(1, 3), st.integers(1, 2), st.integers(0, 10**6),
       st.sampled_from([0.0, 0.2, 1.0]))
def test_maze_is_connected_and_deterministic(h, w, corridor, wall, seed, loops):
    if (h + wall) // (corridor + wall) < 1 or (w + wall) // (corridor + wall) < 1:
        return
    g = maze_grid(h, w, corridor, wall, seed, loops)
    np.testing.assert_array_equal(g, maze_grid(h, w, corridor, wall, seed, loops))
    assert g.shape == (h, w)
    labels, count = connected_components(g)
    assert count == 1
    assert g[0, 0] == False  # noqa: E712  (rooms start at the corner)


def test_maze_loops_open_walls():
    perfect = maze_grid(41, 41, seed=3)
    loopy = maze_grid(41, 41, seed=3, loops=0.5)
    # Loops only remove walls, never add them; a perfect maze of R rooms has R - 1 openings.
    assert (loopy <= perfect).all() and loopy.sum() < perfect.sum()
    rooms = 21 * 21
    assert (~perfect).sum() == rooms + (rooms - 1)
    np.testing.assert_array_equal(load_map("perfect-maze:41x41:1:1:0.5", seed=3).grid, loopy)
    np.testing.assert_array_equal(load_map("perfect-maze:41x41", seed=3).grid, perfect)
    # the older spelling, a bare integer corridor width after maze:, keeps its maze
    np.testing.assert_array_equal(load_map("maze:41x41:1:1:0.5", seed=3).grid, loopy)
    np.testing.assert_array_equal(load_map("maze:21x21:2:1", seed=4).grid, maze_grid(21, 21, 2, 1, 4))
    with pytest.raises(ValueError, match="bad loop fraction 'x'"):
        load_map("perfect-maze:41x41:1:1:x")


def test_maze_corridor_widths():
    g = maze_grid(23, 23, corridor_width=2, wall_width=1, seed=5)
    # Room (0, 0) is a free 2x2 block.
    assert not g[:2, :2].any()
    # Wall intersections between rooms are always obstacles.
    assert g[2::3, 2::3].all()


def test_warehouse_shape_and_masks():
    md = warehouse_map()
    assert isinstance(md, MapData) and md.grid.shape == (33, 46)
    g = md.grid
    # Goals only on free cells touching a shelf from above or below.
    rows, cols = np.nonzero(md.goal_mask)
    assert rows.size > 0 and not g[rows, cols].any()
    above = np.zeros_like(g)
    above[:-1] = g[1:]
    below = np.zeros_like(g)
    below[1:] = g[:-1]
    assert (above | below)[rows, cols].all()
    # Starts only in the side bands.
    rows, cols = np.nonzero(md.start_mask)
    assert ((cols < 5) | (cols >= 41)).all() and rows.size == 2 * 5 * 33
    assert connected_components(g)[1] == 1


def test_connected_components_match_bfs():
    for seed in range(5):
        g = random_grid(15, 17, 0.35, seed)
        labels, count = connected_components(g)
        assert labels.dtype == np.int32 and (labels[g] == -1).all()
        assert set(np.unique(labels[~g])) == set(range(count))
        free = np.argwhere(~g)
        src = free[0]
        reach = bfs_distance(g, src) != UNREACHABLE
        np.testing.assert_array_equal(reach, labels == labels[tuple(src)])
    labels, count = connected_components(np.array([[0, 1, 0], [1, 1, 0], [0, 0, 0]], bool))
    assert count == 2 and labels.tolist() == [[0, -1, 1], [-1, -1, 1], [1, 1, 1]]


def test_empty_grid_and_pogema_string():
    g = empty_grid(2, 3)
    g[1, 2] = True
    assert to_pogema_string(g) == "...\n..#"
    np.testing.assert_array_equal(parse_pogema_map(to_pogema_string(g)).grid, g)


# ---------------------------------------------------------------------------------------------
# POGEMA-toolbox-style mazes

# Reference output of pogema-toolbox 0.1.1, MazeGenerator.generate_maze(width, height,
# obstacle_density, wall_components, go_straight, seed), '#' = wall.
TOOLBOX_MAZES = [
    (dict(height=9, width=11, obstacle_density=0.6, wall_components=3, go_straight=0.8, seed=7),
     "...........|##.###.###.|.....#.....|...#.#.###.|...#.#.#...|...#.#.#.#.|.........#.|"
     ".###.#...#.|..........."),
    (dict(height=13, width=7, obstacle_density=1.0, wall_components=6, go_straight=0.75, seed=123),
     ".......|.#.###.|.#.....|.#.###.|.#.#...|.###.#.|.....#.|######.|.......|.#.###.|.#.#...|"
     ".###...|......."),
]


@pytest.mark.parametrize("kwargs, expected", TOOLBOX_MAZES)
def test_pogema_maze_matches_the_toolbox_draw_for_draw(kwargs, expected):
    want = np.array([[ch == "#" for ch in row] for row in expected.split("|")])
    np.testing.assert_array_equal(pogema_maze_grid(**kwargs), want)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 40), st.integers(1, 40), st.floats(0, 1), st.integers(1, 8),
       st.floats(0.75, 0.85), st.integers(0, 10**6))
def test_pogema_maze_shape_lattice_connectivity(h, w, density, components, go_straight, seed):
    g = pogema_maze_grid(h, w, density, components, go_straight, seed)
    np.testing.assert_array_equal(g, pogema_maze_grid(h, w, density, components, go_straight, seed))
    assert g.shape == (h, w) and g.dtype == bool
    # walls only on joints (odd, odd) and the segments between them: (even, even) stays free
    assert not g[::2, ::2].any()
    # an even size is the odd maze one smaller plus a free last row / column
    if h % 2 == 0:
        assert not g[-1].any()
    if w % 2 == 0:
        assert not g[:, -1].any()
    # growth never closes a wall loop, so all free cells are one component
    assert connected_components(g)[1] == 1


def test_pogema_maze_density_is_honoured():
    def wall_share(density, components=4):
        return np.mean([pogema_maze_grid(21, 21, density, components, 0.8, s).mean() for s in range(10)])
    assert not pogema_maze_grid(21, 21, 0.0, 4, 0.8, 0).any()
    shares = [wall_share(d) for d in (0.05, 0.2, 0.5, 1.0)]
    assert all(a < b for a, b in zip(shares, shares[1:])), shares
    assert 0.05 < shares[0] < 0.15 and 0.3 < shares[-1] < 0.5, shares
    # walls are at most 1 + 2 * components cells each: the budget bounds the wall count
    g = pogema_maze_grid(21, 21, 0.1, 2, 0.8, 3)
    assert g.sum() <= int(23 * 23 * 0.1 // 2) * 5


def test_pogema_maze_differs_by_seed_and_goes_straight():
    a, b = pogema_maze_grid(21, 21, 0.5, 4, 0.8, 1), pogema_maze_grid(21, 21, 0.5, 4, 0.8, 2)
    assert not np.array_equal(a, b)
    # go_straight = 1 keeps every wall on one line: no wall joint turns a corner
    g = pogema_maze_grid(41, 41, 0.05, 8, 1.0, 5)
    padded = np.pad(g, 1, constant_values=False)
    joints = padded[2:-1:2, 2:-1:2]
    vertical = padded[1:-2:2, 2:-1:2] | padded[3::2, 2:-1:2]
    horizontal = padded[2:-1:2, 1:-2:2] | padded[2:-1:2, 3::2]
    assert (joints & vertical & horizontal).sum() < (joints & (vertical ^ horizontal)).sum()


def test_maze_spec_samples_toolbox_ranges_from_the_seed():
    seen = set()
    for seed in range(30):
        p = sample_pogema_maze_params(seed)
        assert p == sample_pogema_maze_params(seed)
        assert 0.0 <= p["obstacle_density"] <= 1.0
        assert POGEMA_MAZE_COMPONENTS[0] <= p["wall_components"] <= POGEMA_MAZE_COMPONENTS[1]
        assert POGEMA_MAZE_GO_STRAIGHT[0] <= p["go_straight"] <= POGEMA_MAZE_GO_STRAIGHT[1]
        seen.add(p["wall_components"])
        md = load_map("maze:21x21", seed=seed)
        np.testing.assert_array_equal(md.grid, pogema_maze_grid(21, 21, seed=seed, **p))
    assert len(seen) >= 5
    # fields given in the spec replace the sampled ones, left to right
    p = sample_pogema_maze_params(9)
    np.testing.assert_array_equal(load_map("maze:15x17:0.3", seed=9).grid,
                                  pogema_maze_grid(15, 17, 0.3, p["wall_components"], p["go_straight"], 9))
    np.testing.assert_array_equal(load_map("MAZE:15x17:0.3:2:0.8", seed=9).grid,
                                  pogema_maze_grid(15, 17, 0.3, 2, 0.8, 9))
    assert load_map("maze:20x24:0", seed=1).grid.shape == (20, 24)
    assert not load_map("maze:20x24:0", seed=1).grid.any()   # "0" is a density, not a corridor
    assert load_map("maze").grid.shape == (21, 21)


def test_bad_pogema_maze_arguments():
    for kwargs, message in ((dict(obstacle_density=-0.1), "obstacle density"),
                            (dict(wall_components=0), "wall components"),
                            (dict(go_straight=1.5), "go_straight"), (dict(height=0), "height")):
        with pytest.raises(ValueError, match=message):
            pogema_maze_grid(**kwargs)
