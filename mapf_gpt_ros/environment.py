"""The environment every process of a fleet runs with: domain id and loopback-only discovery.

By default (allow_network=False) DDS discovery and traffic stay on this host: ROS 2's
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST plus a Fast DDS profile whose only network transport is
UDPv4 whitelisted to 127.0.0.1 (fastdds_localhost.xml, also shortening the participant lease so
a killed node is noticed in seconds). allow_network=True leaves discovery to the user's setup.
"""
from __future__ import annotations

import os
from pathlib import Path

LOCALHOST_PROFILE = Path(__file__).resolve().with_name("fastdds_localhost.xml")


def fleet_environment(domain_id: int | None = None, allow_network: bool = False,
                      base: dict | None = None) -> dict:
    env = dict(os.environ if base is None else base)
    if domain_id is not None:
        if not 0 <= int(domain_id) <= 232:
            raise ValueError(f"ROS domain id must be in 0..232, got {domain_id}")
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if not allow_network:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(LOCALHOST_PROFILE)
        env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(LOCALHOST_PROFILE)
        env.pop("ROS_STATIC_PEERS", None)
    # Children print progress lines that the launcher relays: no block buffering.
    env["PYTHONUNBUFFERED"] = "1"
    return env


def apply_fleet_environment(domain_id: int | None = None, allow_network: bool = False) -> None:
    """Set the same variables in this process (before rclpy.init), e.g. for `mapf-gpt reload`."""
    env = fleet_environment(domain_id, allow_network)
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE",
                "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION"):
        if key in env:
            os.environ[key] = env[key]
    if not allow_network:
        os.environ.pop("ROS_STATIC_PEERS", None)
