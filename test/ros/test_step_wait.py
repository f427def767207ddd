"""StepWaiter (the fleet's one-wait-set read loop): every queued step message reaches its
callback in order, nothing is delivered twice, a timeout returns empty-handed, and a service
request wakes the loop and is reported for the executor (reload must keep working)."""
from __future__ import annotations

import time

import pytest

pytestmark = pytest.mark.ros


@pytest.fixture
def pair(ros):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("step_wait_test", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    yield node, executor, context
    node.destroy_node()
    rclpy.shutdown(context=context)


def test_delivers_every_message_once_and_reports_services(pair):
    from mapf_gpt_msgs.msg import AgentAction
    from mapf_gpt_msgs.srv import ReloadWeights

    from mapf_gpt_ros import qos
    from mapf_gpt_ros.step_wait import StepWaiter

    node, executor, context = pair
    got = {0: [], 1: []}
    subs = [node.create_subscription(AgentAction, f"/sw_test/agent_{i}/action",
                                     lambda msg, i=i: got[i].append(msg.step), qos.ACTION_QOS)
            for i in (0, 1)]
    pubs = [node.create_publisher(AgentAction, f"/sw_test/agent_{i}/action", qos.ACTION_QOS)
            for i in (0, 1)]
    calls = []
    node.create_service(ReloadWeights, "~/reload_weights",
                        lambda req, resp: (calls.append(req.path), resp)[1])
    waiter = StepWaiter(context, subs, [node])

    deadline = time.monotonic() + 10
    while any(p.get_subscription_count() < 1 for p in pubs) and time.monotonic() < deadline:
        time.sleep(0.01)
    t0 = time.monotonic()
    assert waiter.wait(0.2) == (0, False)  # nothing yet: a plain timeout
    assert time.monotonic() - t0 >= 0.15

    for step in range(3):  # three queued on agent 0 (depth 4), one on agent 1
        pubs[0].publish(AgentAction(agent_id=0, step=step, action=1))
    pubs[1].publish(AgentAction(agent_id=1, step=7, action=2))
    total = 0
    deadline = time.monotonic() + 10
    while total < 4 and time.monotonic() < deadline:
        taken, others = waiter.wait(0.5)
        assert not others
        total += taken
    assert total == 4
    assert got == {0: [0, 1, 2], 1: [7]}
    assert waiter.wait(0.05) == (0, False)  # drained: nothing is delivered twice

    client = node.create_client(ReloadWeights, "/step_wait_test/reload_weights")
    assert client.wait_for_service(timeout_sec=10)
    future = client.call_async(ReloadWeights.Request(path="/x.pt"))
    deadline = time.monotonic() + 10
    woke = False
    while not calls and time.monotonic() < deadline:
        _, others = waiter.wait(0.5)
        if others:  # the request woke the step loop; the executor serves it
            woke = True
            executor.spin_once(timeout_sec=0)
    assert woke and calls == ["/x.pt"]
    executor.spin_until_future_complete(future, timeout_sec=10)  # the client's response
    assert future.done()
