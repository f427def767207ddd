"""A policy node's weights and their hot reload, shared by the per-agent and the shard node.

Four ways in, one rule: the service ~/reload_weights (mapf_gpt_msgs/ReloadWeights), the
fleet-wide broadcast /fleet/reload_weights (WeightsUpdate; the answer goes to
/fleet/weights_status), `ros2 param set <node> weights <path>`, and, with `watch_weights`, a
replaced weights file. Only files inside the weights folder (`weights_dir`, default: the
folder of the start-up weights; symbolic links resolved) are loaded. The new file is read and
checked at once, but swapped in only when an
observation for the requested step (by default the node's next one) arrives: all callbacks
run on one thread, so a step is never served by two models. A bad file keeps the old weights
and the answer (or the parameter rejection) says why.

Several reloads may be staged at once, each for its own step (at most MAX_STAGED): each is
swapped in at its step, so every success answer stays true. A second request for the step of
a staged one replaces it, and its answer says which one it replaced; a staged reload whose
step has passed unused (the node missed steps) is logged as skipped. The steps a node counts
come from observations its sender check accepted (the fleet's simulator), never from a
request.
"""
from __future__ import annotations

import os

import numpy as np

from mapf_gpt_core.checkpoint import CheckpointError, read_checkpoint
from mapf_gpt_core.policy import ID_LENGTH

NUM_TOKENS = 256
MAX_STAGED = 16  # reloads waiting for their step at one time
THREADS_PER_PROCESS = 1  # an unset `threads` in a fleet: its processes share the cores


def file_signature(path: str):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_ino, st.st_mtime_ns, st.st_size)


