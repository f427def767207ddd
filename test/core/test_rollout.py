"""Rollouts: episodes reach their goals, intended actions reach the tokenizer, batching."""
import numpy as np
import pytest

from mapf_gpt_core import ACTION_MOVES
from mapf_gpt_core.instances import Instance, generate_instance
from mapf_gpt_core.maps import parse_pogema_map
from mapf_gpt_core.model import random_model
from mapf_gpt_core.policy import Policy
from mapf_gpt_core.rollout import rollout, rollout_many
from mapf_gpt_core.simulator import Simulator

OBSERVER_NEXT = 121 + 9   # the observer's greedy-bits token (first agent block, last entry)
OBSERVER_H5 = 121 + 8     # the observer's latest history letter
TOKEN_LETTER = {0: 45, 1: 46, 2: 47, 3: 48, 4: 49}


class TokenGreedy:
    """A hand-made policy that reads only the tokens: step along the first decreasing
    cost-to-go direction (up, down, left, right) the observer's greedy bits show."""

    def __init__(self):
        self.calls = 0

    def act(self, tokens):
        self.calls += 1
        bits = tokens[:, OBSERVER_NEXT].astype(np.int64) - 50
        masks = np.stack([(bits >> 3) & 1, (bits >> 2) & 1, (bits >> 1) & 1, bits & 1], axis=1)
        return np.where(masks.any(axis=1), masks.argmax(axis=1) + 1, 0)


class Constant:
    def __init__(self, action):
        self.action = action

    def act(self, tokens):
        return np.full(len(tokens), self.action, dtype=np.int64)


TINY = parse_pogema_map("""
. . . . .
. # . # .
. . . . .
. # . # .
. . . . .
""".replace(" ", "")).grid


def tiny_instance():
    return Instance(TINY, starts=[[0, 0], [4, 4], [0, 2]], goals=[[4, 0], [0, 4], [2, 3]])


def test_token_policy_reaches_all_goals_on_a_tiny_map():
    inst = tiny_instance()
    result = rollout(inst, TokenGreedy(), max_steps=32)
    assert result.metrics["CSR"] == 1.0 and result.metrics["ISR"] == 1.0
    t = result.metrics["ep_length"]
    assert result.trajectory.shape == (t + 1, 3, 2) and result.actions.shape == (t, 3)
    np.testing.assert_array_equal(result.trajectory[0], inst.starts)
    np.testing.assert_array_equal(result.trajectory[-1], inst.goals)
    # Replaying the recorded actions in a fresh simulator gives the same trajectory.
    sim = Simulator(inst.grid, inst.starts, inst.goals, 32)
    for a in result.actions:
        sim.step(a)
    np.testing.assert_array_equal(sim.history, result.trajectory)
    assert result.metrics == sim.metrics()
    assert set(result.timings) == {"tokenizer_s", "policy_s", "simulator_s"}


def test_intended_actions_go_into_the_history():
    # Agent 0 at the top row keeps trying to move up: the simulator blocks it (executed 0),
    # but the tokenizer's history must show 'u', as MAPF-GPT's does.
    inst = Instance(TINY, starts=[[0, 2]], goals=[[4, 2]])
    seen = []
    result = rollout(inst, Constant(1), max_steps=3,
                     callback=lambda t, tokens, actions: seen.append(tokens[0].copy()))
    np.testing.assert_array_equal(result.trajectory[:, 0], [[0, 2]] * 4)
    assert seen[0][OBSERVER_H5] == 44                 # no action yet
    assert seen[1][OBSERVER_H5] == TOKEN_LETTER[1]    # 'u', not 'w'
    assert list(seen[2][OBSERVER_H5 - 1:OBSERVER_H5 + 1]) == [46, 46]


def test_truncation_and_no_trajectory():
    result = rollout(tiny_instance(), Constant(0), max_steps=5, keep_trajectory=False)
    assert result.metrics["ep_length"] == 5 and result.metrics["CSR"] == 0.0
    assert result.trajectory is None and result.actions is None
    with pytest.raises(ValueError, match="max_steps"):
        rollout(tiny_instance(), Constant(0), max_steps=0)


def test_bad_policy_output_is_refused():
    class Wrong:
        def act(self, tokens):
            return np.zeros(len(tokens) + 1, dtype=np.int64)

    with pytest.raises(ValueError, match="shape"):
        rollout(tiny_instance(), Wrong(), max_steps=3)


def test_rollout_many_batches_all_episodes_into_one_call_per_step():
    instances = [generate_instance(TINY, 3, seed=s) for s in range(4)]
    instances.append(generate_instance(parse_pogema_map("....\n....").grid, 2, seed=9))
    single = [rollout(inst, TokenGreedy(), max_steps=40) for inst in instances]
    policy = TokenGreedy()
    many = rollout_many(instances, policy, max_steps=40)
    assert policy.calls == max(r.metrics["ep_length"] for r in single)
    for a, b in zip(single, many):
        assert a.metrics == b.metrics
        np.testing.assert_array_equal(a.trajectory, b.trajectory)
        np.testing.assert_array_equal(a.actions, b.actions)
    assert rollout_many([], policy) == []


