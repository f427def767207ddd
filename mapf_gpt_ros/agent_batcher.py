"""Per-agent policy nodes hosted by one process decide together.

Their observations for a step are gathered (briefly, from what the wait set has ready) and
decided in one batched call per set of nodes that hold the same weights. Each agent still
decides from its own observation only; batching is how the process spends its CPU, not what
it computes (with sampling, a group draws from its first node's random stream).
"""
from __future__ import annotations

import time

import numpy as np

from mapf_gpt_core.policy import PolicyOutputError


class AgentBatcher:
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
            try:
                actions, probabilities = items[0][0].policy.decide(
                    np.stack([tokens for _, _, tokens in items]))
            except PolicyOutputError as exc:  # these agents wait; the simulator counts them
                items[0][0].get_logger().error(f"step {items[0][1]}: no actions for "
                                               f"{len(items)} agents: {exc}")
                continue
            decision_ms = (time.perf_counter() - t0) * 1e3
            for (node, step, _), action, p in zip(items, actions, probabilities):
                node.publish_action(step, int(action), decision_ms, p)
