"""Benchmark the ground-truth pipeline: smoothing accuracy, labelling speed, filter agreement.

1. Smoothing accuracy: known motion (accelerating left turn across +-pi, a stop-and-go, a
   straight cruise) sampled at 60 Hz with 5 cm position / 0.5 deg yaw noise; RMSE of speed, yaw
   and yaw rate, Savitzky-Golay (order 2, window 41) vs the paper's raw Eq. (1) differences.
2. Speed: a fake run (``--vehicles`` vehicles, ``--frames`` 640x480 JPEG frames at 30 Hz) is
   labelled frame by frame (labels/s, frames/s) and built into a dataset with I/O.
3. Filter agreement (``--synth-dir RUN...`` or ``--synth``): on runs recorded by ``rp.synth``, the
   FoV + occlusion decision of every (frame, vehicle) is compared with the renderer's truth
   (visible = ``in_fov`` and ``visible_fraction >= 0.5``), labelling the *exact* truth states
   so that only the filters are compared, and with the UAV pipeline (smoothed noisy tracks).

Example::

    python benchmarks/bench_ground_truth.py --synth --out benchmarks/results/bench_ground_truth.txt
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import yaml
from roadside_perception.bag.writer import COMPRESSED_IMAGE, BagWriter, compressed_image
from roadside_perception.calibration import Calibration
from roadside_perception.evaluation.truth import truth_visible
from roadside_perception.geometry import (
    CameraModel,
    CameraPose,
    GridBounds,
    angle_diff,
    wrap_angle,
)
from roadside_perception.ground_truth.align import FrameStates
from roadside_perception.ground_truth.dataset import DatasetConfig, build_dataset
from roadside_perception.ground_truth.runs import RunInputs, RunLabeller, iter_image_frames
from roadside_perception.ground_truth.smoothing import SmoothedVehicle, smooth_vehicle
from roadside_perception.ground_truth.tracks import VehicleTrack
from roadside_perception.ground_truth.visibility import classify_frame

UAV_HZ = 60.0
T0_NS = 1_700_000_000_000_000_000


# ------------------------------------------------------------------------- known motion
def motion(kind: str, duration_s: float = 20.0, sub: int = 20) -> dict[str, np.ndarray]:
    """Exact samples at 60 Hz of a unicycle with speed v(t) and curvature k(t)."""
    dt = 1.0 / (UAV_HZ * sub)
    t = np.arange(0.0, duration_s + 1e-9, dt)
    if kind == "turn":
        v = 3 + 8 / (1 + np.exp(-(t - 4)))
        k = np.convolve(np.where((t > 8) & (t < 12), 1 / 15, 0.0), np.ones(301) / 301, "same")
    elif kind == "stop-go":
        v = np.clip(8 - 2.5 * np.abs(t - 10), 0, 8) ** 1.0
        k = np.zeros_like(t)
    else:
        v, k = np.full_like(t, 13.9), np.full_like(t, 0.002)
    cum = lambda a: np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * dt)])  # noqa: E731
    psi = 3.0 + cum(v * k)
    s = slice(None, None, sub)
    return {"t_s": t[s], "x_m": cum(v * np.cos(psi))[s], "y_m": cum(v * np.sin(psi))[s],
            "yaw_rad": np.asarray(wrap_angle(psi))[s], "speed_mps": v[s], "w": (v * k)[s]}


def smoothing_accuracy(seeds: int) -> list[str]:
    rms = lambda a: float(np.sqrt(np.mean(np.square(a))))  # noqa: E731
    lines = ["1. smoothing accuracy (60 Hz, noise 5 cm / 0.5 deg; RMSE, mean over "
             f"{seeds} seeds)",
             f"   {'motion':<10} {'speed SG':>9} {'speed raw':>10} {'yaw SG':>8} "
             f"{'yaw raw':>8} {'rate SG':>9} {'rate raw':>9}",
             f"   {'':<10} {'[m/s]':>9} {'[m/s]':>10} {'[deg]':>8} {'[deg]':>8} "
             f"{'[deg/s]':>9} {'[deg/s]':>9}"]
    for kind in ("turn", "stop-go", "cruise"):
        tr = motion(kind)
        n = len(tr["t_s"])
        acc = np.zeros(6)
        for seed in range(seeds):
            rng = np.random.default_rng(seed)
            track = VehicleTrack(
                1, "1", tr["t_s"], tr["x_m"] + rng.normal(0, 0.05, n),
                tr["y_m"] + rng.normal(0, 0.05, n),
                np.asarray(wrap_angle(tr["yaw_rad"] + np.deg2rad(rng.normal(0, 0.5, n)))),
                np.full(n, 1.8), np.full(n, 4.5), None, np.arange(n))
            (seg,) = smooth_vehicle(track)[0].segments
            acc += [rms(seg.speed_mps - tr["speed_mps"]), rms(seg.raw_speed_mps - tr["speed_mps"]),
                    np.rad2deg(rms(angle_diff(seg.yaw_rad, tr["yaw_rad"]))),
                    np.rad2deg(rms(angle_diff(seg.raw_yaw_rad, tr["yaw_rad"]))),
                    np.rad2deg(rms(seg.yaw_rate_rps - tr["w"])),
                    np.rad2deg(rms(seg.raw_yaw_rate_rps - tr["w"]))]
        a = acc / seeds
        lines.append(f"   {kind:<10} {a[0]:9.3f} {a[1]:10.3f} {a[2]:8.3f} {a[3]:8.3f} "
                     f"{a[4]:9.2f} {a[5]:9.2f}")
    lines.append("   (targets: speed SG <= 0.15 m/s, yaw SG <= 0.5 deg)")
    return lines


# ------------------------------------------------------------------------------ fake run
def fake_run(d: Path, n_vehicles: int, n_frames: int, fps: float = 30.0) -> Path:
    d.mkdir(parents=True)
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    pose = CameraPose.from_look_at([-30.0, -30.0, 12.0], [0.0, 0.0, 0.0])
    cal = Calibration("bench", "intersection", CameraModel("pinhole", 640, 480, K, np.zeros(5)),
                      pose.H_ground_to_cam(K), pose, None, GridBounds(-32, 32, -32, 32), 80.0,
                      homography_given=True)
    (d / "calibration.yaml").write_text(yaml.safe_dump(cal.to_dict()))
    duration = n_frames / fps + 4.0
    rows = ["t_s,vehicle_id,x_m,y_m,yaw_rad,width_m,length_m"]
    rng = np.random.default_rng(0)
    for vid in range(1, n_vehicles + 1):
        tr = motion("turn" if vid % 2 else "cruise", duration)
        ang = 2 * np.pi * vid / n_vehicles
        c, s = np.cos(ang), np.sin(ang)
        mid = int(np.searchsorted(tr["t_s"], 2.0 + 0.5 * n_frames / fps))  # centre mid-run
        x0, y0 = tr["x_m"] - tr["x_m"][mid], tr["y_m"] - tr["y_m"][mid] + vid - 3
        x = c * x0 - s * y0 + rng.normal(0, 0.05, len(tr["t_s"]))
        y = s * x0 + c * y0 + rng.normal(0, 0.05, len(tr["t_s"]))
        yaw = np.asarray(wrap_angle(tr["yaw_rad"] + ang))
        ln = 12.0 if vid == 1 else 4.5
        rows += [f"{t:.6f},{vid},{a:.4f},{b:.4f},{p:.5f},2.0,{ln}"
                 for t, a, b, p in zip(tr["t_s"], x, y, yaw, strict=True)]
    (d / "uav_tracks.csv").write_text("\n".join(rows) + "\n")
    (d / "run.json").write_text(json.dumps({"scenario": 1, "run": 1,
                                            "uav_t0_stamp_ns": T0_NS - 2_000_000_000}))
    img = cv2.GaussianBlur(rng.integers(0, 255, (480, 640, 3), dtype=np.uint8), (0, 0), 3)
    jpg = cv2.imencode(".jpg", img)[1].tobytes()
    with BagWriter(d / "bag") as bag:
        bag.add_topic("/camera/image_raw/compressed", COMPRESSED_IMAGE)
        for i in range(n_frames):
            st = T0_NS + int(i * 1e9 / fps)
            bag.write("/camera/image_raw/compressed", st, compressed_image(st, "cam", jpg))
    return d


def speed(n_vehicles: int, n_frames: int) -> list[str]:
    with tempfile.TemporaryDirectory() as tmp:
        run = fake_run(Path(tmp) / "s1_r1", n_vehicles, n_frames)
        t = time.perf_counter()
        lab = RunLabeller(RunInputs.load(run))
        t_setup = time.perf_counter() - t
        stamps = [(f.frame, f.stamp_ns) for f in iter_image_frames(run / "bag")]
        t = time.perf_counter()
        kept = states = 0
        drops: Counter[str] = Counter()
        for frame, stamp in stamps:
            fl = lab.label(frame, stamp)
            kept += int(fl.visibility.keep.sum())
            states += len(fl.states)
            drops.update(fl.drop_counts())
        t_label = time.perf_counter() - t
        t = time.perf_counter()
        rep = build_dataset([run], Path(tmp) / "D", DatasetConfig())
        t_build = time.perf_counter() - t
    return ["2. pipeline speed (1 CPU thread, shared machine)",
            f"   fake run: {n_vehicles} vehicles, {n_frames} frames 640x480 at 30 Hz",
            f"   load + smooth tracks: {t_setup:.3f} s",
            f"   labelling only: {len(stamps) / t_label:.1f} frames/s, "
            f"{states / t_label:.1f} vehicle states/s, {kept / t_label:.1f} kept labels/s "
            f"({kept} kept, drops {dict(drops)})",
            f"   build_dataset (bag read + JPEG copy + labels + manifest): "
            f"{rep.n_images / t_build:.1f} frames/s, {rep.n_labels / t_build:.1f} labels/s"]


# ------------------------------------------------------------------------ synth agreement
def _truth_rows(path: Path) -> dict[int, list[dict[str, str]]]:
    frames: dict[int, list[dict[str, str]]] = {}
    with path.open(newline="") as fh:
        for row in csv.DictReader(fh):
            frames.setdefault(int(row["frame"]), []).append(row)
    return frames


def _exact_states(rows: list[dict[str, str]]) -> FrameStates:
    f = lambda k: np.array([float(r[k]) for r in rows])  # noqa: E731
    return FrameStates(stamp_ns=int(rows[0]["stamp_ns"]), t_uav_s=0.0,
                       vehicle_id=np.array([int(r["vehicle_id"]) for r in rows]),
                       x_m=f("x_m"), y_m=f("y_m"), yaw_rad=f("yaw_rad"), width_m=f("width_m"),
                       length_m=f("length_m"), height_m=f("height_m"), vx_mps=f("vx_mps"),
                       vy_mps=f("vy_mps"), speed_mps=f("speed_mps"),
                       yaw_rate_rps=f("yaw_rate_rps"))


def _flag(text: str) -> bool:
    return text.strip().lower() in ("1", "true", "yes")


def _raw_at(veh: SmoothedVehicle, t_s: float, name: str) -> float:
    """The raw value of the UAV sample nearest to ``t_s`` (raw data are not interpolated)."""
    t = veh.concat("t_s")
    return float(veh.concat(name)[int(np.argmin(np.abs(t - t_s)))])


def agreement(run_dir: Path) -> tuple[Counter[str], dict[str, list[float]]]:
    """Counts of agreeing (frame, vehicle) pairs and errors at the roadside frames.

    Pairs: every truth row whose vehicle has a UAV state at that frame (the label candidates;
    the UAV sees only its own area). Decisions compared with the renderer's visible =
    in_fov and visible_fraction >= 0.5: (a) the UAV pipeline (smoothed noisy tracks, CSV
    heights), (b) the exact truth states with truth heights, (c) the exact states with the
    default heights by length. The grid check is left out (the renderer knows no grid).
    """
    lab = RunLabeller(RunInputs.load(run_dir))
    cal, vcfg = lab.cal, lab.cfg.visibility
    c: Counter[str] = Counter()
    err: dict[str, list[float]] = {k: [] for k in ("speed", "yaw", "raw_speed", "raw_yaw")}
    for frame, rows in sorted(_truth_rows(run_dir / "truth.csv").items()):
        exact = _exact_states(rows)
        fl = lab.label(frame, exact.stamp_ns)
        have = np.isin(exact.vehicle_id, fl.states.vehicle_id)
        c["far"] += int(np.sum(~have))
        exact = exact.subset(have)
        rows = [r for r, h in zip(rows, have, strict=True) if h]
        truth_fov = np.array([_flag(r["in_fov"]) for r in rows], dtype=bool)
        truth_vis = truth_visible(rows)  # no grid: the renderer knows none
        no_h = FrameStates(**{**exact.__dict__, "height_m": np.full(len(exact), np.nan)})
        ok = np.ones(len(exact), bool)
        res_exact = classify_frame(cal, exact, ok, vcfg)
        res_no_h = classify_frame(cal, no_h, ok, vcfg)
        order = [int(np.flatnonzero(fl.states.vehicle_id == v)[0]) for v in exact.vehicle_id]
        pipe = classify_frame(cal, fl.states, np.ones(len(fl.states), bool), vcfg).keep[order]
        c["n"] += len(exact)
        c["pipeline"] += int(np.sum(pipe == truth_vis))
        c["exact"] += int(np.sum(res_exact.keep == truth_vis))
        c["exact_default_h"] += int(np.sum(res_no_h.keep == truth_vis))
        c["fov"] += int(np.sum(res_exact.in_fov == truth_fov))
        c["ours_only"] += int(np.sum(pipe & ~truth_vis))
        c["truth_only"] += int(np.sum(~pipe & truth_vis))
        c["truth_visible"] += int(np.sum(truth_vis))
        c["truth_occluded"] += int(np.sum(truth_fov & ~truth_vis))
        c["pipeline_occluded"] += int(np.sum(res_exact.reason == "occluded"))
        for k, i in enumerate(order):
            veh = lab.vehicles[int(exact.vehicle_id[k])]
            err["speed"].append(fl.states.speed_mps[i] - exact.speed_mps[k])
            err["yaw"].append(angle_diff(fl.states.yaw_rad[i], exact.yaw_rad[k]))
            err["raw_speed"].append(_raw_at(veh, fl.states.t_uav_s, "raw_speed_mps")
                                    - exact.speed_mps[k])
            err["raw_yaw"].append(angle_diff(_raw_at(veh, fl.states.t_uav_s, "raw_yaw_rad"),
                                             exact.yaw_rad[k]))
    return c, err


def synth_lines(run_dirs: list[Path]) -> list[str]:
    rms = lambda a: float(np.sqrt(np.mean(np.square(a)))) if a else float("nan")  # noqa: E731
    pct = lambda c, k: 100.0 * c[k] / max(c["n"], 1)  # noqa: E731
    out = ["3. filter agreement with the renderer's visibility truth (visible = in_fov and "
           "visible_fraction >= 0.5)",
           "   over (frame, vehicle) pairs with a UAV state; UAV pipeline / exact states with "
           "truth heights / exact states with default heights / FoV test alone"]
    total: Counter[str] = Counter()
    errs: dict[str, list[float]] = {}
    for d in run_dirs:
        c, e = agreement(d)
        total.update(c)
        for k, v in e.items():
            errs.setdefault(k, []).extend(v)
        out.append(f"   {d.name}: {c['n']} pairs ({c['truth_visible']} visible, "
                   f"{c['truth_occluded']} occluded in view (we: {c['pipeline_occluded']}), "
                   f"{c['far']} rows without UAV state left out): {pct(c, 'pipeline'):.2f}"
                   f" / {pct(c, 'exact'):.2f} / {pct(c, 'exact_default_h'):.2f} / "
                   f"{pct(c, 'fov'):.2f} %; pipeline keeps "
                   f"{c['ours_only']} the renderer hides, drops {c['truth_only']} it shows")
    out.append(f"   all: {total['n']} pairs: {pct(total, 'pipeline'):.2f} / "
               f"{pct(total, 'exact'):.2f} / {pct(total, 'exact_default_h'):.2f} / "
               f"{pct(total, 'fov'):.2f} %  (target >= 98 %)")
    out.append(f"   kinematics at the roadside frames (vs truth.csv): speed RMSE "
               f"{rms(errs['speed']):.3f} m/s smoothed, {rms(errs['raw_speed']):.3f} raw; yaw "
               f"RMSE {np.rad2deg(rms(errs['yaw'])):.3f} deg smoothed, "
               f"{np.rad2deg(rms(errs['raw_yaw'])):.3f} raw")
    return out


def generate_synth(out: Path, duration_s: float) -> list[Path]:
    from roadside_perception.synth.recorder import RunConfig, record_run, run_dir_name
    dirs = []
    for scenario in (1, 2, 3, 4):
        for run in (1, 2, 3, 4, 5):
            d = out / run_dir_name(scenario, run)
            record_run(RunConfig(scenario=scenario, run=run, duration_s=duration_s), d)
            dirs.append(d)
    return dirs


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--vehicles", type=int, default=5)
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--synth-dir", type=Path, nargs="+", default=[],
                   help="rp.synth run directories (with truth.csv)")
    p.add_argument("--synth", action="store_true",
                   help="generate the 4 x 5 synthetic runs (rp.synth defaults) in a temp dir")
    p.add_argument("--synth-duration-s", type=float, default=20.0)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    cv2.setNumThreads(1)
    lines = [f"bench_ground_truth ({time.strftime('%Y-%m-%d')})", ""]
    lines += smoothing_accuracy(args.seeds) + [""]
    lines += speed(args.vehicles, args.frames) + [""]
    with tempfile.TemporaryDirectory() as tmp:
        dirs = list(args.synth_dir)
        if args.synth:
            dirs += generate_synth(Path(tmp), args.synth_duration_s)
        if dirs:
            lines += synth_lines(dirs) + [""]
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
