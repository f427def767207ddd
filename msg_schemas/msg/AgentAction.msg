# One agent's decision for one simulator step (per-agent topic /agent_<id>/action).
uint32 agent_id
# The step of the observation this action answers.
uint32 step
# POGEMA order: 0 wait, 1 up (row-1), 2 down (row+1), 3 left (col-1), 4 right (col+1).
uint8 action
# Content-hash prefix of the weights that produced the action (Policy.checkpoint_id).
string checkpoint_id
# Wall time the policy node spent deciding (model call), for latency accounting.
float64 decision_ms
