"""One definition of each option: `mapf-gpt run`, `mapf-gpt fleet` and the nodes' parameters
come from the same dataclass fields, with the same defaults, and the launcher's flags reach
the nodes unchanged (no DDS needed)."""
from __future__ import annotations

import argparse
import dataclasses

import pytest

from mapf_gpt_core.commands import run
from mapf_gpt_core.commands.options import DEFAULT_AGENTS, DEFAULT_MAP, InstanceOptions
from mapf_gpt_core.config import from_args
from mapf_gpt_core.policy import PRECISIONS
from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.policy_options import PolicyOptions
from mapf_gpt_core.policy_options import PRECISIONS as OPTION_PRECISIONS
from mapf_gpt_ros import launcher, policy_params, simulator_node
from mapf_gpt_ros.fleet_options import ReloadOptions, SimulatorOptions
from mapf_gpt_ros.nodecli import argv_of


def parsed(module, argv=()):
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    return parser.parse_args(list(argv))


def node_defaults(command) -> dict:
    return {p.name: p.to_python(p.default) for p in command.params}


def test_run_fleet_and_policy_node_share_policy_defaults():
    from_run = from_args(PolicyOptions, parsed(run))
    from_fleet = from_args(PolicyOptions, parsed(launcher))
    assert from_run == from_fleet == PolicyOptions()
    node = node_defaults(policy_params.COMMAND)
    for f in dataclasses.fields(PolicyOptions):
        if f.name != "preset":  # a node always has weights: no random init
            assert node[f.name] == getattr(PolicyOptions(), f.name), f.name
    assert OPTION_PRECISIONS == PRECISIONS


def test_fleet_and_simulator_node_share_instance_and_step_defaults():
    fleet = parsed(launcher)
    node = node_defaults(simulator_node.COMMAND)
    assert from_args(InstanceOptions, fleet) == InstanceOptions()
    assert from_args(SimulatorOptions, fleet) == SimulatorOptions()
    assert from_args(ReloadOptions, fleet) == ReloadOptions()
    for f in dataclasses.fields(InstanceOptions) + dataclasses.fields(SimulatorOptions):
        assert node[f.name] == getattr(fleet, f.name), f.name
    assert node["agents"] == DEFAULT_AGENTS
    assert InstanceOptions(**{k: node[k] for k in ("map", "scen")}).map_spec == DEFAULT_MAP


def test_launcher_flags_reach_the_policy_node_unchanged():
    options = PolicyOptions(weights="/w.pt", device="cpu", greedy=True, seed=7,
                            precision="bfloat16-full", batch_size=32, threads=None, compile=True)
    reload = ReloadOptions(watch_weights=True, watch_period=0.25)
    flags, ros_args = policy_params.COMMAND.parse(
        argv_of(options, reload, skip=("preset",)) + ["--agent-ids", "1", "2", "--num-agents", "4",
                                                      "--ros-args", "-p", "x:=1"])
    assert ros_args == ["--ros-args", "-p", "x:=1"]
    values = node_defaults(policy_params.COMMAND)
    values.update({name: policy_params.COMMAND.param(name).to_python(v) for name, v in flags.items()})
    config = policy_params.read_config(values)
    assert config.policy == options.replace(preset=PolicyOptions().preset)
    assert config.reload == reload
    assert config.serving.agents() == [1, 2]


def test_bad_option_values_are_refused_with_a_reason():
    with pytest.raises(OptionError, match="batch_size must be at least 1"):
        PolicyOptions(batch_size=0)
    with pytest.raises(OptionError, match="precision must be one of"):
        PolicyOptions(precision="float16")
    values = node_defaults(policy_params.COMMAND)
    with pytest.raises(OptionError, match="`weights`.*required"):
        policy_params.read_config(values)
    with pytest.raises(OptionError, match="threads must be at least 1"):
        policy_params.read_config({**values, "weights": "/w.pt", "threads": 0})
    serving = policy_params.read_config({**values, "weights": "/w.pt", "agent_id": 3}).serving
    serving.check()  # the name is agent_3 whatever the fleet size: num_agents is optional
    with pytest.raises(OptionError, match="num_agents"):
        dataclasses.replace(serving, num_agents=3).check()  # ... but checks the id when given
    with pytest.raises(OptionError, match="not both"):
        dataclasses.replace(serving, num_agents=4, shard_id=0, num_shards=1).check()
