"""A short-lived rclpy node that talks to a fleet from the launcher's own process.

`with client_node(namespace, env, "prefix") as (node, executor):` makes a node in a context of
its own (so a program that uses rclpy itself is not disturbed), with the fleet's DDS settings
from `env` (its domain id and discovery profile, which DDS reads when the participant is made;
this process's environment is restored right after), in the fleet's namespace. Used by
Fleet.reload (reload.py) and the lifecycle transitions (lifecycle_driver.py).
"""
from __future__ import annotations

import os
import uuid
from contextlib import contextmanager

DDS_KEYS = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE",
            "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION", "ROS_STATIC_PEERS")


@contextmanager
def client_node(namespace: str, env: dict, prefix: str):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    saved = {key: os.environ.get(key) for key in DDS_KEYS}
    context = rclpy.Context()
    try:
        for key in DDS_KEYS:
            if key in env:
                os.environ[key] = env[key]
            else:
                os.environ.pop(key, None)
        rclpy.init(context=context, domain_id=int(env.get("ROS_DOMAIN_ID", "0")))
        node = rclpy.create_node(f"{prefix}_{uuid.uuid4().hex[:8]}", namespace=namespace,
                                 context=context)
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
