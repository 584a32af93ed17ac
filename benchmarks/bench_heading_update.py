"""Benchmark: the heading filter's scalar update, filterpy's ``KalmanFilter.update`` against
the closed form now in :meth:`rp.tracking.heading.HeadingFilter._update`, on the default
tracker over the realistic traffic (``rp.tracking.scenarios``, 74 vehicles, 10 Hz, σ 0.3 m).

Interleaved rounds in one process (the two variants alternate); prints the tracker's CPU per
frame of each round, the load average, and the largest difference between the two variants'
published tracks (ids, positions, speeds, yaws), which must be rounding only.

    python benchmarks/bench_heading_update.py [--rounds 3] [--frames 1500]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from roadside_perception.geometry import angle_diff, wrap_angle
from roadside_perception.tracking import Tracker, TrackerConfig
from roadside_perception.tracking import heading as hd
from roadside_perception.tracking.scenarios import intersection_traffic, traffic_detections

CLOSED_FORM = hd.HeadingFilter._update


def filterpy_update(self: hd.HeadingFilter, residual: float, var: float,
                    H: np.ndarray | None = None) -> None:
    """The update before: filterpy's KalmanFilter.update with a (1, 1) R."""
    H = self.kf.H if H is None else H
    hx = float((H @ self.kf.x)[0, 0])
    self.kf.update(np.array([[hx + residual]]), R=np.array([[var]]), H=H)
    self.kf.x[0, 0] = wrap_angle(self.kf.x[0, 0])


def run(update, stamps, dets):  # type: ignore[no-untyped-def]
    hd.HeadingFilter._update = update
    tracker, out = Tracker(TrackerConfig()), []
    t0 = time.process_time()
    for s, d in zip(stamps, dets, strict=True):
        out.append([(t.track_id, t.x_m, t.y_m, t.speed_mps, t.yaw_rad)
                    for t in tracker.update(int(s), d)])
    return time.process_time() - t0, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--frames", type=int, default=1500)
    args = ap.parse_args()
    stamps, vehicles = intersection_traffic(0)
    dets = traffic_detections(stamps, vehicles, np.random.default_rng(1))
    stamps, dets = stamps[:args.frames], dets[:args.frames]
    n = len(stamps)
    print(f"# load average before: {os.getloadavg()[0]:.2f}; {n} frames, default TrackerConfig")
    variants = {"filterpy KalmanFilter.update": filterpy_update, "closed form": CLOSED_FORM}
    cpu: dict[str, list[float]] = {k: [] for k in variants}
    outs = {}
    for _ in range(args.rounds):
        for name, fn in variants.items():
            dt, outs[name] = run(fn, stamps, dets)
            cpu[name].append(dt / n * 1e6)
    hd.HeadingFilter._update = CLOSED_FORM
    for name, v in cpu.items():
        print(f"{name:30s} tracker CPU per frame [us]: "
              + " / ".join(f"{x:.0f}" for x in v) + f"  (median {np.median(v):.0f})")
    a, b = outs.values()
    pairs = [(p, q) for x, y in zip(a, b, strict=True) for p, q in zip(x, y, strict=True)]
    same = all(len(x) == len(y) for x, y in zip(a, b, strict=True)) \
        and all(p[0] == q[0] for p, q in pairs)
    dmax = max(max(abs(p[1] - q[1]), abs(p[2] - q[2]), abs(p[3] - q[3])) for p, q in pairs)
    dyaw = max(abs(float(angle_diff(p[4], q[4]))) for p, q in pairs)
    print(f"published track-frames {len(pairs)}; same tracks and ids: {same}; "
          f"max |dx|, |dy|, |dv| {dmax:.2e}; max |dyaw| {dyaw:.2e} rad")
    print(f"# load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
