"""Benchmark (issue 15): which motion model gives V2I speeds that can be trusted?

Compared, interleaved on the same detections: ``cv`` (constant velocity KF, the old default),
``ctrv`` (turn-rate UKF) and ``imm`` (stationary / CV / CA interacting multiple model, the new
default), all with the default tracker settings (R from ``meas_std_m = 0.3`` m, scaled online by
the tracker), and the offline RTS smoother over the IMM tracks (``rp.tracking.smoothing``).

Data (``rp.tracking.scenarios``), all at 10 and 30 Hz:
- single vehicles: constant speed, braking to a stop (−2.5 m/s²), pulling away after a 6 s stop
  (2 m/s²), a 90° turn (R = 12 m at 6 m/s);
- real-style traffic: ``intersection_traffic`` (74 vehicles in waves of up to 8: queues that
  stop and pull away one after another, free flow, left/right turns, ACC car following with
  jerk-limited acceleration, no vehicle braking harder than 3.4 m/s² in view: see
  ``bench_traffic_realism.py``; results before that change, on the IDM traffic with its
  near-collisions: ``results/bench_kinematics_10hz_heading.txt`` and older) seen through the
  default calibration's FoV ∩ grid.
Detections: σ = 0.3 / 0.5 m per axis, 3° yaw noise, 5 % π flips, 5 % misses, 0.15 m size noise.
Scores (``score_tracking``): published (confirmed + coasting) tracks vs truth, 2 m gate.
``imm`` (default) learns the site's velocity field online (``rp.tracking.flow``), from nothing
at the start of the run, and so does its estimate of the detector's yaw noise
(``rp.tracking.heading.DetectorYawNoise``); ``imm, warm``: both learned first over another
draw of the same site's traffic (seed + 1, as a node that has been running), then kept over
the scored run; ``imm, no flow prior``: the IMM as before the flow prior.
Single-vehicle scenarios: the warm variant is cold there (no warm-up).

    python benchmarks/bench_kinematics.py --out benchmarks/results/bench_kinematics.txt

``--breakdown``: after each traffic table, the error budget of every model (share of the
matched frames, share of the summed squared speed error, RMSE, bias, p95 per phase: a track's
first second, reported stopped while the vehicle moves, standing, pull-away / braking by the
truth acceleration, within 1.5 s after braking harder than 3 m/s², turning) and of the heading
(share of the frames beyond the heading p95, per phase), so that what dominates the error can
be read off rather than guessed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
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
MODELS = {"cv": TrackerConfig(motion_model="cv"), "ctrv": TrackerConfig(motion_model="ctrv"),
          "imm": TrackerConfig(),  # the default (flow prior on: cold, learned in the run)
          "imm, no flow prior": TrackerConfig(flow_prior=False),
          "imm + ct mode": TrackerConfig(imm_modes=("stationary", "cv", "ca", "ct")),
          # the yaw models (issue 15, session 8): the default is the heading Kalman filter
          # with R from the detector's yaw noise estimated online and the velocity's turn
          # rate as a yaw-rate measurement; before: the exponential smoothing, and the
          # earlier opt-in heading filter (R fixed at the benchmark's 3-degree detector)
          "imm, yaw smoothing (before)": TrackerConfig(heading_filter=False),
          "imm + heading KF, fixed 3-deg R": TrackerConfig(
              det_yaw_std_rad=0.05, det_yaw_noise_adapt=False, heading_rate_from_motion=False),
          "imm + heading KF, no rate": TrackerConfig(heading_rate_from_motion=False),
          "imm, nca in place of cv": TrackerConfig(imm_modes=("stationary", "nca", "ca")),
          "imm, nca beside cv": TrackerConfig(imm_modes=("stationary", "cv", "nca", "ca")),
          "imm, path-aligned nctra/ctra": TrackerConfig(
              imm_modes=("stationary", "nctra", "ctra")),
          "imm, cv/ctra": TrackerConfig(imm_modes=("stationary", "cv", "ctra")),
          "imm, nctra/ca": TrackerConfig(imm_modes=("stationary", "nctra", "ca")),
          "imm, lnca/ctra": TrackerConfig(imm_modes=("stationary", "lnca", "ctra")),
          "imm, lnca/ca": TrackerConfig(imm_modes=("stationary", "lnca", "ca")),
          "imm, cv/lnca/ctra": TrackerConfig(imm_modes=("stationary", "cv", "lnca", "ctra")),
          "imm, warm": TrackerConfig(flow_prior=True)}
#: models whose site flow prior (rp.tracking.flow) is learned first on another draw of the
#: same site's traffic (seed + 1: "the previous hour"), as a node that has run for a while
WARM = ("imm, warm",)
KEYS = (("speed_rmse", "v RMSE", 2), ("speed_p95", "p95|dv|", 2), ("rmse_settled", "v settled", 2),
        ("rmse_high_accel", "v |a|>1.5", 2), ("stopped_mean_speed", "stopped v", 3),
        ("heading_p95_deg", "yaw p95", 1), ("ghost_frames_max", "ghost max", 0),
        ("id_switches", "id sw", 0), ("fragmented", "frag", 0), ("coverage", "cover", 3))


def single(rate_hz: float, region: SensorModel) -> dict[str, tuple[np.ndarray, list]]:
    """Named single-vehicle scenarios as (stamps, [VehicleTruth])."""
    def one(segs: list[Segment], dur: float, **kw: float) -> tuple[np.ndarray, list]:
        st = stamps_ns(dur, rate_hz)
        tr = trajectory(segs, st, **kw)
        inside = np.ones(len(st), dtype=bool)
        return st, [VehicleTruth(1, tr, inside)]
    w = 6.0 / 12.0
    return {
        "constant 10 m/s": one([Segment(15.0)], 15.0, x0_m=-60.0, speed0_mps=10.0),
        "brake to stop": one([Segment(3.0), Segment(4.0, -2.5), Segment(8.0)], 15.0,
                             speed0_mps=10.0),
        "pull away": one([Segment(6.0), Segment(5.0, 2.0), Segment(4.0)], 15.0,
                         speed0_mps=0.0),
        "turn R12": one([Segment(3.0), Segment(np.pi / 2 / w, 0.0, w), Segment(3.0)], 9.2,
                        speed0_mps=6.0),
    }


def run_model(cfg: TrackerConfig, region: SensorModel | None, stamps: np.ndarray,
              dets: list[list], warm: tuple[np.ndarray, list[list]] | None = None
              ) -> tuple[list[list], float, Tracker]:
    tracker = Tracker(cfg, region, record_history=True)
    if warm is not None:  # the flow prior of a tracker that ran over the warm-up traffic
        before = Tracker(cfg, region)
        for s, d in zip(*warm, strict=True):
            before.update(int(s), d)
        tracker.flow = before.flow
        tracker.yaw_noise = before.yaw_noise
    t0 = time.process_time()
    outs = [[t for t in tracker.update(int(s), d) if t.status != TrackStatus.TENTATIVE]
            for s, d in zip(stamps, dets, strict=True)]
    return outs, (time.process_time() - t0) / len(stamps) * 1e6, tracker


PHASES = (
    ("first second of a track", lambda c: c["young"]),
    ("settled", lambda c: ~c["young"]),
    ("coasting (no detection)", lambda c: c["coasting"]),
    ("reported stopped, truth v > 0.3", lambda c: ~c["moving"] & (c["v"] > 0.3)),
    ("reported moving, truth standing", lambda c: c["moving"] & c["standing"]),
    ("truth v < 0.05 m/s", lambda c: c["v"] < 0.05),
    ("truth 0.05 <= v < 2 m/s", lambda c: (c["v"] >= 0.05) & (c["v"] < 2)),
    ("truth v >= 2 m/s", lambda c: c["v"] >= 2),
    ("abs(a) < 0.5", lambda c: np.abs(c["a"]) < 0.5),
    ("a >= 1.5 (pull-away)", lambda c: c["a"] >= 1.5),
    ("a <= -1.5 (braking)", lambda c: c["a"] <= -1.5),
    ("<= 1.5 s after a < -3 (hard stop)", lambda c: c["a_min_1p5s"] < -3),
    ("turning, abs(yaw rate) > 0.1 rad/s", lambda c: c["omega"] > 0.1),
    ("settled, straight, abs(a) < 0.5, v >= 2", lambda c: ~c["young"] & (c["omega"] <= 0.1)
     & (np.abs(c["a"]) < 0.5) & (c["v"] >= 2)),
)


def error_budget(name: str, records: list[dict], vehicles: list[VehicleTruth],
                 rate_hz: float) -> list[str]:
    """Markdown rows: where the squared speed error and the heading tail come from."""
    if not records:
        return []
    col = {k: np.array([r[k] for r in records]) for k in records[0]}
    acc_of = {}
    for v_i, veh in enumerate(vehicles):
        tr = veh.truth
        acc_of[v_i] = np.gradient(tr.speed_mps, tr.stamp_ns * 1e-9) if len(tr.stamp_ns) > 1 \
            else np.zeros(len(tr.stamp_ns))
    back = int(round(1.5 * rate_hz))
    col["a"] = col["accel"]
    col["v"] = np.array([vehicles[r["vehicle"]].truth.speed_mps[r["row"]] for r in records])
    col["omega"] = np.abs([vehicles[r["vehicle"]].truth.yaw_rate_rps[r["row"]]
                           for r in records])
    col["a_min_1p5s"] = np.array([acc_of[r["vehicle"]][max(0, r["row"] - back):r["row"] + 1]
                                  .min() for r in records])
    dv = col["dv"]
    se = dv * dv
    dy = np.degrees(np.abs(col["dyaw"]))
    tail = dy > np.percentile(dy, 95)
    out = [f"error budget of {name}: {len(dv)} matched frames, speed RMSE "
           f"{np.sqrt(se.mean()):.3f} m/s, heading p95 {np.percentile(dy, 95):.2f} deg", "",
           "| phase | frames | speed SE share | v RMSE | v bias | p95 abs(dv) | "
           "share of heading tail | yaw p95 |", "|---|---|---|---|---|---|---|---|"]
    for label, sel in PHASES:
        m = np.asarray(sel(col), dtype=bool)
        if not m.any():
            out.append(f"| {label} | 0 | - | - | - | - | - | - |")
            continue
        out.append(f"| {label} | {m.mean():.1%} | {se[m].sum() / se.sum():.1%} | "
                   f"{np.sqrt(se[m].mean()):.2f} | {dv[m].mean():+.2f} | "
                   f"{np.percentile(np.abs(dv[m]), 95):.2f} | "
                   f"{tail[m].sum() / max(tail.sum(), 1):.1%} | {np.percentile(dy[m], 95):.1f} |")
    return out + [""] + id_switch_causes(records, vehicles)


def id_switch_causes(records: list[dict], vehicles: list[VehicleTruth]) -> list[str]:
    """One line per id switch: the frame, the vehicle's speed and the distance from its true
    centre to the nearest other in-view vehicle's (< ~2 m: two vehicles in one place)."""
    at: dict[int, list[tuple[int, float, float]]] = {}
    for v_i, veh in enumerate(vehicles):
        tr = veh.truth
        for r in np.flatnonzero(veh.in_view):
            at.setdefault(int(tr.stamp_ns[r]), []).append((v_i, tr.x_m[r], tr.y_m[r]))
    by_vehicle: dict[int, list[dict]] = {}
    for r in records:
        by_vehicle.setdefault(r["vehicle"], []).append(r)
    lines = []
    for v_i, rs in sorted(by_vehicle.items()):
        tr = vehicles[v_i].truth
        for a, b in zip(rs, rs[1:], strict=False):
            if a["track_id"] == b["track_id"]:
                continue
            row = b["row"]
            near = min((float(np.hypot(x - tr.x_m[row], y - tr.y_m[row]))
                        for o, x, y in at.get(int(tr.stamp_ns[row]), []) if o != v_i),
                       default=float("inf"))
            lines.append(f"- vehicle {vehicles[v_i].vehicle_id}, frame {b['frame']}: id "
                         f"{a['track_id']} -> {b['track_id']}, speed {tr.speed_mps[row]:.1f} "
                         f"m/s, nearest other vehicle's centre {near:.2f} m")
    return ([f"id switches ({len(lines)}):", ""] + lines + [""]) if lines else []


