"""Perception pipeline: images (or detections) -> tracker -> ``roadside_msgs_py`` messages.

One object serves the ROS node (``process`` per image callback) and the offline bag tool
(``process_batch``: detection in batches, tracking strictly in stamp order). ROS-free.

- Detector: anything with ``detect(list_of_images) -> list[list[Detection]]`` (one list per
  image), ``Detection`` having ``x_m, y_m, width_m, length_m, yaw_rad, score`` in frame F
  (``rp.detector.GroundPlaneDetector``).
- Ground lifter (``mode="two_stage"`` only): the detector returns image boxes
  (:class:`rp.box_detector.BoxDetector`) and :class:`rp.ground_lift.GroundLifter` turns each
  frame's boxes into ground detections in :meth:`Perception.process_detections`, with the yaw of
  the tracks after the previous frame; the tracker and the messages are the same in both modes.
- Tracker: :class:`rp.tracking.Tracker`; its errors (:class:`TrackingError`, e.g. a repeated or
  backwards stamp) propagate, so the caller drops the frame.
- Output: :class:`roadside_msgs_py.VehicleStateArray` with ``header = (stamp_ns, frame_id)``
  holding the confirmed and coasting tracks (plus tentative ones with
  ``include_tentative=True``), sorted by track id. Field mapping in :func:`track_to_state`.
  With the calibration's geodetic origin (``geodetic_deg``) each state also carries its WGS84
  ``lat_deg`` / ``lon_deg`` (:func:`rp.geometry.wgs84_from_enu`), and the SDSM view
  ``to_sdsm_dict(array, *calibration.geodetic_deg)`` puts the same origin in ``refPos``.
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from roadside_msgs_py import Header, TrackStatus, VehicleState, VehicleStateArray

from .detection import Detection
from .errors import ConfigError, ModelError, TrackingError
from .geometry import wgs84_from_enu
from .road_users import category
from .tracking import DetectionLike, Track, Tracker, TrackerConfig, build_tracker
from .tracking.smoothing import FixedLagSmoother

__all__ = ["MODES", "VRU_CONTINUE_SCORE", "Detector", "Perception", "build_perception",
           "track_to_state"]

MODES = ("one_stage", "two_stage")

log = logging.getLogger(__name__)


class Detector(Protocol):
    def detect(self, images: Sequence[np.ndarray]) -> Sequence[Sequence[Any]]: ...


class Lifter(Protocol):
    def lift(self, stamp_ns: int, raw: Sequence[Any],
             tracks: Sequence[Track]) -> list[DetectionLike]: ...


def track_to_state(track: Track, latlon_deg: Sequence[float] | None = None) -> VehicleState:
    """Message form of a tracker snapshot.

    ``vel_std_mps`` = ``speed_std_mps`` (1 σ of the speed), ``pos_std_m`` as is
    (``sqrt(trace(P_xy)/2)``), ``age`` in frames, ``moving`` = not stopped (the tracker's
    stopped state: speed and velocity are then 0), ``object_class`` the track's class vote;
    the score is clipped to [0, 1];
    ``latlon_deg``: the WGS84 position of (x_m, y_m), if the site has a geodetic origin.
    """
    ll = {} if latlon_deg is None else {"lat_deg": float(latlon_deg[0]),
                                        "lon_deg": float(latlon_deg[1])}
    return VehicleState(
        track_id=track.track_id, x_m=track.x_m, y_m=track.y_m, yaw_rad=track.yaw_rad,
        width_m=max(track.width_m, 0.0), length_m=max(track.length_m, 0.0),
        speed_mps=track.speed_mps, vx_mps=track.vx_mps, vy_mps=track.vy_mps,
        yaw_rate_rps=track.yaw_rate_rps, score=min(max(track.score, 0.0), 1.0),
        pos_std_m=track.pos_std_m, vel_std_mps=track.speed_std_mps, age=track.age,
        status=track.status, moving=track.moving,
        object_class=getattr(track, "object_class", "car"), **ll)


class Perception:
    """Detector + tracker + message building for one sensor of one site."""

    def __init__(self, detector: Detector, tracker: Tracker, site_id: str, sensor_id: str,
                 frame_id: str = "intersection", *, include_tentative: bool = False,
                 lifter: Lifter | None = None,
                 geodetic_deg: tuple[float, float] | None = None,
                 reduced_decode: bool = True) -> None:
        for name, value in (("site_id", site_id), ("sensor_id", sensor_id),
                            ("frame_id", frame_id)):
            if not isinstance(value, str) or not value:
                raise ConfigError(f"Perception.{name}: expected a non-empty string, "
                                  f"got {value!r}")
        self.detector = detector
        self.tracker = tracker
        self.site_id = site_id
        self.sensor_id = sensor_id
        self.frame_id = frame_id
        self.include_tentative = include_tentative
        self.lifter = lifter  # two_stage: image boxes -> ground detections
        self.geodetic_deg = geodetic_deg  # WGS84 origin of F: messages then carry lat/lon
        self.mode = "one_stage" if lifter is None else "two_stage"
        self.last_raw: list[Any] = []  # two_stage: the last frame's image boxes
        self.last_tracks: list[Track] = []  # every live track after the last frame
        self.last_detections: list[DetectionLike] = []  # the last frame's detector output
        self.last_smoothed: VehicleStateArray | None = None  # fixed-lag output of the last frame
        self._lag: FixedLagSmoother | None = None
        self.reduced_decode = reduced_decode

    @property
    def jpeg_min_long_side_px(self) -> int | None:
        """What the callers that decode this perception's JPEG frames (the detector node, the
        bag tool) pass to :func:`rp.image_decode.compressed_msg_to_bgr`: the detector's
        ``source_long_side_px`` (a ground-plane detector's ``imgsz``) with ``reduced_decode``
        in mode one_stage, so a frame at least twice that size is decoded at 1/2, 1/4 or 1/8
        scale; else None (full size: two_stage's image boxes are in source pixels)."""
        if not self.reduced_decode or self.lifter is not None:
            return None
        side = getattr(self.detector, "source_long_side_px", None)
        return None if side is None else int(side)

    def enable_fixed_lag(self, lag_s: float) -> None:
        """Also smooth with a delay of ``lag_s`` (:class:`rp.tracking.smoothing.FixedLagSmoother`):
        after each frame, :attr:`last_smoothed` holds the RTS-smoothed states of the newest frame
        at least ``lag_s`` old (its own stamp in the header), or None while there is none."""
        self._lag = FixedLagSmoother(self.tracker.config, lag_s)
        self.tracker.record_history = True
        self.tracker.history_s = self._lag.window_ns * 1e-9 + lag_s

    def reset(self) -> None:
        """Drop every track (the caller saw time jump back, e.g. a looped bag)."""
        self.tracker.reset()
        self.last_tracks = []
        self.last_smoothed = None
        if self._lag is not None:
            self.tracker.history.clear()
            self._lag = FixedLagSmoother(self.tracker.config, self._lag.lag_ns * 1e-9)
        reset = getattr(self.lifter, "reset", None)
        if callable(reset):
            reset()

    def warm_up(self, image_shape: tuple[int, int] = (480, 640),
                frames: int = 4, *, batch: int = 1, concurrent: int = 1) -> VehicleStateArray:
        """Run the per-frame path once on throwaway inputs so that the first real frame does not
        pay its first-use costs: onnxruntime's first run (buffer allocation) and modules imported
        on first use (matplotlib for the field-of-view test, ~100 ms of CPU: the live node dropped
        its second frame for it, ``benchmarks/results/quiet3``).

        Detects in ``batch`` blank (H, W) = ``image_shape`` images at once (the offline
        evaluation warms its batch size), twice in each of ``concurrent`` threads at once (its
        detection threads): onnxruntime plans a shape's memory on its first run and allocates
        the plan from the second, so its arena then holds that many runs and the detector
        keeps a network input per thread; a 200-frame pass otherwise paid ~50-100 page faults
        a frame to grow them, 0-3 after this (``benchmarks/results/quiet8``). Then it tracks
        one synthetic vehicle at
        the origin of F for ``frames`` frames on a *copy* of the tracker, and returns the message
        of the last frame (tentative tracks included), for callers that warm their own output
        path. Leaves this object untouched: tracks, track ids, noise scale and ``last_*``.
        """
        h, w = (int(v) for v in image_shape)
        blank = [np.zeros((h, w, 3), dtype=np.uint8)] * max(1, int(batch))
        runs = range(2 * max(1, int(concurrent)))
        if concurrent > 1:
            with ThreadPoolExecutor(int(concurrent), thread_name_prefix="warm-up") as pool:
                for _ in pool.map(lambda _: self.detect(blank), runs):
                    pass
        else:
            for _ in runs:
                self.detect(blank)
        tracker = copy.deepcopy(self.tracker)
        tracker.reset()
        tracker.record_history = False
        vehicle = Detection(0.0, 0.0, 1.8, 4.5, 0.0, 0.9)
        tracks: list[Track] = []
        for k in range(max(1, int(frames))):
            tracks = tracker.update(k * 100_000_000, [vehicle])
        keep, self.include_tentative = self.include_tentative, True
        try:
            return self._message((max(1, int(frames)) - 1) * 100_000_000, tracks)
        finally:
            self.include_tentative = keep

    def process(self, stamp_ns: int, image_bgr: np.ndarray) -> VehicleStateArray:
        """Detect in one (H, W, 3) uint8 BGR image, track, and return the message."""
        (dets,) = self.detect([image_bgr])
        return self.process_detections(stamp_ns, dets)

    def process_detections(self, stamp_ns: int,
                           detections: Sequence[DetectionLike]) -> VehicleStateArray:
        """Track pre-computed detections of the frame at ``stamp_ns`` (two_stage: the frame's
        image boxes, lifted to the ground here)."""
        if self.lifter is not None:
            self.last_raw = list(detections)
            detections = self.lifter.lift(int(stamp_ns), self.last_raw, self.last_tracks)
        self.last_detections = list(detections)
        self.last_tracks = self.tracker.update(stamp_ns, self.last_detections)
        if self._lag is not None:
            lagged = self._lag.push(int(stamp_ns), self.tracker.history)
            self.last_smoothed = None if lagged is None else self._message(
                lagged[0], lagged[1])  # type: ignore[arg-type]
        return self._message(int(stamp_ns), self.last_tracks)

    def process_batch(self, stamps_ns: Sequence[int], images: Sequence[np.ndarray], *,
                      batch_size: int = 8) -> list[VehicleStateArray]:
        """Detect ``images`` ``batch_size`` at a time, then track frame by frame in order.

        ``stamps_ns[i]`` is the stamp of ``images[i]``; they must increase (tracker rule).
        """
        if len(stamps_ns) != len(images):
            raise TrackingError(f"process_batch: {len(stamps_ns)} stamps for {len(images)} "
                                f"images; expected one stamp per image")
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ConfigError(f"process_batch: batch_size expected an integer >= 1, got "
                              f"{batch_size!r}")
        out: list[VehicleStateArray] = []
        for start in range(0, len(images), batch_size):
            chunk = list(images[start:start + batch_size])
            for k, dets in enumerate(self.detect(chunk)):
                out.append(self.process_detections(stamps_ns[start + k], dets))
        return out

    def detect(self, images: Sequence[np.ndarray]) -> list[list[DetectionLike]]:
        """The detector alone (no tracking): one detection list per image, checked. Touches no
        tracker state, so it may run in another thread than :meth:`process_detections` (the
        offline evaluation pipelines the two, ``rp.evaluation.offline``)."""
        result = self.detector.detect(images)
        if len(result) != len(images):
            raise ModelError(f"detector returned {len(result)} detection lists for "
                             f"{len(images)} images; expected one list per image")
        return [list(dets) for dets in result]

    @property
    def canvas_size(self) -> int | None:
        """The letterbox canvas side :meth:`detect_canvases` takes (the ground-plane detector's
        ``imgsz``) in mode one_stage, else None (the detector takes only images)."""
        if self.lifter is not None or not callable(getattr(self.detector, "detect_canvases",
                                                           None)):
            return None
        size = getattr(self.detector, "imgsz", None)
        return None if size is None else int(size)

    def detect_canvases(self, canvases: np.ndarray) -> list[list[DetectionLike]]:
        """:meth:`detect` on a (B, S, S, 3) uint8 RGB batch already letterboxed to
        :attr:`canvas_size` (``rp.model.preprocess.letterbox_into``; the offline evaluation
        decodes its JPEG frames straight into it); the same detections, no tracker state."""
        result = self.detector.detect_canvases(canvases)  # type: ignore[attr-defined]
        if len(result) != len(canvases):
            raise ModelError(f"detector returned {len(result)} detection lists for "
                             f"{len(canvases)} images; expected one list per image")
        return [list(dets) for dets in result]

    # ---- helpers --------------------------------------------------------------------------
    def _message(self, stamp_ns: int, tracks: list[Track]) -> VehicleStateArray:
        # TrackerConfig.coast_publish_min_hits: a coasting vehicle track with fewer hits is
        # not published (a ghost born from detections of several vehicles; opt-in)
        min_hits = getattr(getattr(self.tracker, "config", None), "coast_publish_min_hits", 0)
        keep = [t for t in tracks
                if (self.include_tentative or t.status != TrackStatus.TENTATIVE)
                and not (min_hits and t.status == TrackStatus.COASTING and t.hits < min_hits
                         and category(t.object_class) == "vehicle")]
        lls: list[Any] = [None] * len(keep)
        if self.geodetic_deg is not None and keep:
            lls = list(wgs84_from_enu(np.array([[t.x_m, t.y_m] for t in keep]),
                                      *self.geodetic_deg))
        return VehicleStateArray(header=Header(stamp_ns=stamp_ns, frame_id=self.frame_id),
                                 site_id=self.site_id, sensor_id=self.sensor_id,
                                 vehicles=tuple(track_to_state(t, ll)
                                                for t, ll in zip(keep, lls, strict=True)))


#: a class-head detector built by :func:`build_perception` reports VRU detections down to
#: this score (``GroundPlaneDetector(vru_conf_threshold=...)``; at most ``conf_threshold``):
#: below ``TrackerConfig.vru_birth_min_score`` they only continue a VRU track (ByteTrack's
#: low threshold; chosen on the pedestrian tuning runs, :mod:`rp.tracking.config`)
VRU_CONTINUE_SCORE = 0.15


def build_perception(checkpoint: Path, *, site_id: str, sensor_id: str,
                     frame_id: str = "intersection", device: str = "cpu",
                     conf_threshold: float = 0.25, backend: str = "auto",
                     nms_radius_m: float | None = None, num_threads: int | None = None,
                     tracker_config: TrackerConfig | None = None, mode: str = "one_stage",
                     calibration: Any = None, ground_method: str = "ray_corrected",
                     imgsz: int | None = None, two_stage_classes: str = "vehicles",
                     reduced_decode: bool = True) -> Perception:
    """The one assembly of detector + tracker shared by the detector node and the bag tool.

    ``mode="one_stage"``: the ground-plane checkpoint (``GroundPlaneDetector``). ``"two_stage"``:
    a 2-D checkpoint (``BoxDetector``, ``imgsz`` default: the checkpoint's, else 640) and a
    ``GroundLifter(calibration, ground_method)``; ``calibration`` (a loaded
    ``rp.calibration.Calibration``) is required there, ``nms_radius_m`` does not apply;
    ``two_stage_classes``: the COCO classes kept (``rp.box_detector.TWO_STAGE_CLASSES``:
    ``vehicles``, or ``road_users`` = also person -> pedestrian and bicycle).
    A ground-plane class head reports VRUs down to :data:`VRU_CONTINUE_SCORE` (the tracker
    starts VRU tracks only from ``TrackerConfig.vru_birth_min_score``).
    ``tracker_config`` defaults to ``TrackerConfig(on_time_backwards="reset")``: a looped bag or
    a camera clock jump restarts tracking instead of stopping the stream. With ``calibration``
    the tracker knows the camera's field of view and per-detection noise
    (:func:`rp.tracking.build_tracker`), and the messages carry WGS84 positions when it has a
    geodetic origin. ``reduced_decode``: see :attr:`Perception.jpeg_min_long_side_px`. torch is
    imported only here, when a model is loaded.
    """
    from .model.weights import load_checkpoint

    if mode not in MODES:
        raise ConfigError(f"mode {mode!r}: expected one of {MODES}")
    kwargs: dict[str, Any] = {"device": device, "conf_threshold": conf_threshold,
                              "backend": backend}
    if num_threads is not None:
        kwargs["num_threads"] = num_threads
    lifter = None
    if mode == "one_stage":
        from .detector import GroundPlaneDetector

        if nms_radius_m is not None:
            kwargs["nms_radius_m"] = nms_radius_m
        kwargs["vru_conf_threshold"] = min(float(conf_threshold), VRU_CONTINUE_SCORE)
        detector: Any = GroundPlaneDetector(load_checkpoint(checkpoint), **kwargs)
    else:
        from .box_detector import TWO_STAGE_CLASSES, BoxDetector
        from .ground_lift import GroundLifter

        if two_stage_classes not in TWO_STAGE_CLASSES:
            raise ConfigError(f"two_stage_classes {two_stage_classes!r}: expected one of "
                              f"{sorted(TWO_STAGE_CLASSES)}")

        if calibration is None:
            raise ConfigError("mode 'two_stage' needs the site calibration (camera pose and "
                              "homography) to put image boxes on the ground")
        lifter = GroundLifter(calibration, ground_method)
        detector = BoxDetector(load_checkpoint(checkpoint), imgsz=imgsz,
                               classes=TWO_STAGE_CLASSES[two_stage_classes], **kwargs)
    tracker = build_tracker(tracker_config or TrackerConfig(on_time_backwards="reset"),
                            calibration, grid=getattr(detector, "grid", None))
    return Perception(detector, tracker, site_id=site_id, sensor_id=sensor_id, frame_id=frame_id,
                      lifter=lifter, geodetic_deg=getattr(calibration, "geodetic_deg", None),
                      reduced_decode=reduced_decode)
