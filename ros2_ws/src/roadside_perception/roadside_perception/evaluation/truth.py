"""Ground truth at the roadside frames, with the *same* rules as the training labels.

The UAV tracks are loaded, Savitzky–Golay smoothed and resampled at each frame stamp by
:mod:`roadside_perception.ground_truth` (``load_uav_tracks`` -> ``smooth_tracks`` ->
``GroundTruthInterpolator.states_at``); each vehicle is then classified by
``visibility.classify_frame`` (FoV, detector grid, outline, occlusion). Vehicles that would not
get a training label are *don't care* (``Objects.evaluated = False``, see :mod:`.matching`).

Road users: a tracks file with a ``class`` column (:mod:`rp.ground_truth.tracks`) holds
vehicles and vulnerable road users (pedestrians, cyclists). :func:`load_truth_report` gives the
vehicles only (so the vehicle figures are computed exactly as on a vehicle-only file), and
:func:`load_road_user_truth` both, smoothed apart; for the per-class figures the VRUs are
classified together with the vehicles (a car hides the pedestrian behind it).
``truth.csv`` rows of pedestrians / cyclists are left out of :func:`exact_truth_frames`.

Near the FoV edge (``near_edge``): a ground-truth vehicle is flagged when its frame lies within
``edge_time_s`` of the start or end of a run of consecutive frames in which its centre is inside
the FoV (its FoV entry / exit), or when its centre is within ``edge_distance_m`` of the FoV
polygon border. A prediction is flagged when its centre is within ``edge_distance_m`` of the
border or outside the FoV.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError, EvaluationError
from ..ground_truth.align import FrameStates, GroundTruthInterpolator
from ..ground_truth.labels import encode_labels, in_grid
from ..ground_truth.smoothing import SmoothedVehicle, SmoothingReport, smooth_tracks
from ..ground_truth.tracks import load_uav_tracks
from ..ground_truth.visibility import VisibilityConfig, classify_frame
from ..road_users import category
from .matching import Objects

__all__ = ["EdgeConfig", "TruthFrames", "RoadUserTruth", "load_truth", "load_truth_report",
           "load_road_user_truth", "truth_frames",
           "distance_to_border_m",
           "flag_entry_exit", "exact_truth_frames", "read_truth_csv", "truth_visible",
           "MIN_VISIBLE_FRACTION"]


@dataclass(frozen=True)
class EdgeConfig:
    """What counts as "near the FoV edge" (see the module docstring)."""

    edge_time_s: float = 1.0
    edge_distance_m: float = 2.0

    def __post_init__(self) -> None:
        if self.edge_time_s < 0 or self.edge_distance_m < 0:
            raise ConfigError(f"EdgeConfig edge_time_s={self.edge_time_s!r}, edge_distance_m="
                              f"{self.edge_distance_m!r}: expected >= 0")


@dataclass(frozen=True)
class TruthFrames:
    """Ground truth per frame plus what the figures need."""

    objects: list[Objects]  # one per stamp, all vehicles with a state (don't-care included)
    in_fov: list[NDArray[np.bool_]]  # per frame, centre inside the FoV
    reasons: list[NDArray[np.object_]]  # per frame, visibility drop reason ("" = kept)
    entry_stamps_ns: dict[int, list[int]]  # FoV entry frames per vehicle


def load_truth(uav_csv: Path) -> dict[int, SmoothedVehicle]:
    """UAV CSV -> smoothed vehicles (the training pipeline's own functions)."""
    return load_truth_report(uav_csv)[0]


def load_truth_report(uav_csv: Path) -> tuple[dict[int, SmoothedVehicle], SmoothingReport]:
    """:func:`load_truth` and the smoother's report (``metrics.json`` ``truth_smoothing``);
    vehicles only (module docstring)."""
    t = load_road_user_truth(uav_csv)
    return t.vehicles, t.report


@dataclass(frozen=True)
class RoadUserTruth:
    """Smoothed ground truth of one tracks file, split by category."""

    vehicles: dict[int, SmoothedVehicle]
    vrus: dict[int, SmoothedVehicle]     # pedestrians and cyclists (empty without classes)
    classes: dict[int, str | None]       # road-user class per track id (None: no class column)
    report: SmoothingReport              # the vehicles'
    vru_report: SmoothingReport


def load_road_user_truth(uav_csv: Path) -> RoadUserTruth:
    """Vehicles and VRUs of ``uav_csv``, each smoothed by the training pipeline's functions;
    EvaluationError when no vehicle track survives."""
    tracks = load_uav_tracks(uav_csv)
    vehicles, report = smooth_tracks(tracks.of_category("vehicle"))
    if not vehicles:
        raise EvaluationError(f"{str(uav_csv)!r}: no vehicle track survived smoothing; expected "
                              "at least one track with >= 12 samples")
    vrus, vru_report = smooth_tracks(tracks.of_category("vru"))
    return RoadUserTruth(vehicles, vrus, tracks.classes, report, vru_report)


def distance_to_border_m(xy_m: np.ndarray, poly: np.ndarray) -> NDArray[np.float64]:
    """(N,) distance of each point to the closest edge of the closed polygon ``poly``."""
    p = np.asarray(xy_m, dtype=np.float64).reshape(-1, 1, 2)
    a = np.asarray(poly, dtype=np.float64)
    b = np.roll(a, -1, axis=0)
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=1), 1e-12), 0, 1)
    closest = a + t[..., None] * ab
    return np.asarray(np.linalg.norm(p - closest, axis=2).min(axis=1), dtype=np.float64)


