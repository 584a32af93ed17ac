"""Benchmark the ground-truth pipeline: smoothing accuracy, labelling speed, filter agreement.

1. Smoothing accuracy: known motion (accelerating left turn across +-pi, a stop-and-go, a
   straight cruise) sampled at 60 Hz with 5 cm position / 0.5 deg yaw noise; RMSE of speed, yaw
   and yaw rate, Savitzky-Golay (order 2, window 41) vs the paper's raw Eq. (1) differences.
2. Speed: a fake run (``--vehicles`` vehicles, ``--frames`` 640x480 JPEG frames at 30 Hz) is
   labelled frame by frame (labels/s, frames/s) and built into a dataset with I/O.
3. Filter agreement (``--synth-dir RUN`` or ``--synth``): on a run recorded by ``rp.synth``, the
   FoV + occlusion decision of every (frame, vehicle) is compared with the renderer's truth
   (visible = ``in_fov`` and ``visible_fraction >= 0.5``), labelling the *exact* truth states
   so that only the filters are compared, and with the UAV pipeline (smoothed noisy tracks).

Example::

    python benchmarks/bench_ground_truth.py --out benchmarks/results/bench_ground_truth.txt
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
from roadside_perception.ground_truth.smoothing import smooth_vehicle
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


def agreement(run_dir: Path, use_height: bool) -> dict[str, float]:
    """Agreement of our keep decision with the renderer's visibility on every truth row."""
    lab = RunLabeller(RunInputs.load(run_dir))
    cal = lab.cal
    c: Counter[str] = Counter()
    speed_err: list[float] = []
    yaw_err: list[float] = []
    for frame, rows in sorted(_truth_rows(run_dir / "truth.csv").items()):
        st = _exact_states(rows)
        if not use_height:
            st = FrameStates(**{**st.__dict__, "height_m": np.full(len(st), np.nan)})
        truth_fov = np.array([_flag(r["in_fov"]) for r in rows])
        truth_vis = truth_fov & np.array([float(r["visible_fraction"]) >= 0.5 for r in rows])
        # grid check off: the renderer's truth knows nothing of the detector grid
        res = classify_frame(cal, st, np.ones(len(st), bool), lab.cfg.visibility)
        ours = res.keep
        c["n"] += len(st)
        c["agree"] += int(np.sum(ours == truth_vis))
        c["fov_agree"] += int(np.sum(res.in_fov == truth_fov))
        c["ours_only"] += int(np.sum(ours & ~truth_vis))
        c["truth_only"] += int(np.sum(~ours & truth_vis))
        fl = lab.label(frame, st.stamp_ns)  # UAV pipeline at the same stamp
        for i, vid in enumerate(st.vehicle_id):
            j = np.flatnonzero(fl.states.vehicle_id == vid)
            if len(j):
                speed_err.append(fl.states.speed_mps[j[0]] - st.speed_mps[i])
                yaw_err.append(angle_diff(fl.states.yaw_rad[j[0]], st.yaw_rad[i]))
        c["pipeline_agree"] += int(np.sum(np.isin(st.vehicle_id[truth_vis], fl.kept_ids)))
        c["pipeline_agree"] += int(np.sum(~np.isin(st.vehicle_id[~truth_vis], fl.kept_ids)))
    rms = lambda a: float(np.sqrt(np.mean(np.square(a)))) if a else float("nan")  # noqa: E731
    return {"n": c["n"], "agree": c["agree"] / c["n"], "fov_agree": c["fov_agree"] / c["n"],
            "ours_only": c["ours_only"], "truth_only": c["truth_only"],
            "pipeline_agree": c["pipeline_agree"] / c["n"], "speed_rmse": rms(speed_err),
            "yaw_rmse_deg": float(np.rad2deg(rms(yaw_err)))}


def synth_lines(run_dir: Path) -> list[str]:
    out = [f"3. filter agreement with the renderer's visibility truth ({run_dir.name})"]
    for use_h in (True, False):
        a = agreement(run_dir, use_h)
        h = "truth heights" if use_h else "default heights by length"
        out.append(f"   exact states, {h}: {a['agree'] * 100:.2f} % of {a['n']} "
                   f"(FoV alone {a['fov_agree'] * 100:.2f} %; kept by us only {a['ours_only']}, "
                   f"by truth only {a['truth_only']})")
    out.append(f"   UAV pipeline (smoothed noisy tracks, default heights): "
               f"{a['pipeline_agree'] * 100:.2f} %; at the roadside frames speed RMSE "
               f"{a['speed_rmse']:.3f} m/s, yaw RMSE {a['yaw_rmse_deg']:.3f} deg")
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--vehicles", type=int, default=5)
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--synth-dir", type=Path, action="append", default=[],
                   help="an rp.synth run directory (with truth.csv); repeatable")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    cv2.setNumThreads(1)
    lines = [f"bench_ground_truth ({time.strftime('%Y-%m-%d')})", ""]
    lines += smoothing_accuracy(args.seeds) + [""]
    lines += speed(args.vehicles, args.frames) + [""]
    for d in args.synth_dir:
        lines += synth_lines(d) + [""]
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