def fmt_row(name: str, sc: dict[str, float], us: float) -> str:
    cells = [f"{sc[k]:.{d}f}" if np.isfinite(sc[k]) else "-" for k, _, d in KEYS]
    return f"| {name} | " + " | ".join(cells) + f" | {us:.0f} |"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicles", type=int, default=74)
    p.add_argument("--rates", type=float, nargs="+", default=[10.0, 30.0])
    p.add_argument("--sigmas", type=float, nargs="+", default=[0.3, 0.5])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-single", action="store_true")
    p.add_argument("--breakdown", action="store_true",
                   help="error budgets per phase after each traffic table (module docstring)")
    p.add_argument("--models", nargs="+", choices=list(MODELS), default=list(MODELS),
                   help="a subset of the models (default: all)")
    p.add_argument("--out", type=Path)
    args = p.parse_args()
    from roadside_perception.tracking.smoothing import smooth_history

    cal = load_calibration(ROOT / "models" / "default.calibration.yaml")
    view = SensorModel.from_calibration(TrackerConfig(), cal)
    lines = [f"bench_kinematics: seed {args.seed}, {args.vehicles} vehicles, load average "
             f"{os.getloadavg()[0]:.2f} at start",
             "columns: speed RMSE / p95 |dv| / RMSE after a track's first second / RMSE where "
             "|a| > 1.5 m/s2 (m/s); stopped vehicles' mean reported speed (standstills >= 2 s); "
             "heading p95 (deg); max ghost frames after a vehicle left the view; id switches; "
             "vehicles with > 1 id; matched share of in-view vehicle frames; CPU us per frame",
             ""]
    header = ("| model | " + " | ".join(h for _, h, _ in KEYS) + " | us/frame |\n|---|"
              + "---|" * (len(KEYS) + 1))
    for rate in args.rates:
        t0 = time.perf_counter()
        stamps, vehicles = intersection_traffic(args.seed, args.vehicles, rate, region=view)
        print(f"traffic at {rate:g} Hz: {len(stamps)} frames, {len(vehicles)} vehicles "
              f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
        sets = {"traffic": (stamps, vehicles)}
        use_warm = any(m in WARM for m in args.models)
        if use_warm:
            warm_stamps, warm_vehicles = intersection_traffic(args.seed + 1, args.vehicles,
                                                              rate, region=view)
        if not args.no_single:
            sets.update(single(rate, view))
        for sigma in args.sigmas:
            for name, (st, vehs) in sets.items():
                rng = np.random.default_rng([args.seed, int(rate), int(sigma * 10)])
                dets = traffic_detections(st, vehs, rng, pos_std_m=sigma)
                warm = None
                if name == "traffic" and use_warm:
                    warm_rng = np.random.default_rng([args.seed + 1, int(rate), int(sigma * 10)])
                    warm = (warm_stamps, traffic_detections(warm_stamps, warm_vehicles, warm_rng,
                                                            pos_std_m=sigma))
                region = view if name == "traffic" else None
                lines += [f"### {name}, {rate:g} Hz, sigma {sigma} m", "", header]
                budgets: list[str] = []
                for model, cfg in ((m, MODELS[m]) for m in args.models):
                    outs, us, tracker = run_model(replace(cfg, on_time_backwards="raise"),
                                                  region, st, dets,
                                                  warm if model in WARM else None)
                    recs: list[dict] = []
                    sc = score_tracking(st, vehs, outs, records=recs)
                    lines.append(fmt_row(model, sc, us))
                    if args.breakdown and name == "traffic":
                        budgets += error_budget(f"{model}, {rate:g} Hz, sigma {sigma} m", recs,
                                                vehs, rate)
                    if model == "imm":
                        smoothed = smooth_history(tracker.history, cfg)
                        sm_outs = [[s for s in smoothed.get(int(s), [])] for s in st]
                        lines.append(fmt_row("imm + RTS (offline)",
                                             score_tracking(st, vehs, sm_outs), us))
                    print(lines[-1], file=sys.stderr, flush=True)
                lines.append("")
                lines += budgets
    lines.append(f"load average at end {os.getloadavg()[0]:.2f}")
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
