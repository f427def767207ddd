#!/usr/bin/env bash
# Creates .venv with every dependency, builds the ROS interfaces (msg_schemas) into it,
# installs this project in editable mode and registers it in the venv's
# ament index. Idempotent: a second run only redoes what changed.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
PY=${PYTHON:-python3}

if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv with $($PY --version)"
  "$PY" -m venv .venv
fi
VPY=$ROOT/.venv/bin/python

stamp=.venv/.setup-stamp
want=$(cat requirements.txt setup.py setup.cfg package.xml scripts/setup.sh scripts/register_ament.py scripts/build_msgs.sh msg_schemas/CMakeLists.txt msg_schemas/msg/* msg_schemas/srv/* 2>/dev/null | sha256sum | cut -c1-16)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  echo "[setup] .venv is up to date"
  exit 0
fi

echo "[setup] installing Python dependencies (requirements.txt)"
"$VPY" -m pip install -q --upgrade pip setuptools wheel
"$VPY" -m pip install -q -r requirements.txt

if [ -f msg_schemas/CMakeLists.txt ]; then
  echo "[setup] building ROS interfaces (msg_schemas) into .venv"
  bash scripts/build_msgs.sh
fi

echo "[setup] installing the project (editable)"
"$VPY" -m pip install -q --no-build-isolation --no-deps -e .
echo "[setup] registering mapf_gpt_ros in the venv's ament index"
"$VPY" scripts/register_ament.py "$ROOT/.venv" > /dev/null
echo "$want" > "$stamp"
echo "[setup] done"
