"""The generated mapf_gpt_msgs interfaces import, serialize and round-trip, and the
conversions refuse what the wire would silently accept or misread."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

os.environ.setdefault("ROS_PYTHON_CHECK_FIELDS", "1")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from mapf_gpt_msgs.msg import (ActionArray, AgentAction, AgentObservation, EpisodeResult,  # noqa: E402
                               FleetState, ObservationArray, WeightsStatus, WeightsUpdate)
from mapf_gpt_msgs.srv import ReloadWeights  # noqa: E402

from mapf_gpt_ros import conversions as conv  # noqa: E402
from mapf_gpt_ros.naming import (NamespaceError, agent_name, agent_topic, fleet_namespace,  # noqa: E402
                                 in_namespace, shard_bounds, shard_name, shard_topic)


def roundtrip(msg):
    return deserialize_message(serialize_message(msg), type(msg))


def test_import_needs_no_environment():
    # A bare environment (no AMENT_PREFIX_PATH, no LD_LIBRARY_PATH) still finds the C
    # typesupports installed into the venv.
    code = ("from mapf_gpt_msgs.msg import AgentObservation, FleetState;"
            "from mapf_gpt_msgs.srv import ReloadWeights;"
            "from rclpy.serialization import serialize_message;"
            "print(len(serialize_message(AgentObservation(agent_id=1))))")
    out = subprocess.run([sys.executable, "-c", code], env={"PATH": "/usr/bin:/bin"},
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout) > 256


def test_agent_messages_roundtrip():
    tokens = np.random.default_rng(0).integers(0, 67, 256).astype(np.uint8)
    obs = roundtrip(conv.make_observation(7, 42, tokens))
    assert (obs.agent_id, obs.step) == (7, 42)
    np.testing.assert_array_equal(conv.read_observation(obs), tokens)
    act = roundtrip(conv.make_action(7, 42, 3, "abcdef012345"))
    assert (act.agent_id, act.step, act.action, act.checkpoint_id) == (7, 42, 3, "abcdef012345")
    assert conv.read_probabilities(act, 1) is None  # an old-style sender: no probabilities
    p = np.array([0.1, 0.2, 0.3, 0.15, 0.25], np.float32)
    act = roundtrip(conv.make_action(7, 42, 3, "ck", probabilities=p))
    np.testing.assert_array_equal(conv.read_probabilities(act, 1), p[None])
    with pytest.raises(conv.MessageError, match="4 probabilities"):
        conv.make_action(7, 42, 3, "ck", probabilities=p[:4])


def test_shard_messages_roundtrip():
    rng = np.random.default_rng(1)
    ids = np.arange(100, 164)
    tokens = rng.integers(0, 67, (64, 256)).astype(np.uint8)
    got_ids, got_tokens = conv.read_observation_array(roundtrip(conv.make_observation_array(2, 9, ids, tokens)))
    np.testing.assert_array_equal(got_ids, ids)
    np.testing.assert_array_equal(got_tokens, tokens)
    actions = rng.integers(0, 5, 64)
    msg = roundtrip(conv.make_action_array(2, 9, ids, actions, "ck"))
    got_ids, got_actions = conv.read_action_array(msg)
    np.testing.assert_array_equal(got_actions, actions)
    probabilities = rng.dirichlet(np.ones(5), 64).astype(np.float32)
    msg = roundtrip(conv.make_action_array(2, 9, ids, actions, "ck", probabilities=probabilities))
    np.testing.assert_array_equal(conv.read_probabilities(msg, 64), probabilities)
    with pytest.raises(conv.MessageError, match="320 probabilities for 63 agents"):
        conv.read_probabilities(msg, 63)
    assert msg.checkpoint_id == "ck" and msg.step == 9 and msg.shard_id == 2


def test_fleet_state_and_other_messages_roundtrip():
    rng = np.random.default_rng(2)
    pos, goals = rng.integers(0, 50, (10, 2)), rng.integers(0, 50, (10, 2))
    on_goal = rng.random(10) < 0.5
    msg = roundtrip(conv.make_fleet_state(5, pos, goals, on_goal, rng.integers(0, 5, 10),
                                          FleetState.STATUS_SUCCESS, missed=3, rejected=1,
                                          late=2, step_latency_ms=1.5))
    state = conv.read_fleet_state(msg)
    np.testing.assert_array_equal(state["positions"], pos)
    np.testing.assert_array_equal(state["goals"], goals)
    np.testing.assert_array_equal(state["on_goal"], on_goal)
    assert (state["step"], state["status"], state["missed_actions"], state["late_messages"]) == (5, 1, 3, 2)
    metrics = {"ISR": 0.5, "CSR": 0.0, "SoC": 12, "makespan": 9, "ep_length": 10,
               "missed_actions": 1, "rejected_messages": 2, "late_messages": 3,
               "mean_step_latency_ms": 1.25, "max_step_latency_ms": 4.5}
    result = roundtrip(conv.make_episode_result(FleetState.STATUS_TRUNCATED, metrics))
    assert conv.read_episode_result(result) == {"status": FleetState.STATUS_TRUNCATED, **metrics}
    for m in (EpisodeResult(isr=0.5, soc=12), WeightsUpdate(path="/x.pt", from_step=4, request_id="r"),
              WeightsStatus(node_name="/n", success=True, effective_step=3),
              ReloadWeights.Request(path="/w.pt", from_step=7),
              ReloadWeights.Response(success=False, message="bad", checkpoint_id="c", effective_step=1)):
        assert roundtrip(m) == m


def test_occupancy_grid_roundtrip():
    grid = np.random.default_rng(3).random((7, 11)) < 0.3
    msg = roundtrip(conv.grid_to_occupancy(grid))
    assert (msg.info.height, msg.info.width) == (7, 11)
    assert msg.data[3 * 11 + 4] == (100 if grid[3, 4] else 0)  # row-major (row, col)
    np.testing.assert_array_equal(conv.occupancy_to_grid(msg), grid)


def test_fixed_token_array_is_length_checked():
    # With ROS_PYTHON_CHECK_FIELDS=1 the generated class refuses a short fixed array...
    with pytest.raises(AssertionError):
        AgentObservation(tokens=np.zeros(10, np.uint8))
    # ...and the conversions refuse it regardless of that variable.
    with pytest.raises(conv.MessageError, match="256 tokens"):
        conv.make_observation(0, 0, np.zeros(255, np.uint8))


def test_malformed_messages_are_rejected_with_reasons():
    bad = ObservationArray(shard_id=1, step=3)
    bad.agent_ids = [0, 1]
    bad.tokens = [0] * 300
    with pytest.raises(conv.MessageError, match="300 tokens for 2 agents"):
        conv.read_observation_array(bad)
    out_of_vocab = ObservationArray(agent_ids=[0], tokens=[70] * 256)
    with pytest.raises(conv.MessageError, match="outside the vocabulary"):
        conv.read_observation_array(out_of_vocab)
    with pytest.raises(conv.MessageError, match="3 actions for 2 agent ids"):
        conv.read_action_array(ActionArray(agent_ids=[0, 1], actions=[0, 1, 2]))
    with pytest.raises(conv.MessageError, match="not in 0..4"):
        conv.read_action_array(ActionArray(agent_ids=[0], actions=[9]))
    with pytest.raises(conv.MessageError, match="not in 0..4"):
        conv.make_action(0, 0, 5, "")
    with pytest.raises(conv.MessageError, match="do not fit"):
        conv.read_fleet_state(FleetState(num_agents=3, positions=[0, 0], goals=[0] * 6, on_goal=[True] * 3))


def test_topic_names_and_shards():
    # Relative names, never padded: they resolve inside the fleet's namespace.
    assert agent_topic(7, 8, "observation") == "agent_7/observation"
    assert agent_topic(7, 1024, "action") == "agent_7/action"
    assert shard_topic(3, 12, "observation") == "shard_3/observation"
    assert agent_name(7, 1024) == "agent_7" and shard_name(3, 12) == "shard_3"
    assert fleet_namespace(None) == "/" and fleet_namespace("robots/a/") == "/robots/a"
    assert in_namespace("/robots/a", "fleet/state") == "/robots/a/fleet/state"
    assert in_namespace("/", "agent_7/action") == "/agent_7/action"
    with pytest.raises(NamespaceError, match="invalid namespace"):
        fleet_namespace("two words")
    b = shard_bounds(1024, 3)
    assert b[0] == 0 and b[-1] == 1024 and np.all(np.diff(b) >= 341)
    with pytest.raises(ValueError, match="shards must be in"):
        shard_bounds(4, 5)


def test_fleet_environment_is_loopback_only_by_default():
    from mapf_gpt_ros.environment import LOCALHOST_PROFILE, fleet_environment

    env = fleet_environment(42, allow_network=False, base={"ROS_STATIC_PEERS": "10.0.0.1"})
    assert env["ROS_DOMAIN_ID"] == "42"
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(LOCALHOST_PROFILE)
    assert "ROS_STATIC_PEERS" not in env
    profile = LOCALHOST_PROFILE.read_text()
    import xml.etree.ElementTree as ET
    ET.fromstring(profile)  # well-formed, or Fast DDS would silently fall back to its defaults
    assert "<address>127.0.0.1</address>" in profile and "<useBuiltinTransports>false" in profile
    open_env = fleet_environment(None, allow_network=True, base={})
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE" not in open_env and "FASTRTPS_DEFAULT_PROFILES_FILE" not in open_env
    with pytest.raises(ValueError, match="0..232"):
        fleet_environment(300)
