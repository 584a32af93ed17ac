"""Benchmark (issue 15): is the benchmark traffic as hard as real traffic?

The issue measured its tracker (constant velocity, the default at filing: the tracker of commit
``ISSUE_REV``) on REAL drone-recorded trajectories (74 cars, unsignalised intersection, 10 Hz)
and gave the figures in ``REAL``. This script runs that very tracker (its source taken from
the git history, imported under its own package name) and today's default on
``intersection_traffic`` (74 vehicles, the default calibration's view) with the issue's noise
(σ 0.3 m, 3° yaw, 5 % π flips, 5 % misses) and with perfect detections, for each variant of
the traffic (``TRAFFIC``: the earlier IDM traffic, with and without near-collisions, the ACC
car-following model, and the ACC without near-collisions (no vehicle braking harder than
3.4 m/s² in view), the default; see ``intersection_traffic``), interleaved. Printed: the
traffic's braking (vehicles in view: how many brake harder than 3 m/s², the hardest
deceleration, percentiles), the share of frames per |a| class (the classes of the issue's
lag breakdown) and of turning frames, and the scores.

    python benchmarks/bench_traffic_realism.py --out benchmarks/results/bench_traffic_realism.txt
"""

from __future__ import annotations

import argparse
import importlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from roadside_msgs_py import TrackStatus
from roadside_perception.calibration import load_calibration
from roadside_perception.tracking import SensorModel, Tracker, TrackerConfig
from roadside_perception.tracking.scenarios import (
    Segment,
    VehicleTruth,
    intersection_traffic,
    score_tracking,
    stamps_ns,
    traffic_detections,
    trajectory,
)

ROOT = Path(__file__).resolve().parents[1]
ISSUE_REV = "1e505e7^"  # the tracker the issue measured (CV default, before the IMM)
PKG = "ros2_ws/src/roadside_perception/roadside_perception"
OLD_FILES = ("errors.py", "geometry.py", "tracking/__init__.py", "tracking/association.py",
             "tracking/config.py", "tracking/heading.py", "tracking/motion.py",
             "tracking/tracker.py")
# the issue's figures on the real trajectories (tracker at filing, CV default)
REAL = {"noisy": {"speed_rmse": 0.55, "speed_p95": 1.09, "heading_p95_deg": 3.4,
                  "rmse_low_accel": 0.17, "rmse_high_accel": 0.99, "id_switches": 0.0},
        "perfect": {"speed_rmse": 0.44}}
TRAFFIC = {  # intersection_traffic keyword arguments per benchmark traffic
    "idm (earlier benchmark)": {"car_following": "idm", "max_decel_mps2": None},
    "idm, no near-collisions": {"car_following": "idm"},
    "acc": {"car_following": "acc", "max_decel_mps2": None},
    "acc, no near-collisions (default)": {},
}
KEYS = (("speed_rmse", "v RMSE", 2), ("speed_p95", "p95|dv|", 2),
        ("rmse_low_accel", "v |a|<0.5", 2), ("rmse_high_accel", "v |a|>1.5", 2),
        ("heading_p95_deg", "yaw p95", 1), ("ghost_frames_max", "ghost max", 0),
        ("id_switches", "id sw", 0))


def issue_tracker(tmp: Path):  # type: ignore[no-untyped-def]
    """The tracker package of ``ISSUE_REV``, importable as ``rp_at_issue15.tracking``."""
    pkg = tmp / "rp_at_issue15"
    (pkg / "tracking").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    for f in OLD_FILES:
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{ISSUE_REV}:{PKG}/{f}"],
                             check=True, capture_output=True, text=True).stdout
        (pkg / f).write_text(src)
    sys.path.insert(0, str(tmp))
    return importlib.import_module("rp_at_issue15.tracking")


def braking_stats(vehicles: list[VehicleTruth]) -> dict[str, float]:
    """Acceleration of the vehicles in view (central differences of the true speed)."""
    acc, mins, omega = [], [], []
    for v in vehicles:
        tr = v.truth
        if len(tr.stamp_ns) < 2 or not v.in_view.any():
            continue
        a = np.gradient(tr.speed_mps, tr.stamp_ns * 1e-9)[v.in_view]
        acc.append(a)
        omega.append(np.abs(tr.yaw_rate_rps[v.in_view]))
        mins.append(float(a.min()))
    a = np.concatenate(acc)
    turning = float(np.mean(np.concatenate(omega) > 0.1))
    brake = a[a < -0.1]
    return {"hard": float(sum(m < -3.0 for m in mins)), "min": min(mins),
            "brake_p50": float(np.percentile(brake, 50)),
            "brake_p5": float(np.percentile(brake, 5)),
            "brake_p1": float(np.percentile(brake, 1)),
            "low": float(np.mean(np.abs(a) < 0.5)), "high": float(np.mean(np.abs(a) > 1.5)),
            "braking": float(np.mean(a <= -1.5)), "pull": float(np.mean(a >= 1.5)),
            "turning": turning}


