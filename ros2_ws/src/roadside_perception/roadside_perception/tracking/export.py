"""Track tables: replay detections through the tracker and write per-vehicle CSV (ROS-free).

:func:`replay` runs :func:`rp.tracking.build_tracker` over frames ``(stamp_ns, detections)``
(e.g. :func:`rp.detection.read_detections_csv`), optionally RTS-smoothing every track
(:mod:`.smoothing`). :func:`write_tracks_csv` writes :data:`TRACK_COLUMNS`, one row per track
and frame, sorted by ``track_id`` then ``stamp_ns``: one file, or one file per vehicle
(``track_<id>.csv``) into a directory.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from roadside_msgs_py import TrackStatus

from . import build_tracker
from .config import TrackerConfig
from .smoothing import smooth_history
from .tracker import Track

__all__ = ["TRACK_COLUMNS", "replay", "write_tracks_csv"]

TRACK_COLUMNS = ("track_id", "stamp_ns", "status", "moving", "x_m", "y_m", "vx_mps", "vy_mps",
                 "speed_mps", "speed_std_mps", "pos_std_m", "yaw_rad", "yaw_rate_rps",
                 "width_m", "length_m", "score", "age", "hits", "time_since_update_s")


def replay(frames: Iterable[tuple[int, Sequence[Any]]], config: TrackerConfig | None = None,
           calibration: Any | None = None, *, smooth: bool = False,
           include_tentative: bool = False) -> list[Track]:
    """All tracks of all frames (live, or RTS-smoothed with ``smooth``), time-ordered."""
    tracker = build_tracker(config, calibration)
    tracker.record_history = smooth
    live: list[Track] = []
    for stamp, dets in frames:
        live += [t for t in tracker.update(int(stamp), dets)
                 if include_tentative or t.status != TrackStatus.TENTATIVE]
    if not smooth:
        return live
    by_stamp = smooth_history(tracker.history, tracker.config)
    return [t for s in sorted(by_stamp) for t in by_stamp[s]]  # type: ignore[misc]


def _row(t: Track) -> list[Any]:
    out = []
    for c in TRACK_COLUMNS:
        v = getattr(t, c)
        out.append(v.value if isinstance(v, TrackStatus) else
                   int(v) if isinstance(v, bool) else v)
    return out


def write_tracks_csv(out: Path, tracks: Iterable[Track]) -> list[Path]:
    """One CSV (``out`` ending in ``.csv``) or one per vehicle in directory ``out``."""
    ordered = sorted(tracks, key=lambda t: (t.track_id, t.stamp_ns))
    out = Path(out)
    groups: dict[Path, list[Track]] = {}
    if out.suffix.lower() == ".csv":
        out.parent.mkdir(parents=True, exist_ok=True)
        groups[out] = ordered
    else:
        out.mkdir(parents=True, exist_ok=True)
        for t in ordered:
            groups.setdefault(out / f"track_{t.track_id}.csv", []).append(t)
    for path, rows in groups.items():
        with open(path, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(TRACK_COLUMNS)
            w.writerows(_row(t) for t in rows)
    return list(groups)
