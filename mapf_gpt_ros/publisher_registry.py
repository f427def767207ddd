"""Who may speak on a topic: the publishers registered for it, checked on the graph.

rclpy (Jazzy) does not tell a callback which writer sent a message, so the check is the
equivalent one on the graph. With every message (and every POLL_S seconds in between) two
numbers are read: the subscription's matched-publisher count (a C call) and how many
publishers it has ever matched (`MatchCounter`, from DDS's matched events, which StepWaiter
handles before the data of the same wake-up). When either differs from what was last seen,
the topic's publishers are looked up by endpoint GID (a graph query, 0.2 ms: too much for
every message of a large fleet). The count alone would miss a publisher that leaves and a
stranger that takes its place between two looks; the total of matches never repeats. Each
match is one publisher GID, so until the graph has shown as many distinct GIDs as there were
matches (and as many now as are matched), the graph lags and every message is refused. While a publisher that is not registered is on the
topic (or one the graph does not show yet), every message there is ambiguous and rejected:
a stranger is counted and logged, never obeyed.

Two uses:

- `PublisherRegistry`, the simulator's action topics. When the episode starts, each action
  topic's one publisher is registered for its agents (a topic with no publisher then takes
  the first one that appears alone, logged). A registered publisher that is gone (a policy
  node that died) is replaced only through `vouch`: the launcher that restarted the node
  names it (the vouch file, in the fleet's private work folder), and the one new publisher
  of that node is registered in its place, once per vouch, with a warning in the log.
  Anything else that appears there is counted and logged, and its agent waits.
- `SenderGate`, the fleet-wide topics the simulator alone publishes (observations, /map,
  /fleet/state, /fleet/result): a message counts only while the topic's one publisher is the
  simulator node of the fleet's namespace, registered the first time it is seen alone.
  Everything the receiver does with a step number (reload scheduling, recording) comes
  after this check.

DDS security (SROS2, docs/ROS.md) is the answer to a stranger that takes a node's name, or
arrives before the fleet.
"""
from __future__ import annotations

import os
import time

# The nodes that run a fleet's episode: simulator_node's and the robots world node's names
# (test_hostile_ros checks they agree). A fleet has one of them.
SIMULATOR_NODES = ("simulator", "world")
GRAPH_WAIT_S = 0.2            # how long a message waits for a changed count to show in the graph
POLL_S = 0.1                  # how often the counts are looked at between messages
LAG_S = 5.0                   # how long the graph may lag the matches before it is believed
MAX_VOUCH_BYTES = 1 << 20


class MatchCounter:
    """How many publishers each subscription has matched so far, from its matched events:
    pass `callbacks(key)` as the subscription's `event_callbacks`."""

    def __init__(self):
        self.total: dict = {}

    def callbacks(self, key):
        from rclpy.event_handler import SubscriptionEventCallbacks

        def on_matched(status, key=key):
            self.total[key] = max(self.total.get(key, 0), int(status.total_count))
        return SubscriptionEventCallbacks(matched=on_matched)

    def get(self, key) -> int:
        return self.total.get(key, 0)


class _NoMatches:
    @staticmethod
    def get(key) -> int:
        return 0


UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"  # what the graph says before a node's name is discovered


def _gids(node, topic: str) -> dict:
    """The topic's publishers by endpoint GID -> node name; those whose node the graph cannot
    name yet are left out (they count as not shown yet)."""
    return {bytes(info.endpoint_gid): f"{info.node_namespace.rstrip('/')}/{info.node_name}"
            for info in node.get_publishers_info_by_topic(topic) if info.node_name != UNKNOWN_NODE}


def _settled_gids(node, sub, wait_s: float) -> tuple[int, dict]:
    """(matched publisher count, the graph's named publishers by GID), polling until the graph
    shows exactly as many as are matched or `wait_s` passed (the graph lags the match, both
    when a publisher comes and when it goes)."""
    deadline = time.monotonic() + wait_s
    while True:
        count = sub.get_publisher_count()
        publishers = _gids(node, sub.topic_name)
        if len(publishers) == count or time.monotonic() >= deadline:
            return count, publishers
        time.sleep(0.01)


