"""The policy node: decides actions from agents' local observations with the MAPF-GPT policy.

It serves either one agent (topics /agent_<id>/observation -> /agent_<id>/action) or a shard
(/shard_<k>/observation -> /shard_<k>/action, one batched model call per step). Several
per-agent nodes may share one process (`agent_ids`): each is still its own ROS node with its
own topics, service and model.

Weights hot-reload, three ways: the service ~/reload_weights (mapf_gpt_msgs/ReloadWeights), the
fleet-wide broadcast /fleet/reload_weights (WeightsUpdate; each node answers on
/fleet/weights_status), and, with `watch_weights`, a replaced weights file. The new file is
read and checked at once, but swapped in only when an observation for the requested step (by
default the node's next one) arrives: all callbacks run on one thread, so a step is never
served by two models. A bad file keeps the old weights and the answer says why. Every action
carries the checkpoint id of the weights that chose it.
"""
from __future__ import annotations

import os
import signal
import sys
import time

import numpy as np

from mapf_gpt_ros.naming import agent_topic, shard_bounds, shard_topic
from mapf_gpt_ros.nodecli import NodeCommand, Param

COMMAND = NodeCommand(
    prog="mapf-gpt-policy-node",
    description=__doc__.split("\n\n")[0] + " Serves one agent (agent_id), several agents with "
    "one node each (agent_ids) or one shard (shard_id).",
    params=[
        Param("weights", "", "checkpoint file (MAPF-GPT layout); required"),
        Param("agent_id", -1, "serve this agent's per-agent topics"),
        Param("agent_ids", [], "serve these agents, one ROS node each, in this process"),
        Param("num_agents", 0, "fleet size (fixes the zero padding of /agent_<id> topic names)"),
        Param("shard_id", -1, "serve shard k's topics /shard_<k>/... instead"),
        Param("num_shards", 0, "number of shards of the fleet (with shard_id)"),
        Param("device", "", "torch device for inference: cpu, cuda, cuda:N, mps (empty: CUDA, then MPS, then CPU)"),
        Param("precision", "auto", "inference precision: auto (bf16 where native), float32, bfloat16",
              choices=["auto", "float32", "bfloat16"]),
        Param("batch_size", 0, "agents per model call (0: the Policy's default for the device)"),
        Param("greedy", False, "argmax decisions; false samples from the policy's distribution "
              "(as MAPF-GPT does)"),
        Param("seed", 0, "sampling seed; each node adds its agent id (or shard id), so agents do "
              "not share one random stream while shard 0 keeps exactly `seed`"),
        Param("watch_weights", False, "reload when the weights file is replaced on disk"),
        Param("watch_period", 0.5, "seconds between checks of the weights file (watch_weights)"),
        Param("threads", 1, "torch intra-op threads per process (0: torch's default)"),
    ],
)


def _file_signature(path: str):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_ino, st.st_mtime_ns, st.st_size)


