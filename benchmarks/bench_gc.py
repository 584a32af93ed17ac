"""Benchmark the cyclic garbage collector's pause in a detector process, with and without
``gc.freeze`` of the start-up heap (what ``detector`` / ``detectors`` do before spinning,
:func:`rp.ros.detector_node.freeze_startup_heap`).

Builds the default ``DetectorNode`` in this process (model, calibration, rclpy: the heap a
``detector`` process has when it starts spinning), then times full collections (``gc.collect()``,
what a generation-2 collection costs when the thresholds trigger one) alternately with the
start-up heap frozen and unfrozen (``gc.freeze`` / ``gc.unfreeze``), ``--repeats`` pairs, and
prints the tracked objects, the pauses (ms, median and max) and the 1-minute load average. A pause
longer than the frame period (33 ms at 30 Hz) is frames dropped as stale.

    python benchmarks/bench_gc.py --repeats 5
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))

import numpy as np  # noqa: E402
from rclpy.context import Context  # noqa: E402
from roadside_perception.ros.detector_node import DetectorNode  # noqa: E402


def full_collection_ms() -> float:
    t0 = time.perf_counter()
    gc.collect()
    return (time.perf_counter() - t0) * 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=5, help="frozen/unfrozen pairs")
    a = p.parse_args()
    print(f"# bench_gc: load average (1 min) {os.getloadavg()[0]:.2f}", flush=True)
    ctx = Context()
    ctx.init()
    node = DetectorNode(context=ctx)
    try:
        gc.collect()
        tracked = len(gc.get_objects())
        times: dict[str, list[float]] = {"unfrozen": [], "frozen": []}
        for _ in range(a.repeats):
            gc.freeze()
            times["frozen"].append(full_collection_ms())
            gc.unfreeze()
            times["unfrozen"].append(full_collection_ms())
        print(f"tracked objects after start-up: {tracked}; frozen: {gc.get_freeze_count()}")
        print("| heap | full collection ms (median) | max | samples |")
        print("|---|---|---|---|")
        for k, v in times.items():
            print(f"| {k} | {np.median(v):.1f} | {max(v):.1f} | {len(v)} |")
        print(f"# load average (1 min) at end {os.getloadavg()[0]:.2f}")
    finally:
        node.destroy_node()
        ctx.try_shutdown()
    sys.exit(0)


if __name__ == "__main__":
    main()
