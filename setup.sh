#!/usr/bin/env bash
# One-shot setup from a fresh clone: venv + pinned deps + colcon build. Idempotent.
#   ./setup.sh            then   source env.sh
# With a real ROS 2 Jazzy in /opt/ros/jazzy, builds against it (no ROS wheels from PyPI).
set -euo pipefail
cd "$(dirname "$0")"
PYTHON="${PYTHON:-python3}"

if [ -f /opt/ros/jazzy/setup.bash ]; then
  echo "[setup] found /opt/ros/jazzy: using the system ROS 2, not the PyPI wheels"
  set +u; source /opt/ros/jazzy/setup.bash; set -u
  [ -d .venv ] || "$PYTHON" -m venv --system-site-packages .venv
  grep -v -E '^ros-' requirements.lock > .venv/requirements-noros.lock
  LOCK=.venv/requirements-noros.lock
else
  [ -d .venv ] || "$PYTHON" -m venv .venv
  LOCK=requirements.lock
fi
if [ ! -f .venv/.lock-installed ] || ! cmp -s "$LOCK" .venv/.lock-installed; then
  echo "[setup] installing pinned dependencies from $LOCK"
  .venv/bin/python -m pip install --quiet --upgrade "pip<27" "setuptools<80"
  .venv/bin/python -m pip install --quiet -r "$LOCK"
  cp "$LOCK" .venv/.lock-installed
else
  echo "[setup] dependencies already installed"
fi

echo "[setup] building the colcon workspace"
set +u; source .venv/bin/activate; set -u
(cd ros2_ws && colcon build --symlink-install --base-paths src >../ros2_ws_build.log 2>&1 \
  || { echo "[setup] colcon build failed; see ros2_ws_build.log"; exit 1; })

echo "[setup] done. Now:  source env.sh   (then e.g. ros2 run roadside_perception bag_tool --help)"
