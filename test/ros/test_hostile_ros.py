"""The fleet against hostile peers, in-process where the rule is pure Python (the action
inbox, the weights reloader, the sender check over a faked graph) and over DDS where it
takes the graph: a policy node that dies and a stranger that takes its topic, forged
observations and fleet states, oversized shard messages, and the launcher's leftovers."""
from __future__ import annotations

import math
from pathlib import Path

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
    from mapf_gpt_core.checkpoint import save_checkpoint
    from mapf_gpt_core.model import random_model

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


# ------------------------------------------------------------------------------ who may speak (a faked graph)

class _Info:
    def __init__(self, gid: int, name: str, namespace: str = "/"):
        self.endpoint_gid = bytes([gid]) * 16
        self.node_name, self.node_namespace = name, namespace


class _Graph:
    """A node's view of the graph: who publishes on a topic, and the matched count."""

    def __init__(self, namespace: str = "/"):
        self.publishers: dict[str, list] = {}
        self.log = _Log()
        self.namespace = namespace

    def get_publishers_info_by_topic(self, topic):
        return list(self.publishers.get(topic, []))

    def get_namespace(self):
        return self.namespace

    def get_logger(self):
        return self.log


class _Sub:
    def __init__(self, graph: _Graph, topic: str):
        self.graph, self.topic_name = graph, topic

    def get_publisher_count(self):
        return len(self.graph.publishers.get(self.topic_name, []))


def _registry(tmp_path, *infos):
    from mapf_gpt_ros.publisher_registry import PublisherRegistry

    graph = _Graph()
    graph.publishers["/agent_0/action"] = list(infos)
    vouch_file = tmp_path / "vouched"
    registry = PublisherRegistry(graph, [_Sub(graph, "/agent_0/action")], vouch_file=str(vouch_file))
    registry.register()
    return graph, registry, vouch_file


def test_a_dead_nodes_topic_is_not_taken_by_the_next_publisher(tmp_path):
    graph, registry, _ = _registry(tmp_path, _Info(1, "agent_0"))
    assert registry.refusal(0) is None
    graph.publishers["/agent_0/action"] = []                 # the policy node died
    registry.poll()                                           # (what the simulator does as it waits)
    graph.publishers["/agent_0/action"] = [_Info(2, "agent_0")]  # a stranger, even with its name
    why = registry.refusal(0)
    assert why is not None and "the registered one is gone; nobody vouched" in why
    assert registry.refusal(0) == why                         # and every later message too
    assert [m for level, m in graph.log.lines if "unregistered publisher" in m] == [why]  # logged once


def test_a_restart_the_launcher_vouched_for_is_registered_once(tmp_path):
    from mapf_gpt_ros.publisher_registry import vouch

    graph, registry, vouch_file = _registry(tmp_path, _Info(1, "agent_0"))
    graph.publishers["/agent_0/action"] = []
    registry.poll()
    vouch(vouch_file, ["/agent_0"])
    graph.publishers["/agent_0/action"] = [_Info(2, "agent_0")]
    assert registry.refusal(0) is None
    assert any("re-registered publisher /agent_0" in m for _, m in graph.log.lines)
    graph.publishers["/agent_0/action"] = []                  # it dies again: the vouch is spent
    registry.poll()
    graph.publishers["/agent_0/action"] = [_Info(3, "agent_0")]
    assert "nobody vouched" in registry.refusal(0)
    vouch(vouch_file, ["/agent_0"])                           # the launcher restarts it again
    graph.publishers["/agent_0/action"] = []
    registry.poll()
    graph.publishers["/agent_0/action"] = [_Info(4, "agent_0")]
    assert registry.refusal(0) is None


