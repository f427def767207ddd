"""The docs/ROS.md subscriber example is the file docs/examples/follow_actions.py, and it
works: it prints the agent's actions from step 0 on, and ends with exit 0 and no traceback
on SIGTERM and on SIGINT."""
from __future__ import annotations

import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.ros
EXAMPLE = REPO / "docs" / "examples" / "follow_actions.py"


def _wait_subscribed(helpers, suffix: str, timeout: float) -> None:
    """Until some process of this test's ROS domain subscribes to a topic ending in `suffix`."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("docs_example_probe", context=context)
        helpers["wait_for"](lambda: any(node.count_subscribers(name) > 0
                                        for name, _ in node.get_topic_names_and_types()
                                        if name.endswith(suffix)),
                            timeout, f"a subscriber of *{suffix}")
    finally:
        rclpy.shutdown(context=context)


def test_the_docs_show_the_example_file():
    doc = (REPO / "docs" / "ROS.md").read_text()
    block = doc.split("```python\n# docs/examples/follow_actions.py\n", 1)[1].split("```", 1)[0]
    assert block == EXAMPLE.read_text()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_follower_keeps_the_first_batch_and_stops_cleanly(ros, helpers, tmp_path, sig):
    weights = helpers["biased_checkpoint"](tmp_path / "right.pt", action=4)
    errors = open(tmp_path / "follower.err", "w+")
    follower = subprocess.Popen([sys.executable, str(EXAMPLE), "--agents", "3", "--agent", "2",
                                 "--namespace", "docs", "--domain-id", str(ros["domain"])],
                                env=dict(ros["env"], PYTHONFAULTHANDLER="1", PYTHONUNBUFFERED="1"),
                                stdout=subprocess.PIPE, stderr=errors, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(follower.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        _wait_subscribed(helpers, "agent_2/action", 60)  # the follower, before the fleet starts
        rc, out, result = helpers["run_fleet"](
            ["--map", "empty:6x6", "--agents", "3", "--max-steps", "5", "--weights", str(weights),
             "--greedy", "--shards", "0", "--namespace", "docs", "--domain-id", str(ros["domain"])],
            ros["env"], tmp_path / "out.json")
        assert rc == 0, out
        steps = len(result["actions"])
        helpers["wait_for"](lambda: len(lines) >= steps, 30, f"the follower to print {steps} steps")
        follower.send_signal(sig)
        try:
            follower.wait(timeout=30)
        except subprocess.TimeoutExpired:  # where it hangs: faulthandler prints every thread
            follower.send_signal(signal.SIGABRT)
            follower.wait(timeout=30)
            errors.seek(0)
            pytest.fail(f"the follower did not stop within 30 s of {sig.name}:\n{errors.read()}")
    finally:
        if follower.poll() is None:
            follower.kill()
    reader.join(timeout=10)
    errors.seek(0)
    stderr = errors.read()
    errors.close()
    assert follower.returncode == 0 and "Traceback" not in stderr, stderr
    lines = [line.rstrip("\n") for line in lines]
    assert lines[0].startswith("step 0: agent 2 -> action 4")
    assert [int(line.split()[1].rstrip(":")) for line in lines] == list(range(steps))
