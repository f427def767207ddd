"""The policy process: one or more per-agent policy nodes, or one shard node, and their loop.

`python -m mapf_gpt_ros.policy_node --agent-id 3 --num-agents 12 --weights W.pt` serves one
agent (agent_policy_node.AgentPolicyNode); `--agent-ids 0 1 2 3` serves several, one ROS node
each, decided together (agent_batcher.AgentBatcher); `--shard-id K --num-shards N` serves a
shard (shard_policy_node.ShardPolicyNode). Weights hot-reload is weights_reloader.py; the
parameters are policy_params.py. Observations are read through one wait set built once
(step_wait.py); the executor serves only the rare rest (reload service and broadcast,
parameter requests, the watch timer).
"""
from __future__ import annotations

import os
import sys

from mapf_gpt_core.errors import OptionError
from mapf_gpt_ros.nodecli import to_options
from mapf_gpt_ros.policy_params import COMMAND, SERVING, ServingOptions

SPIN_TIMEOUT = 0.05  # seconds; also how often an idle process looks at its stop flag
SERVE_EVERY_S = 0.2  # while a process builds its nodes, it serves their requests this often


def read_serving(flags: dict) -> ServingOptions:
    """What this process serves, from flags and --ros-args (a short-lived node reads them)."""
    import rclpy

    probe = rclpy.create_node(f"policy_process_{os.getpid()}",
                              parameter_overrides=COMMAND.overrides_for(flags, SERVING))
    try:
        serving = to_options(ServingOptions, COMMAND.declare(probe, SERVING))
    finally:
        probe.destroy_node()
    serving.check()
    return serving


def build_nodes(serving: ServingOptions, flags: dict, executor=None) -> list:
    """The process's nodes, named-checked together (one discovery window for all), their
    topics opened after. With `executor`, each node joins it as soon as it exists and the
    executor serves their parameter services while the process starts."""
    import time

    from mapf_gpt_ros.agent_policy_node import NAME_TOPIC, AgentPolicyNode
    from mapf_gpt_ros.managed_policy_node import ManagedAgentPolicyNode
    from mapf_gpt_ros.name_guard import refuse_taken_names
    from mapf_gpt_ros.shard_policy_node import ShardPolicyNode

    # The fleet size checks the agent ids: pass what the process read.
    flags = {**flags, "num_agents": serving.num_agents, "num_shards": serving.num_shards}
    agents = serving.agents()
    started = served = time.monotonic()
    nodes = []
    if serving.lifecycle:  # unconfigured: the weights load at configure
        makers = [lambda a=a: ManagedAgentPolicyNode(a, flags) for a in agents]
    else:
        makers = [lambda a=a: AgentPolicyNode(a, flags, open_topics=False,
                                              share_with=nodes[0] if nodes else None)
                  for a in agents]
    for make in (makers
                 or [lambda: ShardPolicyNode(serving.shard_id, flags, open_topics=False)]):
        nodes.append(make())
        if executor is not None:
            executor.add_node(nodes[-1])
            if time.monotonic() - served > SERVE_EVERY_S:  # requests to the nodes made so far
                executor.spin_once(timeout_sec=0)    # (each pass waits on every entity: not
                served = time.monotonic()            # after every node of a hundred)

    def idle(seconds: float) -> None:
        if executor is None:
            time.sleep(seconds)
        else:
            executor.spin_once(timeout_sec=seconds)
    refuse_taken_names(nodes, NAME_TOPIC, started, idle)  # before any topic exists
    for node in nodes:
        node.open()
    return nodes


def main(argv: list[str] | None = None) -> int:
    flags, ros_args = COMMAND.parse(argv)
    from rclpy.executors import SingleThreadedExecutor

    from mapf_gpt_core.checkpoint import CheckpointError
    from mapf_gpt_ros.agent_batcher import AgentBatcher
    from mapf_gpt_ros.name_guard import NAME_TAKEN, NameTakenError
    from mapf_gpt_ros.signals import init_ros, shutdown_ros
    from mapf_gpt_ros.step_wait import StepWaiter

    stop = init_ros("policy_node", ros_args)
    nodes = []
    try:
        executor = SingleThreadedExecutor()
        try:
            serving = read_serving(flags)
            nodes = build_nodes(serving, flags, executor)
        except (OptionError, CheckpointError) as exc:
            print(f"policy_node: {type(exc).__name__}: {exc}", file=sys.stderr)
            return 2
        except NameTakenError as exc:
            print(f"policy_node: {exc}", file=sys.stderr)
            return NAME_TAKEN
        if serving.lifecycle:  # topics come and go with the transitions: the executor serves
            while not stop.requested:
                executor.spin_once(timeout_sec=SPIN_TIMEOUT)
            return 0
        batcher = AgentBatcher(nodes) if len(nodes) > 1 else None
        waiter = StepWaiter(nodes[0].context, [node.obs_sub for node in nodes], nodes)
        while not stop.requested:
            _, others = waiter.wait(SPIN_TIMEOUT)
            if others:
                executor.spin_once(timeout_sec=0)
            if batcher is not None and batcher.pending:
                batcher.gather(waiter, executor)
                batcher.flush()
        return 0
    finally:
        for node in nodes:
            node.destroy_node()
        shutdown_ros()


if __name__ == "__main__":
    sys.exit(main())
