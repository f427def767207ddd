"""`mapf-gpt benchmark --lifelong`: the published scenarios, the results file, resume, the
comparison with the published results."""
import argparse
import csv
import math

import numpy as np
import pytest

from mapf_gpt_core.cli import run_main
from training import benchmark as bm
from training import benchmark_command
from training import benchmark_lifelong as bl
from training import benchmark_lifelong_views as views


def _args(*argv):
    p = argparse.ArgumentParser()
    bm.add_arguments(p)
    return p.parse_args(["--lifelong", *argv])


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_puzzle_scenarios_are_read_seed_major_with_their_settings():
    data = bl.load_suite("puzzles")
    assert data.agents == (2, 3, 4) and data.max_steps == 256
    assert len(data.scenarios) == 160
    keys = [(s.seed, s.map) for s in data.scenarios]
    assert keys[:3] == [(0, "puzzle-00"), (0, "puzzle-01"), (0, "puzzle-02")]
    assert keys[16] == (1, "puzzle-00") and keys == sorted(keys)
    assert bl.load_suite("mazes").max_steps == 128  # as the published file says


def test_an_instance_takes_the_first_n_starts_and_sequences():
    sc = bl.load_suite("puzzles").scenarios[5]
    inst = bl.build_instance("puzzles", sc, 3)
    np.testing.assert_array_equal(inst.starts, sc.starts[:3])
    np.testing.assert_array_equal(inst.goals, [t[0] for t in sc.targets[:3]])
    for i in range(3):
        np.testing.assert_array_equal(inst.source.sequence(i), sc.targets[i])


def test_published_rows_name_each_instance():
    rows = bl.published_rows("puzzles")
    rhcr = [r for r in rows if r["algorithm"] == "RHCR"]
    assert len(rhcr) == 480 and {r["agents"] for r in rhcr} == {2, 3, 4}
    assert {(r["map"], r["seed"]) for r in rhcr} == {(s.map, s.seed) for s in bl.load_suite("puzzles").scenarios}


def test_ratio_and_peers_use_only_the_instances_we_ran():
    rows = [dict(suite="puzzles", map="puzzle-00", seed=0, agents=2, algorithm="search",
                 runtime=2.56, throughput=0.5),
            dict(suite="puzzles", map="puzzle-01", seed=0, agents=2, algorithm="search",
                 runtime=2.56, throughput=0.3)]
    published = {"puzzles": [
        dict(algorithm="RHCR", map="puzzle-00", seed=0, agents=2, throughput=0.25),
        dict(algorithm="RHCR", map="puzzle-01", seed=0, agents=2, throughput=0.15),
        dict(algorithm="RHCR", map="puzzle-02", seed=0, agents=2, throughput=9.0),   # not run
        dict(algorithm="Follower", map="puzzle-00", seed=0, agents=2, throughput=0.1),
        dict(algorithm="RHCR", map="puzzle-00", seed=0, agents=3, throughput=9.0)]}  # other n
    comp = views.compare(rows, published)
    p = comp["puzzles"][2]
    assert p["peers"]["RHCR"] == {("puzzle-00", 0): 0.25, ("puzzle-01", 0): 0.15}
    assert views.ratio_to_reference(p["ours"]["search"], p["peers"]["RHCR"]) == (pytest.approx(2.0), 2)
    assert views.ratio_to_reference(p["ours"]["search"], p["peers"]["Follower"]) == (pytest.approx(5.0), 1)
    assert p["step_ms"]["search"] == pytest.approx(10.0)
    text = views.summary_markdown(comp)
    assert "| 2 | 2 | 0.400 | 2.000 | 10.0 | 0.200 | 0.100 (1) |" in text
    # the targets table: search against RHCR (both instances), Follower (one), MATS-LP (none)
    assert "| Puzzles | 2 | 2.000 | 5.000 (1) | - |" in views.targets_markdown(comp)
    assert math.isnan(views.ratio_to_reference({}, p["peers"]["RHCR"])[0])


