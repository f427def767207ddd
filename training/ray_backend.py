"""Ray backend for expert-data collection (`mapf-gpt generate` and `mapf-gpt ddg --backend ray`).

Each shard is one Ray task: the task builds the shard's pairs (the expert solves, and for DDG /
DAgger the policy's rollouts) and returns the arrays; the driver writes the shard and records it
in the manifest exactly as the multiprocessing path does, so both paths write the same files for
the same settings, and only the driver needs the output folder (a cluster's nodes need the
project installed, and for ddg the weights file at the same path).

Without --ray-address the command starts a private local Ray with --workers CPUs, no dashboard,
and every Ray process bound to 127.0.0.1 (Ray otherwise listens on all interfaces, and without
address="local" ray.init would join any cluster named by RAY_ADDRESS or started on this machine);
it is shut down when the command ends. With --ray-address the tasks go to that cluster.
"""
from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from pathlib import Path

from mapf_gpt_core.config import add_options, from_args, option
from mapf_gpt_core.errors import OptionError
from training.expert_data import build_shard, warm_up
from training.shards import write_shard

BACKENDS = ("processes", "ray")
REQUIREMENT = "ray==2.*"
LOOPBACK = "127.0.0.1"
# Ray's switch that makes a node take the loopback address as its own (it resolves 127.0.0.1 to
# the machine's network address otherwise, and its servers bind to that or to every interface)
_LOCAL_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


class RayUnavailable(OptionError):
    """--backend ray without the ray package, or a Ray that cannot be started or reached."""