def test_model_policy_rollout_is_reproducible():
    policy = Policy(random_model("tiny", 0), device="cpu", seed=3)
    inst = generate_instance(TINY, 4, seed=1)
    a = rollout(inst, policy, max_steps=6)
    b = rollout(inst, policy, max_steps=6)  # reset re-seeds the sampler per episode
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    assert a.actions.min() >= 0 and a.actions.max() <= 4
    many = rollout_many([inst, inst], Policy(random_model("tiny", 0), device="cpu",
                                             greedy=True), max_steps=6)
    np.testing.assert_array_equal(many[0].trajectory, many[1].trajectory)


# ----------------------------------------------------------------- shields

class Decider(TokenGreedy):
    """TokenGreedy that also says how sure it is (the shield ranks by it)."""

    def decide(self, tokens):
        actions = self.act(tokens)
        p = np.full((len(actions), 5), 0.05)
        p[np.arange(len(actions)), actions] = 0.8
        return actions, p


def crowded():
    return generate_instance(parse_pogema_map("\n".join(["." * 6] * 6)).grid, 14, seed=4)


@pytest.mark.parametrize("shield", ["naive", "cs-pibt"])
def test_shielded_actions_are_executed_exactly_and_the_policys_choices_are_kept(shield):
    inst = crowded()
    result = rollout(inst, Decider(), max_steps=30, shield=shield)
    t = result.metrics["ep_length"]
    assert result.actions.shape == result.policy_actions.shape == (t, 14)
    assert (result.actions != result.policy_actions).any()  # the shield did step in
    assert "shield_s" in result.timings
    # every recorded action moves its agent exactly as written
    sim = Simulator(inst.grid, inst.starts, inst.goals, 30)
    for a in result.actions:
        sim.step(a)
        assert np.array_equal(sim.executed_actions, a)
    np.testing.assert_array_equal(sim.history, result.trajectory)
    assert sim.metrics() == result.metrics


def test_no_shield_records_no_policy_actions():
    for shield in (None, "none"):
        result = rollout(tiny_instance(), TokenGreedy(), max_steps=32, shield=shield)
        assert result.policy_actions is None
        assert set(result.timings) == {"tokenizer_s", "policy_s", "simulator_s"}
    with pytest.raises(ValueError, match="unknown shield 'soft'; choose one of none, naive, "
                                         "cs-pibt"):
        rollout(tiny_instance(), TokenGreedy(), max_steps=4, shield="soft")


def test_shield_history_holds_the_policys_choices():
    # with a shield the tokenizer still sees what the policy chose, as without one
    inst = crowded()
    seen = []
    result = rollout(inst, Decider(), max_steps=6, shield="cs-pibt",
                     callback=lambda t, tokens, actions: seen.append(tokens[:, OBSERVER_H5].copy()))
    for step in range(1, len(seen)):
        np.testing.assert_array_equal(seen[step], result.policy_actions[step - 1] + 45)


def test_shielded_rollout_many_matches_separate_rollouts():
    instances = [crowded(), tiny_instance(), generate_instance(TINY, 3, seed=2)]
    single = [rollout(inst, Decider(), max_steps=25, shield="cs-pibt") for inst in instances]
    many = rollout_many(instances, Decider(), max_steps=25, shield="cs-pibt")
    for a, b in zip(single, many):
        assert a.metrics == b.metrics
        np.testing.assert_array_equal(a.trajectory, b.trajectory)
        np.testing.assert_array_equal(a.policy_actions, b.policy_actions)


def test_model_policy_gives_its_probabilities_to_the_shield():
    from mapf_gpt_core.shield import ShieldConfig

    calls = []

    class Spy(Policy):
        def decide(self, tokens):
            calls.append("decide")
            return super().decide(tokens)

        def act(self, tokens):
            calls.append("act")
            return super().act(tokens)

    policy = Spy(random_model("tiny", 0), device="cpu", seed=1)
    inst = crowded()
    result = rollout(inst, policy, max_steps=8,
                     shield=ShieldConfig("cs-pibt", shield_ranking="policy"))
    assert set(calls) == {"decide"} and len(calls) == len(result.actions)
    plain = rollout(inst, policy, max_steps=8)
    assert calls.count("act") == len(plain.actions)
    # the first observation is the same, and so is the sampler: the same first choices
    np.testing.assert_array_equal(result.policy_actions[0], plain.actions[0])


def test_episode_refuses_bad_probabilities_and_actions():
    from mapf_gpt_core.episode import Episode

    for shield in (None, "cs-pibt"):
        episode = Episode(tiny_instance(), 4, shield=shield)
        episode.observe()
        with pytest.raises(ValueError, match="agent 1: .* negative"):
            episode.step(np.zeros(3, np.int64), np.array([[1.0, 0, 0, 0, 0],
                                                          [1.5, -0.5, 0, 0, 0],
                                                          [1.0, 0, 0, 0, 0]]))
        with pytest.raises(ValueError, match=r"shape \(3, 5\)"):
            episode.step(np.zeros(3, np.int64), np.ones((3, 4)) / 4)
        assert episode.step_count == 0
    episode = Episode(tiny_instance(), 4, shield="naive")
    with pytest.raises(ValueError, match="is not an action"):
        episode.step(np.array([0, 7, 0]))


