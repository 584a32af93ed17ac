"""One recorded run: its input files and the per-frame labelling pipeline.

A run directory (DESIGN.md "Synthetic runs", real recordings laid out the same way)::

    RUN/bag/               rosbag2 directory (or a bare .mcap) with the roadside CompressedImage
    RUN/uav_tracks.csv     UAV tracks (format: :mod:`.tracks`)
    RUN/calibration.yaml   site calibration (:mod:`roadside_perception.calibration`)
    RUN/run.json           {"scenario": S, "run": R, "uav_t0_stamp_ns": N, ...}

``run.json`` may be missing when the directory is named ``s{S}_r{R}`` and the offset is given
(``offset_ns``). The offset given to :meth:`RunInputs.load` overrides ``uav_t0_stamp_ns``.

Per frame (:class:`RunLabeller`): UAV states at the frame's header stamp
(:class:`~.align.GroundTruthInterpolator`), labels (:func:`~.labels.encode_labels`), and the
visibility decision (:func:`~.visibility.classify_frame`). Each vehicle of the UAV file is, at
every processed frame, either kept or counted under exactly one drop reason
(:data:`~.visibility.REASONS`).

Road users (the tracks file's optional ``class`` column, :mod:`.tracks`): by default only
vehicle tracks are labelled; pedestrians and cyclists get no label at all (they are in the
images, so the vehicle detector learns them as background: never a vehicle label).
``LabelConfig.road_user_classes`` labels vehicles *and* VRUs, all through the same visibility
filter (so a VRU hides a vehicle behind it and the other way round), and writes each row's
class (:attr:`FrameLabels.kept_classes`; None for a track of a file without classes). Tracks of
class ``unknown`` are never labelled.
"""

from __future__ import annotations

import json
import re
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..bag.reader import TopicInfo, open_bag
from ..calibration import load_calibration
from ..errors import DatasetError, GroundTruthError
from ..stamps import stamp_to_ns
from .align import FrameStates, GroundTruthInterpolator
from .labels import DEFAULT_SIZE_NORM_M, encode_labels, in_grid
from .smoothing import SmoothingConfig, smooth_tracks
from .tracks import TrackFormat, load_uav_tracks
from .visibility import VisibilityConfig, VisibilityResult, check_fov, classify_frame

__all__ = ["IMAGE_TOPIC", "RunInputs", "LabelConfig", "FrameLabels", "RunLabeller",
           "ImageFrame", "iter_image_frames", "image_topic_info"]

IMAGE_TOPIC = "/camera/image_raw/compressed"
_NAME = re.compile(r"^s(\d+)_r(\d+)$")


@dataclass(frozen=True)
class RunInputs:
    """Paths and identity of one run directory."""

    directory: Path
    scenario: int
    run: int
    uav_t0_stamp_ns: int
    offset_source: str  # "run.json" or "override"
    bag: Path
    tracks_csv: Path
    calibration: Path
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"s{self.scenario}_r{self.run}"

    @staticmethod
    def load(directory: str | Path, offset_ns: int | None = None) -> RunInputs:
        d = Path(directory)
        if not d.is_dir():
            raise DatasetError(f"run directory {str(d)!r} does not exist; expected a directory "
                               "with bag/, uav_tracks.csv, calibration.yaml, run.json")
        meta = _read_run_json(d, required=offset_ns is None or not _NAME.match(d.name))
        scenario = _int_field(meta, "scenario", d, _NAME.match(d.name), 1)
        run = _int_field(meta, "run", d, _NAME.match(d.name), 2)
        if offset_ns is None:
            offset, src = _int_field(meta, "uav_t0_stamp_ns", d, None, 0), "run.json"
        else:
            offset, src = int(offset_ns), "override"
        bag = d / "bag"
        if not bag.exists():
            mcaps = sorted(d.glob("*.mcap"))
            if not mcaps:
                raise DatasetError(f"{d}: no bag/ directory and no .mcap file; expected the "
                                   "roadside recording in bag/")
            bag = mcaps[0]
        for p in (d / "uav_tracks.csv", d / "calibration.yaml"):
            if not p.is_file():
                raise DatasetError(f"{d}: missing {p.name}; expected {p}")
        return RunInputs(directory=d, scenario=scenario, run=run, uav_t0_stamp_ns=offset,
                         offset_source=src, bag=bag, tracks_csv=d / "uav_tracks.csv",
                         calibration=d / "calibration.yaml", meta=meta)


def _read_run_json(d: Path, required: bool) -> dict[str, Any]:
    p = d / "run.json"
    if not p.is_file():
        if required:
            raise DatasetError(f"{d}: missing run.json; expected {{'scenario', 'run', "
                               "'uav_t0_stamp_ns'}} (or a directory named s{S}_r{R} and an "
                               "explicit --offset-ns)")
        return {}
    try:
        meta = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise DatasetError(f"{p}: cannot read run.json: {err}") from err
    if not isinstance(meta, dict):
        raise DatasetError(f"{p}: expected a JSON object, got {type(meta).__name__}")
    return meta


def _int_field(meta: dict[str, Any], key: str, d: Path, m: re.Match[str] | None,
               group: int) -> int:
    if key in meta:
        v = meta[key]
        if isinstance(v, bool) or not isinstance(v, int):
            raise DatasetError(f"{d / 'run.json'}: key {key!r}: {v!r}; expected an integer")
        return int(v)
    if m is not None:
        return int(m.group(group))
    raise DatasetError(f"{d / 'run.json'}: key {key!r} missing; expected an integer")


