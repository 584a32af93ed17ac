"""One line per run and setting from ``diagnose.py --tag _NAME`` outputs (issue 17, sixth
session): pedestrian tracks matched one-to-one within 1 m on exact truth (recall, precision),
the share of lone pedestrian-frames (no other VRU within 1.5 m) with two or more pedestrian
tracks within 1.5 m (duplicates), pedestrian-frames with another VRU within 1.5 m (groups,
crossers passing) and their one-to-one recall, published pedestrian track-frames with no
pedestrian within 5 m (phantoms) and the tracked speed-error median; then the totals.

    python benchmarks/road_users/tune_table.py DIR base nms05 b40 ... > table.md
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections import Counter
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("tags", nargs="+")
    a = ap.parse_args(argv)
    print("| run | setting | recall 1:1 | precision 1:1 | lone frames with duplicates | "
          "group frames | group recall 1:1 | phantom track-frames | \\|Δv\\| median m/s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for tag in a.tags:
        agg: Counter[str] = Counter()
        files = sorted(f for f in a.dir.glob(f"s*_{tag}.json")
                       if re.fullmatch(rf"s\d+_r\d+_{re.escape(tag)}\.json", f.name))
        for f in files:
            d = json.loads(f.read_text())
            recs, fp = d["records"], d["false_positives"]
            lone = [r for r in recs if r["nearest_vru_m"] > 1.5]
            grp = [r for r in recs if r["nearest_vru_m"] <= 1.5]
            dup = sum(1 for r in lone if r["extra_track_origins"])
            tp, fpn = fp.get("tracks_1to1_tp", 0), fp.get("tracks_1to1_fp", 0)
            ph = sum(d.get("phantom_tracks", {}).values())
            sp = [r["speed_error_mps"] for r in recs if r["tracked"]]
            rec = np.mean([r["tracked_1to1"] for r in recs]) if recs else float("nan")
            g = np.mean([r["tracked_1to1"] for r in grp]) if grp else float("nan")
            print(f"| {f.name.split('_' + tag)[0]} | {tag} | {rec:.3f} | "
                  f"{tp / max(tp + fpn, 1):.3f} | {dup / max(len(lone), 1):.3f} | {len(grp)} | "
                  f"{g:.3f} | {ph} | {np.median(sp) if sp else float('nan'):.3f} |")
            agg["n"] += len(recs)
            agg["t"] += sum(r["tracked_1to1"] for r in recs)
            agg["tp"] += tp
            agg["fp"] += fpn
            agg["lone"] += len(lone)
            agg["dup"] += dup
            agg["grp"] += len(grp)
            agg["gt"] += sum(r["tracked_1to1"] for r in grp)
            agg["ph"] += ph
        if agg["n"]:
            print(f"| **all {len(files)}** | **{tag}** | **{agg['t'] / agg['n']:.3f}** | "
                  f"**{agg['tp'] / max(agg['tp'] + agg['fp'], 1):.3f}** | "
                  f"{agg['dup'] / max(agg['lone'], 1):.3f} | {agg['grp']} | "
                  f"{agg['gt'] / max(agg['grp'], 1):.3f} | {agg['ph']} | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