def test_a_vouch_is_for_one_publisher_alone_on_the_topic(tmp_path):
    from mapf_gpt_ros.publisher_registry import vouch

    graph, registry, vouch_file = _registry(tmp_path, _Info(1, "agent_0"))
    vouch(vouch_file, ["/agent_0"])
    graph.publishers["/agent_0/action"] = [_Info(2, "agent_0"), _Info(3, "intruder")]
    assert "ambiguous" in registry.refusal(0)
    graph.publishers["/agent_0/action"] = [_Info(3, "intruder")]
    assert "ambiguous" in registry.refusal(0)                  # vouched for /agent_0, not it


def test_the_simulators_topics_count_only_from_the_simulator():
    from mapf_gpt_ros.publisher_registry import SenderGate

    graph = _Graph("/fleet_a")
    sub = _Sub(graph, "/fleet_a/fleet/state")
    gate = SenderGate(graph, sub, poll=False)
    assert gate.expected == ("/fleet_a/simulator", "/fleet_a/world")
    graph.publishers[sub.topic_name] = [_Info(9, "rogue", "/fleet_a")]
    assert "other than /fleet_a/simulator or /fleet_a/world" in gate.refusal()
    graph.publishers[sub.topic_name] = []                      # it leaves (seen by the poll)
    gate.poll()
    graph.publishers[sub.topic_name] = [_Info(1, "simulator", "/fleet_a")]
    assert gate.refusal() is None
    graph.publishers[sub.topic_name] = [_Info(1, "simulator", "/fleet_a"), _Info(9, "rogue", "/fleet_a")]
    assert "(/fleet_a/rogue): its messages are ambiguous" in gate.refusal()
    graph.publishers[sub.topic_name] = [_Info(1, "simulator", "/fleet_a")]
    assert gate.refusal() is None
    graph.publishers[sub.topic_name] = []
    gate.poll()
    graph.publishers[sub.topic_name] = [_Info(2, "simulator", "/fleet_a")]  # a second "simulator"
    assert gate.refusal() is not None and gate.rejected == 3


def test_the_gate_names_the_simulator_node():
    from mapf_gpt_ros.publisher_registry import SIMULATOR_NODES
    from mapf_gpt_ros.simulator_node import SimulatorNode
    from mapf_gpt_ros.world_node import RobotWorldNode

    assert SIMULATOR_NODES == (SimulatorNode.node_name, RobotWorldNode.node_name)


# ------------------------------------------------------------------------------ sizes

def test_a_shard_message_larger_than_the_shard_is_refused_unread():
    from mapf_gpt_msgs.msg import ObservationArray
    from mapf_gpt_ros.shard_policy_node import MAX_SHARD_AGENTS, shard_size_refusal

    own = np.arange(8, 16)
    ok = ObservationArray(shard_id=1, step=0, agent_ids=list(range(8, 16)), tokens=[0] * (8 * 256))
    assert shard_size_refusal(ok, own) is None
    big = ObservationArray(shard_id=1, step=0, agent_ids=list(range(100_000)), tokens=[])
    assert "more than the shard's 8 agents" in shard_size_refusal(big, own)
    tokens = ObservationArray(shard_id=1, step=0, agent_ids=[8], tokens=[0] * (9 * 256))
    assert shard_size_refusal(tokens, own) is not None
    assert shard_size_refusal(big, None) is None and MAX_SHARD_AGENTS < 2 ** 32


# ------------------------------------------------------------------------------ recordings

def test_a_recording_without_the_episodes_end_keeps_the_old_file(tmp_path):
    from mapf_gpt_msgs.msg import FleetState
    from mapf_gpt_ros.recorder_node import StreamingRecording, incomplete_path

    out = tmp_path / "fleet.rrd"
    out.write_bytes(b"the old recording")
    rec = StreamingRecording(str(out), "test")
    rec.set_map(np.zeros((4, 4), bool))
    goals = np.array([[0, 0]])
    for step in range(3):
        rec.add({"step": step, "positions": goals, "goals": goals, "status": FleetState.STATUS_RUNNING,
                 "missed_actions": 0, "rejected_messages": 0, "late_messages": 0, "step_latency_ms": 1.0})
    assert rec.close()
    assert out.read_bytes() == b"the old recording"
    assert Path(incomplete_path(str(out))).stat().st_size > 0
    assert incomplete_path(str(out)) == str(tmp_path / "fleet.incomplete.rrd")


