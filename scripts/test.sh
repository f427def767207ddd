#!/usr/bin/env bash
# Runs the whole test suite inside a loopback-only network namespace. Extra args go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -x .venv/bin/python ] || bash scripts/setup.sh
export ROS_PYTHON_CHECK_FIELDS=1
exec bash scripts/netns.sh .venv/bin/python -m pytest -q "$@"
