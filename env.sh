# Source me: `source env.sh` (bash). Activates the venv, the ROS 2 underlay (if a real
# /opt/ros/jazzy exists) and the colcon workspace; adds a `ros2 run` fallback only when no real
# `ros2` is on PATH.
_rp_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")" && pwd)"
if [ -f /opt/ros/jazzy/setup.bash ] && [ -z "${ROS_DISTRO:-}" ]; then
  # shellcheck disable=SC1091
  source /opt/ros/jazzy/setup.bash
fi
# shellcheck disable=SC1091
source "$_rp_root/.venv/bin/activate"
if [ -f "$_rp_root/ros2_ws/install/setup.bash" ]; then
  # shellcheck disable=SC1091
  source "$_rp_root/ros2_ws/install/setup.bash"
fi
if ! command -v ros2 >/dev/null 2>&1; then
  export PATH="$_rp_root/tools/ros2-fallback:$PATH"
fi
# Keep DDS on this machine unless the caller chose otherwise (see README, "Deployment").
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export RP_ROOT="$_rp_root"
unset _rp_root