def flag_entry_exit(stamps_ns: np.ndarray, inside: np.ndarray, edge_time_s: float
                    ) -> tuple[NDArray[np.bool_], list[int]]:
    """For one vehicle's time-ordered frames: near an entry/exit of a run of ``inside``.

    A run that starts at the vehicle's first frame (already inside when the recording or its
    track starts) has no entry; one that ends at its last frame has no exit. Returns the (F,)
    flags and the stamp of every entry (first frame of each run that has one).
    """
    flags = np.zeros(len(inside), dtype=bool)
    entries: list[int] = []
    edge_ns = int(round(edge_time_s * 1e9))
    i = 0
    while i < len(inside):
        if not inside[i]:
            i += 1
            continue
        j = i
        while j + 1 < len(inside) and inside[j + 1]:
            j += 1
        start, end = int(stamps_ns[i]), int(stamps_ns[j])
        run = stamps_ns[i:j + 1]
        entry, exit_ = i > 0, j < len(inside) - 1
        flags[i:j + 1] = (entry & (run - start < edge_ns)) | (exit_ & (end - run < edge_ns))
        if entry:
            entries.append(start)
        i = j + 1
    return flags, entries


def _objects(states: FrameStates, keep: np.ndarray, near: np.ndarray) -> Objects:
    return Objects.build(states.vehicle_id, states.xy_m, states.yaw_rad, states.width_m,
                         states.length_m, states.speed_mps, keep, near)


