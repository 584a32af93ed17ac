"""UAV vehicle tracks: read, validate and convert to frame F.

Input format (CSV, one header row, comma separated, one row per vehicle per UAV frame)::

    t_s,vehicle_id,x_m,y_m,yaw_rad,width_m,length_m[,height_m]
    0.000000,1,-20.31,1.74,0.0123,1.85,4.60
    0.016667,1,-20.14,1.75,0.0119,1.85,4.60

- Column names are mapped with :class:`ColumnMap` (CLI: ``--columns t=time,id=track,x=X``);
  the keys are ``t, id, x, y, yaw, width, length, height, class``; ``height`` is optional
  (missing -> the visibility filter's default height by length). Extra columns are ignored.
- Road-user class (optional column ``class``): one of ``rp.road_users`` (``car``, ``truck``,
  ``bus``, ``motorcycle``, ``bicycle``, ``pedestrian``, ``unknown``), constant per track. A
  file without the column holds vehicles only (the paper's format): every track's
  :attr:`VehicleTrack.object_class` is ``None``, category ``vehicle``. Synthetic runs with
  pedestrians and cyclists write the column (``rp.synth.recorder``).
- Time (:attr:`TrackFormat.time_unit`): ``s`` (UAV clock seconds), ``ms``, or ``frame`` (UAV
  video frame number; ``t_s = frame / fps``, ``fps`` required). Time must strictly increase per
  vehicle in file order; rows of different vehicles may interleave.
- Vehicle ids: integers are kept; if any id is not an integer, ids are numbered 1, 2, ... by first
  appearance and the original string is kept in :attr:`VehicleTrack.source_id`.
- Position (:attr:`TrackFormat.position_unit`): ``m`` = frame F (x East, y North) metres, yaw
  from +x counter-clockwise; ``top_px`` = UAV top-view image pixels (u right, v down), converted
  with the calibration's :class:`~roadside_perception.geometry.TopViewTransform`; width and
  length are then in pixels too (times ``m_per_px``).
- Yaw unit: ``rad`` or ``deg``. In ``top_px`` mode the yaw is measured in the top-view image from
  +u, counter-clockwise *as seen on screen* (towards −v) by default, i.e. the front points along
  ``(du, dv) = (cos a, −sin a)``; ``top_yaw_clockwise=True`` takes the image convention
  ``atan2(dv, du)`` instead (front along ``(cos a, sin a)``). The F yaw is obtained by mapping
  the centre and a point one pixel ahead through ``TopViewTransform.to_ground`` (so the
  transform's rotation and the v flip are applied once, in geometry). Output yaw is wrapped to
  (−π, π] by :func:`~roadside_perception.geometry.wrap_angle`.

Every malformed input raises :class:`~roadside_perception.errors.GroundTruthError` naming the
file, the line and the column, the value (``!r``) and what was expected.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import GroundTruthError
from ..geometry import wrap_angle
from ..road_users import category, parse_class

__all__ = ["ColumnMap", "TrackFormat", "VehicleTrack", "UavTracks", "load_uav_tracks",
           "parse_column_map"]

_KEYS = ("t", "id", "x", "y", "yaw", "width", "length", "height", "class")


@dataclass(frozen=True)
class ColumnMap:
    """CSV column name for each field (``height`` may be ``None``: not in the file)."""

    t: str = "t_s"
    id: str = "vehicle_id"
    x: str = "x_m"
    y: str = "y_m"
    yaw: str = "yaw_rad"
    width: str = "width_m"
    length: str = "length_m"
    height: str | None = "height_m"
    height_required: bool = False  # False: a missing height column is fine
    object_class: str | None = "class"  # optional road-user class column (None: never read)

    def required(self) -> dict[str, str]:
        out = {k: getattr(self, k) for k in _KEYS[:7]}
        if self.height is not None and self.height_required:
            out["height"] = self.height
        return out


def parse_column_map(text: str, base: ColumnMap | None = None) -> ColumnMap:
    """Parse ``"t=time,id=track,x=X"`` into a :class:`ColumnMap` (unnamed keys keep defaults).

    ``height=`` with an empty name means "no height column"; naming a height column makes it
    required.
    """
    base = base or ColumnMap()
    values: dict[str, Any] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, name = item.partition("=")
        key = key.strip()
        if not sep or key not in _KEYS:
            raise GroundTruthError(
                f"column mapping item {item!r}: expected KEY=COLUMN with KEY one of {_KEYS}")
        if key in values:
            raise GroundTruthError(f"column mapping {text!r}: key {key!r} given twice")
        name = name.strip()
        if not name and key not in ("height", "class"):
            raise GroundTruthError(f"column mapping item {item!r}: empty column name")
        values["object_class" if key == "class" else key] = name or None
    if "height" in values:
        values["height_required"] = values["height"] is not None
    return ColumnMap(**{**base.__dict__, **values})


@dataclass(frozen=True)
class TrackFormat:
    """How to read a tracks CSV: column names and units."""

    columns: ColumnMap = field(default_factory=ColumnMap)
    time_unit: str = "s"  # "s" | "ms" | "frame"
    fps: float | None = None  # required for time_unit == "frame"
    position_unit: str = "m"  # "m" (frame F) | "top_px" (UAV top-view pixels)
    yaw_unit: str = "rad"  # "rad" | "deg"
    top_yaw_clockwise: bool = False  # top_px only: yaw = atan2(dv, du) instead of atan2(-dv, du)

    def __post_init__(self) -> None:
        if self.time_unit not in ("s", "ms", "frame"):
            raise GroundTruthError(f"time_unit {self.time_unit!r}: expected 's', 'ms' or 'frame'")
        if self.time_unit == "frame" and not (self.fps and self.fps > 0):
            raise GroundTruthError(f"time_unit 'frame' needs fps > 0, got fps={self.fps!r}")
        if self.position_unit not in ("m", "top_px"):
            raise GroundTruthError(
                f"position_unit {self.position_unit!r}: expected 'm' or 'top_px'")
        if self.yaw_unit not in ("rad", "deg"):
            raise GroundTruthError(f"yaw_unit {self.yaw_unit!r}: expected 'rad' or 'deg'")


@dataclass(frozen=True)
class VehicleTrack:
    """One vehicle's UAV track in frame F. Arrays are float64 of shape (n,), time ascending."""

    vehicle_id: int
    source_id: str
    t_s: np.ndarray  # UAV clock seconds, strictly increasing
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray  # wrapped to (-pi, pi]
    width_m: np.ndarray
    length_m: np.ndarray
    height_m: np.ndarray | None  # None: no height column
    line: np.ndarray  # (n,) int: CSV line number of each sample
    object_class: str | None = None  # road-user class; None: a file without a class column

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def category(self) -> str:
        """``vehicle``, ``vru`` or ``unknown`` (:func:`rp.road_users.category`); a track of a
        file without a class column is a vehicle."""
        return "vehicle" if self.object_class is None else category(self.object_class)