def test_tiny_lifelong_run_writes_rows_views_and_resumes(tmp_path, monkeypatch):
    out = tmp_path / "run"
    common = ("--suite", "puzzles", "--agents", "3", "--algorithms", "pibt,search",
              "--search-iterations", "8", "--search-window", "5", "--out", str(out), "--quiet")
    assert benchmark_command.main(_args(*common, "--instances", "2")) == 0
    rows = _rows(out / "results.csv")
    assert tuple(rows[0]) == bl.COLUMNS
    assert [(r["map"], r["algorithm"]) for r in rows] == [
        (m, a) for m in ("puzzle-00", "puzzle-01") for a in ("pibt", "search")]
    for r in rows:
        assert r["suite"] == "puzzles" and r["agents"] == "3" and r["weights"] == ""
        # throughput is goals per step of the 256-step episode: a whole number of goals
        assert float(r["throughput"]) * 256 == pytest.approx(round(float(r["throughput"]) * 256), abs=1e-3)
        assert float(r["runtime"]) > 0
    assert (out / "throughput.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = (out / "summary.md").read_text()
    assert "## Puzzles" in summary and "search x RHCR" in summary and "RHCR" in summary
    first = (out / "results.csv").read_text()
    (out / "results.csv").write_text(first + "puzzles,puzzle-02,3,0,pibt,,0.0")  # a cut row
    ran = []
    real = bl.LifelongRunner.run
    monkeypatch.setattr(bl.LifelongRunner, "run", lambda self, group: ran.extend(group) or real(self, group))
    assert benchmark_command.main(_args(*common, "--instances", "3", "--no-views")) == 0
    assert [(t.map, t.algorithm) for t in ran] == [("puzzle-02", "pibt"), ("puzzle-02", "search")]
    assert (out / "results.csv").read_text().startswith(first)
    ran.clear()
    assert benchmark_command.main(_args(*common, "--instances", "3", "--no-views")) == 0
    assert ran == []
    # other search settings: refused on the same folder
    other = ("--suite", "puzzles", "--agents", "3", "--algorithms", "pibt,search",
             "--search-iterations", "9", "--search-window", "5", "--out", str(out), "--quiet")
    assert run_main(benchmark_command.main, _args(*other, "--instances", "3")) == 2


def test_the_same_episode_gives_the_same_row():
    settings = bl.LifelongSettings(None, "", False, 0, 1, 5, 8, 4)
    task = bl.plan_tasks(["puzzles"], [4], 1, ["search"])[0]
    [a] = bl.LifelongRunner(settings).run([task])
    [b] = bl.LifelongRunner(settings).run([task])
    assert a["throughput"] == b["throughput"] and a["SoC"] == b["SoC"]


def test_policy_episodes_grouped_side_by_side_score_as_alone():
    from mapf_gpt_core.commands.options import DEFAULT_WEIGHTS

    tasks = bl.plan_tasks(["puzzles"], [3], 3, ["pibt", "policy+cs-pibt"])
    groups = bl.group_tasks(tasks, 2)
    # the policy's three episodes in groups of two, each planner episode alone, nothing lost
    assert [[(t.index, t.algorithm) for t in g] for g in groups] == [
        [(0, "pibt")], [(0, "policy+cs-pibt"), (1, "policy+cs-pibt")], [(1, "pibt")], [(2, "pibt")],
        [(2, "policy+cs-pibt")]]
    weights, weights_id = str(DEFAULT_WEIGHTS), "w"
    policy = [t for t in tasks if t.algorithm != "pibt"]
    alone = bl.LifelongSettings(weights, weights_id, True, 0, 1)
    together = bl.LifelongSettings(weights, weights_id, True, 0, 1, policy_batch=3)
    rows_alone = [bl.LifelongRunner(alone).run([t])[0] for t in policy]
    rows_together = bl.LifelongRunner(together).run(policy)
    assert [(r["map"], r["throughput"], r["SoC"]) for r in rows_together] == \
        [(r["map"], r["throughput"], r["SoC"]) for r in rows_alone]  # greedy: the same episodes


def test_shield_patience_reaches_the_policys_shield_and_is_recorded():
    from mapf_gpt_core.commands.options import DEFAULT_WEIGHTS
    from mapf_gpt_core.policy import Policy
    from mapf_gpt_core.rollout import rollout
    from mapf_gpt_core.shield import ShieldConfig

    [task] = bl.plan_tasks(["puzzles"], [4], 1, ["policy+cs-pibt"])
    settings = bl.LifelongSettings(str(DEFAULT_WEIGHTS), "w", True, 0, 1, shield_patience=2)
    assert settings.recorded()["shield_patience"] == 2
    assert "shield_patience" not in bl.LifelongSettings(None, "", True, 0, 1).recorded()  # older runs resume
    [row] = bl.LifelongRunner(settings).run([task])
    suite = bl.load_suite("puzzles")
    inst = bl.build_instance("puzzles", suite.scenarios[task.index], 4)
    alone = rollout(inst, Policy(str(DEFAULT_WEIGHTS), device="cpu", greedy=True, seed=0),
                    max_steps=task.max_steps, keep_trajectory=False,
                    shield=ShieldConfig("cs-pibt", shield_patience=2)).metrics
    assert float(row["throughput"]) == pytest.approx(alone["avg_throughput"])
    [without] = bl.LifelongRunner(bl.LifelongSettings(str(DEFAULT_WEIGHTS), "w", True, 0, 1)).run([task])
    assert without["throughput"] != row["throughput"]  # the rule changes this puzzle's episode


@pytest.mark.parametrize("argv,message", [
    (("--suite", "puzzles", "--shield-patience", "-1"), "patience must be an integer >= 0"),
    (("--suite", "forest"), "unknown suite 'forest'"),
    (("--algorithms", "search,lacam*"), "unknown lifelong algorithm 'lacam*'"),
    (("--algorithms", "pibt,pibt"), "names an algorithm twice"),
    (("--suite", "puzzles", "--agents", "5", "--algorithms", "pibt"), "holds 4 agents, asked for 5"),
    (("--suite", "puzzles", "--algorithms", "search", "--search-window", "0"), "window must be >= 1"),
])
def test_bad_lifelong_requests_are_one_line_errors(tmp_path, capsys, argv, message):
    assert run_main(benchmark_command.main, _args(*argv, "--out", str(tmp_path / "o"), "--quiet")) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_merging_results_files_keeps_one_row_per_episode(tmp_path):
    head = ",".join(bl.COLUMNS)
    a = tmp_path / "a.csv"
    b = tmp_path / "b.csv"
    a.write_text(head + "\npuzzles,puzzle-00,2,0,pibt,,0.0,0.0,512,256,0.5,0.25\n")
    b.write_text(head + "\npuzzles,puzzle-00,2,0,pibt,,0.0,0.0,512,256,0.7,0.5\n"
                 "puzzles,puzzle-00,2,0,search,,0.0,0.0,512,256,0.9,0.75\n")
    assert views.main([str(a), str(b), "--out", str(tmp_path / "v")]) == 0
    rows = _rows(tmp_path / "v" / "results.csv")
    assert [(r["algorithm"], r["throughput"]) for r in rows] == [("pibt", "0.25"), ("search", "0.75")]
    assert "| 2 | 1 | 0.250 | 0.750 |" in (tmp_path / "v" / "summary.md").read_text()
