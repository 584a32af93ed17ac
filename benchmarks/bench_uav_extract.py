"""uav_extract on synthetic shaky hover videos: accuracy against exact truth and throughput.

Two parts (each resumable: finished videos and extractions in --work are reused):

  --part hd        60 s of 1920x1080 at 60 Hz (--hd-duration-s, --hd-fps; random traffic,
                   rp.synth.traffic), the paper's drone format: stabilisation residual
                   against the true hover homographies (all frames), the residual uav_extract
                   reports, vehicle errors, speed after Savitzky-Golay smoothing, frames/s of
                   rendering and of each extraction pass.
  --part e2e       the label chain: for standard runs (roadside bag + exact UAV tracks, from
                   `synth --out RUNS`), render the run's own UAV hover video (1920x1080 at
                   --e2e-fps, on the run's UAV clock), extract tracks, build the dataset with
                   make_dataset from the extracted and from the exact tracks, and compare the
                   labels image by image (Hungarian on the ground, within 2 m).
  --part standard  the 20 standard runs (scenarios 1-4 x runs 1-5, 20 s) at --std-size and
                   --std-fps (smaller and slower than the drone's, to fit a 2-core CPU): id
                   switches and found fractions over all runs.

  python benchmarks/bench_uav_extract.py --part hd --work /tmp/bench_uav --out benchmarks/results
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
from roadside_perception.ground_truth.extraction import (
    extract_uav_tracks,
    load_top_view,
)
from roadside_perception.ground_truth.extraction.evaluate import (
    evaluate_extraction,
    stabilisation_error_px,
)
from roadside_perception.synth.traffic import TRAFFIC_SCENARIO
from roadside_perception.synth.uav_video import HoverConfig, render_uav_video


class Timer:
    def __init__(self) -> None:
        self.t: dict[str, list[float]] = {}
        self.n: dict[str, int] = {}

    def __call__(self, stage: str, done: int, total: int | None) -> None:
        now = time.monotonic()
        self.t.setdefault(stage, [now, now])[1] = now
        self.n[stage] = done

    def rates(self) -> dict[str, float]:
        return {k: self.n[k] / max(v[1] - v[0], 1e-9) for k, v in self.t.items()}


def one(work: Path, name: str, scenario: int, run: int, hc: HoverConfig,
        density: str | None = None) -> dict:
    d = work / name
    res_path = d / "result.json"
    if res_path.exists():
        return json.loads(res_path.read_text())
    video = d / "video"
    t0 = time.monotonic()
    t_render = None                           # None: the video was reused (not timed)
    if not (video / "uav_video.json").exists():
        render_uav_video(scenario, run, 0, hc, video, density=density)
        t_render = time.monotonic() - t0
    timer = Timer()
    t0 = time.monotonic()
    res = extract_uav_tracks(video / "video.avi", load_top_view(video / "top_view.yaml"),
                             d / "ext", clean_plate=video / "clean_plate.png", progress=timer)
    t_extract = time.monotonic() - t0
    resid = stabilisation_error_px(video, d / "ext")
    m = evaluate_extraction(d / "ext" / "uav_tracks.csv", video / "truth.csv",
                            unresolved_ids=res.unresolved_heading)
    out = {"name": name, "scenario": scenario, "run": run, "frames": hc.n_frames,
           "size": [hc.width, hc.height], "fps": hc.fps,
           "stab_truth_rms_px": float(np.sqrt(np.mean(resid ** 2))),
           "stab_truth_max_px": float(resid.max()),
           "stab_reported_rms_px": res.residual_px_rms, "flagged": res.n_flagged,
           "unresolved_heading": res.unresolved_heading,
           "render_s": t_render, "extract_s": t_extract,
           "pass_frames_per_s": timer.rates(), "metrics": m}
    res_path.write_text(json.dumps(out, indent=1))
    if os.environ.get("BENCH_UAV_KEEP_VIDEO") != "1" and (video / "video.avi").exists():
        (video / "video.avi").unlink()       # a few GB per HD minute; truth stays
    return out


def fmt(r: dict) -> str:
    m = r["metrics"]
    return (f"{r['name']:<10} {r['frames']:>5} {r['stab_truth_rms_px']:8.3f} "
            f"{r['stab_truth_max_px']:8.3f} {r['stab_reported_rms_px']:8.3f} {r['flagged']:>4} "
            f"{m['found_fraction']:6.3f} {m['centre_rms_m']:7.3f} {m['yaw_rms_deg']:6.2f} "
            f"{m.get('yaw_rms_deg_resolved', float('nan')):6.2f} "
            f"{m['size_max_abs_err_m']:6.2f} {m['speed_rmse_mps']:6.3f} {m['id_switches']:>3} "
            f"{m['extra_detections']:>5}")


HEAD = ("run         frames stab|tru|rms max[px] rep.rms flag  found  centre  yaw   yaw*   size  "
        "speed  idsw extra\n"
        "                   (vs true H)         (px)        frac  RMS m  RMS deg (deg) max m "
        "RMSE m/s\n"
        "(yaw*: without the tracks whose heading uav_extract reports as unresolved)")


E2E_HEAD = ("run      exact   extract matched  pos RMS yaw RMS  w RMSE l RMSE\n"
            "         labels  labels  (<2 m)   m       deg      m      m")


def _labels(ds: Path) -> dict[str, np.ndarray]:
    man = json.loads((ds / "manifest.json").read_text())
    g = man["grid"]
    sx, sy = g["x_max_m"] - g["x_min_m"], g["y_max_m"] - g["y_min_m"]
    out = {}
    for f in sorted((ds / "labels").glob("*.txt")):
        rows = [list(map(float, ln.split())) for ln in f.read_text().splitlines() if ln.strip()]
        a = np.array(rows).reshape(-1, 6)
        x = g["x_min_m"] + a[:, 1] * sx
        y = g["y_max_m"] - a[:, 2] * sy
        yaw = a[:, 5] * 2 * np.pi - np.pi if man["yaw_encoding"] == "paper" else a[:, 5]
        out[f.stem] = np.c_[x, y, a[:, 3] * man["size_norm_m"], a[:, 4] * man["size_norm_m"],
                            yaw]
    return out


def e2e(work: Path, run_dir: Path, fps: float) -> dict:
    """Labels from extracted tracks vs labels from the exact tracks, same roadside frames."""
    import subprocess

    from roadside_perception.geometry import angle_diff
    from scipy.optimize import linear_sum_assignment
    name = run_dir.name
    d = work / f"e2e_{name}"
    res_path = d / "result.json"
    if res_path.exists():
        return json.loads(res_path.read_text())
    meta = json.loads((run_dir / "run.json").read_text())
    lead = (meta["first_stamp_ns"] - meta["uav_t0_stamp_ns"]) * 1e-9
    hc = HoverConfig(fps=fps, start_s=meta["start_s"] - lead,
                     duration_s=meta["duration_s"] + lead + 0.5)
    video = d / "video"
    if not (video / "uav_video.json").exists():      # video clock = the run's UAV clock
        render_uav_video(meta["scenario"], meta["run"], meta["seed"], hc, video)
    ext = d / "ext"
    if not (ext / "uav_tracks.csv").exists():
        extract_uav_tracks(video / "video.avi", load_top_view(video / "top_view.yaml"), ext,
                           clean_plate=video / "clean_plate.png")
    fake = d / "run_extracted" / name
    fake.mkdir(parents=True, exist_ok=True)
    for f in ("run.json", "calibration.yaml", "bag"):
        if not (fake / f).exists():
            (fake / f).symlink_to((run_dir / f).resolve())
    shutil.copy(ext / "uav_tracks.csv", fake / "uav_tracks.csv")
    for src, ds in ((run_dir, d / "ds_exact"), (fake, d / "ds_extracted")):
        subprocess.run(["ros2", "run", "roadside_perception", "make_dataset", "--runs",
                        str(src), "--out", str(ds)], check=True)
    la, lb = _labels(d / "ds_exact"), _labels(d / "ds_extracted")
    pos, yaw, dw, dl, matched = [], [], [], [], 0
    for k, a in la.items():
        b = lb.get(k, np.zeros((0, 5)))
        if not len(a) or not len(b):
            continue
        dd = np.linalg.norm(a[:, None, :2] - b[None, :, :2], axis=2)
        r, c = linear_sum_assignment(np.where(dd < 2.0, dd, 1e6))
        for i, j in zip(r, c, strict=True):
            if dd[i, j] < 2.0:
                matched += 1
                pos.append(dd[i, j])
                yaw.append(float(angle_diff(b[j, 4], a[i, 4])))
                dw.append(b[j, 2] - a[i, 2])
                dl.append(b[j, 3] - a[i, 3])
    rms = (lambda v: float(np.sqrt(np.mean(np.square(v)))) if v else float("nan"))
    out = {"run": name, "exact_labels": int(sum(len(v) for v in la.values())),
           "extracted_labels": int(sum(len(v) for v in lb.values())), "matched": matched,
           "pos_rms_m": rms(pos), "yaw_rms_deg": float(np.degrees(rms(yaw))),
           "width_rmse_m": rms(dw), "length_rmse_m": rms(dl)}
    res_path.write_text(json.dumps(out, indent=1))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--part", choices=("hd", "standard", "e2e"), required=True)
    p.add_argument("--work", type=Path, default=Path("/tmp/bench_uav"))
    p.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    p.add_argument("--hd-duration-s", type=float, default=60.0)
    p.add_argument("--hd-fps", type=float, default=60.0)
    p.add_argument("--hd-size", default="1920x1080",
                   help="frame size of the long run (smaller on a shared 2-core CPU)")
    p.add_argument("--std-size", default="960x540")
    p.add_argument("--std-fps", type=float, default=15.0)
    p.add_argument("--std-runs", default="",
                   help="only these standard runs (s1_r1,...; to split the work over processes "
                        "sharing --work: a last call without it reuses their results)")
    p.add_argument("--suffix", default="", help="appended to the result file names")
    p.add_argument("--runs-dir", type=Path, help="synth runs for --part e2e")
    p.add_argument("--e2e-runs", default="s2_r1,s4_r1")
    p.add_argument("--e2e-fps", type=float, default=30.0)
    a = p.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    a.out.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()
    lines = [f"# bench_uav_extract --part {a.part}  (load average at start {load[0]:.1f} "
             f"{load[1]:.1f} {load[2]:.1f} on {os.cpu_count()} cores)", HEAD]
    results = []
    if a.part == "hd":
        w, h = (int(v) for v in a.hd_size.split("x"))
        hc = HoverConfig(width=w, height=h, duration_s=a.hd_duration_s, fps=a.hd_fps,
                         start_s=4.0)
        name = "hd_traffic" if (w, h) == (1920, 1080) else f"traffic_{w}x{h}"
        r = one(a.work, f"{name}_{a.hd_duration_s:g}s_{a.hd_fps:g}hz", TRAFFIC_SCENARIO, 1, hc,
                density="medium")
        results.append(r)
        lines.append(fmt(r))
        rend = "video reused (not timed)" if not r["render_s"] else \
            f"{r['frames'] / r['render_s']:.2f} frames/s"
        lines.append(f"render {rend} ({w}x{h}); extraction "
                     f"{r['frames'] / r['extract_s']:.2f} frames/s overall; per pass "
                     + ", ".join(f"{k} {v:.1f}/s" for k, v in r["pass_frames_per_s"].items()))
        qa = a.work / r["name"] / "ext" / "qa.png"
        if qa.exists():
            shutil.copy(qa, a.out / "uav_extract_qa.png")
    elif a.part == "e2e":
        lines[1] = E2E_HEAD
        for name in a.e2e_runs.split(","):
            r = e2e(a.work, a.runs_dir / name, a.e2e_fps)
            results.append(r)
            lines.append(f"{name:<8} {r['exact_labels']:>7} {r['extracted_labels']:>7} "
                         f"{r['matched']:>7} {r['pos_rms_m']:7.3f} {r['yaw_rms_deg']:7.2f} "
                         f"{r['width_rmse_m']:6.3f} {r['length_rmse_m']:6.3f}")
    else:
        w, h = (int(v) for v in a.std_size.split("x"))
        hc = HoverConfig(width=w, height=h, fps=a.std_fps, duration_s=20.0)
        only = set(filter(None, a.std_runs.split(",")))
        for s in (1, 2, 3, 4):
            for run in (1, 2, 3, 4, 5):
                if only and f"s{s}_r{run}" not in only:
                    continue
                r = one(a.work, f"s{s}_r{run}", s, run, hc)
                results.append(r)
                lines.append(fmt(r))
                print(lines[-1], flush=True)
        ms = [r["metrics"] for r in results]
        tot = sum(m["truth_vehicle_frames"] for m in ms)

        def pooled(key: str) -> float:      # RMS over every matched vehicle-frame
            return float(np.sqrt(sum(m[key] ** 2 * m["found"] for m in ms if m["found"])
                                 / max(sum(m["found"] for m in ms), 1)))
        floors = (("found >= 0.99", lambda m: m["found_fraction"] >= 0.99),
                  ("centre <= 0.10 m", lambda m: m["centre_rms_m"] <= 0.10),
                  ("yaw <= 1.0 deg", lambda m: m["yaw_rms_deg"] <= 1.0),
                  ("yaw* <= 1.0 deg", lambda m: m.get("yaw_rms_deg_resolved", 1e9) <= 1.0),
                  ("sizes within 0.15 m", lambda m: m["size_max_abs_err_m"] <= 0.15),
                  ("speed <= 0.15 m/s", lambda m: m["speed_rmse_mps"] <= 0.15),
                  ("0 id switches", lambda m: m["id_switches"] == 0))
        lines.append("runs meeting: " + ", ".join(f"{k} {sum(bool(f(m)) for m in ms)}/{len(ms)}"
                                                   for k, f in floors))
        lines.append("pooled over all matched vehicle-frames: centre RMS "
                     f"{pooled('centre_rms_m'):.3f} m, yaw RMS {pooled('yaw_rms_deg'):.2f} deg; "
                     "unresolved-heading tracks "
                     + ", ".join(f"{r['name']} {r['unresolved_heading']}" for r in results
                                 if r["unresolved_heading"]))
        lines.append(f"all 20 runs: found {sum(m['found'] for m in ms)}/{tot} "
                     f"({sum(m['found'] for m in ms) / tot:.4f}), id switches "
                     f"{sum(m['id_switches'] for m in ms)}, extra "
                     f"{sum(m['extra_detections'] for m in ms)}, worst centre RMS "
                     f"{max(m['centre_rms_m'] for m in ms):.3f} m, worst yaw RMS "
                     f"{max(m['yaw_rms_deg'] for m in ms):.2f} deg")
    text = "\n".join(lines) + "\n"
    print(text)
    (a.out / f"bench_uav_extract_{a.part}{a.suffix}.txt").write_text(text)
    (a.out / f"bench_uav_extract_{a.part}{a.suffix}.json").write_text(json.dumps(results,
                                                                                indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
