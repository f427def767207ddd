"""MAPF-GPT tokenizer: exact replay of the reference fixtures, plus properties and errors."""
import numpy as np
import pytest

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