def _make_node_class():
    from rclpy.node import Node

    from mapf_gpt_msgs.msg import ActionArray, AgentAction, AgentObservation, ObservationArray
    from mapf_gpt_msgs.msg import WeightsStatus, WeightsUpdate
    from mapf_gpt_msgs.srv import ReloadWeights

    from mapf_gpt_core.model import CheckpointError, read_checkpoint
    from mapf_gpt_core.policy import ID_LENGTH, Policy

    from mapf_gpt_ros import conversions as conv
    from mapf_gpt_ros import qos

    class PolicyNode(Node):
        """One agent (agent >= 0) or one shard (shard >= 0)."""

        def __init__(self, values: dict, agent: int = -1, shard: int = -1):
            name = (f"mapf_gpt_policy_agent_{agent}" if agent >= 0 else f"mapf_gpt_policy_shard_{shard}")
            # Parameters were parsed once for the process; each node exposes them too.
            from rclpy.parameter import Parameter
            overrides = [Parameter(k, value=v) for k, v in values.items()
                         if not (isinstance(v, list) and not v)]
            super().__init__(name, parameter_overrides=overrides,
                             automatically_declare_parameters_from_overrides=True)
            self.values = values
            self.agent, self.shard = agent, shard
            self.weights_path = values["weights"]
            if not self.weights_path:
                raise ValueError("parameter `weights` (a checkpoint file) is required")
            self.policy = self._new_policy(self.weights_path)  # CheckpointError -> exit
            self._warm_up(self.policy)
            self.staged = None  # (path, from_step, checkpoint_id) checked, not yet in use
            self.batcher = None  # AgentBatcher when several per-agent nodes share the process
            self.last_step = -1
            self._watch_sig = _file_signature(self.weights_path)
            self.get_logger().info(f"serving {'agent ' + str(agent) if agent >= 0 else 'shard ' + str(shard)} "
                                   f"with {self.weights_path} (checkpoint {self.policy.checkpoint_id})")

            if agent >= 0:
                n = int(values["num_agents"])
                if n < 1:
                    raise ValueError("num_agents (the fleet size) is required: it fixes the zero "
                                     "padding of the /agent_<id> topic names")
                if agent >= n:
                    raise ValueError(f"agent_id {agent} is not below num_agents {n}")
                self.act_pub = self.create_publisher(AgentAction, agent_topic(agent, n, "action"), qos.ACTION_QOS)
                self.obs_sub = self.create_subscription(AgentObservation, agent_topic(agent, n, "observation"),
                                                        self._on_agent_observation, qos.STEP_QOS)
            else:
                k = int(values["num_shards"])
                if not 0 <= shard < k:
                    raise ValueError(f"shard_id {shard} is not in 0..num_shards-1 (num_shards={k})")
                if int(values["num_agents"]) > 0:
                    b = shard_bounds(int(values["num_agents"]), k)
                    self.expected_ids = np.arange(b[shard], b[shard + 1])
                else:
                    self.expected_ids = None
                self.act_pub = self.create_publisher(ActionArray, shard_topic(shard, k, "action"), qos.ACTION_QOS)
                self.obs_sub = self.create_subscription(ObservationArray, shard_topic(shard, k, "observation"),
                                                        self._on_shard_observation, qos.STEP_QOS)
            self.create_service(ReloadWeights, "~/" + qos.RELOAD_SERVICE, self._on_reload_service)
            self.create_subscription(WeightsUpdate, qos.RELOAD_TOPIC, self._on_reload_broadcast, qos.CONTROL_QOS)
            self.status_pub = self.create_publisher(WeightsStatus, qos.WEIGHTS_STATUS_TOPIC, qos.CONTROL_QOS)
            if values["watch_weights"]:
                self.create_timer(max(0.05, float(values["watch_period"])), self._check_weights_file)
            self._WeightsStatus = WeightsStatus
            self._conv = conv

        def _new_policy(self, path: str):
            threads = int(self.values["threads"])
            offset = self.agent if self.agent >= 0 else self.shard
            return Policy(path, device=self.values["device"] or None, greedy=bool(self.values["greedy"]),
                          seed=int(self.values["seed"]) + offset, num_threads=threads if threads > 0 else None,
                          precision=self.values["precision"],
                          batch_size=int(self.values["batch_size"]) or None)

        @staticmethod
        def _warm_up(policy) -> None:
            """One forward pass now, so step 0 does not pay torch's first-call costs (oneDNN
            kernel selection, autocast). Policy.logits does not touch the sampler."""
            policy.logits(np.zeros((1, conv.NUM_TOKENS), dtype=np.uint8))

        # -------------------------------------------------------------- reload
        def reload(self, path: str, from_step: int) -> tuple[bool, str, str, int]:
            """Read and check `path` now; swap it in from `from_step` (or the next step)."""
            path = os.path.abspath(path or self.weights_path)
            effective = max(int(from_step), self.last_step + 1)
            try:
                checkpoint = read_checkpoint(path)
            except (CheckpointError, OSError, ValueError) as exc:
                message = f"kept checkpoint {self.policy.checkpoint_id}: cannot load {path}: {exc}"
                self.get_logger().error(message)
                return False, message, self.policy.checkpoint_id, self.last_step + 1
            new_id = checkpoint.sha256[:ID_LENGTH]
            self.staged = (path, effective, new_id)
            self.weights_path = path
            self._watch_sig = _file_signature(path)
            message = f"loaded {path} (checkpoint {new_id}); in use from step {effective}"
            self.get_logger().info(message)
            return True, message, new_id, effective

        def _apply_staged(self, step: int) -> None:
            """Swap at a step boundary. Policy.load_weights keeps the sampling generator, so a
            reload does not restart the random stream; it re-reads the (atomically written)
            file, and if that fails now the old weights stay."""
            if self.staged is None or step < self.staged[1]:
                return
            path, _, expected = self.staged
            self.staged = None
            try:
                got = self.policy.load_weights(path)
            except (CheckpointError, OSError, ValueError) as exc:
                self.get_logger().error(f"step {step}: kept checkpoint {self.policy.checkpoint_id}: "
                                        f"{path} became unreadable: {exc}")
                return
            if got != expected:
                self.get_logger().warning(f"{path} changed again after it was checked: using {got}")
            self.get_logger().info(f"step {step}: now deciding with checkpoint {got}")

        def _on_reload_service(self, request, response):
            response.success, response.message, response.checkpoint_id, response.effective_step = \
                self.reload(request.path, request.from_step)
            return response

        def _on_reload_broadcast(self, msg) -> None:
            ok, message, checkpoint_id, effective = self.reload(msg.path, msg.from_step)
            status = self._WeightsStatus()
            status.node_name = self.get_fully_qualified_name()
            status.request_id = msg.request_id
            status.success, status.message = ok, message
            status.checkpoint_id, status.effective_step = checkpoint_id, effective
            self.status_pub.publish(status)

        def _check_weights_file(self) -> None:
            sig = _file_signature(self.weights_path)
            if sig is not None and sig != self._watch_sig:
                self._watch_sig = sig
                self.get_logger().info(f"{self.weights_path} changed on disk: reloading")
                self.reload(self.weights_path, 0)

        # -------------------------------------------------------------- decisions
        def _on_agent_observation(self, msg) -> None:
            if msg.agent_id != self.agent:
                self.get_logger().warning(f"ignored observation for agent {msg.agent_id} on agent {self.agent}'s topic")
                return
            try:
                tokens = self._conv.read_observation(msg)
            except self._conv.MessageError as exc:
                self.get_logger().warning(f"ignored observation: {exc}")
                return
            self._apply_staged(msg.step)
            if self.last_step < 0:
                self.get_logger().info(f"first observation (step {msg.step})")
            self.last_step = max(self.last_step, int(msg.step))
            if self.batcher is not None:  # decided together with this process's other agents
                self.batcher.add(self, int(msg.step), tokens)
                return
            t0 = time.perf_counter()
            action = int(self.policy.act(tokens[None, :])[0])
            self.publish_action(int(msg.step), action, (time.perf_counter() - t0) * 1e3)

        def publish_action(self, step: int, action: int, decision_ms: float) -> None:
            self.act_pub.publish(self._conv.make_action(self.agent, step, action,
                                                        self.policy.checkpoint_id, decision_ms))

        def _on_shard_observation(self, msg) -> None:
            try:
                ids, tokens = self._conv.read_observation_array(msg)
            except self._conv.MessageError as exc:
                self.get_logger().warning(f"ignored observation: {exc}")
                return
            if self.expected_ids is not None and not np.array_equal(ids, self.expected_ids):
                self.get_logger().warning(f"step {msg.step}: shard {self.shard} got agent ids "
                                          f"{ids[:4].tolist()}..., not its own; answering them anyway")
            self._apply_staged(msg.step)
            t0 = time.perf_counter()
            actions = self.policy.act(tokens) if ids.size else np.zeros(0, np.int64)
            decision_ms = (time.perf_counter() - t0) * 1e3
            self.last_step = max(self.last_step, int(msg.step))
            self.act_pub.publish(self._conv.make_action_array(
                self.shard, msg.step, ids, np.asarray(actions), self.policy.checkpoint_id, decision_ms))

    return PolicyNode


