"""mapf_gpt_ros: MAPF-GPT as a ROS 2 fleet.

    from mapf_gpt_ros import Fleet, FleetConfig

    with Fleet(FleetConfig(map="random:20x20:0.2", agents=16, seed=0, max_steps=64)) as fleet:
        result = fleet.run()

Fleet, FleetConfig, FleetResult and FleetError are imported on first use, so that the nodes'
own imports of this package stay light.
"""
from __future__ import annotations

__all__ = ["Fleet", "FleetConfig", "FleetError", "FleetResult"]


def __getattr__(name: str):
    if name == "FleetConfig":
        from mapf_gpt_ros.fleet_config import FleetConfig
        return FleetConfig
    if name in ("Fleet", "FleetError", "FleetResult"):
        from mapf_gpt_ros import fleet
        return getattr(fleet, name)
    raise AttributeError(f"module 'mapf_gpt_ros' has no attribute {name!r}")
