"""The cyclists' table of one or more ``sweep_vru.py`` outputs (issue 17): per setting, summed
over the runs every file holds it for: bicycle tracked recall / precision (bag_tool eval's 1 m
gate) and TP / FP / FN, the median over runs of the per-run bicycle speed-error medians, bicycle
id switches; and the pedestrians' mean recall / precision / speed-error median (cyclists share
the VRU category with them, so a cyclist setting can move them).

    python benchmarks/road_users/bike_table.py OUT1/sweep.json [OUT2/sweep.json ...]
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    paths = [Path(p) for p in (sys.argv[1:] if argv is None else argv)]
    if not paths:
        raise SystemExit(__doc__)
    d: dict[str, dict] = {}
    for p in paths:
        d.update(json.loads(p.read_text()))
    settings = list(dict.fromkeys(k.split("/")[1] for k in d))
    runs = sorted({k.split("/")[0] for k in d}, key=lambda r: (len(r), r))
    print("| setting | runs | bicycle recall | precision | TP / FP / FN | speed-error median "
          "(median of runs) m/s | id switches | ped. recall (mean) | ped. precision (mean) | "
          "ped. \\|Δv\\| (mean) m/s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for s in settings:
        rs = [d[f"{r}/{s}"] for r in runs if f"{r}/{s}" in d]
        tp = sum(x["bicycle_tp"] or 0 for x in rs)
        fp = sum(x["bicycle_fp"] or 0 for x in rs)
        fn = sum(x["bicycle_fn"] or 0 for x in rs)
        sp = [x["bicycle_speed_median_mps"] for x in rs
              if x["bicycle_speed_median_mps"] is not None]
        print(f"| {s} | {len(rs)} | {tp / max(tp + fn, 1):.3f} | {tp / max(tp + fp, 1):.3f} | "
              f"{tp} / {fp} / {fn} | {statistics.median(sp):.3f} | "
              f"{sum(x['bicycle_id_switches'] or 0 for x in rs)} | "
              f"{statistics.mean(x['ped_recall'] for x in rs):.3f} | "
              f"{statistics.mean(x['ped_precision'] for x in rs):.3f} | "
              f"{statistics.mean(x['ped_speed_median_mps'] for x in rs):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
