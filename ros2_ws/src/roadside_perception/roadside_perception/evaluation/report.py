"""Evaluation outputs: ``metrics.json``, ``frames.csv``, figures, ``report.md``.

Every file is written to a temporary name in the output directory and moved into place with
``os.replace``, so a rerun into an existing directory never leaves a half-written file.

``frames.csv``: one row per frame: ``frame, stamp_ns, t_s`` (seconds since the first frame),
``n_pred, n_gt`` (evaluated ground truth), ``tp, fp, fn, ignored`` and the frame's mean position
error [m], mean |Δψ| [deg] and mean |Δv| [m/s] over its true positives (empty when none).

``matches.csv``: one row per object per frame (:class:`.metrics.MatchRow` fields plus ``t_s``);
``kind`` is ``tp``, ``fp``, ``fn`` or ``ignored`` (matched to a don't-care vehicle); angles in
radians, NaN where not applicable.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import write_bytes
from .metrics import Frame, MatchRow

__all__ = ["write_outputs", "render_markdown"]


def _save_fig(path: Path, fig: Any) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    write_bytes(path, buf.getvalue())


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, Path):
        return str(x)
    return x


def _csv_text(rows: Sequence[MatchRow], t0_ns: int) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t_s", *MatchRow._fields])
    for r in rows:
        w.writerow([f"{(r.stamp_ns - t0_ns) * 1e-9:.6f}",
                    *(f"{v:.6g}" if isinstance(v, float) else v for v in r)])
    return buf.getvalue()


def _mean_text(v: np.ndarray) -> str:
    v = np.asarray(v, dtype=np.float64)
    return f"{np.nanmean(v):.6g}" if np.isfinite(v).any() else ""


def _frames_csv(rows: Sequence[MatchRow], frames: Sequence[Frame], t0_ns: int) -> str:
    by_frame: dict[int, list[MatchRow]] = {}
    for r in rows:
        by_frame.setdefault(r.frame, []).append(r)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "stamp_ns", "t_s", "n_pred", "n_gt", "tp", "fp", "fn", "ignored",
                "position_error_m", "yaw_error_deg", "speed_error_mps"])
    for f in frames:
        fr = by_frame.get(f.index, [])
        n = Counter(r.kind for r in fr)
        tp = [r for r in fr if r.kind == "tp"]
        w.writerow([f.index, f.stamp_ns, f"{(f.stamp_ns - t0_ns) * 1e-9:.6f}", len(f.pred),
                    int(np.count_nonzero(f.gt.evaluated)), n["tp"], n["fp"], n["fn"],
                    n["ignored"], _mean_text(np.array([r.position_error_m for r in tp])),
                    _mean_text(np.degrees(np.abs([r.yaw_error_rad for r in tp]))),
                    _mean_text(np.abs(np.array([r.speed_error_mps for r in tp], dtype=float)))])
    return buf.getvalue()


def _fmt(v: Any, digits: int = 3) -> str:
    return "–" if v is None else (f"{v:.{digits}f}" if isinstance(v, float) else str(v))


def _trio(m: dict[str, Any], keys: Sequence[str], digits: int = 3) -> str:
    return " / ".join(_fmt(m[k], digits) for k in keys)


def _table_row(name: str, m: dict[str, Any]) -> str:
    pos, yaw, spd = m["position_error_m"], m["yaw_error_deg"], m["speed_error_mps"]
    pos_u, yaw_u = m["position_error_m_ungated"], m["yaw_error_deg_ungated"]
    return (f"| {name} | {_fmt(m['precision'])} | {_fmt(m['recall'])} | "
            f"{_trio(pos, ('mean', 'median', 'p95'))} | {_trio(pos_u, ('median', 'p95'))} | "
            f"{_trio(yaw, ('mean', 'median', 'p95'), 2)} | {_trio(yaw_u, ('median', 'p95'), 2)} | "
            f"{_fmt(m['size_error_m']['median'])} | {_trio(spd, ('mean', 'p95'))} |")


def render_markdown(metrics: dict[str, Any], figures: dict[str, str]) -> str:
    """report.md text: run summary, metrics table, per-vehicle table, the figures."""
    gate = metrics.get("gate_m", 2.0)
    head = ("| subset | precision | recall | pos. err. mean / median / p95 [m] | pos. err. "
            "median / p95, misses at the gate [m] | \\|Δψ\\| mean / median / p95 [deg] | "
            "\\|Δψ\\| median / p95, misses at 180° [deg] | size err. median [m] | \\|Δv\\| "
            "mean / p95 [m/s] |\n|---|---|---|---|---|---|---|---|---|")
    lines = ["# Evaluation report", "",
             f"- bag: `{metrics['inputs']['bag']}` (topic `{metrics['inputs']['topic']}`, "
             f"mode {metrics['inputs']['mode']})",
             f"- ground truth: `{metrics['inputs']['gt']}`; calibration: "
             f"`{metrics['inputs']['calibration']}`",
             f"- frames evaluated: {metrics['frames']}; id switches: {metrics['id_switches']}",
             f"- time offset uav_t0_stamp_ns = {metrics['time_offset']['uav_t0_stamp_ns']} "
             f"({metrics['time_offset']['source']})"]
    if metrics.get("stopped_at"):
        s = metrics["stopped_at"]
        lines.append(f"- **reading stopped early**: {s.get('description', s.get('reason'))}")
    if metrics.get("decode_failures"):
        lines.append(f"- frames that failed to decode: {metrics['decode_failures']}")
    if metrics.get("skipped_messages"):
        lines.append(f"- skipped messages: {metrics['skipped_messages']}")
    lines += ["", "## Metrics", "",
              f"Hungarian matching on centre distance, gate {gate:g} m. Errors are over the "
              "matches; the *misses at the gate* columns count every evaluated vehicle, a miss "
              f"at {gate:g} m (position) or 180° (yaw). Rows: the tracked states (all, near the "
              "FoV edge, inside), and the detector's own output before tracking (the tracker "
              "fuses yaw with the direction of motion, so only the detector row measures the "
              "model's heading).", "", head, _table_row("all", metrics),
              _table_row("near FoV edge", metrics["near_fov_edge"]),
              _table_row("inside", metrics["inside"])]
    if "detector" in metrics:
        lines.append(_table_row("detector, before tracking", metrics["detector"]))
    if "exact_truth" in metrics:
        lines.append(_table_row("all, exact truth.csv", metrics["exact_truth"]))
    if "road_users" in metrics:
        ru = metrics["road_users"]
        lines += ["", "## Pedestrians and cyclists", "",
                  f"The rows above are the vehicles (vehicle predictions against vehicle truth). "
                  f"Here each VRU class's predictions against its truth, gate {ru['gate_m']:g} m "
                  f"(*vru*: any VRU class). Vehicle false positives within {gate:g} m of a "
                  f"pedestrian or cyclist: {ru['vehicle_false_positives_on_vrus']} of "
                  f"{ru['vehicle_false_positives']}.", "", head]
        for name, c in ru["classes"].items():
            lines.append(_table_row(f"{name} ({c['truth_tracks']} tracks)", c))
            if "detector" in c:
                lines.append(_table_row(f"{name}, detector", c["detector"]))
    lines += ["", "## Per vehicle", "",
              "| vehicle | frames | coverage | pos. err. mean [m] | \\|Δψ\\| mean [deg] | "
              "\\|Δv\\| mean [m/s] | id switches | tracks |", "|---|---|---|---|---|---|---|---|"]
    for vid, v in metrics["per_vehicle"].items():
        lines.append(f"| {vid} | {v['frames']} | {_fmt(v['coverage'])} | "
                     f"{_fmt(v['position_error_m']['mean'])} | "
                     f"{_fmt(v['yaw_error_deg']['mean'], 2)} | "
                     f"{_fmt(v['speed_error_mps']['mean'])} | {v['id_switches']} | "
                     f"{v['track_ids']} |")
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"![{name}]({f})" for name, f in figures.items() if name != "composite"]
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, metrics: dict[str, Any], rows: Sequence[MatchRow],
                  frames: Sequence[Frame], truth: Any, vehicles: dict[int, Any], cal: Any,
                  src: Any, preds: Any, cfg: Any) -> None:
    """Write every output file of one evaluation into ``out`` (atomically, see above)."""
    out.mkdir(parents=True, exist_ok=True)
    t0 = frames[0].stamp_ns if frames else 0
    figures: dict[str, str] = {}
    if cfg.figures and frames:
        from .figures import gt_series, save_all

        tp_count = Counter(r.frame for r in rows if r.kind == "tp")
        mid = frames[len(frames) // 2].index  # most true positives, nearest the middle
        best = max(frames, key=lambda f: (tp_count[f.index], -abs(f.index - mid)))
        image = src.image_at(best.stamp_ns) if src.info.msgtype != "std_msgs/msg/String" \
            else None
        ctx = {"rows": rows, "fov": np.asarray(cal.fov_polygon_m()),
               "camera_xy": np.asarray(cal.camera_pose.position_m)[:2],
               "tracks_xy": {vid: np.column_stack([v.concat("x_m"), v.concat("y_m")])
                             for vid, v in vehicles.items()},
               "image": image, "cal": cal, "frame": best, "t0_ns": t0,
               "series": gt_series(frames, truth.in_fov), "entries": truth.entry_stamps_ns}
        figures = save_all(out, ctx, _save_fig)
    metrics["figures"] = figures
    write_bytes(out / "metrics.json",
                       json.dumps(_jsonable(metrics), indent=2, allow_nan=False).encode())
    write_bytes(out / "frames.csv", _frames_csv(rows, frames, t0).encode())
    write_bytes(out / "matches.csv", _csv_text(rows, t0).encode())
    write_bytes(out / "report.md", render_markdown(_jsonable(metrics), figures).encode())
