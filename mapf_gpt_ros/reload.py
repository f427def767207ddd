"""`mapf-gpt reload --weights PATH`: hot-reload every policy node of a running fleet.

Finds every ~/reload_weights service (mapf_gpt_msgs/srv/ReloadWeights) on the fleet's domain,
calls them all, and prints which nodes took the new weights, from which step, and why the
others did not. With --broadcast it publishes one WeightsUpdate on NS/fleet/reload_weights
instead and collects the nodes' answers from NS/fleet/weights_status (NS: --namespace). A
node that cannot load the file keeps its old weights. Exits 0 only when at least one node was found and all took
the new weights.
"""
from __future__ import annotations

import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from mapf_gpt_core.config import add_options, option

DESCRIPTION = __doc__
SERVICE_TYPE = "mapf_gpt_msgs/srv/ReloadWeights"
DISCOVERY_S = 3.0          # --discovery without --expect: whatever answers by then
EXPECT_DISCOVERY_S = 60.0  # --discovery with --expect N: it returns as soon as N are found


def add_arguments(parser) -> None:
    add_options(parser, ReloadCommandOptions)


@dataclass
class ReloadCommandOptions:
    """`mapf-gpt reload`'s options."""

    weights: str = option(None, "checkpoint file to load (made absolute)", required=True)
    from_step: int = option(0, "first simulator step that uses the new weights (0: each node's "
                            "next step)")
    broadcast: bool = option(False, "use the /fleet/reload_weights topic instead of calling each "
                             "node's service")
    expect: int = option(0, "wait up to --discovery seconds until this many policy nodes are "
                         "found, then reload them (0: whatever appears in --discovery s)")
    discovery: float | None = option(
        None, f"seconds to discover the fleet's policy nodes (default: {DISCOVERY_S:g} s, or "
        f"{EXPECT_DISCOVERY_S:g} s with --expect, enough for a fleet that is still starting)")
    timeout: float = option(30.0, "seconds to wait for the answers")
    namespace: str | None = option(None, "the fleet's --namespace (default: /): only its policy "
                                   "nodes reload")
    domain_id: int | None = option(None, "ROS_DOMAIN_ID of the fleet")
    allow_network: bool = option(False, "discover over real network interfaces (default: loopback "
                                 "only, like the fleet)")


def _discover(node, executor, seconds: float, expect: int) -> list[str]:
    """The reload services of the policy nodes directly in `node`'s namespace (the fleet's:
    NS/agent_3/reload_weights, never another fleet's NS/other/agent_3/...)."""
    ns = node.get_namespace().rstrip("/") + "/"
    deadline = time.monotonic() + seconds
    found: list[str] = []
    while True:
        found = sorted(name for name, types in node.get_service_names_and_types()
                       if SERVICE_TYPE in types and name.startswith(ns)
                       and name[len(ns):].count("/") == 1 and name.endswith("/reload_weights"))
        if expect and len(found) >= expect:
            return found
        if time.monotonic() >= deadline:
            return found
        executor.spin_once(timeout_sec=0.1)


