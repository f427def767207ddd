"""Who may answer for an agent: the action publishers the simulator registered at start-up.

rclpy (Jazzy) does not tell a callback which writer sent a message, so the check is the
equivalent one on the graph: when the episode starts, each action topic's one publisher (its
endpoint GID) is registered; from then on the subscription's matched-publisher count is read
with every message (a C call, no graph query), and when it differs from what was last seen,
the topic's publishers are looked up by GID. While a publisher that is not registered is on
an agent's topic (or one the graph does not show yet), every message there is ambiguous and
rejected: an intruder is counted and logged, never obeyed, and its agent waits. A registered
publisher that is gone (a policy node that died) may be replaced: when none of the registered
ones is left and exactly one publisher is there, it is registered in its place (what
`mapf-gpt fleet --restart-policy-nodes` does). DDS security (SROS2, docs/ROS.md) is the
answer to an intruder that arrives before the fleet, or replaces a dead node first.
"""
from __future__ import annotations


def _gids(node, topic: str) -> dict:
    return {bytes(info.endpoint_gid): f"{info.node_namespace.rstrip('/')}/{info.node_name}"
            for info in node.get_publishers_info_by_topic(topic)}


class PublisherRegistry:
    """`PublisherRegistry(node, subscriptions)`; `register()` once at start-up; then
    `refusal(index)` per message on subscription `index`: None, or why it is rejected."""

    def __init__(self, node, subscriptions: list):
        self.node = node
        self.subs = list(subscriptions)
        self.registered: list[set] = [set() for _ in self.subs]
        self.seen_count = [-1] * len(self.subs)
        self.reason: list[str | None] = [None] * len(self.subs)

    def register(self) -> None:
        log = self.node.get_logger()
        for i, sub in enumerate(self.subs):
            publishers = _gids(self.node, sub.topic_name)
            if len(publishers) == 1:
                self.registered[i] = set(publishers)
            elif len(publishers) > 1:
                log.warning(f"{len(publishers)} publishers on {sub.topic_name} at start-up "
                            f"({sorted(publishers.values())}): none registered; its actions are "
                            f"rejected until one is left")
            self._refresh(i)

    def refusal(self, index: int) -> str | None:
        if self.subs[index].get_publisher_count() != self.seen_count[index]:
            self._refresh(index)
        return self.reason[index]

    def _refresh(self, i: int) -> None:
        sub = self.subs[i]
        count = sub.get_publisher_count()
        publishers = _gids(self.node, sub.topic_name)
        alive = self.registered[i] & set(publishers)
        unknown = {g: name for g, name in publishers.items() if g not in self.registered[i]}
        if not alive and len(publishers) == 1 and count == 1:
            self.registered[i] = set(publishers)
            if unknown:
                self.node.get_logger().warning(
                    f"{sub.topic_name}: registered publisher {next(iter(unknown.values()))} "
                    f"(the registered one is gone)")
            unknown = {}
        if len(publishers) < count:  # matched, but not in the graph yet: unknown too
            self.reason[i] = (f"{sub.topic_name} has {count - len(publishers)} publisher(s) "
                              f"the graph does not show yet")
            return  # seen_count stays stale: look again with the next message
        self.seen_count[i] = count
        self.reason[i] = (None if not unknown else
                          f"unregistered publisher on {sub.topic_name} "
                          f"({', '.join(sorted(unknown.values()))}): its messages are ambiguous")
