# Next goals for one agent of a lifelong fleet (topic agent_<k>/goals, or fleet/goals for any
# agent): appended to the agent's goal queue, served one per arrival before the generator (or
# the goal sequences) take over again. Rejected and counted (FleetState.rejected_messages), never
# applied in part: an agent id that does not exist or is not the topic's, an empty list, a cell
# off the map, on an obstacle or outside the agent's connected component, a full queue.
std_msgs/Header header
uint32 agent_id
# Flattened (M, 2) unpadded (row, col) cells, in the order the agent should visit them.
int32[] cells
