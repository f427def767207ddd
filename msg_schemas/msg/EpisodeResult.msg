# The end of an episode (topic /fleet/result, transient local): POGEMA metrics plus the
# ROS-side counters. Also written to the simulator's `output` JSON file.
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
