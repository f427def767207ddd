# Observations of one shard of agents for one simulator step (topic /shard_<k>/observation).
# One message per shard and step, so thousands of agents do not need thousands of topics.
# stamp: the simulator's clock when it published the step (ObservationArray, EpisodeResult,
# fleet/actions) or the shard node's when it published its decision (shard_<k>/action);
# frame_id: the fleet's map frame ("map"), as /map's.
std_msgs/Header header
uint32 shard_id
uint32 step
uint32[] agent_ids
# Row-major (len(agent_ids), 256) token matrix, flattened: len(tokens) == 256 * len(agent_ids).
uint8[] tokens
