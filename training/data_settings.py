"""DataSettings: what decides a dataset's instances and their expert labels, defined once.

Its fields make the instance and expert options of `mapf-gpt generate` and `mapf-gpt ddg`;
`manifest_settings` turns them (with the dataset seed and shard size) into the settings dict
that a manifest records and that resume compares, so a shard's content is decided by that
dict alone.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from mapf_gpt_core.config import add_options, from_args, int_list, option
from mapf_gpt_core.constants import GENERATE_TRAIN_SEEDS, GENERATE_VAL_SEEDS
from mapf_gpt_core.errors import OptionError


@dataclass
class DataSettings:
    agents: str = option(
        "32", "agent counts, comma-separated; each instance draws one (e.g. 16,24,32)")
    maze_ratio: float = option(
        0.9, "fraction of instances on mazes; the rest are random maps")
    sizes: str = option(
        "17,18,19,20,21", "square map sides to draw from, comma-separated")
    densities: str = option(
        "0.1,0.3", "random-map obstacle density range MIN,MAX (uniform)")
    maze_style: str = option(
        "pogema", "pogema: POGEMA-toolbox mazes (`maze:HxW`, density/components/go_straight drawn from the "
        "toolbox's ranges), the family MAPF-GPT trains and tests on; corridor: "
        "`perfect-maze:HxW:C:1` corridor mazes with --maze-corridors", choices=["pogema", "corridor"])
    maze_corridors: str = option(
        "2", "corridor widths to draw from with --maze-style corridor, comma-separated (walls are 1 "
        "wide; 1-wide corridors make a tree, where 32 agents are rarely solvable)")
    max_steps: int = option(
        128, "record at most this many steps of each plan (the episode length)")
    algorithm: str = option(
        "lacam*", "expert solver", choices=["lacam*", "lacam", "pibt"])
    time_limit: float = option(
        2.0, "expert time limit per instance, seconds (only with --expert-budget 0)")
    expert_budget: int = option(
        20000, "deterministic work budget of the expert per instance (LNS iterations; LaCAM* gets "
        "1/8 of it as search iterations), so a shard's content never depends on machine load, "
        "workers or interruptions; 0 = stop on --time-limit instead (not reproducible)")
    dedupe: str = option(
        "pair", "remove repeated rows within a shard: identical (observation, action) pairs, identical "
        "observations (MAPF-GPT's reference), or nothing", choices=["pair", "observation", "none"])
    max_wait_fraction: float = option(
        0.2, "per shard, drop random rows of agents waiting on their own goal until waits are at most "
        "this fraction (MAPF-GPT caps them at 0.2); 1 keeps all")

    @classmethod
    def add_arguments(cls, parser, defaults: dict | None = None) -> None:
        add_options(parser, cls, defaults=defaults)

    @classmethod
    def from_args(cls, args) -> "DataSettings":
        return from_args(cls, args)

    def replace(self, **changes) -> "DataSettings":
        return dataclasses.replace(self, **changes)

    def manifest_settings(self, seed: int, instances_per_shard: int) -> dict:
        """The manifest's `settings` (OptionError for values that cannot make a dataset)."""
        agents = int_list(self.agents, "--agents")
        sizes = int_list(self.sizes, "--sizes")
        corridors = int_list(self.maze_corridors, "--maze-corridors")
        try:
            dens = [float(x) for x in self.densities.split(",")]
        except ValueError:
            raise OptionError(f"--densities must be MIN,MAX numbers, got {self.densities!r}") from None
        if len(dens) == 1:
            dens = dens * 2
        if len(dens) != 2 or not 0 <= dens[0] <= dens[1] < 1:
            raise OptionError(f"--densities must be MIN,MAX with 0 <= MIN <= MAX < 1, got {self.densities!r}")
        if not 0.0 < self.max_wait_fraction <= 1.0:
            raise OptionError(f"--max-wait-fraction must be in (0, 1], got {self.max_wait_fraction}")
        if not 0.0 <= self.maze_ratio <= 1.0:
            raise OptionError(f"--maze-ratio must be in [0, 1], got {self.maze_ratio}")
        if instances_per_shard < 1 or self.max_steps < 1 or self.time_limit <= 0:
            raise OptionError("--instances-per-shard and --max-steps must be >= 1 and --time-limit > 0")
        if self.expert_budget < 0:
            raise OptionError(f"--expert-budget must be >= 0, got {self.expert_budget}")
        solver = {"algorithm": self.algorithm, "time_limit": float(self.time_limit)}
        if self.expert_budget:  # absent with 0, so datasets made before the budget still resume
            solver["budget"] = int(self.expert_budget)
        return {
                              "generator": {"maze_ratio": float(self.maze_ratio), "maze_style": self.maze_style, "sizes": sizes,
                              "densities": dens, "maze_corridors": corridors, "agents": agents},
                              "solver": solver,
                              "episode": {"max_steps": int(self.max_steps)},
                              "seeds": {"dataset_seed": seed, "train_base": GENERATE_TRAIN_SEEDS.start + seed,
                              "val_base": GENERATE_VAL_SEEDS.start + seed, "instances_per_shard": instances_per_shard},
                              "dedupe": self.dedupe,
                              "max_wait_fraction": float(self.max_wait_fraction),
        }


def settings_from_args(args) -> dict:
    """Everything that decides a shard's content (the manifest refuses to mix different
    settings): DataSettings' fields of `args` with its --seed and --instances-per-shard."""
    return DataSettings.from_args(args).manifest_settings(args.seed, args.instances_per_shard)
