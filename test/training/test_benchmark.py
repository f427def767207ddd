"""`mapf-gpt benchmark`: the POGEMA protocol's instances, the results file, resume, views."""
import argparse
import csv
from collections import deque

import numpy as np
import pytest

from mapf_gpt_core.cli import run_main
from training import benchmark as bm
from training import benchmark_suites as suites
from training import benchmark_views as views


def _args(*argv):
    p = argparse.ArgumentParser()
    bm.add_arguments(p)
    return p.parse_args(list(argv))


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# ---------------------------------------------------------------------------------------------
# Instances: POGEMA's placement rules

def _pogema_pairing(grid, n, seed):
    """Independent version of POGEMA's rule for unmarked maps, written as a plain loop: the
    free cells in row-major order, shuffled as a Python list by default_rng(seed); walking
    them, a cell is the goal of the agent waiting in its component, else a new start while
    its component still has two unvisited cells and agents are missing."""
    h, w = grid.shape
    comp = -np.ones((h, w), int)
    sizes = []
    for r in range(h):
        for c in range(w):
            if grid[r, c] or comp[r, c] >= 0:
                continue
            comp[r, c] = len(sizes)
            q, size = deque([(r, c)]), 1
            while q:
                a, b = q.popleft()
                for da, db in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    x, y = a + da, b + db
                    if 0 <= x < h and 0 <= y < w and not grid[x, y] and comp[x, y] < 0:
                        comp[x, y] = len(sizes)
                        size += 1
                        q.append((x, y))
            sizes.append(size)
    order = [(r, c) for r in range(h) for c in range(w) if not grid[r, c]]
    np.random.default_rng(seed).shuffle(order)
    waiting, starts, goals = {}, [], [None] * n
    left = list(sizes)
    for cell in order:
        k = comp[cell]
        if k in waiting:
            goals[waiting.pop(k)] = cell
            if len(starts) == n and not waiting:
                break
        elif len(starts) < n and left[k] >= 2:
            left[k] -= 2
            waiting[k] = len(starts)
            starts.append(cell)
    return starts, goals


def _pogema_marked(md, n, seed):
    """Independent version of POGEMA's rule for marked maps: row-major lists of possible
    starts and goals, both shuffled (starts first) by one default_rng(seed), first n taken."""
    h, w = md.grid.shape
    s = [(r, c) for r in range(h) for c in range(w) if md.start_mask[r, c]]
    g = [(r, c) for r in range(h) for c in range(w) if md.goal_mask[r, c]]
    rng = np.random.default_rng(seed)
    rng.shuffle(s)
    rng.shuffle(g)
    return s[:n], g[:n]


def _bfs_reachable(grid, a, b):
    seen, q = {tuple(a)}, deque([tuple(a)])
    while q:
        r, c = q.popleft()
        if (r, c) == tuple(b):
            return True
        for x, y in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if 0 <= x < grid.shape[0] and 0 <= y < grid.shape[1] and not grid[x, y] and (x, y) not in seen:
                seen.add((x, y))
                q.append((x, y))
    return False


def test_recorded_instances_for_one_seed():
    # recorded from the generator when it was written (and equal to the rules below)
    cases = {
        ("warehouse", "wfi_warehouse", 4, 7): ([[1, 41], [26, 40], [31, 44], [5, 40]],
                                               [[7, 18], [5, 22], [11, 14], [5, 36]]),
        ("mazes", "validation-mazes-seed-003", 4, 0): ([[4, 9], [6, 3], [8, 1], [13, 7]],
                                                       [[10, 16], [16, 8], [5, 18], [8, 5]]),
        ("puzzles", "puzzle-05", 3, 2): ([[2, 0], [2, 4], [3, 4]], [[3, 0], [2, 3], [2, 1]]),
    }
    for key, (starts, goals) in cases.items():
        inst = suites.build_instance(suites.InstanceKey(*key))
        assert inst.starts.tolist() == starts and inst.goals.tolist() == goals


