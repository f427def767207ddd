"""A clock that jumps back is said in one log line, never obeyed blindly.

With use_sim_time a node's clock follows /clock. A second publisher of /clock (another
simulated-time fleet on the same domain and namespace, a bag being replayed, a restarted
simulator) can make it jump back. The fleet never waits on ROS time (every wait is on the
monotonic clock), so nothing stalls; this watcher makes the jump visible: one warning per jump
with its size, and a counter (`jumps_back`).
"""
from __future__ import annotations


class ClockWatch:
    def __init__(self, node):
        from rclpy.clock import JumpThreshold, ROSClock
        from rclpy.duration import Duration

        self.node = node
        self.jumps_back = 0
        self.handle = None
        clock = node.get_clock()
        if isinstance(clock, ROSClock):
            self.handle = clock.create_jump_callback(
                JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1),
                              on_clock_change=True),
                post_callback=self._on_jump)

    def _on_jump(self, jump) -> None:
        delta = jump.delta.nanoseconds * 1e-9
        if delta < 0:
            self.jumps_back += 1
            self.node.get_logger().warning(
                f"the ROS clock jumped back by {-delta:.3f} s (jump {self.jumps_back}): another "
                f"/clock publisher or a restarted simulator? Stamps follow it; waits do not")
