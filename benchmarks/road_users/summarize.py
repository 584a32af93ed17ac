"""Tables of the road-user experiment (issue 17) from the outputs of run_experiment.sh eval.

Reads RUNS/eval_road_users_{A,R}/ (evaluate_model's detection_metrics.json, bag_tool eval's
metrics.json) and writes benchmarks/road_users/results.md and results.json:

* detector (evaluate_model, 1 m gate): vehicles as before, per class (pedestrian, bicycle);
* tracked (bag_tool eval): the same in-context runs with and without pedestrians (vehicle
  precision / recall / errors, the issue's comparison) and per-class road-user figures.

Usage: python benchmarks/road_users/summarize.py --runs runs
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
MODELS = {"A": "default.pt (vehicle head, the paper's)",
          "R": "road-user class head (stages 1-2, 13 epochs)",
          "R3": "R + 4 epochs (stage 3)",
          "R3t": "R3 through the fourth session's tracker (online R scale per category; "
                 "detector rows = R3's)",
          "At": "A through the fifth session's code (plain runs; detector rows = A's)",
          "R5": "R3 + 6 epochs (8 planned, resumed for 6 to end in time) with the backbone "
                "unfrozen (freeze 2) on ds_site: the twin runs with pedestrians on every "
                "sidewalk (fifth session; bundled as models/road_users.pt)",
          "R5t": "R5 through the sixth session's post-processing and VRU tracker defaults "
                 "(same checkpoint)",
          "R5s": "R5 through the seventh session's code (cyclists start tracks from a 0.65 "
                 "detection; same checkpoint, detector rows = R5's)",
          "R6a": "R5 at 480 px input: 5 epochs of a 4,500-image seeded subset of ds_waits "
                 "(site + site_waits twin runs), freeze 2, lr0 0.01 (seventh session, "
                 "step train6a)"}
RUNS_IN = ("s1_r5", "s2_r5", "s4_r5")


def _load(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _f(v: Any, spec: str = ".3f") -> str:
    return "–" if v is None else format(v, spec)


def _get(d: Any, *keys: str) -> Any:
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def detector_rows(root: Path) -> tuple[list[str], dict[str, Any]]:
    lines = ["| model | dataset / split | vehicle recall@1m | vehicle precision | pos. median m | "
             "\\|Δψ\\| median ° | pedestrian recall@1m | ped. precision | ped. pos. median m | "
             "bicycle recall@1m | bicycle precision | vehicle dets on VRUs |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    out: dict[str, Any] = {}
    for r in MODELS:
        for sub, label in (("detector", "ds_cls"), ("detector_vru_test", "vru_test")):
            d = _load(root / f"eval_road_users_{r}" / sub / "detection_metrics.json")
            if d is None:
                continue
            splits = d["per_split"]
            for split, m in splits.items():
                pc = d.get("per_class", {})
                ped, bike = pc.get("pedestrian", {}), pc.get("bicycle", {})
                row = {"vehicle_recall_1m": _get(m, "recall_at_m", "1"),
                       "vehicle_precision": m.get("precision"),
                       "position_median_m": _get(m, "position_error_m", "median"),
                       "yaw_median_deg": _get(m, "yaw_error_deg", "median"),
                       "pedestrian_recall_1m": _get(ped, "recall_at_m", "1"),
                       "pedestrian_precision": ped.get("precision"),
                       "pedestrian_position_median_m": _get(ped, "position_error_m", "median"),
                       "bicycle_recall_1m": _get(bike, "recall_at_m", "1"),
                       "bicycle_precision": bike.get("precision"),
                       "vehicle_detections_on_vrus": d.get("vehicle_detections_on_vrus")}
                out[f"{r}/{label}/{split}"] = row
                # per_class is over all evaluated splits: print it on the last split only
                last = split == list(splits)[-1]
                cls = [row[k] if last else None for k in
                       ("pedestrian_recall_1m", "pedestrian_precision",
                        "pedestrian_position_median_m", "bicycle_recall_1m",
                        "bicycle_precision")]
                lines.append(
                    f"| {r} | {label} / {split} | {_f(row['vehicle_recall_1m'])} | "
                    f"{_f(row['vehicle_precision'])} | {_f(row['position_median_m'])} | "
                    f"{_f(row['yaw_median_deg'], '.2f')} | {_f(cls[0])} | {_f(cls[1])} | "
                    f"{_f(cls[2])} | {_f(cls[3])} | {_f(cls[4])} | "
                    f"{_f(row['vehicle_detections_on_vrus'] if last else None, 'd')} |")
    return lines, out


def tracked_rows(root: Path) -> tuple[list[str], dict[str, Any]]:
    lines = ["| model | run | vehicle precision | vehicle recall | pos. median m | "
             "\\|Δψ\\| median ° | \\|Δv\\| median m/s | id sw. | veh. FPs on VRUs | "
             "ped. recall@1m | ped. precision | ped. \\|Δv\\| median | bicycle recall@1m | "
             "bicycle \\|Δv\\| median |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    out: dict[str, Any] = {}
    names = [f"{k}_{r}" for r in RUNS_IN for k in ("plain", "peds")]
    names += ["vru_s19_r1", "vru_s19_r2"]
    for r in MODELS:
        for run in names:
            m = _load(root / f"eval_road_users_{r}" / "bag" / run / "metrics.json")
            if m is None:
                continue
            ru = m.get("road_users", {})
            ped = _get(ru, "classes", "pedestrian") or {}
            bike = _get(ru, "classes", "bicycle") or {}
            row = {"precision": m.get("precision"), "recall": m.get("recall"),
                   "position_median_m": _get(m, "position_error_m", "median"),
                   "yaw_median_deg": _get(m, "yaw_error_deg", "median"),
                   "speed_median_mps": _get(m, "speed_error_mps", "median"),
                   "id_switches": m.get("id_switches"),
                   "vehicle_fps_on_vrus": ru.get("vehicle_false_positives_on_vrus"),
                   "pedestrian_recall": ped.get("recall"),
                   "pedestrian_precision": ped.get("precision"),
                   "pedestrian_speed_median_mps": _get(ped, "speed_error_mps", "median"),
                   "bicycle_recall": bike.get("recall"),
                   "bicycle_speed_median_mps": _get(bike, "speed_error_mps", "median")}
            out[f"{r}/{run}"] = row
            lines.append(
                f"| {r} | {run} | {_f(row['precision'])} | {_f(row['recall'])} | "
                f"{_f(row['position_median_m'])} | {_f(row['yaw_median_deg'], '.2f')} | "
                f"{_f(row['speed_median_mps'])} | {_f(row['id_switches'], 'd')} | "
                f"{_f(row['vehicle_fps_on_vrus'], 'd')} | {_f(row['pedestrian_recall'])} | "
                f"{_f(row['pedestrian_precision'])} | "
                f"{_f(row['pedestrian_speed_median_mps'])} | {_f(row['bicycle_recall'])} | "
                f"{_f(row['bicycle_speed_median_mps'])} |")
    return lines, out


def precision_deltas(tracked: dict[str, Any]) -> list[str]:
    """Vehicle precision with pedestrians minus without, per model and run (issue: >= -0.02)."""
    lines = ["| model | run | precision without | with pedestrians | difference |",
             "|---|---|---|---|---|"]
    for r in MODELS:
        for run in RUNS_IN:
            a, b = tracked.get(f"{r}/plain_{run}"), tracked.get(f"{r}/peds_{run}")
            if a is None or b is None:
                continue
            lines.append(f"| {r} | {run} | {_f(a['precision'])} | {_f(b['precision'])} | "
                         f"{b['precision'] - a['precision']:+.3f} |")
    return lines


def vehicle_error_deltas(tracked: dict[str, Any]) -> list[str]:
    """Vehicle figures of each model minus the baseline's on the runs without pedestrians
    (issue: recall and errors no worse than today's model); the baseline is At (A through the
    current code) where it was evaluated, else A."""
    base = "At" if any(k.startswith("At/") for k in tracked) else "A"
    lines = [f"Baseline: {base}.", "",
             "| model | run | recall | pos. median m | \\|Δψ\\| median ° | \\|Δv\\| median m/s |",
             "|---|---|---|---|---|---|"]
    keys = ("recall", "position_median_m", "yaw_median_deg", "speed_median_mps")
    for r in MODELS:
        if r in ("A", base):
            continue
        for run in RUNS_IN:
            a, b = tracked.get(f"{base}/plain_{run}"), tracked.get(f"{r}/plain_{run}")
            if a is None or b is None or any(a[k] is None or b[k] is None for k in keys):
                continue
            d = [b[k] - a[k] for k in keys]
            lines.append(f"| {r} | {run} | {d[0]:+.3f} | {d[1]:+.3f} | {d[2]:+.2f} | "
                         f"{d[3]:+.3f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=Path("runs"))
    args = ap.parse_args()
    det_lines, det = detector_rows(args.runs)
    trk_lines, trk = tracked_rows(args.runs)
    md = ["# Road-user class head (issue 17): results", "",
          "Models: " + "; ".join(f"**{k}** = {v}" for k, v in MODELS.items()) + ".", "",
          "## Detector (evaluate_model, 1 m gate)", "",
          "Per-class columns (pedestrian, bicycle, vehicle detections on VRUs) are over all "
          "evaluated splits of that dataset and printed on its last row.", "", *det_lines, "",
          "## Tracked (bag_tool eval; vehicles 2 m gate, road users 1 m)", "", *trk_lines, "",
          "## Vehicle precision with and without pedestrians (same runs)", "",
          *precision_deltas(trk), "",
          "## Vehicle recall and errors against the baseline (runs without pedestrians)", "",
          *vehicle_error_deltas(trk), ""]
    (HERE / "results.md").write_text("\n".join(md), encoding="utf-8")
    (HERE / "results.json").write_text(json.dumps({"detector": det, "tracked": trk}, indent=1,
                                                  sort_keys=True) + "\n", encoding="utf-8")
    print("\n".join(md))


if __name__ == "__main__":
    main()
