# A policy node's answer to a reload (topic /fleet/weights_status).
string node_name
string request_id
bool success
string message
# Checkpoint id that will be used from `effective_step` on (the old one when success=false).
string checkpoint_id
int64 effective_step
