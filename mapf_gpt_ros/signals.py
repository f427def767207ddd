"""Ctrl-C and SIGTERM for a process that spins rclpy: a flag its loop polls.

rclpy's default handlers shut the context down from inside the signal. A spin_once that is
building its wait set at that moment raises RCLError ("the given context is not valid")
instead of returning, and the process exits 1 on a plain SIGTERM. With the flag the loop ends
between two spins and the process shuts rclpy down itself, exit 0.
"""
from __future__ import annotations

import signal
from typing import Callable


class StopSignals:
    """SIGINT and SIGTERM set `requested` (and run the callbacks given to `on_stop`)."""

    def __init__(self):
        self.requested = False
        self._callbacks: list[Callable[[], None]] = []
        signal.signal(signal.SIGINT, self._on_signal)
        signal.signal(signal.SIGTERM, self._on_signal)

    def _on_signal(self, _signum, _frame) -> None:
        self.requested = True
        for callback in self._callbacks:
            callback()

    def on_stop(self, callback: Callable[[], None]) -> None:
        """Call `callback` on the next signal, or now when one came already."""
        self._callbacks.append(callback)
        if self.requested:
            callback()


def init_ros(name: str, ros_args: list[str]) -> StopSignals:
    """rclpy.init without rclpy's signal handlers, ours installed instead."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    stop = StopSignals()
    rclpy.init(args=[name, *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    return stop


def shutdown_ros() -> None:
    import rclpy

    rclpy.try_shutdown()