# ------------------------------------------------------------------------------ over DDS

def _context():
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    return context, executor


def _spin_until(executor, predicate, timeout, what):
    import time

    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    assert predicate(), f"timed out waiting for {what}"


@pytest.mark.ros
def test_a_forged_observation_step_is_never_served_nor_scheduled_by(ros, helpers, tmp_path):
    """A stranger's observation with step 2^32-1 gets no answer and does not move the node's
    step; a reload then takes effect at the simulator's next step, not at 2^32."""
    import subprocess
    import sys
    import time

    import rclpy

    from mapf_gpt_core.policy import Policy
    from mapf_gpt_msgs.msg import AgentAction, AgentObservation
    from mapf_gpt_msgs.srv import ReloadWeights
    from mapf_gpt_ros import qos

    left = helpers["biased_checkpoint"](tmp_path / "left.pt", action=3)
    up = helpers["biased_checkpoint"](tmp_path / "up.pt", action=1)
    up_id = Policy(str(up)).checkpoint_id
    proc = subprocess.Popen([sys.executable, "-m", "mapf_gpt_ros.policy_node", "--weights", str(left),
                             "--agent-id", "1", "--num-agents", "2", "--greedy", "true"],
                            env=ros["env"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context, executor = _context()
    sim = rclpy.create_node("simulator", context=context)
    executor.add_node(sim)
    answers = []
    sim.create_subscription(AgentAction, "/agent_1/action", answers.append, qos.ACTION_QOS)
    obs = sim.create_publisher(AgentObservation, "/agent_1/observation", qos.STEP_QOS)
    tokens = np.zeros(256, np.uint8)
    try:
        _spin_until(executor, lambda: obs.get_subscription_count() > 0 and len(
            sim.get_publishers_info_by_topic("/agent_1/action")) > 0, 90, "the policy node")
        time.sleep(0.3)
        obs.publish(AgentObservation(agent_id=1, step=0, tokens=tokens))
        _spin_until(executor, lambda: len(answers) == 1, 30, "the answer to step 0")
        rogue = rclpy.create_node("rogue", context=context)
        executor.add_node(rogue)
        forged = rogue.create_publisher(AgentObservation, "/agent_1/observation", qos.STEP_QOS)
        _spin_until(executor, lambda: forged.get_subscription_count() > 0, 30, "the rogue to match")
        time.sleep(0.5)
        forged.publish(AgentObservation(agent_id=1, step=4294967295, tokens=tokens))
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        assert len(answers) == 1                               # the forged step got no answer
        rogue.destroy_node()
        client = sim.create_client(ReloadWeights, "/agent_1/reload_weights")
        _spin_until(executor, lambda: client.service_is_ready(), 30, "the reload service")
        future = client.call_async(ReloadWeights.Request(path=str(up), from_step=0))
        _spin_until(executor, future.done, 30, "the reload answer")
        answer = future.result()
        assert answer.success and answer.effective_step == 1, answer.message
        time.sleep(1.0)                                        # the rogue's leaving is seen
        obs.publish(AgentObservation(agent_id=1, step=1, tokens=tokens))
        _spin_until(executor, lambda: len(answers) == 2, 30, "the answer to step 1")
        assert (answers[1].step, answers[1].action, answers[1].checkpoint_id) == (1, 1, up_id)
    finally:
        rclpy.shutdown(context=context)
        proc.kill()
        out = proc.communicate(timeout=30)[0]
    assert "other than /simulator or /world on /agent_1/observation (/rogue)" in out, out[-3000:]


_ROGUE_STATE = """
import time, rclpy
from mapf_gpt_msgs.msg import FleetState
from mapf_gpt_ros import qos
rclpy.init()
node = rclpy.create_node("rogue")
pub = node.create_publisher(FleetState, qos.FLEET_STATE_TOPIC, qos.STATE_QOS)
deadline = time.monotonic() + 60
while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
end = time.monotonic() + 3.0
while time.monotonic() < end:   # a forged final state, again and again
    pub.publish(FleetState(step=4294967295, status=FleetState.STATUS_SUCCESS, num_agents=1,
                           positions=[0, 0], goals=[3, 3], on_goal=[False]))
    rclpy.spin_once(node, timeout_sec=0.2)
print("sent", flush=True)
node.destroy_node()
rclpy.shutdown()
"""


@pytest.mark.ros
def test_a_forged_final_state_does_not_end_the_recording(ros, tmp_path):
    import subprocess
    import sys
    import time

    import rclpy

    from mapf_gpt_msgs.msg import EpisodeResult, FleetState
    from mapf_gpt_ros import conversions as conv
    from mapf_gpt_ros import qos
    from nav_msgs.msg import OccupancyGrid

    out = tmp_path / "fleet.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "mapf_gpt_ros.recorder_node", "--output", str(out),
                             "--result-timeout", "0.5"],
                            env=ros["env"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context, executor = _context()
    sim = rclpy.create_node("simulator", context=context)
    executor.add_node(sim)
    grid = np.zeros((4, 4), bool)
    map_pub = sim.create_publisher(OccupancyGrid, qos.MAP_TOPIC, qos.MAP_QOS)
    state_pub = sim.create_publisher(FleetState, qos.FLEET_STATE_TOPIC, qos.STATE_QOS)
    result_pub = sim.create_publisher(EpisodeResult, qos.RESULT_TOPIC, qos.RESULT_QOS)
    pos, goals = np.array([[0, 0]]), np.array([[3, 3]])

    def state(step, status=FleetState.STATUS_RUNNING):
        return conv.make_fleet_state(step, pos, goals, np.array([False]), None, status, 0, 0, 0, 1.0)
    try:
        _spin_until(executor, lambda: state_pub.get_subscription_count() > 0, 90, "the recorder")
        map_pub.publish(conv.grid_to_occupancy(grid))
        time.sleep(1.5)  # the recorder's reader must match too (volatile states are not resent)
        for step in range(3):
            state_pub.publish(state(step))
        rogue_proc = subprocess.run([sys.executable, "-c", _ROGUE_STATE], env=ros["env"], timeout=120,
                                    capture_output=True, text=True)
        assert "sent" in rogue_proc.stdout, rogue_proc.stderr[-2000:]
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        assert proc.poll() is None                              # still recording
        for step in range(3, 6):
            state_pub.publish(state(step))
        state_pub.publish(state(5, FleetState.STATUS_TRUNCATED))
        result_pub.publish(conv.make_episode_result(FleetState.STATUS_TRUNCATED, {
            "ISR": 0.0, "missed_actions": 0, "rejected_messages": 0, "late_messages": 0,
            "mean_step_latency_ms": 1.0, "max_step_latency_ms": 1.0}))
        try:
            out_text = proc.communicate(timeout=60)[0]
        except subprocess.TimeoutExpired:
            proc.kill()
            pytest.fail("the recorder did not finish:\n" + proc.communicate()[0][-3000:])
    finally:
        rclpy.shutdown(context=context)
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out_text[-3000:]
    # (states published before the recorder's reader matched are not resent: volatile QoS)
    assert "final state at step 5 (status 2)" in out_text and "4294967295" not in out_text, out_text
    assert "other than /simulator or /world on /fleet/state (/rogue)" in out_text


@pytest.mark.ros
def test_a_dead_policy_nodes_topic_is_not_taken_over(ros, tmp_path):
    """The registered policy of agent 0 answers "right", then its node goes away; a stranger
    that then publishes "up" on the topic is never obeyed; a node the launcher vouched for
    ("down") is."""
    import json
    import subprocess
    import sys
    import time

    import rclpy

    from mapf_gpt_msgs.msg import AgentAction, AgentObservation
    from mapf_gpt_ros import qos
    from mapf_gpt_ros.publisher_registry import vouch

    out, vouched = tmp_path / "sim.json", tmp_path / "vouched"
    proc = subprocess.Popen([sys.executable, "-m", "mapf_gpt_ros.simulator_node", "--output", str(out),
                             "--map", "empty:16x16", "--agents", "2", "--max-steps", "14",
                             "--action-timeout", "0.3", "--startup-timeout", "60", "--step-period", "0.3",
                             "--vouch-file", str(vouched)],
                            env=ros["env"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context, executor = _context()
    nodes = {"policy": rclpy.create_node("agent_0", context=context)}
    executor.add_node(nodes["policy"])
    pubs = {"policy": (nodes["policy"].create_publisher(AgentAction, "/agent_0/action", qos.ACTION_QOS), 4)}
    phase = {"now": "policy"}

    def on_obs(msg):
        step = msg.step
        want = "policy" if step < 3 else "stranger" if step < 7 else "restarted"
        if want != phase["now"]:
            old = phase["now"]
            executor.remove_node(nodes[old])
            nodes.pop(old).destroy_node()
            pubs.pop(old)
            if want == "restarted":
                vouch(vouched, ["/restarted"])
            nodes[want] = rclpy.create_node(want, context=context)
            executor.add_node(nodes[want])
            pubs[want] = (nodes[want].create_publisher(AgentAction, "/agent_0/action", qos.ACTION_QOS),
                          1 if want == "stranger" else 2)
            phase["now"] = want
            time.sleep(0.3)
        pub, action = pubs[phase["now"]]
        pub.publish(AgentAction(agent_id=0, step=step, action=action, checkpoint_id=phase["now"]))

    watcher = rclpy.create_node("watcher", context=context)  # and agent 1's policy: it waits
    executor.add_node(watcher)
    watcher.create_subscription(AgentObservation, "/agent_0/observation", on_obs, qos.STEP_QOS)
    other = watcher.create_publisher(AgentAction, "/agent_1/action", qos.ACTION_QOS)
    watcher.create_subscription(AgentObservation, "/agent_1/observation", lambda m: other.publish(
        AgentAction(agent_id=1, step=m.step, action=0, checkpoint_id="wait")), qos.STEP_QOS)
    try:
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        stdout = proc.communicate(timeout=30)[0]
    finally:
        rclpy.shutdown(context=context)
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stdout[-3000:]
    result = json.loads(out.read_text())
    actions = np.asarray(result["actions"])[:, 0].tolist()
    assert len(actions) == 14 and 1 not in actions and "stranger" not in result["checkpoint_ids"], actions
    assert actions[:3] == [4, 4, 4] and 2 in actions[7:], actions
    assert "the registered one is gone; nobody vouched for a restart" in stdout
    assert "re-registered publisher /restarted" in stdout
    assert result["metrics"]["rejected_messages"] >= 3


@pytest.mark.ros
def test_the_fleet_leaves_no_temporary_folder(ros, helpers, tmp_path):
    env = {**ros["env"], "TMPDIR": str(tmp_path / "tmp")}
    (tmp_path / "tmp").mkdir()
    weights = helpers["random_checkpoint"](tmp_path / "w.pt")
    rc, out, result = helpers["run_fleet"](
        ["--map", "empty:6x6", "--agents", "2", "--max-steps", "3", "--weights", str(weights),
         "--log-dir", str(tmp_path / "logs")], env, tmp_path / "r.json")
    assert rc == 0 and result is not None, out[-3000:]
    assert list((tmp_path / "tmp").iterdir()) == []
    assert sorted(p.name for p in (tmp_path / "logs").iterdir())  # the logs asked for are kept
