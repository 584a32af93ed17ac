"""uav_extract's vehicle pass over a frame range of a measured run, every track scored.

A diagnostic for the template-matching tracker, a few seconds of CPU per range: a run
directory of ``bench_uav_extract.py`` (``video/`` with ``video.avi``, ``top_view.yaml`` and
``truth.csv``; ``ext/`` with the ``stabilisation.csv``, ``reference.png``,
``background.png`` and ``summary.json`` of a finished extraction) is tracked again over
``--frames A B`` with the current code (and ``--config`` overrides of ``ExtractConfig``), and
each track's poses are compared with the nearest truth vehicle in each frame: the error along
and across the vehicle (mean / std, m), yaw (deg), the final length and width, centre RMS.
``--poses ID`` prints one track's per-frame errors. Compare variants on the frame ranges
where a run fails before a 20-run measurement:

  python benchmarks/uav_extract_range.py /tmp/bench_uav/s2_r1 --frames 150 199 \\
      --config '{"ground_ratio_tol": 0.0}'
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
from roadside_perception.geometry import apply_homography
from roadside_perception.ground_truth.extraction import _read_stab, load_top_view
from roadside_perception.ground_truth.extraction.stabilise import Stabiliser
from roadside_perception.ground_truth.extraction.vehicles import (
    ExtractConfig,
    TemplateTracker,
    blobs,
    segment,
)


def track_range(run: Path, a: int, b: int, cfg: ExtractConfig, fps: float):
    ext = run / "ext"
    rows = {r["frame"]: r for r in _read_stab(ext / "stabilisation.csv")}
    bg = cv2.imread(str(ext / "background.png"))
    stab = Stabiliser(cv2.imread(str(ext / "reference.png")))
    tk = TemplateTracker(cfg, bg)
    tk.shadow_k = json.loads((ext / "summary.json").read_text())["shadow_ratio"]
    cap = cv2.VideoCapture(str(run / "video" / "video.avi"))
    i = -1
    if a > 0 and cap.set(cv2.CAP_PROP_POS_FRAMES, a) \
            and int(cap.get(cv2.CAP_PROP_POS_FRAMES)) == a:
        i = a - 1                    # seeked (exact for intra-only codecs such as MJPG)
    while i < b:
        ok, img = cap.read()
        i += 1
        if not ok:
            break
        if i < a or i not in rows or not rows[i]["ok"]:
            continue
        H = rows[i]["H"]
        ref = stab.warp_to_reference(img, H)
        valid = stab.coverage(H, img.shape[:2], margin=cfg.border_margin_px)
        fg, k = segment(ref, bg, valid, cfg, tk.shadow_k)
        if k is not None:
            tk.shadow_k = 0.9 * tk.shadow_k + 0.1 * k
        h, w = img.shape[:2]
        outline = apply_homography(np.linalg.inv(H), np.array(
            [[0.0, 0.0], [w - 1.0, 0.0], [w - 1.0, h - 1.0], [0.0, h - 1.0]]), strict=False)
        tk.step(i, i / fps, ref, valid, blobs(fg, cfg), fg, outline)
    return tk.close()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="a run directory of bench_uav_extract.py")
    p.add_argument("--frames", type=int, nargs=2, default=(0, 10 ** 9), metavar=("A", "B"))
    p.add_argument("--config", default="{}", help="ExtractConfig overrides (JSON)")
    p.add_argument("--fps", type=float, default=10.0, help="the run's frame rate")
    p.add_argument("--poses", type=int, help="print this track's per-frame errors")
    p.add_argument("--min-frames", type=int, default=10)
    a = p.parse_args()
    cfg = dataclasses.replace(ExtractConfig(), **json.loads(a.config))
    tracks = track_range(a.run, a.frames[0], a.frames[1], cfg, a.fps)
    top = load_top_view(a.run / "video" / "top_view.yaml")
    truth: dict[int, list[dict]] = {}
    with open(a.run / "video" / "truth.csv", newline="") as f:
        for t in csv.DictReader(f):
            if t["in_frame"] == "1":
                truth.setdefault(round(float(t["t_s"]) * a.fps), []).append(t)
    m = cfg.m_per_px
    for tr in tracks:
        ins = [q for q in tr.poses if q.inside]
        if len(ins) < a.min_frames:
            continue
        errs, vids = [], []
        xy = top.to_ground(np.array([[q.u, q.v] for q in ins]))
        for q, (x, y) in zip(ins, xy, strict=True):
            near = [(np.hypot(float(t["x_m"]) - x, float(t["y_m"]) - y), t)
                    for t in truth.get(q.frame, [])]
            if not near:
                continue
            dist, t = min(near, key=lambda e: e[0])
            if dist > 2.0:
                continue
            yaw = float(t["yaw_rad"])
            dx, dy = x - float(t["x_m"]), y - float(t["y_m"])
            dyaw = np.degrees(np.angle(np.exp(1j * (-q.phi - yaw))))
            if abs(dyaw) > 90:                      # heading unresolved: the axis only
                dyaw = np.degrees(np.angle(np.exp(1j * (-q.phi - yaw + np.pi))))
            e = (dx * np.cos(yaw) + dy * np.sin(yaw), -dx * np.sin(yaw) + dy * np.cos(yaw),
                 dyaw, tr.length_px * m - float(t["length_m"]),
                 tr.width_px * m - float(t["width_m"]))
            errs.append(e)
            vids.append(int(t["vehicle_id"]))
            if a.poses == tr.track_id:
                print(f"  frame {q.frame} score {q.score:.3f} along {e[0]:+.3f} "
                      f"across {e[1]:+.3f} yaw {e[2]:+.2f}")
        if not errs:
            continue
        e = np.array(errs)
        veh = max(set(vids), key=vids.count)
        print(f"{a.run.name} track {tr.track_id} vehicle {veh} frames {len(e)} "
              f"along {e[:, 0].mean():+.3f}/{e[:, 0].std():.3f} "
              f"across {e[:, 1].mean():+.3f}/{e[:, 1].std():.3f} m "
              f"yaw {e[:, 2].mean():+.2f}/{e[:, 2].std():.2f} deg "
              f"dL {e[0, 3]:+.3f} dW {e[0, 4]:+.3f} m "
              f"centre RMS {np.sqrt((e[:, 0] ** 2 + e[:, 1] ** 2).mean()):.3f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