class _Sightings:
    """Every publisher GID the graph showed on one topic, against how many publishers DDS
    matched there. `lagging(count, publishers, matches)`: True while the graph has shown fewer
    GIDs than there were matches (or shows another number than is matched now). A publisher
    that matched and left before the graph showed it would keep that true for ever: after
    LAG_S of it with the graph agreeing on the present, the graph as it is now is believed
    (and said so)."""

    def __init__(self):
        self.gids: set = set()
        self.forgiven = 0
        self.since: float | None = None

    def lagging(self, node, topic, count: int, publishers: dict, matches: int) -> bool:
        self.gids |= set(publishers)
        if len(publishers) == count and matches <= len(self.gids) + self.forgiven:
            self.since = None
            return False
        now = time.monotonic()
        if self.since is None:
            self.since = now
        elif len(publishers) == count and now - self.since > LAG_S:
            missing = matches - len(self.gids) - self.forgiven
            self.forgiven += missing
            self.since = None
            node.get_logger().warning(f"{topic}: {missing} matched publisher(s) never appeared in "
                                      f"the graph in {LAG_S:.0f} s; believing the graph as it is now")
            return False
        return True


def simulators_of(node) -> tuple[str, ...]:
    """The fully qualified names the episode's node of `node`'s namespace may have."""
    return tuple(f"{node.get_namespace().rstrip('/')}/{name}" for name in SIMULATOR_NODES)


def read_vouches(path: str | None) -> dict[str, int]:
    """How often the launcher vouched for each node name (one line per restart)."""
    if not path:
        return {}
    from mapf_gpt_core.fileio import InputFileError, read_bounded

    try:
        text = read_bounded(path, "vouch file", MAX_VOUCH_BYTES).decode("utf-8", "replace")
    except (InputFileError, OSError):
        return {}
    counts: dict[str, int] = {}
    for line in text.splitlines():
        name = line.strip()
        if name:
            counts[name] = counts.get(name, 0) + 1
    return counts


def vouch(path: str | os.PathLike, node_names: list[str]) -> None:
    """The launcher's side: append `node_names` (fully qualified) to the vouch file before it
    starts the restarted process, so the simulator may register that node's new publisher."""
    fd = os.open(os.fspath(path), os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o600)
    try:
        os.write(fd, "".join(f"{n}\n" for n in node_names).encode())
    finally:
        os.close(fd)


class PublisherRegistry:
    """`PublisherRegistry(node, subscriptions, vouch_file=None)`; `register()` once at
    start-up; then `refusal(index)` per message on subscription `index`: None, or why it is
    rejected."""

    def __init__(self, node, subscriptions: list, vouch_file: str | None = None,
                 matches: MatchCounter | None = None):
        self.node = node
        self.subs = list(subscriptions)
        self.matches = matches or _NoMatches()  # keyed by subscription index
        self.seen_matches = [-1] * len(self.subs)
        self.shown = [_Sightings() for _ in self.subs]
        self.registered: list[set] = [set() for _ in self.subs]
        self.ever: list[bool] = [False] * len(self.subs)  # a publisher was registered once
        self.seen_count = [-1] * len(self.subs)
        self.reason: list[str | None] = [None] * len(self.subs)
        self.vouch_file = vouch_file
        self.used_vouches: dict[str, int] = {}
        self.strangers_logged: list[frozenset] = [frozenset() for _ in self.subs]

    def register(self) -> None:
        log = self.node.get_logger()
        for i, sub in enumerate(self.subs):
            publishers = _gids(self.node, sub.topic_name)
            if len(publishers) == 1:
                self.registered[i] = set(publishers)
                self.ever[i] = True
            elif len(publishers) > 1:
                log.warning(f"{len(publishers)} publishers on {sub.topic_name} at start-up "
                            f"({sorted(publishers.values())}): none registered; its actions are "
                            f"rejected until one is left")
            self._refresh(i)

    def _changed(self, i: int) -> bool:
        return (self.subs[i].get_publisher_count() != self.seen_count[i]
                or self.matches.get(i) != self.seen_matches[i])

    def refusal(self, index: int) -> str | None:
        if self._changed(index):
            self._refresh(index)
        return self.reason[index]

    def poll(self) -> None:
        """Look at every topic now (the simulator calls this while it waits), so a
        publisher that leaves is seen even when no message comes. Never waits for the graph:
        the other agents' answers are being collected."""
        for i in range(len(self.subs)):
            if self._changed(i):
                self._refresh(i, wait_s=0.0)

    def _may_replace(self, name: str) -> bool:
        """One unused vouch for node `name`: consume it."""
        granted = read_vouches(self.vouch_file).get(name, 0)
        if granted > self.used_vouches.get(name, 0):
            self.used_vouches[name] = self.used_vouches.get(name, 0) + 1
            return True
        return False

    def _refresh(self, i: int, wait_s: float = GRAPH_WAIT_S) -> None:
        sub = self.subs[i]
        log = self.node.get_logger()
        matches = self.matches.get(i)
        count, publishers = _settled_gids(self.node, sub, 0.0 if self.shown[i].since else wait_s)
        if self.shown[i].lagging(self.node, sub.topic_name, count, publishers, matches):
            self.reason[i] = (f"{sub.topic_name} has {count} matched publisher(s) ({matches} so far), "
                              f"the graph shows {len(publishers)} ({len(self.shown[i].gids)} so far)")
            return  # seen_count stays stale: look again with the next message
        alive = self.registered[i] & set(publishers)
        unknown = {g: name for g, name in publishers.items() if g not in self.registered[i]}
        if not alive and len(unknown) == 1 and len(publishers) == 1 and count == 1:
            gid, name = next(iter(unknown.items()))
            if not self.ever[i]:
                log.warning(f"{sub.topic_name}: registered publisher {name} (none was there at "
                            f"start-up)")
            elif self._may_replace(name):
                log.warning(f"{sub.topic_name}: re-registered publisher {name}: the registered "
                            f"one is gone and the launcher vouched for the restarted node")
            else:
                gid = None
            if gid is not None:
                self.registered[i], self.ever[i], unknown = {gid}, True, {}
        self.seen_count[i], self.seen_matches[i] = count, matches
        if not unknown:
            self.reason[i] = None
            return
        names = ", ".join(sorted(unknown.values()))
        gone = " (the registered one is gone; nobody vouched for a restart)" if self.ever[i] and not alive else ""
        self.reason[i] = f"unregistered publisher on {sub.topic_name} ({names}){gone}: its messages are ambiguous"
        key = frozenset(unknown)
        if key != self.strangers_logged[i]:  # once per new set of strangers; every message is counted
            self.strangers_logged[i] = key
            log.warning(self.reason[i])


