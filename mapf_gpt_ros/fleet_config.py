"""FleetConfig: every option of `mapf-gpt fleet` as one dataclass (no ROS imports).

    from mapf_gpt_ros import FleetConfig
    config = FleetConfig(map="random:20x20:0.2", agents=16, seed=0, max_steps=64)

Its fields are the fields of the option dataclasses the fleet is made of, in this order and
with their defaults and help: the instance (mapf_gpt_core.commands.options.InstanceOptions),
the policy (PolicyOptions; its sampler seed is the instance `seed`), weights reloading
(ReloadOptions), the simulator (SimulatorOptions), the shield (ShieldConfig), lifelong MAPF
(LifelongOptions, LifelongFleetOptions) and what only the launcher does (FleetOptions). The fields are not copied: FleetConfig is made from those
classes, so a default or a help text lives in exactly one place, and `mapf-gpt fleet`'s flags
are these fields with dashes (`max_steps` is `--max-steps`). `config.part(SimulatorOptions)`
gives one part back; a value out of range raises OptionError when the config is made.
"""
from __future__ import annotations

import dataclasses
import typing

from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.commands.options import InstanceOptions
from mapf_gpt_core.lifelong_options import LifelongOptions
from mapf_gpt_core.policy_options import PolicyOptions
from mapf_gpt_core.shield import ShieldConfig
from mapf_gpt_core.fake_robots import FakeRobotOptions
from mapf_gpt_core.robot_world import ExecutionOptions
from mapf_gpt_ros.fleet_options import FleetOptions, ReloadOptions, SimulatorOptions
from mapf_gpt_ros.lifelong_fleet import LifelongFleetOptions
from mapf_gpt_ros.robots_options import RobotsOptions

# (part, fields it leaves to another part): PolicyOptions' seed is the instance seed.
PARTS: tuple[tuple[type, tuple[str, ...]], ...] = (
    (InstanceOptions, ()), (PolicyOptions, ("seed",)), (ReloadOptions, ()),
    (SimulatorOptions, ()), (ShieldConfig, ()), (LifelongOptions, ()),
    (LifelongFleetOptions, ()), (FleetOptions, ()),
    (RobotsOptions, ()), (ExecutionOptions, ()), (FakeRobotOptions, ()))


def _fields() -> list[tuple]:
    out, owner = [], {}
    for cls, skip in PARTS:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.name in skip or "help" not in f.metadata:
                continue
            if f.name in owner:
                raise TypeError(f"option {f.name} is declared by both {owner[f.name].__name__} "
                                f"and {cls.__name__}")
            owner[f.name] = cls
            kw = {"metadata": f.metadata}
            if f.default_factory is not dataclasses.MISSING:
                kw["default_factory"] = f.default_factory
            else:
                kw["default"] = f.default
            out.append((f.name, hints[f.name], dataclasses.field(**kw)))
    return out


class _FleetConfigMethods:
    def __post_init__(self):
        self.parts()  # each part checks its own fields

    def part(self, cls):
        """The option object `cls` (one of PARTS) with this config's values."""
        names = {f.name for f in dataclasses.fields(cls)}
        values = {name: getattr(self, name) for name in names if hasattr(self, name)}
        if cls is PolicyOptions:
            values["seed"] = self.seed
        try:
            return cls(**values)
        except (OptionError, OptionError, OptionError) as exc:
            raise OptionError(str(exc)) from None

    def parts(self) -> dict:
        return {cls: self.part(cls) for cls, _ in PARTS}

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_args(cls, args):
        """From the parsed `mapf-gpt fleet` options (argparse.Namespace)."""
        return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls)
                      if hasattr(args, f.name)})


FleetConfig = dataclasses.make_dataclass(
    "FleetConfig", _fields(), bases=(_FleetConfigMethods,),
    namespace={"__doc__": "Every option of `mapf-gpt fleet` (see the module docstring): "
               "FleetConfig(map=..., agents=..., seed=..., max_steps=..., weights=..., "
               "shards=..., output=..., ...)."})
FleetConfig.__module__ = __name__


def option_names() -> list[str]:
    """The fields of FleetConfig, in order: the `mapf-gpt fleet` options with underscores."""
    return [f.name for f in dataclasses.fields(FleetConfig)]