# ----------------------------------------------------------------- `mapf-gpt run` end to end

def run_cli(*argv):
    from mapf_gpt_core import cli
    return cli.main(["run", *map(str, argv)])


def test_run_command_random_init_writes_json_recording_and_picture(tmp_path, capsys,
                                                                     monkeypatch):
    import json

    from mapf_gpt_core.commands import run as run_command
    monkeypatch.setattr(run_command, "DEFAULT_WEIGHTS", tmp_path / "absent.pt")
    out = tmp_path / "out"
    rc = run_cli("--map", "random:8x8:0.1", "--agents", 3, "--max-steps", 6, "--preset", "tiny",
                 "--quiet", "--output", out / "run.json", "--record", out / "run.rrd",
                 "--animation", out / "run.png")
    captured = capsys.readouterr()
    assert rc == 0
    assert "RANDOM initialisation of preset tiny" in captured.err
    assert "| ISR" in captured.out and "ep_length" in captured.out
    record = json.loads((out / "run.json").read_text())
    steps = record["metrics"]["ep_length"]
    traj = np.array(record["trajectory"])
    assert traj.shape == (steps + 1, 3, 2)
    assert np.array(record["actions"]).shape == (steps, 3)
    np.testing.assert_array_equal(traj[0], record["starts"])
    assert set(record["metrics"]) == {"ISR", "CSR", "SoC", "makespan", "ep_length"}
    assert record["weights"] == "random:tiny:seed0"
    assert (out / "run.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "run.rrd").stat().st_size > 0


def test_run_command_with_weights_is_deterministic_and_refuses_bad_files(tmp_path, capsys):
    import json

    from mapf_gpt_core.checkpoint import file_digest, save_checkpoint
    weights = save_checkpoint(tmp_path / "w.pt", random_model("tiny", 4))
    common = ["--map", "random:8x8:0.1", "--agents", 3, "--max-steps", 5, "--quiet",
              "--weights", weights, "--seed", 2]
    assert run_cli(*common, "--output", tmp_path / "a.json", "--animation", tmp_path / "a.gif") == 0
    assert run_cli(*common, "--output", tmp_path / "b.json") == 0
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    assert a["trajectory"] == b["trajectory"] and a["actions"] == b["actions"]
    assert a["checkpoint_id"] == file_digest(weights)[:12]
    assert (tmp_path / "a.gif").read_bytes()[:4] == b"GIF8"
    capsys.readouterr()
    (tmp_path / "bad.pt").write_text("nope")
    assert run_cli(*common[:-4], "--weights", tmp_path / "bad.pt") == 2
    assert "bad.pt" in capsys.readouterr().err
    assert run_cli(*common, "--animation", tmp_path / "x.mp4") == 2


def test_run_command_with_a_shield_writes_executed_and_policy_actions(tmp_path, capsys):
    import json

    from mapf_gpt_core.checkpoint import save_checkpoint
    weights = save_checkpoint(tmp_path / "w.pt", random_model("tiny", 4))
    common = ["--map", "random:8x8:0.1", "--agents", 12, "--max-steps", 6, "--quiet",
              "--weights", weights]
    for shield in ("naive", "cs-pibt"):
        out = tmp_path / f"{shield}.json"
        assert run_cli(*common, "--shield", shield, "--output", out) == 0
        record = json.loads(out.read_text())
        assert record["shield"].startswith(shield)
        traj = np.array(record["trajectory"])
        actions = np.array(record["actions"])
        # every recorded action moves its agent exactly as written
        np.testing.assert_array_equal(traj[1:], traj[:-1] + ACTION_MOVES[actions])
        assert np.array(record["policy_actions"]).shape == actions.shape
    assert "shield cs-pibt (blend" in capsys.readouterr().out
    assert run_cli(*common, "--output", tmp_path / "none.json") == 0
    record = json.loads((tmp_path / "none.json").read_text())
    assert record["shield"] == "none" and "policy_actions" not in record
    capsys.readouterr()
    assert run_cli(*common, "--shield", "bogus") == 2
    err = capsys.readouterr().err
    assert err == "error: unknown shield 'bogus'; choose one of none, naive, cs-pibt\n"
    assert run_cli(*common, "--shield", "cs-pibt", "--shield-weight", "-1") == 2


def test_run_help_explains_every_option(capsys):
    with pytest.raises(SystemExit):
        run_cli("--help")
    text = capsys.readouterr().out
    for option in ("--map", "--scen", "--agents", "--seed", "--weights", "--preset", "--device",
                   "--greedy", "--max-steps", "--output", "--record", "--animation",
                   "--precision", "--batch-size", "--threads", "--compile", "--quiet",
                   "--shield", "--shield-ranking", "--shield-weight", "--shield-order",
                   "--shield-distances"):
        assert option in text
