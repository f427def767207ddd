"""mapf_gpt_core: maps, instances, the simulator, cost-to-go, the tokenizer, the model, the
policy, the expert solvers and the in-process rollout. Knows nothing of ROS or training loops."""
import numpy as np

# POGEMA's GridConfig.MOVES order: wait, up (row-1), down (row+1), left (col-1), right (col+1).
ACTION_MOVES = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.int64)
ACTION_MOVES.setflags(write=False)
NUM_ACTIONS = 5
