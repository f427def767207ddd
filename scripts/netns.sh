#!/usr/bin/env bash
# Runs a command inside a private network namespace that has only loopback, so DDS discovery
# can never reach a real interface. Needs root (or user namespaces). Usage: netns.sh CMD ARGS...
set -euo pipefail
if [ "${MAPF_GPT_IN_NETNS:-0}" = "1" ]; then exec "$@"; fi
export MAPF_GPT_IN_NETNS=1
exec unshare --net -- sh -c 'ip link set lo up && exec "$@"' _ "$@"
