"""The lifelong options of `mapf-gpt run` and `fleet` (and the simulator node's parameters):
one definition, fields make the flags.

`--lifelong` runs POGEMA's `on_target="restart"` (mapf_gpt_core.lifelong): goals from the
seeded generator (`--seed`), or from `--goals FILE` (goal sequences, mapf_gpt_core.goalfile).
"""
from __future__ import annotations

from dataclasses import dataclass

from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.config import option


@dataclass(frozen=True)
class LifelongOptions:
    lifelong: bool = option(False, "lifelong MAPF (POGEMA's on_target=restart): an agent on its "
                                   "goal scores one and gets its next goal at once; the episode "
                                   "runs --max-steps steps (simulated fleet: 0 = until stopped) and "
                                   "reports avg_throughput (goals reached per step). Next goals "
                                   "from POGEMA's seeded generator (--seed), or from --goals",
                      group="lifelong")
    goals: str | None = option(None, "with --lifelong: JSON file of goal sequences, a list "
                                     "[[[row, col], ...], ...] (agent k at index k) or "
                                     "{\"goals\": {\"<agent id>\": [[row, col], ...]}}; each "
                                     "agent's first entry is its first goal, then the next, "
                                     "cycling", metavar="FILE", group="lifelong")

    def __post_init__(self):
        if self.goals is not None and not self.lifelong:
            raise OptionError("--goals needs --lifelong")

    def make(self, instance, seed: int):
        """The LifelongInstance of a one-shot Instance (its starts; its goals as the first
        goals with the generator), or None without --lifelong. GoalError / OSError for a bad
        goals file."""
        if not self.lifelong:
            return None
        from mapf_gpt_core.lifelong import GoalGenerator, LifelongInstance

        if self.goals is None:
            return LifelongInstance(instance.grid, instance.starts, instance.goals,
                                    GoalGenerator(seed), instance.name)
        from mapf_gpt_core.goalfile import read_goal_sequences

        sequences = read_goal_sequences(self.goals, instance.num_agents)
        try:
            return LifelongInstance(instance.grid, instance.starts, None, sequences,
                                    instance.name)
        except ValueError as e:
            raise type(e)(f"{self.goals}: {e}") from None
