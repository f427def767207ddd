#!/usr/bin/env bash
# One command for a new user: set everything up, then run the main job (a fleet simulation on
# the default map with the shipped default weights), loopback-only.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out
exec bash scripts/netns.sh .venv/bin/mapf-gpt demo "$@"