def test_warehouse_follows_the_marked_cell_rule():
    md = suites.load_maps("warehouse")["wfi_warehouse"]
    assert suites.has_marks(md) and suites.max_agents(md) == 192
    for n, seed in ((32, 0), (192, 5), (96, 127)):
        inst = suites.pogema_instance(md, n, seed)
        s, g = _pogema_marked(md, n, seed)
        assert inst.starts.tolist() == [list(x) for x in s]
        assert inst.goals.tolist() == [list(x) for x in g]
        # starts only on '@' / '.', goals only on '$' / '.', all distinct and reachable
        assert md.start_mask[inst.starts[:, 0], inst.starts[:, 1]].all()
        assert md.goal_mask[inst.goals[:, 0], inst.goals[:, 1]].all()
        assert len({tuple(x) for x in inst.starts}) == n == len({tuple(x) for x in inst.goals})
        assert all(_bfs_reachable(md.grid, a, b) for a, b in zip(inst.starts[:8], inst.goals[:8]))


@pytest.mark.parametrize("suite,agents", [("puzzles", 4), ("random", 24), ("mazes", 16)])
def test_unmarked_maps_follow_pogemas_pairing_rule(suite, agents):
    for key in suites.instance_keys(suite, agents, 4):
        md = suites.load_maps(suite)[key.map]
        assert not suites.has_marks(md)
        inst = suites.build_instance(key)
        s, g = _pogema_pairing(md.grid, agents, key.seed)
        assert inst.starts.tolist() == [list(x) for x in s]
        assert inst.goals.tolist() == [list(x) for x in g]
        assert not md.grid[inst.starts[:, 0], inst.starts[:, 1]].any()
        assert all(_bfs_reachable(md.grid, a, b) for a, b in zip(inst.starts, inst.goals))


def test_suites_order_instances_seed_major():
    keys = suites.instance_keys("puzzles", 2, 18)
    assert [(k.map, k.seed) for k in keys[14:18]] == [("puzzle-14", 0), ("puzzle-15", 0),
                                                      ("puzzle-00", 1), ("puzzle-01", 1)]
    assert [k.seed for k in suites.instance_keys("warehouse", 32, 3)] == [0, 1, 2]
    assert len(suites.instance_keys("random", 8)) == 128


# ---------------------------------------------------------------------------------------------
# Confidence band

def test_wilson_interval_on_known_inputs():
    # by hand with z = 1.96: 0/10 -> centre 0.19207/1.38415 = 0.13876, half
    # 1.41603 * sqrt(3.8415/400) = 0.13877; 5/10 -> 0.5 -/+ 1.41603 * sqrt(0.025 + 0.0096037)
    lo, hi = views.wilson_interval([0, 5, 10, 16], [10, 10, 10, 32])
    np.testing.assert_allclose(lo, [0.0, 0.23659, 0.72247, 0.33631], atol=2e-5)
    np.testing.assert_allclose(hi, [0.27753, 0.76341, 1.0, 0.66369], atol=2e-5)
    with pytest.raises(ValueError):
        views.wilson_interval(3, 2)


def test_soc_ratio_uses_only_instances_both_solved():
    base = {"suite": "puzzles", "map": "m", "agents": 2, "makespan": 5.0, "runtime": 0.1, "ISR": 1.0}
    rows = [dict(base, seed=0, algorithm="lacam*", weights="", CSR=1.0, SoC=10.0),
            dict(base, seed=0, algorithm="policy", weights="w", CSR=1.0, SoC=12.0),
            dict(base, seed=1, algorithm="lacam*", weights="", CSR=1.0, SoC=10.0),
            dict(base, seed=1, algorithm="policy", weights="w", CSR=0.0, SoC=256.0)]
    s = views.aggregate(rows)[("puzzles", "policy", 2)]
    assert s["ratios"] == [1.2] and s["CSR"] == 0.5 and s["n"] == 2


# ---------------------------------------------------------------------------------------------
# The command