@dataclass
class CollectionBackend:
    backend: str = option(
        "processes", "where the shard jobs run: processes (a local multiprocessing pool of --workers) or "
        "ray (Ray tasks: a private local Ray of --workers CPUs, loopback only, or the cluster of "
        "--ray-address)", choices=list(BACKENDS))
    ray_address: str | None = option(
        None, "an existing Ray cluster to run the shard jobs on (e.g. 10.0.0.5:6379 or ray://host:10001; "
        "implies --backend ray); default with --backend ray: start a local one")

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise OptionError(f"--backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.ray_address is not None:
            if not self.ray_address.strip():
                raise OptionError("--ray-address must not be empty")
            self.backend = "ray"

    @property
    def uses_ray(self) -> bool:
        return self.backend == "ray"

    @classmethod
    def add_arguments(cls, parser) -> None:
        add_options(parser, cls)

    @classmethod
    def from_args(cls, args) -> "CollectionBackend":
        return from_args(cls, args)


def import_ray():
    """The ray module (RayUnavailable without the package)."""
    try:
        import ray
    except ImportError:
        raise RayUnavailable(f"--backend ray needs the ray package: pip install '{REQUIREMENT}'") from None
    return ray


def _init_local(ray, **kwargs):
    """ray.init of a new local Ray whose processes all take the loopback address. The switch is
    on only while the processes start (they inherit it; the workers start from the raylet), so
    a later connection to a real cluster from this process advertises a reachable address."""
    import ray._private.ray_constants as constants

    saved_env, saved_flag = os.environ.get(_LOCAL_ONLY_ENV), constants.ENABLE_RAY_CLUSTER
    os.environ[_LOCAL_ONLY_ENV] = "0"
    constants.ENABLE_RAY_CLUSTER = False  # ray read the variable when it was imported
    try:
        return ray.init(address="local", _node_ip_address=LOOPBACK, **kwargs)
    finally:
        constants.ENABLE_RAY_CLUSTER = saved_flag
        if saved_env is None:
            os.environ.pop(_LOCAL_ONLY_ENV, None)
        else:
            os.environ[_LOCAL_ONLY_ENV] = saved_env


class RaySession:
    """A connection to Ray for one command: `with RaySession(num_cpus, address): ...`.
    No address: a new local Ray (loopback, no dashboard) of num_cpus CPUs, shut down at exit.
    An address: that cluster, disconnected (not stopped) at exit. A process already connected
    to Ray (a library caller, a test) keeps its connection: it is used and left open."""

    def __init__(self, num_cpus: int, address: str | None = None):
        if address is None and num_cpus < 1:
            raise OptionError(f"a local Ray needs at least 1 CPU, got {num_cpus}")
        self.num_cpus = num_cpus
        self.address = address
        self.owned = False

    def __enter__(self) -> "RaySession":
        import logging

        ray = import_ray()
        if ray.is_initialized():
            return self
        common = dict(include_dashboard=False, logging_level=logging.WARNING, log_to_driver=True)
        try:
            if self.address is None:
                context = _init_local(ray, num_cpus=self.num_cpus, **common)
                node_ip = context.address_info.get("node_ip_address")
                if node_ip != LOOPBACK:  # a Ray version that ignores the switch: never run exposed
                    ray.shutdown()
                    raise RayUnavailable(f"the local Ray took the address {node_ip}, not {LOOPBACK}; "
                                         "refusing to run it beyond the loopback")
            else:
                ray.init(address=self.address, **common)
        except ConnectionError as e:
            raise RayUnavailable(f"--ray-address {self.address}: {e}") from None
        self.owned = True
        return self

    def __exit__(self, *exc) -> None:
        if self.owned:
            import ray

            ray.shutdown()
            self.owned = False


def _build_task(build, settings: dict, split: str, index: int):
    """One shard's pairs on a Ray worker (solver and kernels compiled once per worker)."""
    warm_up(settings["solver"]["algorithm"])
    return build(settings, split, index)


class RayShardPool:
    """Runs shard jobs `(root, settings, split, index)` as Ray tasks of `build(settings, split,
    index) -> (tokens, actions, stats)` (training.expert_data.build_shard by default) and writes
    each finished shard on the driver; iterate `pool(jobs)` for (split, manifest entry) in
    completion order, as the multiprocessing pool's imap_unordered gives them.

    `stop` (a threading.Event) ends the iteration early and cancels the tasks not yet finished,
    so that a collection running beside fine-tuning stops with it; finished shards stay written
    and recorded, and the next run resumes from them."""

    def __init__(self, build=None, stop: threading.Event | None = None):
        self.build = build or build_shard
        self.stop = stop

    def __call__(self, jobs):
        import ray

        task = ray.remote(num_cpus=1)(_build_task)
        pending = {task.remote(self.build, settings, split, index): (root, split, index)
                   for root, settings, split, index in jobs}
        try:
            while pending:
                if self.stop is not None and self.stop.is_set():
                    return
                done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                for ref in done:
                    root, split, index = pending.pop(ref)
                    tokens, actions, stats = ray.get(ref)
                    entry = write_shard(Path(root), split, index, tokens, actions)  # as generate.shard_job
                    entry.update(stats)
                    yield split, entry
        finally:
            for ref in pending:  # stopped or failed: the unfinished shards are redone on resume
                ray.cancel(ref, force=True)



class CollectionAhead:
    """Collections that run in a background thread of the driver (their shards are Ray tasks)
    while the main thread fine-tunes: `start(key, collect, ...)`, later `result(key)` waits
    for it and returns its value (or raises its error). Leaving the `with` block stops what is
    still running (RayShardPool's `stop`) and waits for the thread; shards finished by then
    are recorded, so the next run resumes that collection."""

    def __init__(self):
        from concurrent.futures import ThreadPoolExecutor

        self.stop = threading.Event()
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="collect-ahead")
        self._pending: dict = {}

    def start(self, key, fn, *args, **kwargs) -> None:
        if key in self._pending:
            raise RuntimeError(f"collection {key!r} is already running")
        self._pending[key] = self._executor.submit(fn, *args, **kwargs)

    def running(self, key) -> bool:
        return key in self._pending

    def result(self, key):
        return self._pending.pop(key).result()

    def __enter__(self) -> "CollectionAhead":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop.set()
        pending, self._pending = list(self._pending.values()), {}
        self._executor.shutdown(wait=True)
        if exc_type is None:  # an unclaimed collection failed: say so (not over another error)
            for future in pending:
                future.result()
