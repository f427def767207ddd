"""mapf_gpt_core: maps, instances, the simulator, cost-to-go, the tokenizer, the model, the
policy, the expert solvers and the in-process rollout. Knows nothing of ROS or training loops."""
import os

# OpenMP workers that spin after each parallel region steal cores from the other thread pool in
# the same process (Numba kernels and torch alternate every step) and, on a shared CPU, made each
# Numba parallel launch wait 10-28 ms for a time slice; passive waiting costs ~5 us per launch.
os.environ.setdefault("OMP_WAIT_POLICY", "passive")

import numpy as np  # noqa: E402

# POGEMA's GridConfig.MOVES order: wait, up (row-1), down (row+1), left (col-1), right (col+1).
ACTION_MOVES = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.int64)
ACTION_MOVES.setflags(write=False)
from mapf_gpt_core.constants import NUM_ACTIONS  # noqa: E402,F401
