"""Topic names and QoS profiles of the fleet graph (the contract in docs/ROS.md).

Kept in one place so that the simulator, the policy nodes, the recorder and users' own nodes
agree. Importing this module imports rclpy.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Relative to the fleet namespace (naming.py): /map, /fleet/state... in the default "/".
MAP_TOPIC = "map"
FLEET_STATE_TOPIC = "fleet/state"
RESULT_TOPIC = "fleet/result"
RELOAD_TOPIC = "fleet/reload_weights"
WEIGHTS_STATUS_TOPIC = "fleet/weights_status"
MARKERS_TOPIC = "fleet/markers"
FLEET_ACTIONS_TOPIC = "fleet/actions"  # ActionArray of every agent, once per step, every mode
FLEET_POSES_TOPIC = "fleet/poses"      # geometry_msgs/PoseArray, agent order
CLOCK_TOPIC = "/clock"  # rosgraph_msgs/Clock with --use-sim-time (absolute, as ROS wants it;
#                         a fleet in namespace NS remaps it to NS/clock on every node)
RELOAD_SERVICE = "reload_weights"  # private: ~/reload_weights on every policy node

# Published once, kept for late joiners (the recorder, RViz, a user's node started later).
MAP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
RESULT_QOS = MAP_QOS

# Observations and actions: one message per agent (or shard) and step. Reliable, because a
# lost message costs a whole step timeout; a short history, because the step number makes
# anything older than the current step useless.
STEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=4,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)

# Actions: the same, but transient local. The simulator can see its own reader match a policy
# node's writer, not the writer match the reader; an action written in that gap would reach no
# one under VOLATILE (that stalled step 0 for a whole timeout). With TRANSIENT_LOCAL the reader
# gets the writer's last samples once matched; stale ones are dropped by their step number.
ACTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=4,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)

# The recorder must see every step to rebuild the trajectories: a deep reliable history.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

# fleet/actions: the documented way to follow any robot; as deep as the state, so a follower
# that lags still gets every step.
FLEET_ACTIONS_QOS = STATE_QOS

# Markers for RViz / Foxglove: reliable (RViz's default), a short history.
MARKERS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)

# Poses: as RViz subscribes by default (reliable, volatile), a short history.
GEOMETRY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
# Paths: the latest is the whole story; kept for a viewer that starts later.
PATH_QOS = MAP_QOS
# /clock: what rclpy's TimeSource subscribes with (reliable enough for a step clock).
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

CONTROL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)


def incompatible_qos_warning(node, topic: str, counter: dict):
    """Publisher event callbacks that say, in one warning per subscriber, that one asked for a
    QoS this fleet's publisher cannot give (it would receive nothing, silently), and count it
    in `counter[topic]`. The fleet's publishers are never changed by a subscriber."""
    from rclpy.event_handler import PublisherEventCallbacks
    from rclpy.qos import QoSPolicyKind

    def on_incompatible(info) -> None:
        counter[topic] = counter.get(topic, 0) + int(info.total_count_change or 1)
        try:
            policy = QoSPolicyKind(info.last_policy_kind).name
        except ValueError:
            policy = str(info.last_policy_kind)
        node.get_logger().warning(
            f"{node.resolve_topic_name(topic)}: a subscriber asks for a QoS this publisher cannot "
            f"give ({policy}); it receives nothing. Subscribe with the profile in "
            f"mapf_gpt_ros.qos (docs/ROS.md, Topics)")
    return PublisherEventCallbacks(incompatible_qos=on_incompatible)
