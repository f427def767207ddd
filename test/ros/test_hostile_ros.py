"""The fleet against hostile peers, in-process where the rule is pure Python (the action
inbox, the weights reloader, the sender check over a faked graph) and over DDS where it
takes the graph: a policy node that dies and a stranger that takes its topic, forged
observations and fleet states, oversized shard messages, and the launcher's leftovers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mapf_gpt_msgs.msg import ActionArray, AgentAction

from mapf_gpt_ros import action_inbox
from mapf_gpt_ros.action_inbox import ActionInbox
from mapf_gpt_ros.naming import shard_bounds


def agent_msg(agent, step, action=1, checkpoint="ck", decision_ms=1.0):
    return AgentAction(agent_id=agent, step=step, action=action, checkpoint_id=checkpoint,
                       decision_ms=decision_ms)


# ------------------------------------------------------------------------------ what the output stores

@pytest.mark.parametrize("ms", [math.inf, -math.inf, math.nan, -1.0, action_inbox.MAX_DECISION_MS * 2])
def test_a_decision_time_that_is_no_duration_is_rejected(ms):
    inbox = ActionInbox(2)
    inbox.open(0)
    assert "decision_ms" in inbox.offer_agent(0, agent_msg(0, 0, decision_ms=ms))
    assert not inbox.received[0] and inbox.rejected == 1 and inbox.decision_ms == 0.0
    assert inbox.offer_agent(0, agent_msg(0, 0, decision_ms=action_inbox.MAX_DECISION_MS)) is None
    bounds = shard_bounds(2, 1)
    inbox = ActionInbox(2, bounds)
    inbox.open(0)
    msg = ActionArray(shard_id=0, step=0, agent_ids=[0, 1], actions=[1, 1], checkpoint_id="ck",
                      decision_ms=ms)
    assert "decision_ms" in inbox.offer_shard(0, msg)


def test_checkpoint_ids_are_bounded_in_length_and_number():
    inbox = ActionInbox(1)
    inbox.open(0)
    assert "checkpoint_id of 1,000,000 characters" in inbox.offer_agent(0, agent_msg(0, 0, checkpoint="x" * 10**6))
    for step in range(action_inbox.MAX_CHECKPOINT_IDS):
        inbox.open(step)
        assert inbox.offer_agent(0, agent_msg(0, step, checkpoint=f"{step:012x}")) is None
    inbox.open(step + 1)
    why = inbox.offer_agent(0, agent_msg(0, step + 1, checkpoint="y" * 12))
    assert why is not None and "distinct checkpoint" in why
    assert inbox.offer_agent(0, agent_msg(0, step + 1, checkpoint="000000000000")) is None  # a known one
    assert len(inbox.checkpoint_ids) == action_inbox.MAX_CHECKPOINT_IDS


# ------------------------------------------------------------------------------ reloads

class _Log:
    def __init__(self):
        self.lines = []

    def info(self, m):
        self.lines.append(("info", m))

    def warning(self, m):
        self.lines.append(("warning", m))

    def error(self, m):
        self.lines.append(("error", m))


class _Node:
    def __init__(self):
        self.log = _Log()

    def get_logger(self):
        return self.log

    def has_parameter(self, name):
        return False


@pytest.fixture()
def weights(tmp_path):
    from mapf_gpt_core.model import random_model, save_checkpoint

    paths = [save_checkpoint(tmp_path / f"{name}.pt", random_model("tiny", seed=seed))
             for seed, name in enumerate(("start", "a", "b"))]
    return paths


def _reloader(start):
    from mapf_gpt_core.policy_options import PolicyOptions
    from mapf_gpt_ros.fleet_options import ReloadOptions
    from mapf_gpt_ros.weights_reloader import WeightsReloader

    return WeightsReloader(_Node(), PolicyOptions(weights=str(start), device="cpu"), 0, ReloadOptions())


def _serve(reloader, step):
    reloader.apply(step)
    reloader.served(step)
    return reloader.policy.checkpoint_id


def test_two_reloads_to_one_node_both_happen_at_their_steps(weights):
    start, a, b = weights
    r = _reloader(start)
    ids = {p: r.policy.checkpoint_id for p in (start,)}
    ok_a, message_a, id_a, from_a = r.reload(str(a), 60)
    ok_b, message_b, id_b, from_b = r.reload(str(b), 0)
    assert ok_a and ok_b and (from_a, from_b) == (60, 0)
    assert f"until step 60, when the staged checkpoint {id_a} takes over" in message_b
    served = [_serve(r, step) for step in range(70)]
    assert served[:60] == [id_b] * 60 and served[60:] == [id_a] * 10
    assert ids[start] not in served


def test_a_second_reload_for_the_same_step_says_what_it_replaces(weights):
    start, a, b = weights
    r = _reloader(start)
    _, _, id_a, _ = r.reload(str(a), 5)
    ok, message, id_b, effective = r.reload(str(b), 5)
    assert ok and effective == 5 and f"replaces checkpoint {id_a} staged for that step" in message
    assert [_serve(r, s) for s in range(7)][5:] == [id_b, id_b]


def test_a_reload_whose_step_was_missed_is_logged_as_skipped(weights):
    start, a, b = weights
    r = _reloader(start)
    _, _, id_a, _ = r.reload(str(a), 3)
    _, _, id_b, _ = r.reload(str(b), 4)
    _serve(r, 0)
    assert _serve(r, 9) == id_b                                 # steps 1..8 never came
    assert any(level == "warning" and f"checkpoint {id_a} staged for step 3 was never used" in m
               for level, m in r.node.log.lines)


def test_reloads_are_bounded(weights):
    from mapf_gpt_ros.weights_reloader import MAX_STAGED

    start, a, _ = weights
    r = _reloader(start)
    for step in range(MAX_STAGED):
        assert r.reload(str(a), 100 + step)[0]
    ok, message, checkpoint_id, _ = r.reload(str(a), 1000)
    assert not ok and "already staged" in message and checkpoint_id == r.policy.checkpoint_id


def test_a_node_that_cannot_load_keeps_its_weights_whatever_the_file_holds(weights, tmp_path):
    import torch

    start = weights[0]
    r = _reloader(start)
    before = r.policy.checkpoint_id
    data = torch.load(start, weights_only=True)
    key = "transformer.h.0.mlp.c_fc.weight"
    for name, make in (("sparse", lambda t: t.to_sparse()), ("float8", lambda t: t.to(torch.float8_e4m3fn)),
                       ("meta", lambda t: torch.empty_like(t, device="meta")),
                       ("huge", lambda t: t * 1e38)):
        bad = {**data, "model": {**data["model"], key: make(data["model"][key])}}
        torch.save(bad, start.parent / f"{name}.pt")
        ok, message, checkpoint_id, _ = r.reload(str(start.parent / f"{name}.pt"), 0)
        assert not ok and message.startswith(f"kept checkpoint {before}: cannot load"), (name, message)
        assert checkpoint_id == before and _serve(r, 0) == before
