"""V2I consumer: validate the detector's vehicle states and show them live (or write CSV).

Subscribes to ``vehicle_states`` (std_msgs/String with roadside_msgs_py VehicleStateArray JSON;
relative and remappable), parses every message strictly (``VehicleStateArray.from_json``; a
failure is counted as invalid and logged, throttled) and reports the end-to-end latency
``now - header.stamp`` against the *node clock* (with live cameras the stamp is the image capture
time). The node honours rclpy's ``use_sim_time``: replaying a bag with ``bag_tool play --clock``
and ``-p use_sim_time:=true`` on the detector and here gives the true processing latency. A
latency beyond ``clock_mismatch_s`` (either sign) means the stamps and the node clock disagree
(a bag replayed against wall time): such messages are counted, logged once, left out of the
latency figures (CSV cell empty) and the summary says the latency is not meaningful.

Examples::

    ros2 run roadside_perception v2i_consumer
    ros2 run roadside_perception v2i_consumer --csv states.csv --duration-s 60
    ros2 run roadside_perception v2i_consumer --ros-args -r vehicle_states:=/cam1/vehicle_states
    ros2 run roadside_perception v2i_consumer --ros-args -r __ns:=/camera -p use_sim_time:=true

CSV columns: ``receive_ns,stamp_ns,latency_ms,site_id,sensor_id,`` + every VehicleState field,
one row per vehicle. ``--csv`` may also come from the ROS parameter ``csv_path``. On exit a
summary line gives messages, invalid, latency median/p95 (or why it is not meaningful).
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from dataclasses import fields
from pathlib import Path
from typing import IO, Any

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.utilities import remove_ros_args
from roadside_msgs_py import MessageError, VehicleState, VehicleStateArray
from std_msgs.msg import String

from ..errors import ConfigError, RoadsideError

_STATE_FIELDS = tuple(f.name for f in fields(VehicleState))
CSV_COLUMNS = ("receive_ns", "stamp_ns", "latency_ms", "site_id", "sensor_id", *_STATE_FIELDS)
_LATENCY_WINDOW = 10_000
#: default of the ``clock_mismatch_s`` parameter
CLOCK_MISMATCH_S = 10.0


class V2IConsumer(Node):
    """Counts, validates and keeps the latest VehicleStateArray; optional CSV sink."""

    def __init__(self, csv_path: Path | None = None, **node_kwargs: Any) -> None:
        super().__init__("v2i_consumer", **node_kwargs)
        param = self.declare_parameter("csv_path", "", ParameterDescriptor(
            description="write one CSV row per vehicle here (the --csv flag wins)")).value
        self.csv_path = csv_path if csv_path is not None else (Path(param) if param else None)
        self.clock_mismatch_s = float(self.declare_parameter(
            "clock_mismatch_s", CLOCK_MISMATCH_S, ParameterDescriptor(
                description="a |node clock - stamp| beyond this many seconds marks the latency "
                            "not meaningful (stamps and clock disagree: replayed bag without "
                            "--clock/use_sim_time)")).value)
        if not self.clock_mismatch_s > 0:
            super().destroy_node()
            raise ConfigError(f"parameter 'clock_mismatch_s' = {self.clock_mismatch_s!r} is "
                              "invalid; expected a number > 0")
        self.received = self.invalid = 0
        self.clock_mismatched = 0             # valid messages whose latency is not meaningful
        self.last_mismatch_s: float | None = None
        self.latest: VehicleStateArray | None = None
        self.latencies_ms: list[float] = []
        self._csv_file: IO[str] | None = None
        self._csv = None
        if self.csv_path is not None:
            try:
                self._csv_file = open(self.csv_path, "w", newline="")  # noqa: SIM115
            except OSError as err:
                super().destroy_node()
                raise ConfigError(f"csv_path {str(self.csv_path)!r}: cannot write: {err}") from err
            self._csv = csv.writer(self._csv_file)
            self._csv.writerow(CSV_COLUMNS)
        self.create_subscription(String, "vehicle_states", self._on_states, 10)

    def destroy_node(self) -> None:
        if self._csv_file is not None:
            self._csv_file.close()
            self._csv_file = None
        super().destroy_node()

    def _on_states(self, msg: String) -> None:
        self.received += 1
        now_ns = self.get_clock().now().nanoseconds
        try:
            states = VehicleStateArray.from_json(msg.data)
        except MessageError as err:
            self.invalid += 1
            self.get_logger().warning(f"invalid vehicle_states message: {err}",
                                      throttle_duration_sec=5.0)
            return
        latency_ms: float | None = (now_ns - states.header.stamp_ns) * 1e-6
        if abs(latency_ms) > self.clock_mismatch_s * 1e3:
            self.clock_mismatched += 1
            self.last_mismatch_s = latency_ms * 1e-3
            self.get_logger().warning(
                f"vehicle_states stamps are {latency_ms * 1e-3:.3f} s from this node's clock "
                f"(more than clock_mismatch_s = {self.clock_mismatch_s} s): latency is not "
                f"meaningful. {_MISMATCH_HINT}", once=True)
            latency_ms = None
        elif len(self.latencies_ms) < _LATENCY_WINDOW:
            self.latencies_ms.append(latency_ms)
        self.latest = states
        if self._csv is not None:
            cell = "" if latency_ms is None else f"{latency_ms:.3f}"
            for v in states.vehicles:
                self._csv.writerow([now_ns, states.header.stamp_ns, cell,
                                    states.site_id, states.sensor_id,
                                    *(_cell(getattr(v, name)) for name in _STATE_FIELDS)])

    def latency_summary(self) -> tuple[float, float]:
        """(median, p95) latency in ms; NaN before the first valid message."""
        if not self.latencies_ms:
            return float("nan"), float("nan")
        arr = np.asarray(self.latencies_ms)
        return float(np.median(arr)), float(np.percentile(arr, 95))

    def summary(self) -> str:
        head = f"{self.received} messages, {self.invalid} invalid"
        med, p95 = self.latency_summary()
        latency = (f"latency median {med:.1f} ms, p95 {p95:.1f} ms" if self.latencies_ms
                   else "latency -")
        if self.clock_mismatched:
            latency = (f"latency not meaningful for {self.clock_mismatched} message(s): stamps "
                       f"{self.last_mismatch_s:.3f} s from the node clock (use_sim_time "
                       f"{self.use_sim_time()}); " + latency)
        return f"{head}, {latency}"

    def use_sim_time(self) -> bool:
        return bool(self.get_parameter("use_sim_time").value)

    def table(self) -> str:
        """Compact text table of the latest message."""
        lines = [self.summary()]
        if self.latest is None:
            return "\n".join(lines + ["(no valid message yet)"])
        s = self.latest
        lines.append(f"site {s.site_id}  sensor {s.sensor_id}  stamp {s.header.stamp_ns}  "
                     f"frame {s.header.frame_id}  vehicles {len(s.vehicles)}")
        lines.append(f"{'id':>5} {'x_m':>8} {'y_m':>8} {'yaw_deg':>8} {'speed':>7} "
                     f"{'w_m':>5} {'l_m':>5} {'score':>5} status")
        for v in sorted(s.vehicles, key=lambda v: v.track_id):
            lines.append(f"{v.track_id:>5} {v.x_m:>8.2f} {v.y_m:>8.2f} "
                         f"{np.degrees(v.yaw_rad):>8.1f} {v.speed_mps:>7.2f} {v.width_m:>5.2f} "
                         f"{v.length_m:>5.2f} {v.score:>5.2f} {_cell(v.status)}")
        return "\n".join(lines)


_MISMATCH_HINT = ("Replaying a bag? Run `bag_tool play --clock` and give the detector and this "
                  "node `-p use_sim_time:=true`, or play with `--restamp`.")


def _cell(value: object) -> object:
    return getattr(value, "value", value)     # enums (TrackStatus) -> their string


def run(csv_path: Path | None = None, duration_s: float | None = None,
        max_messages: int | None = None, refresh_s: float = 1.0, quiet: bool = False,
        ros_args: list[str] | None = None) -> int:
    """Consume until Ctrl-C, ``duration_s`` or ``max_messages``; 0, or 1 on an error."""
    ctx = Context()
    ctx.init(args=ros_args)
    node: V2IConsumer | None = None
    try:
        node = V2IConsumer(csv_path, context=ctx)
        _spin(node, ctx, duration_s, max_messages, refresh_s,
              quiet or node.csv_path is not None)
        print(node.summary())
        return 0
    except RoadsideError as err:
        print(f"v2i_consumer: {err}", file=sys.stderr)
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        ctx.try_shutdown()


def _spin(node: V2IConsumer, ctx: Context, duration_s: float | None, max_messages: int | None,
          refresh_s: float, quiet: bool) -> None:
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    end = time.monotonic() + duration_s if duration_s is not None else None
    next_refresh = time.monotonic() + refresh_s
    try:
        while ctx.ok():
            if end is not None and time.monotonic() >= end:
                break
            if max_messages is not None and node.received >= max_messages:
                break
            executor.spin_once(timeout_sec=0.05)
            if not quiet and time.monotonic() >= next_refresh:
                next_refresh += refresh_s
                print("\x1b[2J\x1b[H" + node.table(), flush=True)   # clear + home, redraw
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown(timeout_sec=1.0)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    parser = argparse.ArgumentParser(prog="v2i_consumer", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--csv", dest="csv_path", type=Path, default=None,
                        help="write one CSV row per vehicle to this file (no live table)")
    parser.add_argument("--duration-s", type=float, default=None, help="stop after N seconds")
    parser.add_argument("--max-messages", type=int, default=None, help="stop after N messages")
    parser.add_argument("--refresh-s", type=float, default=1.0, help="table refresh period")
    parser.add_argument("--quiet", action="store_true", help="no live table, summary only")
    args = parser.parse_args(remove_ros_args(args=argv)[1:])
    return run(**vars(args), ros_args=argv)


if __name__ == "__main__":
    sys.exit(main())
