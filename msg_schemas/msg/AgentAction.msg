# One agent's decision for one simulator step (per-agent topic /agent_<id>/action).
# stamp: when the simulator published the step (FleetState, AgentObservation) or the policy
# node its decision (AgentAction); frame_id: the fleet's map frame ("map"), as /map's.
std_msgs/Header header
uint32 agent_id
# The step of the observation this action answers.
uint32 step
# POGEMA order: 0 wait, 1 up (row-1), 2 down (row+1), 3 left (col-1), 4 right (col+1).
uint8 action
# Content-hash prefix of the weights that produced the action (Policy.checkpoint_id).
string checkpoint_id
# Wall time the policy node spent deciding (model call), for latency accounting.
float64 decision_ms
# The policy's probabilities of the 5 actions, in the order of `action`, from the same logits
# (and temperature) that chose it: what a collision shield ranks by (simulator `shield`).
# Empty from a sender that has none: a shield then ranks by the one-hot of `action`. A vector
# that is not a distribution (wrong length, NaN, negative, sum not 1) is a rejected message.
float32[<=5] probabilities
