"""Benchmark (issue 15): how noisy, and how persistent, is a detector's yaw?

The heading filter (``TrackerConfig(heading_filter=True)``) treats each detector yaw as an
independent measurement of 1 σ ``det_yaw_std_rad``. This script measures what a detector's yaw
error really is on clips with exact truth (a synthetic run's ``truth.csv``): the detections of
``bench_tracker_replay.py --export`` (one CSV per clip, the bundled model's own output) are
matched per frame to the truth vehicles in view (``in_fov``, visible fraction >= 0.5;
Hungarian on the centre distance, 2 m gate) and the π-folded yaw errors give: a robust σ
(1.4826 MAD), the plain std and p95 (the tails), and the lag-1 autocorrelation ρ of each
vehicle's error series over consecutive frames. For errors that persist (AR(1) with ρ), the
variance of a white-noise measurement carrying the same information over a window is
σ² (1 + ρ) / (1 − ρ): printed as ``sigma_eff``. A white 3° detector (the kinematics benchmark's)
has σ 0.052 rad, ρ 0, sigma_eff 0.052, for comparison (``--white``).

    python benchmarks/bench_detector_yaw_noise.py --cache DIR bags/sample bags/turns
"""

from __future__ import annotations

import argparse
import csv
import os
from pathlib import Path

import numpy as np
from roadside_perception.detection import read_detections_csv
from roadside_perception.geometry import angle_diff
from scipy.optimize import linear_sum_assignment


def yaw_errors(detections_csv: Path, truth_csv: Path) -> dict[int, list[tuple[int, float]]]:
    """{truth vehicle id: [(frame index, π-folded detector yaw error, rad)]}."""
    truth: dict[int, list[dict[str, str]]] = {}
    with truth_csv.open(newline="") as f:
        for r in csv.DictReader(f):
            if r["in_fov"] == "1" and float(r["visible_fraction"]) >= 0.5:
                truth.setdefault(int(r["stamp_ns"]), []).append(r)
    series: dict[int, list[tuple[int, float]]] = {}
    for k, (stamp, dets) in enumerate(read_detections_csv(detections_csv)):
        rows = truth.get(int(stamp), [])
        if not rows or not dets:
            continue
        t = np.array([[float(r["x_m"]), float(r["y_m"])] for r in rows])
        d = np.array([[x.x_m, x.y_m] for x in dets])
        cost = np.hypot(*(t[:, None] - d[None]).transpose(2, 0, 1))
        for i, j in zip(*linear_sum_assignment(np.where(cost < 2.0, cost, 1e6)), strict=True):
            if cost[i, j] >= 2.0:
                continue
            e = float(angle_diff(dets[j].yaw_rad, float(rows[i]["yaw_rad"])))
            series.setdefault(int(rows[i]["vehicle_id"]), []).append(
                (k, (e + np.pi / 2) % np.pi - np.pi / 2))
    return series


def stats(series: dict[int, list[tuple[int, float]]]) -> dict[str, float]:
    e = np.array([x for s in series.values() for _, x in s])
    sigma = 1.4826 * float(np.median(np.abs(e - np.median(e))))
    num = den = 0.0
    for s in series.values():
        k = np.array([x[0] for x in s])
        v = np.array([x[1] for x in s])
        ok = np.diff(k) == 1
        num += float(np.sum(v[:-1][ok] * v[1:][ok]))
        den += float(np.sum(v[:-1][ok] ** 2 + v[1:][ok] ** 2)) / 2
    rho = num / den if den > 0 else 0.0
    return {"n": float(len(e)), "sigma": sigma, "std": float(e.std()),
            "p95_deg": float(np.degrees(np.percentile(np.abs(e), 95))), "rho": rho,
            "sigma_eff": sigma * float(np.sqrt((1 + rho) / max(1 - rho, 1e-6)))}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("clips", type=Path, nargs="+", help="clip directories with truth.csv")
    p.add_argument("--cache", type=Path, required=True,
                   help="bench_tracker_replay.py --export's directory (<clip>.detections.csv)")
    p.add_argument("--white", action="store_true", help="also a white 3-degree detector")
    p.add_argument("--out", type=Path)
    args = p.parse_args()
    lines = [f"bench_detector_yaw_noise: load average {os.getloadavg()[0]:.2f}", "",
             "| clip | matched | robust sigma (rad) | std (rad) | p95 abs (deg) | lag-1 rho | "
             "sigma_eff (rad) |", "|---|---|---|---|---|---|---|"]
    rows = []
    for clip in args.clips:
        st = stats(yaw_errors(args.cache / f"{clip.name}.detections.csv", clip / "truth.csv"))
        rows.append((clip.name, st))
    if args.white:
        rng = np.random.default_rng(0)
        rows.append(("white 3 deg (simulated)", stats(
            {v: list(enumerate(rng.normal(0, np.radians(3.0), 200))) for v in range(20)})))
    for name, st in rows:
        lines.append(f"| {name} | {st['n']:.0f} | {st['sigma']:.3f} | {st['std']:.3f} | "
                     f"{st['p95_deg']:.1f} | {st['rho']:.2f} | {st['sigma_eff']:.3f} |")
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
