"""The public Episode: the one wiring of tokenizer, simulator and action history."""
import numpy as np
import pytest

from mapf_gpt_core.episode import Episode
from mapf_gpt_core.instances import Instance
from mapf_gpt_core.tokenizer import Tokenizer


def corridor() -> Instance:
    grid = np.zeros((3, 5), dtype=bool)
    grid[0, :] = grid[2, :] = True
    return Instance(grid, [[1, 0], [1, 4]], [[1, 2], [1, 3]])


def test_step_returns_executed_actions_and_history_keeps_intended_ones():
    episode = Episode(corridor(), max_steps=8)
    episode.observe()
    # agent 0 moves right; agent 1 tries to move right into the map's edge (blocked)
    executed = episode.step(np.array([4, 4]))
    assert executed.tolist() == [4, 0]
    assert episode.positions.tolist() == [[1, 1], [1, 4]]
    tokens = episode.observe()
    # the observation's history records the intended moves, exactly like a tokenizer fed
    # the intended actions by hand
    reference = Tokenizer(episode.instance.grid)
    reference.reset(episode.instance.starts, episode.instance.goals)
    reference.update(episode.instance.starts, episode.instance.goals, np.array([-1, -1]))
    expected = reference.update(episode.positions, episode.goals, np.array([4, 4]))
    assert np.array_equal(tokens, expected)
    result = episode.result()
    assert result.actions.tolist() == [[4, 4]]
    assert result.trajectory.shape == (2, 2, 2)


def test_episode_ends_when_every_agent_is_on_its_goal():
    episode = Episode(corridor(), max_steps=8)
    while not episode.done:
        episode.observe()
        pos, goal = episode.positions, episode.goals
        episode.step(np.where(pos[:, 1] < goal[:, 1], 4, np.where(pos[:, 1] > goal[:, 1], 3, 0)))
    m = episode.metrics()
    assert m["CSR"] == 1.0 and episode.step_count == 2


def test_bad_actions_are_refused_with_their_shape():
    episode = Episode(corridor(), max_steps=4)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        episode.step(np.zeros(3, dtype=np.int64))
    with pytest.raises(ValueError, match="non-integer"):
        episode.step(np.zeros(2))
