"""The simulator's action rules, in-process (no DDS): the first valid answer of each agent
counts, late answers are dropped and counted, everything malformed is rejected with a reason
and counted, and the inbox never applies a rejected action."""
from __future__ import annotations

import numpy as np

from mapf_gpt_msgs.msg import ActionArray, AgentAction

from mapf_gpt_ros.action_inbox import ActionInbox
from mapf_gpt_ros.naming import shard_bounds


def agent_msg(agent, step, action, checkpoint="ck", decision_ms=1.0):
    return AgentAction(agent_id=agent, step=step, action=action, checkpoint_id=checkpoint,
                       decision_ms=decision_ms)


def shard_msg(shard, step, ids, actions, checkpoint="ck"):
    return ActionArray(shard_id=shard, step=step, agent_ids=list(ids), actions=list(actions),
                       checkpoint_id=checkpoint, decision_ms=2.0)


def test_per_agent_rules():
    inbox = ActionInbox(3)
    inbox.open(5)
    assert inbox.offer_agent(0, agent_msg(0, 5, 4, "a")) is None
    assert "twice" in inbox.offer_agent(0, agent_msg(0, 5, 2, "b"))
    assert "agent id 0 on the topic of agent 1" in inbox.offer_agent(1, agent_msg(0, 5, 1))
    assert "not in 0..4" in inbox.offer_agent(1, agent_msg(1, 5, 7))
    assert "answered step 6 during step 5" in inbox.offer_agent(1, agent_msg(1, 6, 1))
    assert inbox.offer_agent(2, agent_msg(2, 4, 1)) is None  # late: dropped, not rejected
    assert inbox.offer_agent(2, agent_msg(2, 5, 3, "c", decision_ms=7.5)) is None
    assert (inbox.rejected, inbox.late) == (4, 1)
    np.testing.assert_array_equal(inbox.actions, [4, 0, 3])
    np.testing.assert_array_equal(inbox.received, [True, False, True])
    assert [inbox.checkpoint_ids[i] if i >= 0 else None for i in inbox.checkpoint] == ["a", None, "c"]
    assert inbox.decision_ms == 7.5
    assert inbox.close() == 1 and inbox.missed == 1
    inbox.open(6)  # a new step forgets the old answers, keeps the counters and checkpoint ids
    assert not inbox.received.any() and not inbox.actions.any() and (inbox.checkpoint == -1).all()
    assert inbox.offer_agent(0, agent_msg(0, 6, 1, "c")) is None
    assert inbox.checkpoint_ids == ["a", "c"] and inbox.checkpoint[0] == 1
    assert inbox.close() == 2 and inbox.missed == 3 and inbox.rejected == 4


def test_shard_rules():
    bounds = shard_bounds(6, 2)  # shard 0: agents 0..2, shard 1: agents 3..5
    inbox = ActionInbox(6, bounds)
    inbox.open(2)
    assert inbox.offer_shard(1, shard_msg(1, 2, [3, 4, 5], [1, 2, 3])) is None
    assert "shard id 0 on the topic of shard 1" in inbox.offer_shard(1, shard_msg(0, 2, [3], [1]))
    assert "outside 0..2" in inbox.offer_shard(0, shard_msg(0, 2, [2, 3], [1, 1]))
    assert "duplicate agent ids" in inbox.offer_shard(0, shard_msg(0, 2, [1, 1], [1, 1]))
    assert "duplicate agent ids" in inbox.offer_shard(1, shard_msg(1, 2, [3], [4]))  # answered already
    assert "2 actions for 1 agent ids" in inbox.offer_shard(0, shard_msg(0, 2, [0], [1, 2]))
    assert "not in 0..4" in inbox.offer_shard(0, shard_msg(0, 2, [0], [9]))
    assert "answered step 3 during step 2" in inbox.offer_shard(0, shard_msg(0, 3, [0], [1]))
    assert inbox.offer_shard(0, shard_msg(0, 1, [0, 1, 2], [1, 1, 1])) is None  # late
    assert (inbox.rejected, inbox.late) == (7, 1)
    np.testing.assert_array_equal(inbox.actions, [0, 0, 0, 1, 2, 3])
    assert inbox.close() == 3


def test_a_partial_shard_answer_counts_for_its_agents_only():
    inbox = ActionInbox(4, shard_bounds(4, 1))
    inbox.open(0)
    assert inbox.offer_shard(0, shard_msg(0, 0, [2, 0], [4, 3])) is None
    np.testing.assert_array_equal(inbox.actions, [3, 0, 4, 0])
    assert inbox.close() == 2


def test_probabilities_are_kept_or_the_message_is_rejected():
    inbox = ActionInbox(3)
    inbox.open(0)
    good = [0.1, 0.2, 0.3, 0.2, 0.2]
    msg = agent_msg(0, 0, 2)
    msg.probabilities = good
    assert inbox.offer_agent(0, msg) is None
    for bad, why in (([float("nan")] * 5, "not all finite"), ([0.5, 0.6, -0.1, 0.0, 0.0], "negative"),
                     ([0.5, 0.1, 0.1, 0.1, 0.1], "sum to"), ([0.5, 0.5], "2 probabilities")):
        msg = agent_msg(1, 0, 1)
        msg.probabilities = bad
        assert why in inbox.offer_agent(1, msg)
    assert inbox.rejected == 4 and not inbox.received[1]
    assert inbox.offer_agent(2, agent_msg(2, 0, 3)) is None  # no probabilities: one-hot
    joint = inbox.joint_probabilities()
    np.testing.assert_allclose(joint, [good, [1, 0, 0, 0, 0], [0, 0, 0, 1, 0]], rtol=1e-6)


def test_shard_probabilities_are_checked_per_row():
    inbox = ActionInbox(4, shard_bounds(4, 2))
    inbox.open(0)
    msg = shard_msg(0, 0, [0, 1], [1, 2])
    msg.probabilities = [1.0, 0.0, 0.0, 0.0, 0.0] + [0.2] * 5
    assert inbox.offer_shard(0, msg) is None
    msg = shard_msg(1, 0, [2, 3], [1, 2])
    msg.probabilities = [0.2] * 5 + [0.3] * 5  # the second row sums to 1.5
    assert "agent 1: probabilities" in inbox.offer_shard(1, msg)
    msg.probabilities = [0.2] * 5  # one row for two agents
    assert "5 probabilities for 2 agents" in inbox.offer_shard(1, msg)
    assert inbox.rejected == 2 and inbox.received.tolist() == [True, True, False, False]
    np.testing.assert_allclose(inbox.joint_probabilities()[:2], [[1, 0, 0, 0, 0], [0.2] * 5])
