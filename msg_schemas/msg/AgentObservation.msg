# One agent's MAPF-GPT observation for one simulator step (per-agent topic
# /agent_<id>/observation). `step` lets a policy node answer for the right step and lets the
# simulator drop late answers.
# stamp: when the simulator published the step (FleetState, AgentObservation) or the policy
# node its decision (AgentAction); frame_id: the fleet's map frame ("map"), as /map's.
std_msgs/Header header
uint32 agent_id
uint32 step
# 256 tokens from a vocabulary of 67 (mapf_gpt_core.tokenizer): 11x11 cost-to-go window,
# then up to 13 nearest agents. Length is fixed; receivers must still validate it.
uint8[256] tokens
