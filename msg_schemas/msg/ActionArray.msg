# Decisions of one shard of agents for one simulator step (topic /shard_<k>/action).
# stamp: the simulator's clock when it published the step (ObservationArray, EpisodeResult,
# fleet/actions) or the shard node's when it published its decision (shard_<k>/action);
# frame_id: the fleet's map frame ("map"), as /map's.
std_msgs/Header header
uint32 shard_id
uint32 step
uint32[] agent_ids
# One action per agent id, POGEMA order (0 wait, 1 up, 2 down, 3 left, 4 right).
uint8[] actions
string checkpoint_id
# Wall time the policy node spent deciding (model call), for latency accounting.
float64 decision_ms
# Row-major (len(agent_ids), 5) action probabilities, flattened (see AgentAction), or empty.
float32[] probabilities