SPIN_TIMEOUT = 0.05  # seconds; also how often an idle node looks at its stop flag


class AgentBatcher:
    """Per-agent nodes hosted by one process decide together: their observations for a step
    are gathered (briefly, from what the executor has ready) and decided in one batched call
    per set of nodes that hold the same weights. Each agent still decides from its own
    observation only; batching is how the process spends its CPU, not what it computes
    (with sampling, a group draws from its first node's random stream)."""

    def __init__(self, nodes: list, gather_s: float = 0.01):
        self.nodes = nodes
        self.gather_s = gather_s
        self.pending: list[tuple] = []
        for node in nodes:
            node.batcher = self

    def add(self, node, step: int, tokens: np.ndarray) -> None:
        self.pending.append((node, step, tokens))

    def gather(self, waiter, executor) -> None:
        """Wait a few ms more while agents of the newest step are missing, so that one
        batched call serves every hosted agent (the simulator publishes a step's
        observations back to back, so they arrive together)."""
        deadline = time.monotonic() + self.gather_s
        while self.pending:
            newest = max(step for _, step, _ in self.pending)
            have = sum(1 for _, step, _ in self.pending if step == newest)
            remaining = deadline - time.monotonic()
            if have >= len(self.nodes) or remaining <= 0:
                return
            _, others = waiter.wait(remaining)
            if others:
                executor.spin_once(timeout_sec=0)

    def flush(self) -> None:
        groups: dict[str, list] = {}
        for item in self.pending:
            groups.setdefault(item[0].policy.checkpoint_id, []).append(item)
        self.pending = []
        for items in groups.values():
            t0 = time.perf_counter()
            actions = items[0][0].policy.act(np.stack([tokens for _, _, tokens in items]))
            decision_ms = (time.perf_counter() - t0) * 1e3
            for (node, step, _), action in zip(items, actions):
                node.publish_action(step, int(action), decision_ms)