def noise_floor(old, sigma: float, rate_hz: float, seeds: int = 5) -> list[str]:  # type: ignore[no-untyped-def]
    """The issue-time tracker's speed RMSE on one vehicle at constant speed (8 m/s) and on one
    standing, 60 s, at ``sigma`` per axis (same detection noise otherwise): no lag, so this is
    the least any trajectory's |a| < 0.5 class can show with that noise."""
    st = stamps_ns(60.0, rate_hz)
    out = []
    for v0 in (8.0, 0.0):
        tr = trajectory([Segment(60.0)], st, x0_m=-100.0, speed0_mps=v0)
        veh = [VehicleTruth(1, tr, np.ones(len(st), dtype=bool))]
        r = [score_tracking(st, veh, run(old.Tracker(old.TrackerConfig()), st,
                                         traffic_detections(st, veh, np.random.default_rng(k),
                                                            pos_std_m=sigma)))["speed_rmse"]
             for k in range(seeds)]
        out.append(f"| {sigma:g} | {'standing' if v0 == 0 else f'{v0:g} m/s'} | "
                   f"{np.mean(r):.3f} |")
    return out


def run(tracker, stamps: np.ndarray, dets: list[list]) -> list[list]:  # type: ignore[no-untyped-def]
    return [[t for t in tracker.update(int(s), d) if t.status != TrackStatus.TENTATIVE]
            for s, d in zip(stamps, dets, strict=True)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicles", type=int, default=74)
    p.add_argument("--rate", type=float, default=10.0)
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--traffic", nargs="+", default=list(TRAFFIC), choices=list(TRAFFIC))
    p.add_argument("--sigmas", type=float, nargs="+", default=[0.3],
                   help="detection position noise per axis (m); 0.212 = 0.3 m radial RMS")
    p.add_argument("--floor-only", action="store_true", help="only the noise-floor table")
    p.add_argument("--out", type=Path)
    args = p.parse_args()
    if args.floor_only:
        args.seeds = []
    cal = load_calibration(ROOT / "models" / "default.calibration.yaml")
    view = SensorModel.from_calibration(TrackerConfig(), cal)
    lines = [f"bench_traffic_realism: {args.vehicles} vehicles, {args.rate:g} Hz, seeds "
             f"{args.seeds}, issue-time tracker = {ISSUE_REV}, load average "
             f"{os.getloadavg()[0]:.2f} at start", ""]
    stats_rows = ["| traffic | seed | vehicles braking < -3 m/s2 | hardest | braking a p50 / "
                  "p5 / p1 | frames abs(a) < 0.5 | abs(a) > 1.5 | a <= -1.5 | a >= 1.5 | "
                  "turning (yaw rate > 0.1 rad/s) |", "|---|---|---|---|---|---|---|---|---|---|"]
    score_rows = ["| traffic | seed | tracker | detections | "
                  + " | ".join(h for _, h, _ in KEYS) + " |",
                  "|---|---|---|---|" + "---|" * len(KEYS)]
    score_rows.append("| **real (issue)** | - | issue-time CV | sigma 0.3 | " + " | ".join(
        f"{REAL['noisy'][k]:.{d}f}" if k in REAL["noisy"] else "-" for k, _, d in KEYS) + " |")
    score_rows.append("| **real (issue)** | - | issue-time CV | perfect | " + " | ".join(
        f"{REAL['perfect'][k]:.{d}f}" if k in REAL["perfect"] else "-" for k, _, d in KEYS)
        + " |")
    floor_rows = ["| sigma per axis (m) | vehicle | issue-time CV speed RMSE (5 seeds) |",
                  "|---|---|---|"]
    with tempfile.TemporaryDirectory() as tmp:
        old = issue_tracker(Path(tmp))
        for sg in args.sigmas:
            floor_rows += noise_floor(old, sg, args.rate)
        trackers = {"issue-time CV": lambda: old.Tracker(old.TrackerConfig()),
                    "imm (default)": lambda: Tracker(TrackerConfig(), view)}
        for seed in args.seeds:
            for model in args.traffic:
                t0 = time.perf_counter()
                stamps, vehicles = intersection_traffic(seed, args.vehicles, args.rate,
                                                        region=view, **TRAFFIC[model])
                print(f"{model} seed {seed}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
                b = braking_stats(vehicles)
                stats_rows.append(
                    f"| {model} | {seed} | {b['hard']:.0f} | {b['min']:.2f} | {b['brake_p50']:.2f}"
                    f" / {b['brake_p5']:.2f} / {b['brake_p1']:.2f} | {b['low']:.3f} | "
                    f"{b['high']:.3f} | {b['braking']:.3f} | {b['pull']:.3f} | "
                    f"{b['turning']:.3f} |")
                noise: dict[str, dict[str, float]] = {
                    f"sigma {sg:g}": {"pos_std_m": sg} for sg in args.sigmas}
                noise |= {"perfect": {"pos_std_m": 0.0, "yaw_std_rad": 0.0, "flip_prob": 0.0,
                                      "miss_prob": 0.0, "size_std_m": 0.0}}
                for det_name, kw in noise.items():
                    dets = traffic_detections(stamps, vehicles,
                                              np.random.default_rng([seed, 10, 3]), **kw)
                    for name, make in trackers.items():
                        sc = score_tracking(stamps, vehicles, run(make(), stamps, dets))
                        cells = " | ".join(f"{sc[k]:.{d}f}" for k, _, d in KEYS)
                        score_rows.append(f"| {model} | {seed} | {name} | {det_name} | {cells} |")
                        print(score_rows[-1], file=sys.stderr, flush=True)
    lines += ["braking of the vehicles in view (central differences of the true speed, m/s2):",
              "", *stats_rows, "", "tracker scores (score_tracking; 'real (issue)': the issue's "
              "figures on the real trajectories):", "", *score_rows, "",
              "noise floor (no acceleration: what the |a| < 0.5 class cannot go below):", "",
              *floor_rows, "", f"load average at end {os.getloadavg()[0]:.2f}"]
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
