"""Benchmark: constant velocity (KF) vs constant turn rate (UKF) on synthetic trajectories.

Detections: truth + N(0, 0.3 m) per axis at 10 Hz (yaw noise 3°). For each motion model and
process-noise setting the single-target filter from ``rp.tracking.motion.make_motion_filter``
is run over several seeds; errors are taken after a 1 s burn-in. Then the full ``Tracker``
(defaults, each model) runs the same scenarios and a crossing, reporting speed RMSE and id
switches. Example::

    python benchmarks/bench_tracking.py --seeds 8 --out benchmarks/results/bench_tracking.txt
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from roadside_perception.geometry import angle_diff
from roadside_perception.tracking import Tracker, TrackerConfig
from roadside_perception.tracking.motion import make_motion_filter
from roadside_perception.tracking.scenarios import (
    Segment,
    Truth,
    noisy_detections,
    stamps_ns,
    trajectory,
)

BURN_IN_S = 1.0
Array3 = tuple[float, float, float]


def scenarios() -> dict[str, Truth]:
    """Named truths at 10 Hz."""
    w15, w10 = 7.0 / 15.0, 6.0 / 10.0
    return {
        "straight 10 m/s": trajectory([Segment(12.0)], stamps_ns(12.0), yaw0_rad=0.3,
                                      speed0_mps=10.0),
        "turn R15 7 m/s": trajectory([Segment(3.0), Segment(np.pi / 2 / w15, 0.0, w15)],
                                     stamps_ns(10.4), speed0_mps=7.0),
        "turn R10 6 m/s": trajectory([Segment(3.0), Segment(np.pi / 2 / w10, 0.0, w10)],
                                     stamps_ns(9.6), speed0_mps=6.0),
        "stop-go 2.5 m/s2": trajectory([Segment(5.0, 2.0), Segment(3.0), Segment(4.0, -2.5)],
                                       stamps_ns(13.0), speed0_mps=0.0),
        "15 s stop, 2 m/s2": trajectory([Segment(15.0), Segment(5.0, 2.0)], stamps_ns(22.0),
                                        yaw0_rad=2.0, speed0_mps=0.0),
    }


def filter_errors(cfg: TrackerConfig, truth: Truth, seed: int) -> tuple[Array3, float]:
    """Squared errors (speed, position, motion heading) and seconds per update."""
    dets = noisy_detections(truth, np.random.default_rng(seed))
    f = make_motion_filter(cfg, np.array([dets[0].x_m, dets[0].y_m]), dets[0].yaw_rad)
    rows = []
    t0 = time.perf_counter()
    for i in range(1, len(dets)):
        f.predict((int(truth.stamp_ns[i]) - int(truth.stamp_ns[i - 1])) * 1e-9)
        f.update(np.array([dets[i].x_m, dets[i].y_m]))
        v = f.velocity_mps
        rows.append((f.speed_mps, *f.xy_m, np.arctan2(v[1], v[0])))
    per_update = (time.perf_counter() - t0) / (len(dets) - 1)
    o = np.array(rows)
    t_s = (truth.stamp_ns[1:] - truth.stamp_ns[0]) * 1e-9
    keep = t_s >= BURN_IN_S
    moving = keep & (truth.speed_mps[1:] > 2.0)
    e_v = (o[:, 0] - truth.speed_mps[1:])[keep] ** 2
    e_p = ((o[:, 1] - truth.x_m[1:]) ** 2 + (o[:, 2] - truth.y_m[1:]) ** 2)[keep]
    e_h = np.asarray(angle_diff(o[:, 3], truth.yaw_rad[1:]))[moving] ** 2
    return (float(e_v.mean()), float(e_p.mean()), float(e_h.mean())), per_update


def model_grid() -> list[TrackerConfig]:
    grid = [TrackerConfig(motion_model="cv", accel_std_mps2=q) for q in (0.5, 0.75, 1.0, 1.5)]
    grid += [TrackerConfig(motion_model="ctrv", accel_std_mps2=q, yaw_accel_std_rps2=qy)
             for q in (0.5, 0.75, 1.0, 1.5) for qy in (0.1, 0.3)]
    return grid


def filter_table(seeds: int, out: list[str]) -> None:
    truths = scenarios()
    names = list(truths)
    out.append("Single-target filter, RMSE after 1 s burn-in over "
               f"{seeds} seeds (speed m/s | position m | motion heading deg):")
    out.append(f"{'model':5s} {'q_acc':>5s} {'q_yaw':>5s} {'us/upd':>6s}  " +
               "  ".join(f"{n:>22s}" for n in names))
    out.append("(q_acc = accel_std_mps2, q_yaw = yaw_accel_std_rps2; us/upd = one predict+update)")
    for cfg in model_grid():
        cells, times = [], []
        for name in names:
            errs = []
            for s in range(seeds):
                e, dt = filter_errors(cfg, truths[name], s)
                errs.append(e)
                times.append(dt)
            v, p, h = np.sqrt(np.mean(errs, axis=0))
            cells.append(f"{v:6.3f} | {p:5.3f} | {np.degrees(h):5.2f}")
        q_yaw = f"{cfg.yaw_accel_std_rps2:5.2f}" if cfg.motion_model == "ctrv" else "    -"
        out.append(f"{cfg.motion_model:5s} {cfg.accel_std_mps2:5.2f} {q_yaw} "
                   f"{1e6 * np.mean(times):6.0f}  " + "  ".join(f"{c:>22s}" for c in cells))
        print(out[-1], file=sys.stderr)


def tracker_speed_rmse(cfg: TrackerConfig, truth: Truth, seeds: int,
                       dropout: slice | None = None) -> tuple[float, int]:
    """Speed RMSE of the confirmed track after burn-in, and id changes, over seeds."""
    sq, switches = [], 0
    for s in range(seeds):
        dets = noisy_detections(truth, np.random.default_rng(100 + s), flip_prob=0.2)
        tracker = Tracker(cfg)
        ids = set()
        for i, stamp in enumerate(truth.stamp_ns):
            lost = dropout is not None and dropout.start <= i < dropout.stop
            tracks = [t for t in tracker.update(int(stamp), [] if lost else [dets[i]])
                      if t.status.value != "tentative"]
            if (stamp - truth.stamp_ns[0]) * 1e-9 >= BURN_IN_S and tracks:
                sq.append((tracks[0].speed_mps - truth.speed_mps[i]) ** 2)
                ids.add(tracks[0].track_id)
        switches += max(len(ids) - 1, 0)
    return float(np.sqrt(np.mean(sq))), switches


def tracker_table(seeds: int, out: list[str]) -> None:
    out.append("")
    out.append(f"Full Tracker (defaults except model/gate; 20 % of detection yaws flipped by pi), "
               f"speed RMSE m/s after 1 s over {seeds} seeds [id switches]; 'R10+drop' = the "
               "R10 turn with 5 frames missing mid-turn:")
    truths = scenarios()
    cases = [(n, t, None) for n, t in truths.items()]
    cases.append(("R10+drop", truths["turn R10 6 m/s"], slice(50, 55)))
    for model in ("cv", "ctrv"):
        for gate in (9.21, 13.82):
            cfg = replace(TrackerConfig(), motion_model=model, gate_chi2=gate)
            t0 = time.perf_counter()
            cells = []
            for name, truth, drop in cases:
                rmse, sw = tracker_speed_rmse(cfg, truth, seeds, drop)
                cells.append(f"{name}: {rmse:.3f} [{sw}]")
            frames = seeds * sum(len(t.stamp_ns) for _, t, _ in cases)
            us = 1e6 * (time.perf_counter() - t0) / frames
            out.append(f"  {model:4s} gate {gate:5.2f} ({us:4.0f} us/frame) " + "; ".join(cells))
            print(out[-1], file=sys.stderr)


def run(seeds: int, out: Path | None) -> int:
    lines: list[str] = ["bench_tracking: CV (filterpy KalmanFilter) vs CTRV (filterpy UKF), "
                        "detection noise 0.3 m, 10 Hz", ""]
    t0 = time.perf_counter()
    filter_table(seeds, lines)
    tracker_table(seeds, lines)
    lines.append("")
    lines.append(f"(total {time.perf_counter() - t0:.1f} s CPU-bound, single thread)")
    text = "\n".join(lines) + "\n"
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text, encoding="utf-8")
    print(text)
    return 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=8, help="noise seeds per scenario")
    parser.add_argument("--out", type=Path, default=None, help="write the tables here too")
    sys.exit(run(**vars(parser.parse_args())))


if __name__ == "__main__":
    main()
