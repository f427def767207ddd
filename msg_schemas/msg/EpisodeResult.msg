# The end of an episode (topic /fleet/result, transient local): POGEMA metrics plus the
# ROS-side counters. Also written to the simulator's `output` JSON file.
# stamp: the simulator's clock when it published the step (ObservationArray, EpisodeResult,
# fleet/actions) or the shard node's when it published its decision (shard_<k>/action);
# frame_id: the fleet's map frame ("map"), as /map's.
std_msgs/Header header
uint8 status
# Individual success rate: fraction of agents on their goal at the end.
float64 isr
# Cooperative success rate: 1 when every agent is on its goal, else 0.
float64 csr
int64 soc
int64 makespan
int64 episode_length
uint32 missed_actions
uint32 rejected_messages
uint32 late_messages
float64 mean_step_latency_ms
float64 max_step_latency_ms
# Lifelong episodes: true, goals reached in all and avg_throughput (goals reached per step:
# / max_steps, or / steps run when the episode ran until stopped).
bool lifelong
uint64 goals_reached
float64 throughput
