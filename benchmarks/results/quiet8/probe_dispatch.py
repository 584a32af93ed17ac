"""Issue 13, quiet8: is bench_node's "probe middleware -> probe callback" (~0.5 ms) the probe's
own cost? A second process publishes a PoseArray like the detector's (stamped now, 3 poses)
at 30 Hz; this process receives it exactly as bench_node's Probe does (SingleThreadedExecutor,
spin_once loop, message-info callback) with no detector running anywhere, and prints the
medians of publisher write -> this middleware (rmw source -> received timestamp) and
middleware -> callback. Run from the repository root after ``source env.sh``:
    python benchmarks/results/quiet8/probe_dispatch.py --seconds 20
"""

import argparse
import os
import subprocess
import sys
import time

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
import rclpy  # noqa: E402
from geometry_msgs.msg import PoseArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

PUBLISHER = """
import time, rclpy
from geometry_msgs.msg import Pose, PoseArray
rclpy.init(); n = rclpy.create_node('fake_detector')
pub = n.create_publisher(PoseArray, 'vehicles', 10)
end = time.monotonic() + {seconds} + 4.5; t = time.monotonic()
while time.monotonic() < end:
    m = PoseArray(); m.header.frame_id = 'intersection'; m.poses = [Pose() for _ in range(3)]
    ns = n.get_clock().now().nanoseconds
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(ns, 10**9)
    pub.publish(m); t += 1 / 30; time.sleep(max(0.0, t - time.monotonic()))
"""


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--seconds", type=float, default=20.0)
    a = p.parse_args()
    rclpy.init()
    node = rclpy.create_node("dispatch_probe")
    split: list[tuple[float, float]] = []

    def on_pose(m: PoseArray, info: dict) -> None:
        now = node.get_clock().now().nanoseconds
        src, rcv = info.get("source_timestamp"), info.get("received_timestamp")
        if src and rcv:
            split.append(((rcv - src) * 1e-6, (now - rcv) * 1e-6))

    node.create_subscription(PoseArray, "vehicles", on_pose, 100)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    pub = subprocess.Popen([sys.executable, "-c", PUBLISHER.format(seconds=a.seconds)])
    try:
        t_end = time.monotonic() + 4.0
        while time.monotonic() < t_end:  # discovery + warm-up
            ex.spin_once(timeout_sec=0.05)
        split.clear()
        t_end = time.monotonic() + a.seconds
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
    finally:
        try:
            pub.wait(timeout=20)  # it stops by itself
        except subprocess.TimeoutExpired:
            pub.kill()
    arr = np.asarray(split)
    print(f"{len(arr)} PoseArrays, no detector running: publisher write -> probe middleware "
          f"{np.median(arr[:, 0]):.3f} ms, probe middleware -> probe callback "
          f"{np.median(arr[:, 1]):.3f} ms (p95 {np.percentile(arr[:, 1], 95):.3f}); load "
          f"{os.getloadavg()[0]:.2f}")
    ex.shutdown()
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
