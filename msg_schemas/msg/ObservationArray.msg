# Observations of one shard of agents for one simulator step (topic /shard_<k>/observation).
# One message per shard and step, so thousands of agents do not need thousands of topics.
uint32 shard_id
uint32 step
uint32[] agent_ids
# Row-major (len(agent_ids), 256) token matrix, flattened: len(tokens) == 256 * len(agent_ids).
uint8[] tokens
