"""What `--agent-topics` costs a shard node: making the agent_<k>/action publishers once, and
publishing one AgentAction per agent per step (conversions.make_action + publish, as
ShardPolicyNode._publish_agent_actions does), for shards of 64 to 1,024 agents: with nobody
listening, and with a reader on every topic (another node of the same process).

    bash scripts/netns.sh .venv/bin/python benchmarks/bench_agent_topics.py [--agents 64 256 1024]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from machine import header, load_average


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[64, 256, 1024])
    parser.add_argument("--steps", type=int, default=20)
    args = parser.parse_args()
    from mapf_gpt_ros.environment import apply_fleet_environment

    apply_fleet_environment(domain_id=78)
    import rclpy

    from mapf_gpt_msgs.msg import AgentAction
    from mapf_gpt_ros import conversions as conv
    from mapf_gpt_ros import qos
    from mapf_gpt_ros.naming import agent_topic

    print(header(), flush=True)
    rclpy.init()
    rows = []
    for n in args.agents:
        for readers in (False, True):
            node = rclpy.create_node(f"bench_shard_{n}_{int(readers)}")
            t0 = time.perf_counter()
            pubs = [node.create_publisher(AgentAction, agent_topic(k, kind="action"), qos.ACTION_QOS)
                    for k in range(n)]
            made = time.perf_counter() - t0
            reader = None
            if readers:
                reader = rclpy.create_node(f"bench_reader_{n}")
                for k in range(n):
                    reader.create_subscription(AgentAction, agent_topic(k, kind="action"),
                                               lambda m: None, qos.ACTION_QOS)
            rng = np.random.default_rng(0)
            actions = rng.integers(0, 5, n)
            p = rng.dirichlet(np.ones(5), n).astype(np.float32)
            stamp = node.get_clock().now().to_msg()
            times = []
            for step in range(args.steps):
                t0 = time.perf_counter()
                for k, pub in enumerate(pubs):
                    pub.publish(conv.make_action(k, step, int(actions[k]), "0123456789abcdef", 1.0, p[k],
                                                 stamp=stamp))
                times.append(time.perf_counter() - t0)
            rows.append((n, readers, made, float(np.median(times)), load_average()))
            if reader is not None:
                reader.destroy_node()
            node.destroy_node()
    rclpy.shutdown()
    print("\n| agents in the shard | readers | make the publishers (once) | publish one step (median) | per agent | load after |")
    print("|---:|---|---:|---:|---:|---|")
    for n, readers, made, step, after in rows:
        print(f"| {n} | {'one per topic' if readers else 'none'} | {made:.2f} s | {step * 1e3:.1f} ms | "
              f"{step / n * 1e6:.0f} us | {after} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