def main(argv: list[str] | None = None) -> int:
    overrides, ros_args = COMMAND.parse(argv)
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=["mapf-gpt-policy-node", *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    stop = {"flag": False}

    def on_signal(signum, _frame):
        stop["flag"] = True
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        # Read the parameters once with a throwaway node (flags and --ros-args -p both count).
        probe = rclpy.create_node("mapf_gpt_policy_params")
        try:
            values = COMMAND.declare(probe, overrides)
        finally:
            probe.destroy_node()
        cls = _make_node_class()
        agents = list(values["agent_ids"]) or ([int(values["agent_id"])] if int(values["agent_id"]) >= 0 else [])
        if agents and int(values["shard_id"]) >= 0:
            raise ValueError("give either agent_id/agent_ids or shard_id, not both")
        if agents:
            nodes = [cls(values, agent=a) for a in agents]
        elif int(values["shard_id"]) >= 0:
            nodes = [cls(values, shard=int(values["shard_id"]))]
        else:
            raise ValueError("nothing to serve: set agent_id, agent_ids or shard_id")
        executor = SingleThreadedExecutor()
        for node in nodes:
            executor.add_node(node)
        batcher = AgentBatcher(nodes) if len(nodes) > 1 and agents else None
        # Observations are read through one wait set built once (step_wait); the executor
        # only serves the rare rest (reload service and broadcast, parameters, the timer).
        from mapf_gpt_ros.step_wait import StepWaiter
        waiter = StepWaiter(nodes[0].context, [node.obs_sub for node in nodes], nodes)
        while not stop["flag"]:
            _, others = waiter.wait(SPIN_TIMEOUT)
            if others:
                executor.spin_once(timeout_sec=0)
            if batcher is not None and batcher.pending:
                batcher.gather(waiter, executor)
                batcher.flush()
        return 0
    except ExternalShutdownException:
        return 0
    except Exception as exc:  # CheckpointError, ValueError: say why and exit non-zero
        name = type(exc).__name__
        print(f"mapf-gpt-policy-node: {name}: {exc}", file=sys.stderr)
        return 2
    finally:
        for node in nodes:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
