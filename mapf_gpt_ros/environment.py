"""The environment every process of a fleet runs with: domain id and loopback-only discovery.

By default (allow_network=False) DDS discovery and traffic stay on this host: ROS 2's
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST plus a Fast DDS profile whose only network transport is
UDPv4 whitelisted to 127.0.0.1 (fastdds_localhost.xml, also shortening the participant lease so
a killed node is noticed in seconds). allow_network=True leaves discovery to the user's setup,
or, with `interface`, limits DDS to that one network interface (interface_profile: the same
profile with the interface's IPv4 address in place of 127.0.0.1, and unicast `peers` for
discovery), which is how the fleet runs across machines (test: two network namespaces
joined by a veth pair).
"""
from __future__ import annotations

import os
from pathlib import Path

LOCALHOST_PROFILE = Path(__file__).resolve().with_name("fastdds_localhost.xml")


def interface_profile(address: str, peers=()) -> str:
    """The loopback profile's text for one network interface: UDPv4 only on `address`, and
    `peers` (IPv4 addresses of the other machines) as initial discovery peers."""
    import ipaddress

    for value in (address, *peers):
        ipaddress.IPv4Address(value)  # ValueError for anything else
    text = LOCALHOST_PROFILE.read_text()
    text = text.replace("<address>127.0.0.1</address>", f"<address>{address}</address>")
    text = text.replace("<transport_id>mapf_gpt_loopback_udp</transport_id>",
                        "<transport_id>mapf_gpt_interface_udp</transport_id>")
    locators = "".join(f"<locator><udpv4><address>{peer}</address></udpv4></locator>"
                       for peer in peers)
    if locators:
        text = text.replace("<discovery_config>", "<initialPeersList>" + locators
                            + "</initialPeersList>\n          <discovery_config>", 1)
    return text


def fleet_environment(domain_id: int | None = None, allow_network: bool = False,
                      base: dict | None = None, interface_profile_file: str | None = None) -> dict:
    env = dict(os.environ if base is None else base)
    if domain_id is not None:
        if not 0 <= int(domain_id) <= 232:
            raise ValueError(f"ROS domain id must be in 0..232, got {domain_id}")
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if interface_profile_file is not None:  # one network interface (interface_profile)
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(interface_profile_file)
        env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(interface_profile_file)
    elif not allow_network:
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