@dataclass(frozen=True)
class UavTracks:
    """All tracks of one CSV, keyed by (integer) vehicle id."""

    path: Path
    vehicles: dict[int, VehicleTrack]

    @property
    def ids(self) -> list[int]:
        return sorted(self.vehicles)

    @property
    def classes(self) -> dict[int, str | None]:
        """Road-user class per vehicle id (None: the file has no class column)."""
        return {vid: v.object_class for vid, v in self.vehicles.items()}

    def of_category(self, *categories: str) -> UavTracks:
        """The tracks whose :attr:`VehicleTrack.category` is one of ``categories``."""
        return UavTracks(self.path, {vid: v for vid, v in self.vehicles.items()
                                     if v.category in categories})

    def time_range_s(self) -> tuple[float, float]:
        return (min(float(v.t_s[0]) for v in self.vehicles.values()),
                max(float(v.t_s[-1]) for v in self.vehicles.values()))


def load_uav_tracks(path: str | Path, fmt: TrackFormat | None = None, top_view: Any = None,
                    vehicle_ids: list[int] | None = None) -> UavTracks:
    """Read and validate a tracks CSV (see the module docstring for the format).

    ``top_view`` (a ``TopViewTransform``) is needed for ``position_unit='top_px'``.
    ``vehicle_ids`` keeps only those vehicles; an id that is not in the file is an error.
    """
    fmt = fmt or TrackFormat()
    path = Path(path)
    if fmt.position_unit == "top_px" and top_view is None:
        raise GroundTruthError(f"{path}: positions in top-view pixels need a calibration with a "
                               "'top_view' section (TopViewTransform); none was given")
    rows, src_ids, lines, has_height, classes = _read_rows(path, fmt.columns)
    tracks = _split_vehicles(path, rows, src_ids, lines, has_height, classes)
    tracks = {vid: _convert(tr, fmt, top_view) for vid, tr in tracks.items()}
    if vehicle_ids is not None:
        unknown = sorted(set(vehicle_ids) - set(tracks))
        if unknown:
            raise GroundTruthError(f"{path}: vehicle id(s) {unknown!r} requested but not in the "
                                   f"file; expected ids from {sorted(tracks)!r}")
        tracks = {vid: tracks[vid] for vid in sorted(set(vehicle_ids))}
    return UavTracks(path=path, vehicles=tracks)


