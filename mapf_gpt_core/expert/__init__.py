"""Expert solvers: PIBT, LaCAM and anytime LaCAM* (compiled with Numba), plus a plan validator.

    from mapf_gpt_core.expert import solve, Solution, validate_plan, PlanError, paths_to_actions
"""
from mapf_gpt_core.numba_cache import drop_stale

drop_stale("kernels")

from .api import ALGORITHMS, Solution, literature_costs, pogema_costs, solve  # noqa: E402
from .validate import PlanError, paths_to_actions, validate_plan  # noqa: E402

__all__ = ["solve", "Solution", "validate_plan", "PlanError", "paths_to_actions", "ALGORITHMS",
           "literature_costs", "pogema_costs"]