def truth_frames(vehicles: dict[int, SmoothedVehicle], cal: object, uav_t0_stamp_ns: int,
                 stamps_ns: Sequence[int], edge: EdgeConfig | None = None,
                 visibility: VisibilityConfig | None = None) -> TruthFrames:
    """Ground truth at every stamp (see the module docstring)."""
    edge = edge or EdgeConfig()
    interp = GroundTruthInterpolator(vehicles, uav_t0_stamp_ns)
    poly = np.asarray(cal.fov_polygon_m())  # type: ignore[attr-defined]
    grid = cal.grid  # type: ignore[attr-defined]
    states, results = [], []
    for s in stamps_ns:
        st = interp.states_at(int(s))
        grid_ok = in_grid(encode_labels(st.x_m, st.y_m, st.width_m, st.length_m, st.yaw_rad,
                                        grid))
        states.append(st)
        results.append(classify_frame(cal, st, grid_ok, visibility))
    # entry / exit flags per vehicle over its frames
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    near_time = [np.zeros(len(st), dtype=bool) for st in states]
    entries: dict[int, list[int]] = {}
    for vid in vehicles:
        idx = [(f, int(np.flatnonzero(st.vehicle_id == vid)[0])) for f, st in enumerate(states)
               if np.any(st.vehicle_id == vid)]
        if not idx:
            continue
        inside = np.array([results[f].in_fov[k] for f, k in idx], dtype=bool)
        flags, entries[vid] = flag_entry_exit(stamps[[f for f, _ in idx]], inside,
                                              edge.edge_time_s)
        for (f, k), flag in zip(idx, flags, strict=True):
            near_time[f][k] = flag
    objects = []
    for st, res, nt in zip(states, results, near_time, strict=True):
        near = nt | (res.in_fov & (distance_to_border_m(st.xy_m, poly) < edge.edge_distance_m)
                     if len(st) else nt)
        objects.append(_objects(st, res.keep, near))
    return TruthFrames(objects, [r.in_fov for r in results], [r.reason for r in results],
                       entries)


MIN_VISIBLE_FRACTION = 0.5  # renderer's visible share of a vehicle for it to count as seen


def read_truth_csv(truth_csv: Path) -> dict[int, list[dict[str, str]]]:
    """A synthetic run's ``truth.csv`` (written by :mod:`rp.synth.recorder`) as rows per
    ``stamp_ns``, in file order; EvaluationError naming the file when unreadable."""
    by_stamp: dict[int, list[dict[str, str]]] = {}
    try:
        with open(truth_csv, newline="") as f:
            for row in csv.DictReader(f):
                by_stamp.setdefault(int(row["stamp_ns"]), []).append(row)
    except (OSError, KeyError, ValueError) as err:
        raise EvaluationError(f"{str(truth_csv)!r}: unreadable truth.csv (column stamp_ns): "
                              f"{err!r}") from err
    return by_stamp


def truth_visible(rows: Sequence[dict[str, str]], grid: Any = None,
                  min_visible_fraction: float = MIN_VISIBLE_FRACTION) -> NDArray[np.bool_]:
    """The one "visible truth" rule for ``truth.csv`` rows: ``in_fov``, ``visible_fraction >=
    min_visible_fraction`` and, with ``grid`` (a ``GridBounds``), the centre inside it."""
    vis = np.array([r["in_fov"].strip().lower() in ("1", "true") for r in rows], dtype=bool)
    if rows:
        vis &= np.array([float(r["visible_fraction"]) for r in rows]) >= min_visible_fraction
        if grid is not None:
            xy = np.array([[float(r["x_m"]), float(r["y_m"])] for r in rows])
            vis &= np.asarray(grid.contains(xy), dtype=bool)
    return vis


def exact_truth_frames(truth_csv: Path, stamps_ns: Sequence[int], grid: Any = None,
                       min_visible_fraction: float = MIN_VISIBLE_FRACTION) -> list[Objects]:
    """Objects per stamp from a synthetic run's ``truth.csv`` (renderer's exact states).

    Evaluated = :func:`truth_visible`; frames of the bag without rows get no ground truth;
    pedestrians and cyclists (class ``pedestrian`` / ``bicycle``) are left out.
    """
    by_stamp = read_truth_csv(truth_csv)
    out = []
    for s in stamps_ns:
        rows = [r for r in by_stamp.get(int(s), []) if category(r.get("class") or "") != "vru"]

        def col(k: str, rows: list[dict[str, str]] = rows) -> list[float]:
            return [float(r[k]) for r in rows]

        xy = np.column_stack([col("x_m"), col("y_m")]) if rows else np.zeros((0, 2))
        out.append(Objects.build([int(r["vehicle_id"]) for r in rows], xy,
                                 col("yaw_rad"), col("width_m"), col("length_m"),
                                 col("speed_mps"), truth_visible(rows, grid,
                                                                 min_visible_fraction)))
    return out