def _read_rows(path: Path, cols: ColumnMap
               ) -> tuple[np.ndarray, list[str], np.ndarray, bool, list[str] | None]:
    """Rows as float array (n, 7|8) [t, x, y, yaw, w, l, (h)], raw id strings, line numbers,
    whether there is a height column, the class per row (None: no class column)."""
    try:
        fh = path.open(newline="", encoding="utf-8")
    except OSError as err:
        raise GroundTruthError(f"cannot open UAV tracks file {str(path)!r}: {err}") from err
    with fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            raise GroundTruthError(f"{path}: empty file; expected a header row with columns "
                                   f"{list(cols.required().values())!r}")
        header = [h.strip() for h in header]
        index = _column_index(path, header, cols)
        has_height = "height" in index
        num_keys = [k for k in ("t", "x", "y", "yaw", "width", "length", "height") if k in index]
        values: list[list[float]] = []
        ids: list[str] = []
        lines: list[int] = []
        classes: list[str] | None = [] if "class" in index else None
        for row in reader:
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise GroundTruthError(
                    f"{path}:{reader.line_num}: {len(row)} fields, expected {len(header)} "
                    f"(header {header!r}); row {','.join(row)!r}")
            ids.append(row[index["id"]].strip())
            if classes is not None:
                classes.append(_road_user_class(path, reader.line_num, header[index["class"]],
                                                row[index["class"]]))
            values.append([_number(path, reader.line_num, header[index[k]], row[index[k]])
                           for k in num_keys])
            lines.append(reader.line_num)
    if not values:
        raise GroundTruthError(f"{path}: no data rows after the header; expected one row per "
                               "vehicle per UAV frame")
    return np.asarray(values, dtype=np.float64), ids, np.asarray(lines), has_height, classes


def _road_user_class(path: Path, line: int, column: str, text: str) -> str:
    try:
        return parse_class(text.strip(), f"{path}:{line}: column {column!r}").value
    except ValueError as err:
        raise GroundTruthError(str(err)) from None


def _column_index(path: Path, header: list[str], cols: ColumnMap) -> dict[str, int]:
    required = cols.required()
    missing = [name for name in required.values() if name not in header]
    if missing:
        raise GroundTruthError(f"{path}:1: missing column(s) {missing!r} in header {header!r}; "
                               f"expected columns {list(required.values())!r} (see --columns)")
    index = {k: header.index(name) for k, name in required.items()}
    if cols.height is not None and cols.height in header:
        index["height"] = header.index(cols.height)
    if cols.object_class is not None and cols.object_class in header:
        index["class"] = header.index(cols.object_class)
    return index


