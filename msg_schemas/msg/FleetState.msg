# The whole fleet after `step` simulator steps (topic /fleet/state), published once per step
# and once more when the episode ends.
uint8 STATUS_RUNNING=0
# every agent is on its goal
uint8 STATUS_SUCCESS=1
# the step limit was reached first
uint8 STATUS_TRUNCATED=2
# the simulator stopped early (shutdown, error)
uint8 STATUS_ABORTED=3

# stamp: when the simulator published the step (FleetState, AgentObservation) or the policy
# node its decision (AgentAction); frame_id: the fleet's map frame ("map"), as /map's.
std_msgs/Header header
uint32 step
uint32 num_agents
# Flattened (num_agents, 2) arrays of unpadded (row, col) cells.
int32[] positions
int32[] goals
bool[] on_goal
# Actions applied at the last step (blocked moves are 0); empty at step 0.
uint8[] executed_actions
uint8 status
# Running counters of the episode.
uint32 missed_actions
uint32 rejected_messages
uint32 late_messages
# Wall time of the last step: publish observations -> all actions in -> simulator stepped.
float64 step_latency_ms
# Lifelong episodes (on_target=restart; empty / 0 in one-shot episodes): goals reached per
# agent so far (`goals` above is every agent's current goal) and in all.
uint32[] goals_reached
uint64 total_goals_reached
