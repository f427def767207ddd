# Fleet-wide reload broadcast (topic /fleet/reload_weights): every policy node loads `path`.
string path
# First simulator step that must use the new weights; 0 (the default) or any step the node
# has already served means its next step.
int64 from_step
# Echoed in WeightsStatus so a caller can match the answers to its request.
string request_id