def reload_fleet(node, executor, weights: str, from_step: int = 0, discovery: float = 3.0,
                 expect: int = 0, timeout: float = 30.0, broadcast: bool = False) -> list[dict]:
    """-> one dict per policy node: node, success, checkpoint_id, effective_step, message."""
    from mapf_gpt_msgs.msg import WeightsStatus, WeightsUpdate
    from mapf_gpt_msgs.srv import ReloadWeights

    from mapf_gpt_ros import qos

    services = _discover(node, executor, discovery, expect)
    results: list[dict] = []
    if broadcast:
        request_id = uuid.uuid4().hex
        answers: dict[str, dict] = {}

        def on_status(msg):
            if msg.request_id == request_id:
                answers[msg.node_name] = dict(node=msg.node_name, success=msg.success,
                                              checkpoint_id=msg.checkpoint_id,
                                              effective_step=msg.effective_step, message=msg.message)
        node.create_subscription(WeightsStatus, qos.WEIGHTS_STATUS_TOPIC, on_status, qos.CONTROL_QOS)
        pub = node.create_publisher(WeightsUpdate, qos.RELOAD_TOPIC, qos.CONTROL_QOS)
        wanted = max(expect, len(services))
        deadline = time.monotonic() + discovery
        while pub.get_subscription_count() < wanted and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        pub.publish(WeightsUpdate(path=weights, from_step=from_step, request_id=request_id))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and (len(answers) < wanted or not wanted):
            executor.spin_once(timeout_sec=0.1)
        return sorted(answers.values(), key=lambda r: r["node"])

    clients = {}
    for name in services:
        client = node.create_client(ReloadWeights, name)
        clients[name] = client
    futures = {}
    deadline = time.monotonic() + timeout
    for name, client in clients.items():
        while not client.service_is_ready() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        futures[name] = client.call_async(ReloadWeights.Request(path=weights, from_step=from_step))
    while time.monotonic() < deadline and not all(f.done() for f in futures.values()):
        executor.spin_once(timeout_sec=0.05)
    for name, future in futures.items():
        node_name = name[: -len("/reload_weights")]
        if future.done() and future.result() is not None:
            r = future.result()
            results.append(dict(node=node_name, success=r.success, checkpoint_id=r.checkpoint_id,
                                effective_step=r.effective_step, message=r.message))
        else:
            results.append(dict(node=node_name, success=False, checkpoint_id="", effective_step=-1,
                                message="no answer before the timeout"))
    return results


def reload_in_namespace(weights: str, namespace: str, env: dict, **kwargs) -> list[dict]:
    """reload_fleet from a short-lived node of its own rclpy context with the fleet's DDS
    settings (graph_client.client_node), so that a program that uses rclpy itself is not
    disturbed."""
    from mapf_gpt_ros.graph_client import client_node

    with client_node(namespace, env, "mapf_gpt_reload") as (node, executor):
        return reload_fleet(node, executor, str(weights), **kwargs)


def main(args) -> int:
    from mapf_gpt_ros.environment import apply_fleet_environment

    weights = Path(args.weights).expanduser().resolve()
    if not weights.is_file():
        why = "is a directory, not a weights file" if weights.is_dir() else "no such weights file"
        print(f"mapf-gpt reload: {weights}: {why}", file=sys.stderr)
        return 2
    from mapf_gpt_ros.naming import NamespaceError, fleet_namespace

    try:
        namespace = fleet_namespace(args.namespace)
    except NamespaceError as exc:
        print(f"mapf-gpt reload: {exc}", file=sys.stderr)
        return 2
    apply_fleet_environment(args.domain_id, args.allow_network)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    rclpy.init(args=["mapf-gpt-reload"])
    node = rclpy.create_node(f"mapf_gpt_reload_{uuid.uuid4().hex[:8]}", namespace=namespace)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        discovery = args.discovery
        if discovery is None:
            discovery = EXPECT_DISCOVERY_S if args.expect else DISCOVERY_S
        results = reload_fleet(node, executor, str(weights), args.from_step, discovery,
                               args.expect, args.timeout, args.broadcast)
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    if not results:
        print(f"mapf-gpt reload: no policy node found in {discovery:g} s (is a fleet running on "
              f"this domain and namespace?)", file=sys.stderr)
        return 1
    ok = sum(r["success"] for r in results)
    width = max(len(r["node"]) for r in results)
    print(f"| {'node':<{width}} | took it | checkpoint       | from step | message")
    for r in results:
        print(f"| {r['node']:<{width}} | {'yes' if r['success'] else 'NO':<7} | {r['checkpoint_id']:<16} "
              f"| {r['effective_step']:>9} | {r['message']}")
    print(f"{ok}/{len(results)} policy nodes took {weights}")
    if args.expect and len(results) < args.expect:
        print(f"mapf-gpt reload: expected {args.expect} nodes, found {len(results)}", file=sys.stderr)
        return 1
    return 0 if ok == len(results) else 1
