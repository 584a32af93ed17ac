"""The detector's output value, kept free of torch so trackers, evaluation and tests can use it."""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any, NamedTuple

from .errors import TrackingError

__all__ = ["DETECTION_CSV_COLUMNS", "Detection", "read_detections_csv", "write_detections_csv"]


class Detection(NamedTuple):
    """One road-user footprint in frame F (x East, y North; yaw CCW from +x, in (−π, π]).

    ``object_class``: an :class:`roadside_msgs_py.ObjectClass` value (``rp.road_users``); the
    vehicle-only head names its detections ``car`` / ``truck`` by footprint length.
    ``class_score``: the class head's probability of that class (1.0 without a class head).
    """

    x_m: float
    y_m: float
    width_m: float
    length_m: float
    yaw_rad: float
    score: float
    object_class: str = "car"
    class_score: float = 1.0


# ---------------------------------------------------------------------------- detection CSV
#: Columns of a detection CSV (one row per detection; a row with only ``stamp_ns`` is a frame
#: without detections, so that misses and empty frames replay as they happened).
DETECTION_CSV_COLUMNS = ("stamp_ns", "x_m", "y_m", "width_m", "length_m", "yaw_rad", "score")


def read_detections_csv(path: str | Path) -> list[tuple[int, list[Detection]]]:
    """Frames ``(stamp_ns, detections)`` of a detection CSV, in increasing stamp order.

    Format (header row required, extra columns ignored): ``stamp_ns`` integer nanoseconds, the
    detection in frame F (x East, y North, metres; yaw CCW from East, radians; ``score`` in
    [0, 1]). Rows of one frame share ``stamp_ns``; a row whose other fields are all empty
    declares a frame without detections. Bad input: :class:`TrackingError` naming the file,
    line and column.
    """
    frames: dict[int, list[Detection]] = {}
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            missing = [c for c in DETECTION_CSV_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise TrackingError(f"{str(path)!r}: missing column(s) {missing}; expected a "
                                    f"header with {list(DETECTION_CSV_COLUMNS)}")
            for row in reader:
                line = reader.line_num
                stamp = _cell(row, "stamp_ns", path, line, int)
                if stamp < 0:
                    raise TrackingError(f"{str(path)}:{line}: stamp_ns {stamp!r}: expected "
                                        "integer nanoseconds >= 0")
                dets = frames.setdefault(stamp, [])
                if all(not (row.get(c) or "").strip() for c in DETECTION_CSV_COLUMNS[1:]):
                    continue
                det = Detection(*(_cell(row, c, path, line, float)
                                  for c in DETECTION_CSV_COLUMNS[1:]))
                if det.width_m < 0 or det.length_m < 0 or not 0.0 <= det.score <= 1.0:
                    raise TrackingError(f"{str(path)}:{line}: expected width_m, length_m >= 0 "
                                        f"and score in [0, 1], got {det.width_m!r}, "
                                        f"{det.length_m!r}, {det.score!r}")
                dets.append(det)
    except OSError as err:
        raise TrackingError(f"{str(path)!r}: cannot read the detection CSV: {err}") from err
    return sorted(frames.items())


def write_detections_csv(path: str | Path,
                         frames: Iterable[tuple[int, Iterable[Detection]]]) -> None:
    """Write frames in the :func:`read_detections_csv` format (empty frames included)."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(DETECTION_CSV_COLUMNS)
        for stamp, dets in frames:
            rows = [[int(stamp), *(repr(float(getattr(d, c)))
                                   for c in DETECTION_CSV_COLUMNS[1:])] for d in dets]
            w.writerows(rows or [[int(stamp), "", "", "", "", "", ""]])


def _cell(row: dict[str, str], col: str, path: Path, line: int, kind: type) -> Any:
    text = (row.get(col) or "").strip()
    try:
        value = kind(text)
    except ValueError:
        raise TrackingError(f"{str(path)}:{line}: column {col!r}: expected "
                            f"{'an integer' if kind is int else 'a number'}, got {text!r}"
                            ) from None
    if kind is float and not math.isfinite(value):
        raise TrackingError(f"{str(path)}:{line}: column {col!r}: expected a finite number, "
                            f"got {text!r}")
    return value