class SenderGate:
    """`SenderGate(node, subscription, expected)`: `refusal()` per message -> None while the
    topic's one publisher is the node first seen alone there among `expected` (fully qualified
    names; default: the simulator or robots world node of the node's namespace), else why the
    message does not count."""

    def __init__(self, node, subscription, expected: str | None = None, poll: bool = True,
                 matches: MatchCounter | None = None, key=0, strict: bool = True):
        self.node = node
        self.sub = subscription
        self.matches, self.key, self.seen_matches = matches or _NoMatches(), key, -1
        self.shown = _Sightings()
        self.strict = strict  # False: refuse only while a stranger is seen (a lagging graph passes)
        self.expected = (expected,) if isinstance(expected, str) else tuple(expected or simulators_of(node))
        self.expected_text = " or ".join(self.expected)
        self.registered: bytes | None = None
        self.seen_count = -1
        self.reason: str | None = f"no publisher of {self.expected_text} seen on {subscription.topic_name} yet"
        self.rejected = 0
        if poll:  # a publisher that leaves is seen even when no message comes
            node.create_timer(POLL_S, self.poll)

    def _changed(self) -> bool:
        return (self.sub.get_publisher_count() != self.seen_count
                or self.matches.get(self.key) != self.seen_matches)

    def poll(self) -> None:
        if self._changed():
            self._refresh()

    def refusal(self) -> str | None:
        if self._changed():
            self._refresh()
        if self.reason is not None:
            self.rejected += 1
        return self.reason

    def _refresh(self) -> None:
        topic = self.sub.topic_name
        matches = self.matches.get(self.key)
        count, publishers = _settled_gids(self.node, self.sub, 0.0 if self.shown.since else GRAPH_WAIT_S)
        if self.registered is None and count == 1 and len(publishers) == 1:
            gid, name = next(iter(publishers.items()))
            if name in self.expected:
                self.registered = gid
        if self.shown.lagging(self.node, topic, count, publishers, matches):  # look again next time
            strangers = [n for g, n in publishers.items() if g != self.registered and n not in self.expected]
            self.reason = (f"{topic} has {count} matched publisher(s) ({matches} so far), the graph "
                           f"shows {len(publishers)} ({len(self.shown.gids)} so far)"
                           + (f", among them {', '.join(sorted(strangers))}" if strangers else ""))
            if not self.strict and not strangers:
                self.reason = None
            return
        self.seen_count, self.seen_matches = count, matches
        others = sorted(name for gid, name in publishers.items() if gid != self.registered
                        and not (self.registered is None and name in self.expected and len(publishers) == 1))
        if others:
            self.reason = (f"publisher(s) other than {self.expected_text} on {topic} ({', '.join(others)}): "
                           f"its messages are ambiguous")
        elif self.registered is None or self.registered not in publishers:
            self.reason = None if not self.strict else f"{self.expected_text} does not publish on {topic}"
            if self.reason is None:
                return
        else:
            self.reason = None
            return
        self.node.get_logger().warning(self.reason)