def _number(path: Path, line: int, column: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise GroundTruthError(f"{path}:{line}: column {column!r}: {text!r} is not a number; "
                               "expected a decimal number") from None
    if not math.isfinite(value):
        raise GroundTruthError(f"{path}:{line}: column {column!r}: {text!r} is not finite; "
                               "expected a finite number (drop the row instead of writing NaN)")
    return value


def _vehicle_ids(src_ids: list[str]) -> tuple[np.ndarray, dict[int, str]]:
    try:
        ints = [int(s) for s in src_ids]
        return np.asarray(ints, dtype=np.int64), dict(zip(ints, src_ids, strict=True))
    except ValueError:
        order: dict[str, int] = {}
        for s in src_ids:
            order.setdefault(s, len(order) + 1)
        return (np.asarray([order[s] for s in src_ids], dtype=np.int64),
                {i: s for s, i in order.items()})


def _split_vehicles(path: Path, rows: np.ndarray, src_ids: list[str], lines: np.ndarray,
                    has_height: bool, classes: list[str] | None = None
                    ) -> dict[int, VehicleTrack]:
    ids, names = _vehicle_ids(src_ids)
    for j, name in ((4, "width"), (5, "length")) + (((6, "height"),) if has_height else ()):
        bad = np.flatnonzero(rows[:, j] <= 0)
        if bad.size:
            k = int(bad[0])
            raise GroundTruthError(f"{path}:{lines[k]}: {name} {float(rows[k, j])!r} <= 0; "
                                   "expected a positive vehicle size")
    out: dict[int, VehicleTrack] = {}
    for vid in sorted(set(ids.tolist())):
        sel = np.flatnonzero(ids == vid)
        t = rows[sel, 0]
        dt = np.diff(t)
        tl = t.tolist()
        bad = np.flatnonzero(dt <= 0)
        if bad.size:
            k = int(bad[0])
            a, b = int(lines[sel[k]]), int(lines[sel[k + 1]])
            what = "duplicates the time of" if dt[k] == 0 else "goes back in time from"
            raise GroundTruthError(
                f"{path}:{b}: vehicle {names[vid]!r} time {tl[k + 1]!r} {what} line {a} "
                f"(time {tl[k]!r}); expected strictly increasing time per vehicle")
        cls = None
        if classes is not None:
            names_here = [classes[i] for i in sel]
            cls = names_here[0]
            other = next((i for i, c in zip(sel, names_here, strict=True) if c != cls), None)
            if other is not None:
                raise GroundTruthError(
                    f"{path}:{lines[other]}: vehicle {names[vid]!r} class {classes[other]!r} "
                    f"differs from its class {cls!r} at line {lines[sel[0]]}; expected one "
                    "road-user class per track")
        out[vid] = VehicleTrack(
            vehicle_id=int(vid), source_id=names[vid], t_s=t, x_m=rows[sel, 1],
            y_m=rows[sel, 2], yaw_rad=rows[sel, 3], width_m=rows[sel, 4],
            length_m=rows[sel, 5], height_m=rows[sel, 6] if has_height else None,
            line=lines[sel], object_class=cls)
    return out


def _convert(tr: VehicleTrack, fmt: TrackFormat, top_view: Any) -> VehicleTrack:
    """Units -> seconds, metres, radians in F (yaw wrapped)."""
    t = tr.t_s / 1000.0 if fmt.time_unit == "ms" else tr.t_s
    if fmt.time_unit == "frame":
        t = tr.t_s / float(fmt.fps)  # type: ignore[arg-type]
    yaw = np.deg2rad(tr.yaw_rad) if fmt.yaw_unit == "deg" else tr.yaw_rad
    x, y, w, ln, h = tr.x_m, tr.y_m, tr.width_m, tr.length_m, tr.height_m
    if fmt.position_unit == "top_px":
        uv = np.stack([x, y], axis=1)
        sign = 1.0 if fmt.top_yaw_clockwise else -1.0
        ahead = uv + np.stack([np.cos(yaw), sign * np.sin(yaw)], axis=1)
        xy = np.asarray(top_view.to_ground(uv), dtype=np.float64)
        d = np.asarray(top_view.to_ground(ahead), dtype=np.float64) - xy
        x, y, yaw = xy[:, 0], xy[:, 1], np.arctan2(d[:, 1], d[:, 0])
        scale = float(top_view.m_per_px)
        w, ln = w * scale, ln * scale
        # height is a physical size, never measured in the top view: kept as metres
    return VehicleTrack(vehicle_id=tr.vehicle_id, source_id=tr.source_id, t_s=t, x_m=x, y_m=y,
                        yaw_rad=np.asarray(wrap_angle(yaw), dtype=np.float64), width_m=w,
                        length_m=ln, height_m=h, line=tr.line, object_class=tr.object_class)