def test_tiny_protocol_writes_rows_and_views(tmp_path, capsys):
    out = tmp_path / "run"
    args = _args("--suite", "puzzles", "--agents", "2", "--instances", "2", "--lacam-time-limit",
                 "0.1", "--out", str(out), "--quiet")
    assert run_main(bm.main, args) == 0
    rows = _rows(out / "results.csv")
    assert tuple(rows[0]) == bm.COLUMNS
    assert [(r["map"], r["algorithm"]) for r in rows] == [
        (m, a) for m in ("puzzle-00", "puzzle-01") for a in ("policy", "lacam*", "pibt", "baseline")]
    for r in rows:
        assert r["suite"] == "puzzles" and r["agents"] == "2" and r["seed"] == "0"
        assert (r["weights"] != "") == (r["algorithm"] == "policy")
        assert float(r["CSR"]) in (0.0, 1.0) and 0.0 <= float(r["ISR"]) <= 1.0
        assert int(r["SoC"]) >= 1 and 0 <= int(r["makespan"]) <= 128 and float(r["runtime"]) >= 0
    assert {float(r["CSR"]) for r in rows if r["algorithm"] == "lacam*"} == {1.0}
    for name in ("csr.png", "soc_ratio.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = (out / "summary.md").read_text()
    assert "## Puzzles" in summary and "| 2 | lacam* | 2 | 1.000 [0.342, 1.000] |" in summary


def test_resume_skips_finished_rows_and_repairs_a_cut_line(tmp_path, monkeypatch):
    out = tmp_path / "run"
    common = ("--suite", "puzzles", "--agents", "3", "--algorithms", "pibt,baseline",
              "--out", str(out), "--quiet", "--no-views")
    assert run_main(bm.main, _args(*common, "--instances", "2")) == 0
    first = (out / "results.csv").read_text()
    # an interrupt in the middle of a row leaves a line without its newline
    (out / "results.csv").write_text(first + "puzzles,puzzle-02,3,0,pibt,,1.0")
    ran = []
    real = bm.EpisodeRunner.run
    monkeypatch.setattr(bm.EpisodeRunner, "run", lambda self, task: ran.append(task) or real(self, task))
    assert run_main(bm.main, _args(*common, "--instances", "3")) == 0
    assert [(t.map, t.algorithm.name) for t in ran] == [("puzzle-02", "pibt"), ("puzzle-02", "baseline")]
    text = (out / "results.csv").read_text()
    assert text.startswith(first) and text.count("\n") == 1 + 6
    ran.clear()
    assert run_main(bm.main, _args(*common, "--instances", "3")) == 0
    assert ran == []


@pytest.mark.parametrize("argv,message", [
    (("--suite", "forest"), "unknown suite 'forest'"),
    (("--agents", "8,x"), "--agents must be comma-separated integers"),
    (("--agents", "0"), "--agents must list positive integers"),
    (("--algorithms", "policy,astar"), "unknown algorithm 'astar'"),
    (("--algorithms", "policy+soft"), "unknown shield 'soft'"),
    (("--suite", "puzzles", "--agents", "5"), "holds at most 4 agents"),
])
def test_bad_requests_are_one_line_errors(tmp_path, capsys, argv, message):
    assert run_main(bm.main, _args(*argv, "--out", str(tmp_path / "o"), "--quiet")) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_missing_weights_is_a_one_line_error(tmp_path, capsys):
    missing = tmp_path / "none.pt"
    args = _args("--suite", "puzzles", "--weights", str(missing), "--out", str(tmp_path / "o"))
    assert run_main(bm.main, args) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and err.count("\n") == 1


def test_resume_with_other_settings_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    common = ("--suite", "puzzles", "--agents", "2", "--instances", "1", "--algorithms", "baseline",
              "--out", str(out), "--quiet", "--no-views")
    assert run_main(bm.main, _args(*common)) == 0
    assert run_main(bm.main, _args(*common, "--lacam-time-limit", "5")) == 2
    assert "lacam_time_limit was 2.0, now 5.0" in capsys.readouterr().err


def test_shield_names_reach_the_policy_episode(monkeypatch):
    for name in ("naive", "cs-pibt"):
        spec = bm.parse_algorithm(f"policy+{name}")
        assert (spec.kind, spec.shield, spec.name) == ("policy", name, f"policy+{name}")
    with pytest.raises(bm.BenchmarkError):
        bm.parse_algorithm("pibt+naive")
    seen = []
    monkeypatch.setattr("mapf_gpt_core.rollout.rollout",
                        lambda *a, shield=None, **k: seen.append(shield) or argparse.Namespace(metrics={}))
    bm.policy_episode("I", "P", 8, "cs-pibt")
    assert seen == ["cs-pibt"]