@dataclass(frozen=True)
class LabelConfig:
    """Everything that decides the labels of a frame."""

    track_format: TrackFormat = field(default_factory=TrackFormat)
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    visibility: VisibilityConfig = field(default_factory=VisibilityConfig)
    size_norm_m: float = DEFAULT_SIZE_NORM_M
    vehicle_ids: tuple[int, ...] | None = None  # None: all vehicles of the CSV
    road_user_classes: bool = False  # label VRUs too, with a class token (module docstring)

    @property
    def categories(self) -> tuple[str, ...]:
        """Track categories that get labels."""
        return ("vehicle", "vru") if self.road_user_classes else ("vehicle",)


@dataclass(frozen=True)
class FrameLabels:
    """One frame's ground truth: all vehicles with a state, their labels and visibility."""

    frame: int
    stamp_ns: int
    states: FrameStates
    labels: np.ndarray  # (N, 5) for every vehicle of ``states``
    visibility: VisibilityResult
    classes: tuple[str | None, ...] = ()  # road-user class per vehicle of ``states``

    @property
    def kept_ids(self) -> np.ndarray:
        return self.states.vehicle_id[self.visibility.keep]

    @property
    def kept_labels(self) -> np.ndarray:
        return self.labels[self.visibility.keep]

    @property
    def kept_classes(self) -> list[str | None]:
        return [c for c, k in zip(self.classes, self.visibility.keep, strict=True) if k]

    def drop_counts(self) -> Counter[str]:
        c = Counter(r for r in self.visibility.reason.tolist() if r)
        if self.states.outside_ids:
            c["outside_uav_time"] += len(self.states.outside_ids)
        return c


class RunLabeller:
    """Loads a run's calibration and tracks once, then labels frames by stamp."""

    def __init__(self, inputs: RunInputs, cfg: LabelConfig | None = None) -> None:
        self.inputs = inputs
        self.cfg = cfg or LabelConfig()
        self.cal = load_calibration(inputs.calibration)
        check_fov(self.cal, str(inputs.calibration))
        ids = None if self.cfg.vehicle_ids is None else list(self.cfg.vehicle_ids)
        self.tracks = load_uav_tracks(inputs.tracks_csv, self.cfg.track_format,
                                      top_view=self.cal.top_view,
                                      vehicle_ids=ids).of_category(*self.cfg.categories)
        if not self.tracks.vehicles:
            raise GroundTruthError(f"{inputs.tracks_csv}: no track of category "
                                   f"{' / '.join(self.cfg.categories)} to label")
        self.classes = self.tracks.classes
        self.vehicles, self.smoothing_report = smooth_tracks(self.tracks, self.cfg.smoothing)
        self.interp = GroundTruthInterpolator(self.vehicles, inputs.uav_t0_stamp_ns)

    def label(self, frame: int, stamp_ns: int) -> FrameLabels:
        states = self.interp.states_at(stamp_ns)
        labels = encode_labels(states.x_m, states.y_m, states.width_m, states.length_m,
                               states.yaw_rad, self.cal.grid, self.cfg.size_norm_m)
        vis = classify_frame(self.cal, states, in_grid(labels), self.cfg.visibility)
        return FrameLabels(frame=frame, stamp_ns=int(stamp_ns), states=states, labels=labels,
                           visibility=vis,
                           classes=tuple(self.classes[int(v)] for v in states.vehicle_id))

    def check_overlap(self, first_stamp_ns: int, last_stamp_ns: int) -> None:
        """GroundTruthError if no roadside stamp can fall inside the UAV time range."""
        t0, t1 = self.interp.time_range_s()
        off = self.inputs.uav_t0_stamp_ns
        a, b = (first_stamp_ns - off) * 1e-9, (last_stamp_ns - off) * 1e-9
        if b < t0 or a > t1:
            raise GroundTruthError(
                f"{self.inputs.directory}: roadside frames span UAV time [{a:.3f}, {b:.3f}] s "
                f"with uav_t0_stamp_ns={off!r} ({self.inputs.offset_source}), but the UAV "
                f"tracks in {self.inputs.tracks_csv.name} cover [{t0:.3f}, {t1:.3f}] s; "
                "expected overlapping times (check the offset)")


@dataclass(frozen=True)
class ImageFrame:
    frame: int  # index of the image on the topic, 0-based, before any stride
    stamp_ns: int  # header stamp (capture time)
    fmt: str
    data: bytes  # the compressed bytes as recorded


def image_topic_info(bag_path: Path, topic: str = IMAGE_TOPIC) -> TopicInfo:
    """Count and stamp range of the image topic (BagError if missing or of another type)."""
    with open_bag(bag_path) as bag:
        return bag.require_topic(topic, ["sensor_msgs/msg/CompressedImage"])


def iter_image_frames(bag_path: Path, topic: str = IMAGE_TOPIC,
                      stride: int = 1) -> Iterator[ImageFrame]:
    """CompressedImage frames of ``topic`` in bag order, every ``stride``-th (0, s, 2s, ...)."""
    with open_bag(bag_path) as bag:
        bag.require_topic(topic, ["sensor_msgs/msg/CompressedImage"])
        for i, m in enumerate(bag.messages([topic])):
            if i % stride:
                continue
            fmt = str(m.msg.format)
            if "jpeg" not in fmt.lower() and "jpg" not in fmt.lower():
                raise DatasetError(f"{bag_path}: topic {topic!r} message {i}: format {fmt!r}; "
                                   "expected JPEG ('jpeg'), copied without re-encoding")
            yield ImageFrame(frame=i, stamp_ns=stamp_to_ns(m.msg.header.stamp), fmt=fmt,
                             data=np.asarray(m.msg.data, dtype=np.uint8).tobytes())
