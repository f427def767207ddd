"""One reusable wait set over a process's step subscriptions, read without the executor.

rclpy's executor builds a fresh wait set over every entity of every node (each node alone
has six parameter services) on each pass, wraps every message in a task and runs one callback
per pass. On the fleet's hot path (32 action messages per step into the simulator, a handful
of observations into each policy process) that Python work, not DDS, was most of the per-step
overhead. StepWaiter keeps one rcl wait set for the process, re-arms it with C calls, and on
wake-up drains every ready step subscription with `take_message` into its normal callback.
The nodes' other entities (parameter and reload services, the reload broadcast, timers) sit
in the same wait set, so their arrival wakes the loop; `wait` then reports them and the caller
lets the executor serve them (rare, so its cost does not matter). The step subscriptions'
own events (a publisher matched, incompatible QoS) are in the wait set too and run before the
messages of the same wake-up: a sender check (publisher_registry) then knows of a new
publisher before it judges that publisher's first message.
"""
from __future__ import annotations


class StepWaiter:
    def __init__(self, context, step_subscriptions: list, nodes: list = ()):
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        self.step_subs = list(step_subscriptions)
        step_ids = {id(s) for s in self.step_subs}
        self.other_subs = [s for n in nodes for s in n.subscriptions if id(s) not in step_ids]
        self.services = [s for n in nodes for s in n.services]
        self.timers = [t for n in nodes for t in n.timers]
        self.events = [h for s in self.step_subs for h in getattr(s, "event_handlers", ())]
        with context.handle:
            self.wait_set = _rclpy.WaitSet(len(self.step_subs) + len(self.other_subs), 0,
                                           len(self.timers), 0, len(self.services), len(self.events),
                                           context.handle)
        self._sub_handles = [s.handle for s in self.step_subs + self.other_subs]
        self._service_handles = [s.handle for s in self.services]
        self._timer_handles = [t.handle for t in self.timers]
        self._by_pointer = {s.handle.pointer: s for s in self.step_subs}

    def wait(self, timeout_s: float) -> tuple[int, bool]:
        """Block up to timeout_s; -> (step messages delivered to their callbacks, whether
        another entity of the nodes is ready and needs `executor.spin_once(timeout_sec=0)`)."""
        ws = self.wait_set
        ws.clear_entities()
        for h in self._sub_handles:
            ws.add_subscription(h)
        for h in self._service_handles:
            ws.add_service(h)
        for h in self._timer_handles:
            ws.add_timer(h)
        for e in self.events:
            e.add_to_wait_set(ws)
        ws.wait(max(0, int(timeout_s * 1e9)))
        for e in self.events:  # before the messages: see the module's docstring
            if e.is_ready(ws):
                _run(e.execute(e.take_data()))
        ready = ws.get_ready_entities("subscription")
        taken, others = 0, False
        for pointer in ready:
            sub = self._by_pointer.get(pointer)
            if sub is None:
                others = True
                continue
            taken += self.drain(sub)
        if not others and (ws.get_ready_entities("service") or ws.get_ready_entities("timer")):
            others = True
        return taken, others

    @staticmethod
    def drain(sub) -> int:
        """Every message queued on `sub`, through its callback (KEEP_LAST may hold several)."""
        n = 0
        handle, msg_type, callback = sub.handle, sub.msg_type, sub.callback
        while True:
            taken = handle.take_message(msg_type, sub.raw)
            if taken is None:
                return n
            callback(taken[0])
            n += 1


def _run(coroutine) -> None:
    """Run an event handler's `execute` (a coroutine that does not await anything that
    suspends: it calls its callback) to its end, here."""
    try:
        coroutine.send(None)
    except StopIteration:
        return
    coroutine.close()
