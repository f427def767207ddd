#!/usr/bin/env bash
# Builds the ROS interfaces in msg_schemas/ (package mapf_gpt_msgs) with plain CMake against
# the ROS 2 Jazzy wheels in .venv and installs them into .venv, so that
# `from mapf_gpt_msgs.msg import ...` works with no environment variables.
# Idempotent: skips everything when the sources and the venv's interpreter did not change.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
VENV=${VENV:-$ROOT/.venv}
VPY=$VENV/bin/python
BUILD=${MSGS_BUILD_DIR:-$ROOT/build/msgs}

[ -x "$VPY" ] || { echo "[build_msgs] no venv at $VENV (run scripts/setup.sh)" >&2; exit 1; }
command -v cmake >/dev/null || { echo "[build_msgs] cmake is required (apt-get install cmake)" >&2; exit 1; }
command -v g++ >/dev/null || { echo "[build_msgs] g++ is required (apt-get install g++)" >&2; exit 1; }
GEN=()
if command -v ninja >/dev/null; then GEN=(-G Ninja); fi

want=$( (cat msg_schemas/CMakeLists.txt msg_schemas/package.xml msg_schemas/msg/* msg_schemas/srv/* scripts/build_msgs.sh; "$VPY" --version) | sha256sum | cut -c1-16)
stamp=$VENV/share/mapf_gpt_msgs/.build-stamp
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] \
   && "$VPY" -c "from mapf_gpt_msgs.msg import AgentObservation; from mapf_gpt_msgs.srv import ReloadWeights" 2>/dev/null; then
  echo "[build_msgs] mapf_gpt_msgs is up to date"
  exit 0
fi

# A stale cache from another venv or generator would be reused silently: start clean.
rm -rf "$BUILD"; mkdir -p "$(dirname "$BUILD")"
echo "[build_msgs] configuring ($BUILD)"
cmake -S msg_schemas -B "$BUILD" "${GEN[@]}" \
  -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_PREFIX_PATH="$VENV" \
  -DCMAKE_INSTALL_PREFIX="$VENV" \
  -DPython3_EXECUTABLE="$VPY" \
  -DPython3_FIND_STRATEGY=LOCATION \
  -DPython3_FIND_VIRTUALENV=ONLY \
  -DBUILD_TESTING=OFF > "$BUILD.configure.log" 2>&1 \
  || { tail -40 "$BUILD.configure.log" >&2; echo "[build_msgs] configure failed (log: $BUILD.configure.log)" >&2; exit 1; }
echo "[build_msgs] building"
cmake --build "$BUILD" -j "${MSGS_JOBS:-2}" > "$BUILD.build.log" 2>&1 \
  || { tail -40 "$BUILD.build.log" >&2; echo "[build_msgs] build failed (log: $BUILD.build.log)" >&2; exit 1; }
cmake --install "$BUILD" > "$BUILD.install.log" 2>&1 \
  || { tail -20 "$BUILD.install.log" >&2; echo "[build_msgs] install failed" >&2; exit 1; }

"$VPY" -c "from mapf_gpt_msgs.msg import AgentObservation, ObservationArray, FleetState; from mapf_gpt_msgs.srv import ReloadWeights" \
  || { echo "[build_msgs] installed, but 'import mapf_gpt_msgs' fails in $VPY" >&2; exit 1; }
echo "$want" > "$stamp"
echo "[build_msgs] installed mapf_gpt_msgs into $VENV"