class WeightsReloader:
    """`WeightsReloader(node, policy_options, seed_offset)`: builds the node's Policy
    (`.policy`), stages reloads (`reload`) and swaps them in at a step boundary (`apply`)."""

    def __init__(self, node, policy_options, seed_offset: int, reload_options, share_with=None):
        self.node = node
        self.weights_path = os.path.abspath(policy_options.weights)
        options = policy_options.replace(weights=self.weights_path,
                                         seed=policy_options.seed + seed_offset)
        if share_with is not None:  # another node of this process, same options: its model
            self.policy = share_with.policy.sibling(options.seed)
        else:
            self.policy = options.build(threads_default=THREADS_PER_PROCESS)  # CheckpointError
            # One forward pass now, so step 0 does not pay torch's first-call costs (oneDNN
            # kernel selection, autocast). Policy.logits does not touch the sampler.
            self.policy.logits(np.zeros((1, NUM_TOKENS), dtype=np.uint8))
        self.staged: list[tuple[int, str, str]] = []  # (from_step, path, checkpoint_id), by step
        self.last_step = -1
        self._watch_sig = file_signature(self.weights_path)
        self._syncing_parameter = False
        self.reload_options = reload_options
        self.weights_dir = os.path.realpath(reload_options.weights_dir
                                            or os.path.dirname(self.weights_path))

    # ------------------------------------------------------------------ the rule
    def reload(self, path: str, from_step: int) -> tuple[bool, str, str, int]:
        """Read and check `path` now; swap it in from `from_step` (or the next step).
        -> (success, message, checkpoint id in use from `effective`, effective)."""
        path = os.path.abspath(path or self.weights_path)
        effective = max(int(from_step), self.last_step + 1)
        log = self.node.get_logger()
        real = os.path.realpath(path)
        if os.path.commonpath([real, self.weights_dir]) != self.weights_dir:
            message = (f"kept checkpoint {self.policy.checkpoint_id}: {path} is outside the "
                       f"weights folder {self.weights_dir} (weights_dir, fleet --weights-dir)")
            log.error(message)
            return False, message, self.policy.checkpoint_id, self.last_step + 1
        try:
            checkpoint = read_checkpoint(path)
        except (CheckpointError, OSError) as exc:
            message = f"kept checkpoint {self.policy.checkpoint_id}: cannot load {path}: {exc}"
            log.error(message)
            return False, message, self.policy.checkpoint_id, self.last_step + 1
        new_id = checkpoint.sha256[:ID_LENGTH]
        same = [s for s in self.staged if s[0] == effective]
        if not same and len(self.staged) >= MAX_STAGED:
            message = (f"kept checkpoint {self.policy.checkpoint_id}: {MAX_STAGED} reloads are "
                       f"already staged (steps {[s[0] for s in self.staged]})")
            log.error(message)
            return False, message, self.policy.checkpoint_id, self.last_step + 1
        self.staged = sorted([s for s in self.staged if s[0] != effective] + [(effective, path, new_id)])
        self.weights_path = path
        self._watch_sig = file_signature(path)
        self._sync_parameter(path)
        message = f"loaded {path} (checkpoint {new_id}); in use from step {effective}"
        if same:
            message += f"; replaces checkpoint {same[0][2]} staged for that step"
        later = [s for s in self.staged if s[0] > effective]
        if later:
            message += (f"; until step {later[0][0]}, when the staged checkpoint "
                        f"{later[0][2]} takes over")
        log.info(message)
        return True, message, new_id, effective

    def apply(self, step: int) -> None:
        """Swap at a step boundary. Policy.load_weights keeps the sampling generator, so a
        reload does not restart the random stream; it re-reads the (atomically written)
        file, and if that fails now the old weights stay."""
        due = [s for s in self.staged if s[0] <= step]
        if not due:
            return
        self.staged = [s for s in self.staged if s[0] > step]
        log = self.node.get_logger()
        for skipped in due[:-1]:
            log.warning(f"step {step}: checkpoint {skipped[2]} staged for step {skipped[0]} was "
                        f"never used (no observation of that step): checkpoint {due[-1][2]}, "
                        f"staged for step {due[-1][0]}, follows it")
        _, path, expected = due[-1]
        try:
            got = self.policy.load_weights(path)
        except (CheckpointError, OSError) as exc:
            log.error(f"step {step}: kept checkpoint {self.policy.checkpoint_id}: "
                      f"{path} became unreadable: {exc}")
            return
        if got != expected:
            log.warning(f"{path} changed again after it was checked: using {got}")
        if path != self.weights_path and not self.staged:  # the last staged one: it names the weights
            self.weights_path = path
            self._watch_sig = file_signature(path)
            self._sync_parameter(path)
        log.info(f"step {step}: now deciding with checkpoint {got}")

    def served(self, step: int) -> None:
        self.last_step = max(self.last_step, int(step))

    # ------------------------------------------------------------------ ROS entry points
    def attach(self) -> None:
        """The service, the broadcast, the status topic, the `weights` parameter callback
        and (with watch_weights) the file watch timer, on the node."""
        from rcl_interfaces.msg import SetParametersResult

        from mapf_gpt_msgs.msg import WeightsStatus, WeightsUpdate
        from mapf_gpt_msgs.srv import ReloadWeights

        from mapf_gpt_ros import qos

        node = self.node
        self._WeightsStatus = WeightsStatus
        self._SetParametersResult = SetParametersResult
        node.create_service(ReloadWeights, "~/" + qos.RELOAD_SERVICE, self._on_service)
        node.create_subscription(WeightsUpdate, qos.RELOAD_TOPIC, self._on_broadcast, qos.CONTROL_QOS)
        self.status_pub = node.create_publisher(WeightsStatus, qos.WEIGHTS_STATUS_TOPIC, qos.CONTROL_QOS)
        node.add_on_set_parameters_callback(self._on_set_parameters)
        if self.reload_options.watch_weights:
            node.create_timer(max(0.05, float(self.reload_options.watch_period)), self._check_file)

    def _on_service(self, request, response):
        response.success, response.message, response.checkpoint_id, response.effective_step = \
            self.reload(request.path, request.from_step)
        return response

    def _on_broadcast(self, msg) -> None:
        ok, message, checkpoint_id, effective = self.reload(msg.path, msg.from_step)
        status = self._WeightsStatus()
        status.node_name = self.node.get_fully_qualified_name()
        status.request_id = msg.request_id
        status.success, status.message = ok, message
        status.checkpoint_id, status.effective_step = checkpoint_id, effective
        self.status_pub.publish(status)

    def _on_set_parameters(self, parameters):
        """`ros2 param set <node> weights PATH` reloads as the service does; a bad file is a
        rejection with the service's message, and the parameter keeps its value."""
        for p in parameters:
            if p.name == "weights" and not self._syncing_parameter:
                self._syncing_parameter = True  # the parameter takes the value itself
                try:
                    ok, message, _, _ = self.reload(str(p.value), 0)
                finally:
                    self._syncing_parameter = False
                return self._SetParametersResult(successful=ok, reason=message)
        return self._SetParametersResult(successful=True)

    def _sync_parameter(self, path: str) -> None:
        """After a reload through the service, broadcast or watch, `weights` names the file."""
        from rclpy.parameter import Parameter

        node = self.node
        if self._syncing_parameter or not node.has_parameter("weights") \
                or node.get_parameter("weights").value == path:
            return
        self._syncing_parameter = True
        try:
            node.set_parameters([Parameter("weights", value=path)])
        finally:
            self._syncing_parameter = False

    def _check_file(self) -> None:
        sig = file_signature(self.weights_path)
        if sig is not None and sig != self._watch_sig:
            self._watch_sig = sig
            self.node.get_logger().info(f"{self.weights_path} changed on disk: reloading")
            self.reload(self.weights_path, 0)
