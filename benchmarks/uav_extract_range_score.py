"""uav_extract's vehicle pass over frames A..B of a measured run, scored like the benchmark.

``uav_extract_range.py`` tracks a frame range again with the current code and compares each
track with the truth pose by pose; this scores the same tracks the way ``bench_uav_extract``
scores a whole run: tracks of >= 10 in-view poses, headings resolved as ``uav_extract`` does
(motion, then the lane's traffic), written with ``_write_tracks`` and evaluated with
``evaluate_extraction`` against the truth of frames A..B (found, id switches, centre, yaw,
sizes, speed), then per truth vehicle: the frames it is wholly in view, those missed (as
ranges) and the track ids that found it. For a clip too long to re-measure on a shared CPU
(the 60 s 1080p60 clip: ~18 min of CPU), the ranges where it failed:

  python benchmarks/uav_extract_range_score.py /work/wt12/out/bench_uav/hd_traffic_60s_60hz \\
      --frames 1290 1500 --fps 60 --out /tmp/hd_1290
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np
from roadside_perception.ground_truth.extraction import (
    _resolve_by_flow,
    _write_tracks,
    load_top_view,
)
from roadside_perception.ground_truth.extraction.evaluate import (
    _rows_by_time,
    evaluate_extraction,
    load_truth_csv,
)
from roadside_perception.ground_truth.extraction.vehicles import ExtractConfig
from scipy.optimize import linear_sum_assignment

sys.path.insert(0, str(Path(__file__).resolve().parent))
from uav_extract_range import track_range  # noqa: E402


def per_vehicle(tracks_csv: Path, truth_csv: Path, fps: float, gate_m: float = 2.0) -> list[str]:
    """Per truth vehicle: frames wholly in view, missed frame ranges, (track id, first, last)."""
    ext, tru = load_truth_csv(tracks_csv), load_truth_csv(truth_csv)
    eb, tb = _rows_by_time(ext), _rows_by_time(tru)
    per: dict[int, list[tuple[int, int | None]]] = {}
    for t, ti in sorted(tb.items()):
        ti = [i for i in ti if tru["in_frame"][i] > 0]
        ei = eb.get(t, [])
        got: dict[int, int] = {}
        if ti and ei:
            d = np.linalg.norm(np.c_[tru["x_m"][ti], tru["y_m"][ti]][:, None]
                               - np.c_[ext["x_m"][ei], ext["y_m"][ei]][None], axis=2)
            r, c = linear_sum_assignment(np.where(d <= gate_m, d, 1e6))
            got = {ti[a]: int(ext["vehicle_id"][ei[b]]) for a, b in zip(r, c, strict=True)
                   if d[a, b] <= gate_m}
        for i in ti:
            per.setdefault(int(tru["vehicle_id"][i]), []).append((round(t * fps), got.get(i)))
    out = []
    for v, rows in sorted(per.items()):
        miss: list[list[int]] = []
        ids: list[list[int]] = []
        for f, k in rows:
            if k is None:
                if miss and f == miss[-1][1] + 1:
                    miss[-1][1] = f
                else:
                    miss.append([f, f])
            elif ids and ids[-1][0] == k:
                ids[-1][2] = f
            else:
                ids.append([k, f, f])
        out.append(f"vehicle {v}: {len(rows)} frames in view, {sum(b - a + 1 for a, b in miss)} "
                   f"missed {miss}, tracks (id, first, last) {ids}")
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="a run directory of bench_uav_extract.py")
    p.add_argument("--frames", type=int, nargs=2, required=True, metavar=("A", "B"))
    p.add_argument("--fps", type=float, default=10.0)
    p.add_argument("--out", type=Path, required=True, help="for uav_tracks.csv / truth.csv")
    a = p.parse_args()
    lo, hi = a.frames
    a.out.mkdir(parents=True, exist_ok=True)
    cfg = ExtractConfig()
    tracks = [t for t in track_range(a.run, lo, hi, cfg, a.fps)
              if sum(q.inside for q in t.poses) >= 10]
    _resolve_by_flow(tracks, cfg.m_per_px)
    top = load_top_view(a.run / "video" / "top_view.yaml")
    _write_tracks(a.out / "uav_tracks.csv", tracks, top, top.m_per_px)
    with open(a.run / "video" / "truth.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    with open(a.out / "truth.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(r for r in rows if lo <= round(float(r["t_s"]) * a.fps) <= hi)
    unres = [t.track_id for t in tracks if not t.heading_resolved]
    m = evaluate_extraction(a.out / "uav_tracks.csv", a.out / "truth.csv", unresolved_ids=unres)
    m.pop("sizes")
    print(f"{a.run.name} frames {lo}-{hi}: {json.dumps(m)} unresolved {unres}")
    for t in tracks:
        print(f"track {t.track_id}: poses {t.poses[0].frame}-{t.poses[-1].frame}, "
              f"{sum(q.inside for q in t.poses)} in view, {t.length_px:.1f} x {t.width_px:.1f} px"
              f", heading {'resolved' if t.heading_resolved else 'unresolved'}")
    print("\n".join(per_vehicle(a.out / "uav_tracks.csv", a.out / "truth.csv", a.fps)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
