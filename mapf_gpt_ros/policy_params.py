"""The policy node's parameters: what the process serves (ServingOptions), how its policy is
built (mapf_gpt_core.policy_options.PolicyOptions) and how it reloads (ReloadOptions).

The process reads the serving parameters once to know which nodes to create; every node then
declares all parameters on itself, so `ros2 param get /<node> ...` and a node-scoped
`--params-file` YAML (`mapf_gpt_policy_agent_3: {ros__parameters: {greedy: true}}`) work.
Everything is start-up only except `weights`, which hot-reloads (weights_reloader.py).
No ROS imports.
"""
from __future__ import annotations

from dataclasses import dataclass

from mapf_gpt_core.config import option
from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.policy_options import PolicyOptions
from mapf_gpt_ros.fleet_options import ReloadOptions
from mapf_gpt_ros.nodecli import NodeCommand, params_of, to_options


@dataclass
class ServingOptions:
    agent_id: int = option(-1, "serve this agent's per-agent topics")
    agent_ids: list[int] = option([], "serve these agents, one ROS node each, in this process")
    num_agents: int = option(0, "fleet size: checks the agent ids (per-agent and shard "
                                "mode) and lets a shard node make its agent_<k>/action topics "
                                "before step 0 (0: unknown)")
    shard_id: int = option(-1, "serve shard k's topics instead")
    num_shards: int = option(0, "number of shards of the fleet (with shard_id)")
    lifecycle: bool = option(False, "per-agent mode: managed (lifecycle) nodes, unconfigured at "
                                    "start: configure loads the weights, activate decides, "
                                    "deactivate stops, cleanup frees the model")
    agent_topics: bool = option(True, "shard mode: also publish agent_<k>/action "
                                      "(mapf_gpt_msgs/AgentAction) for every agent of the shard, "
                                      "as a per-agent node does")

    def agents(self) -> list[int]:
        return list(self.agent_ids) or ([self.agent_id] if self.agent_id >= 0 else [])

    def check(self) -> None:
        agents = self.agents()
        if agents and self.shard_id >= 0:
            raise OptionError("give either agent_id/agent_ids or shard_id, not both")
        if self.lifecycle and not agents:
            raise OptionError("lifecycle is for per-agent nodes (agent_id / agent_ids)")
        if not agents and self.shard_id < 0:
            raise OptionError("nothing to serve: set agent_id, agent_ids or shard_id")
        if agents:
            bad = [a for a in agents if a < 0 or 0 < self.num_agents <= a]
            if bad:
                raise OptionError(f"agent_id {bad[0]} is not in 0..num_agents-1 "
                                  f"(num_agents={self.num_agents})")
        elif not 0 <= self.shard_id < self.num_shards:
            raise OptionError(f"shard_id {self.shard_id} is not in 0..num_shards-1 "
                              f"(num_shards={self.num_shards})")


LIVE = ("weights",)  # setting it reloads, exactly as ~/reload_weights does

COMMAND = NodeCommand(
    prog="policy_node",
    description="The policy node: decides actions from agents' local observations with the "
    "MAPF-GPT policy. Serves one agent (agent_id), several agents with one node each "
    "(agent_ids) or one shard (shard_id).",
    params=(params_of(ServingOptions) + params_of(PolicyOptions, skip=("preset",), live=LIVE, helps={
        "weights": "checkpoint file (MAPF-GPT layout); required; setting it reloads as "
                   "~/reload_weights does"})
            + params_of(ReloadOptions)),
)
SERVING = [p.name for p in params_of(ServingOptions)]


@dataclass
class PolicyNodeConfig:
    serving: ServingOptions
    policy: PolicyOptions
    reload: ReloadOptions


def read_config(values: dict) -> PolicyNodeConfig:
    """Declared parameter values -> the three option objects (OptionError if unusable)."""
    config = PolicyNodeConfig(to_options(ServingOptions, values),
                              to_options(PolicyOptions, values),
                              to_options(ReloadOptions, values))
    if not config.policy.weights:
        raise OptionError("parameter `weights` (a checkpoint file) is required")
    return config
