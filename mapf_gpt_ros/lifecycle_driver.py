"""Lifecycle transitions of a fleet's managed policy nodes (`mapf-gpt fleet --lifecycle`).

`change_states(node, executor, names, transition, timeout)` calls
`<name>/change_state` (lifecycle_msgs/srv/ChangeState) on every node at once and returns
{name: (success, message)}; a node that never answers is (False, "no answer ..."). The
launcher drives configure then activate on every agent_<k> once the processes run;
`ros2 lifecycle set /agent_3 deactivate` (or this function) pauses one robot the standard way.
"""
from __future__ import annotations

import time

TRANSITIONS = ("configure", "activate", "deactivate", "cleanup", "shutdown")


def transition_id(name: str) -> int:
    from lifecycle_msgs.msg import Transition

    ids = {"configure": Transition.TRANSITION_CONFIGURE, "activate": Transition.TRANSITION_ACTIVATE,
           "deactivate": Transition.TRANSITION_DEACTIVATE, "cleanup": Transition.TRANSITION_CLEANUP,
           "shutdown": Transition.TRANSITION_UNCONFIGURED_SHUTDOWN}
    if name not in ids:
        raise ValueError(f"unknown transition {name!r}; one of {', '.join(TRANSITIONS)}")
    return ids[name]


def change_states(node, executor, names: list[str], transition: str, timeout: float = 60.0) -> dict:
    from lifecycle_msgs.srv import ChangeState

    tid = transition_id(transition)
    clients = {name: node.create_client(ChangeState, f"{name}/change_state") for name in names}
    deadline = time.monotonic() + timeout
    futures, out = {}, {}
    while time.monotonic() < deadline and len(futures) < len(clients):
        for name, client in clients.items():
            if name not in futures and client.service_is_ready():
                request = ChangeState.Request()
                request.transition.id = tid
                futures[name] = client.call_async(request)
        executor.spin_once(timeout_sec=0.05)
    while time.monotonic() < deadline and not all(f.done() for f in futures.values()):
        executor.spin_once(timeout_sec=0.05)
    for name in names:
        future = futures.get(name)
        if future is not None and future.done() and future.result() is not None:
            ok = bool(future.result().success)
            out[name] = (ok, "" if ok else f"{transition} refused (see the node's log)")
        else:
            out[name] = (False, f"no answer to {transition} in {timeout:.0f} s")
    for client in clients.values():
        node.destroy_client(client)
    return out
