"""The per-agent policy node as a managed (lifecycle) node, for `mapf-gpt fleet --lifecycle`.

`agent_<k>` starts unconfigured with every parameter declared (so `ros2 param get` answers);
the standard transitions (lifecycle_msgs/srv/ChangeState on `agent_<k>/change_state`,
`ros2 lifecycle set /agent_3 deactivate`) then do:

    configure   load the weights (the checkpoint is read and checked; a bad one fails the
                transition and the node stays unconfigured), create ~/action and the reload
                entry points (weights_reloader.py)
    activate    decide: ~/observation is subscribed (the first time: the simulator starts step
                0 once every agent's is there) and each observation answered on ~/action
    deactivate  stop deciding: observations are not answered, so the simulator counts the
                agent's action missing and the agent waits, step after step
    cleanup     destroy the topics and reload entry points and free the model

The launcher (fleet.py) drives configure and activate for every node of the fleet once the
processes run (lifecycle_driver.py). Without --lifecycle the fleet uses AgentPolicyNode, which
serves from its creation. Each managed node decides alone (no batching across the nodes of
its process) and its process serves it through the executor.
"""
from __future__ import annotations

import time

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

from mapf_gpt_msgs.msg import AgentAction, AgentObservation

from mapf_gpt_ros import qos
from mapf_gpt_ros.clock_watch import ClockWatch
from mapf_gpt_ros.naming import agent_name
from mapf_gpt_ros.agent_policy_node import AgentPolicyNode, decide_alone, observation_tokens
from mapf_gpt_ros.policy_params import COMMAND, read_config
from mapf_gpt_ros.publisher_registry import MatchCounter, SenderGate
from mapf_gpt_ros.weights_reloader import WeightsReloader


class ManagedAgentPolicyNode(LifecycleNode):
    """`ManagedAgentPolicyNode(agent, flags)`: OptionError when the parameters cannot
    serve (at creation); a bad weights file fails `configure`."""

    def __init__(self, agent: int, flags: dict, **node_kwargs):
        own = {**flags, "agent_id": int(agent), "agent_ids": [int(agent)]}
        self.created = time.monotonic()
        super().__init__(agent_name(agent), parameter_overrides=COMMAND.overrides_for(own),
                         **node_kwargs)
        self.config = read_config(COMMAND.declare(self))
        self.config.serving.check()
        self.agent = int(agent)
        self.batcher = None
        self.reloader = None
        self.act_pub = self.obs_sub = None
        self.deciding = False
        self._owned: dict = {}
        self.clock_watch = ClockWatch(self)

    def open(self) -> None:
        """Nothing until configure (the process calls open() on every node it built)."""

    @property
    def policy(self):
        return None if self.reloader is None else self.reloader.policy

    # ------------------------------------------------------------------ transitions
    def on_configure(self, state) -> TransitionCallbackReturn:
        from mapf_gpt_core.checkpoint import CheckpointError

        before = self._entities()
        try:
            self.reloader = WeightsReloader(self, self.config.policy, self.agent, self.config.reload)
        except (CheckpointError, OSError) as exc:
            self.get_logger().error(f"configure failed: cannot load {self.config.policy.weights}: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.act_pub = self.create_lifecycle_publisher(AgentAction, "~/action", qos.ACTION_QOS)
        callbacks = list(self._on_set_parameters_callbacks)
        self.reloader.attach()
        self._owned = {kind: [e for e in now if id(e) not in {id(b) for b in before[kind]}]
                       for kind, now in self._entities().items()}
        self._owned["parameter_callbacks"] = [
            cb for cb in self._on_set_parameters_callbacks if cb not in callbacks]
        self.get_logger().info(f"configured: agent {self.agent} with {self.reloader.weights_path} "
                               f"(checkpoint {self.policy.checkpoint_id})")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        if self.obs_sub is None:  # made here, so the simulator starts step 0 once all are active
            matches, timers = MatchCounter(), list(self.timers)
            self.obs_sub = self.create_subscription(AgentObservation, "~/observation",
                                                    self._on_observation, qos.STEP_QOS,
                                                    event_callbacks=matches.callbacks(0))
            self.sender = SenderGate(self, self.obs_sub, matches=matches)  # only the simulator's count
            self._owned.setdefault("subscriptions", []).append(self.obs_sub)
            self._owned.setdefault("timers", []).extend(t for t in self.timers if t not in timers)
        self.deciding = True
        self.get_logger().info("active: deciding")
        return super().on_activate(state)

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self.deciding = False
        self.get_logger().info("inactive: observations go unanswered (the agent waits)")
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._release()
        self.get_logger().info("cleaned up: topics gone, model freed")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _entities(self) -> dict:
        return {"publishers": list(self.publishers), "subscriptions": list(self.subscriptions),
                "services": list(self.services), "timers": list(self.timers)}

    def _release(self) -> None:
        self.deciding = False
        for pub in self._owned.get("publishers", []):
            if pub is self.act_pub:
                self.destroy_lifecycle_publisher(pub)
            else:
                self.destroy_publisher(pub)
        for sub in self._owned.get("subscriptions", []):
            self.destroy_subscription(sub)
        for srv in self._owned.get("services", []):
            self.destroy_service(srv)
        for timer in self._owned.get("timers", []):
            self.destroy_timer(timer)
        for cb in self._owned.get("parameter_callbacks", []):
            self.remove_on_set_parameters_callback(cb)
        self._owned = {}
        self.act_pub = self.obs_sub = None
        self.reloader = None  # the model goes with its last reference

    # ------------------------------------------------------------------ deciding
    def _on_observation(self, msg) -> None:
        if not self.deciding or self.reloader is None:
            return
        tokens = observation_tokens(self, msg)
        if tokens is None:
            return
        self.reloader.served(msg.step)
        decide_alone(self, int(msg.step), tokens)

    publish_action = AgentPolicyNode.publish_action
