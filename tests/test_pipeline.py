"""Perception pipeline with a fake detector: message content, status filter, batch == per-frame,
error propagation, JSON/SDSM of real output, and the ROS-free rule for tracking + pipeline."""

from __future__ import annotations

import ast
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from roadside_msgs_py import TrackStatus, VehicleStateArray, from_json, to_sdsm_dict
from roadside_perception.errors import ConfigError, ModelError, TrackingError
from roadside_perception.pipeline import Perception, track_to_state
from roadside_perception.tracking import Tracker, TrackerConfig
from roadside_perception.tracking.scenarios import (
    Detection,
    Segment,
    noisy_detections,
    stamps_ns,
    trajectory,
)
from roadside_perception.tracking.sensor import SensorModel

RP = Path(__file__).resolve().parents[1] / "ros2_ws/src/roadside_perception/roadside_perception"


class FakeDetector:
    """Looks up detections by the frame number stored in pixel [0, 0, 0] of the image."""

    def __init__(self, frames: list[list[Detection]]) -> None:
        self.frames = frames
        self.calls: list[int] = []

    def detect(self, images: Sequence[np.ndarray]) -> list[list[Detection]]:
        self.calls.append(len(images))
        return [self.frames[int(img[0, 0, 0])] for img in images]


def scene() -> tuple[np.ndarray, list[list[Detection]]]:
    rng = np.random.default_rng(0)
    st = stamps_ns(4.0)
    a = trajectory([Segment(4.0)], st, x0_m=-20.0, yaw0_rad=0.0, speed0_mps=8.0)
    b = trajectory([Segment(4.0)], st, y0_m=15.0, yaw0_rad=-math.pi / 2, speed0_mps=5.0)
    da, db = noisy_detections(a, rng), noisy_detections(b, rng)
    frames = [[da[i], db[i]] for i in range(len(st))]
    frames[20].append(Detection(30.0, -30.0, 1.8, 4.5, 0.0, 0.4))  # one-frame false alarm
    return st, frames


def images(n: int) -> list[np.ndarray]:
    out = []
    for i in range(n):
        img = np.zeros((4, 4, 3), np.uint8)
        img[0, 0, 0] = i
        out.append(img)
    return out


def make(frames: list[list[Detection]], **kw: Any) -> Perception:
    return Perception(FakeDetector(frames), Tracker(), "site-a", "cam0", **kw)


def test_process_returns_confirmed_and_coasting_only() -> None:
    st, frames = scene()
    p = make(frames)
    msgs = [p.process(int(s), img) for s, img in zip(st, images(len(st)), strict=True)]
    assert all(isinstance(m, VehicleStateArray) for m in msgs)
    assert [len(m.vehicles) for m in msgs[:3]] == [0, 0, 2]  # confirmed at the third hit
    assert len(msgs[20].vehicles) == 2 and len(p.last_tracks) == 2  # the false alarm is gone
    m = msgs[-1]
    assert m.header.stamp_ns == int(st[-1]) and m.header.frame_id == "intersection"
    assert (m.site_id, m.sensor_id) == ("site-a", "cam0")
    assert [v.track_id for v in m.vehicles] == [1, 2]
    east, south = m.vehicles
    assert east.speed_mps == pytest.approx(8.0, abs=0.6)
    assert abs(east.yaw_rad) < math.radians(6)
    assert south.vx_mps == pytest.approx(0.0, abs=0.6) and south.vy_mps < -4.0
    assert all(v.status == TrackStatus.CONFIRMED and v.age == len(st) for v in m.vehicles)


def test_include_tentative_and_coasting() -> None:
    st, frames = scene()
    p = make(frames, include_tentative=True)
    first = p.process_detections(int(st[0]), frames[0])
    assert [v.status for v in first.vehicles] == [TrackStatus.TENTATIVE] * 2
    for i in range(1, 10):
        p.process_detections(int(st[i]), frames[i])
    coasting = p.process_detections(int(st[10]), frames[10][:1])
    assert [v.status for v in coasting.vehicles] == [TrackStatus.CONFIRMED,
                                                     TrackStatus.COASTING]


def test_coasting_vehicle_published_only_from_min_hits() -> None:
    """``TrackerConfig.coast_publish_min_hits``: a coasting vehicle track with fewer hits is
    left out of the message (a short-lived ghost), one with enough hits is kept (occlusion);
    the tracker's tracks are the same either way; 0 (default) publishes every coasting one."""
    st, frames = scene()
    msgs = {}
    for n in (0, 8):
        p = Perception(FakeDetector(frames), Tracker(TrackerConfig(coast_publish_min_hits=n)),
                       "site-a", "cam0")
        for i in range(6):  # 6 hits each, then track 2 loses its detections
            p.process_detections(int(st[i]), frames[i])
        out = [p.process_detections(int(st[i]), frames[i][:1]) for i in range(6, 9)]
        msgs[n] = ([[v.track_id for v in m.vehicles] for m in out],
                   [t.status for t in p.last_tracks])
    assert msgs[0][0] == [[1, 2]] * 3 and msgs[8][0] == [[1]] * 3  # 6 hits < 8: not published
    assert msgs[0][1] == msgs[8][1] == [TrackStatus.CONFIRMED, TrackStatus.COASTING]
    p = Perception(FakeDetector(frames), Tracker(TrackerConfig(coast_publish_min_hits=5)),
                   "site-a", "cam0")
    for i in range(6):
        p.process_detections(int(st[i]), frames[i])
    assert [v.track_id for v in p.process_detections(int(st[6]), frames[6][:1]).vehicles] == \
        [1, 2]  # 6 hits >= 5: the coasting track is published
    with pytest.raises(ConfigError, match=r"coast_publish_min_hits: expected an integer >= 0"):
        TrackerConfig(coast_publish_min_hits=-1)


def test_batch_equals_per_frame() -> None:
    """process_batch batches detection but gives exactly the per-frame results."""
    st, frames = scene()
    imgs = images(len(st))
    per_frame = make(frames)
    expected = [per_frame.process(int(s), img) for s, img in zip(st, imgs, strict=True)]
    batched = make(frames)
    got = batched.process_batch([int(s) for s in st], imgs, batch_size=8)
    assert got == expected
    det = batched.detector
    assert isinstance(det, FakeDetector)
    assert det.calls == [8] * (len(st) // 8) + ([len(st) % 8] if len(st) % 8 else [])


def test_jpeg_decode_side_follows_detector_mode_and_switch() -> None:
    """:attr:`Perception.jpeg_min_long_side_px`: a detector that reports ``source_long_side_px``
    (the ground-plane detector's imgsz) lets callers decode JPEGs down to it, unless
    ``reduced_decode`` is off or a ground lifter needs the source pixels (two_stage)."""

    class Letterboxing(FakeDetector):
        source_long_side_px = 320

    assert make([]).jpeg_min_long_side_px is None          # a detector without the attribute
    det = Letterboxing([])
    assert Perception(det, Tracker(), "s", "c").jpeg_min_long_side_px == 320
    assert Perception(det, Tracker(), "s", "c",
                      reduced_decode=False).jpeg_min_long_side_px is None
    lifter = type("Lifter", (), {"lift": lambda self, s, raw, tracks: []})()
    assert Perception(det, Tracker(), "s", "c", lifter=lifter).jpeg_min_long_side_px is None


def test_warm_up_detects_in_several_threads_at_once() -> None:
    """warm_up(concurrent=N): the detector runs N calls at the same time (each blocks until
    N are in flight, which fails with a timeout if they ran one after another), twice per
    thread, on N threads; the tracker is left untouched."""
    import threading

    st, frames = scene()
    barrier = threading.Barrier(2, timeout=10)
    threads: list[str] = []

    class Concurrent(FakeDetector):
        def detect(self, images: Sequence[np.ndarray]) -> list[list[Detection]]:
            threads.append(threading.current_thread().name)
            barrier.wait()
            return super().detect(images)

    cfg = TrackerConfig()
    p = Perception(Concurrent(frames), Tracker(cfg, SensorModel(cfg)), "site-a", "cam0")
    p.warm_up((6, 8), batch=3, concurrent=2)
    assert len(threads) == 4 and len(set(threads)) == 2
    assert p.tracker.tracks() == [] and p.last_tracks == []


def test_warm_up_runs_every_stage_and_leaves_no_state() -> None:
    """warm_up detects in a blank image of the given shape and tracks a synthetic vehicle on a
    copy of the tracker (the field-of-view test included: its first-use import is what it is
    for); afterwards the pipeline gives exactly what a fresh one gives (ids from 1, same noise
    scale, no leftover tracks)."""
    st, frames = scene()
    shapes: list[tuple[int, ...]] = []
    region_calls: list[int] = []

    class Recording(FakeDetector):
        def detect(self, images: Sequence[np.ndarray]) -> list[list[Detection]]:
            shapes.extend(img.shape for img in images)
            return super().detect(images)

    def region(xy: np.ndarray) -> np.ndarray:
        region_calls.append(len(xy))
        return np.ones(len(xy), dtype=bool)

    def build() -> Perception:
        cfg = TrackerConfig()
        return Perception(Recording(frames), Tracker(cfg, SensorModel(cfg, region=region)),
                          "site-a", "cam0")

    warmed, fresh = build(), build()
    out = warmed.warm_up((6, 8), frames=4)
    assert shapes == [(6, 8, 3)] * 2 and region_calls  # detection ran (twice: onnxruntime
    # allocates its memory plan on the second run), the FoV test ran
    (v,) = out.vehicles                             # the synthetic vehicle, tentative included
    assert (v.x_m, v.y_m) == pytest.approx((0.0, 0.0), abs=1e-6) and v.age == 4
    assert warmed.last_tracks == [] and warmed.tracker.tracks() == []
    assert warmed.last_detections == [] and warmed.last_smoothed is None
    shapes.clear()
    warmed.warm_up((6, 8), batch=3)                  # the offline evaluation's full batch
    assert shapes == [(6, 8, 3)] * 6
    shapes.clear()
    imgs = images(len(st))
    got = [warmed.process(int(s), img) for s, img in zip(st, imgs, strict=True)]
    assert got == [fresh.process(int(s), img) for s, img in zip(st, imgs, strict=True)]
    assert [v.track_id for v in got[-1].vehicles] == [1, 2]


def test_errors_propagate() -> None:
    st, frames = scene()
    p = make(frames)
    p.process(int(st[1]), images(2)[1])
    with pytest.raises(TrackingError, match="before the previous stamp"):
        p.process(int(st[0]), images(1)[0])
    with pytest.raises(TrackingError, match="2 stamps for 3 images"):
        p.process_batch([1, 2], images(3))
    with pytest.raises(ConfigError, match="batch_size expected an integer >= 1"):
        p.process_batch([1], images(1), batch_size=0)

    class Broken:
        def detect(self, imgs: Sequence[np.ndarray]) -> list[list[Detection]]:
            return []

    with pytest.raises(ModelError, match="returned 0 detection lists for 1 images"):
        Perception(Broken(), Tracker(), "s", "c").process(1, images(1)[0])
    with pytest.raises(ConfigError, match="Perception.site_id: expected a non-empty string"):
        Perception(Broken(), Tracker(), "", "c")


def test_output_serialises_and_maps_to_sdsm() -> None:
    st, frames = scene()
    p = make(frames)
    for s, dets in zip(st, frames, strict=True):
        msg = p.process_detections(int(s), dets)
    assert from_json(msg.to_json()) == msg
    sdsm = to_sdsm_dict(msg, 42.30, -83.70)
    east = sdsm["objects"][0]["detObjCommon"]
    assert east["objectID"] == 1 and abs(east["heading"] - 7200) < 6 / 0.0125
    assert east["pos"]["offsetX"] == round(msg.vehicles[0].x_m * 10)


def test_wgs84_in_messages_and_sdsm_use_one_conversion() -> None:
    """With a geodetic origin every state carries lat/lon = wgs84_from_enu(x, y); the SDSM view
    with that origin as refPos decodes (refPos + East/North offsets) to the same lat/lon."""
    from roadside_perception.geometry import enu_from_wgs84, wgs84_from_enu

    origin = (42.30, -83.70)
    st, frames = scene()
    p, plain = make(frames, geodetic_deg=origin), make(frames)
    for s, dets in zip(st, frames, strict=True):
        msg = p.process_detections(int(s), dets)
        ref = plain.process_detections(int(s), dets)
    assert msg.vehicles and all(v.lat_deg is not None for v in msg.vehicles)
    assert all(v.lat_deg is None for v in ref.vehicles)
    for v in msg.vehicles:
        assert (v.lat_deg, v.lon_deg) == tuple(wgs84_from_enu([v.x_m, v.y_m], *origin)[0])
        back = enu_from_wgs84(v.lat_deg, v.lon_deg, *origin)[0]
        assert np.hypot(back[0] - v.x_m, back[1] - v.y_m) < 1e-6
    assert from_json(msg.to_json()) == msg
    sdsm = to_sdsm_dict(msg, *origin)
    lat0, lon0 = sdsm["refPos"]["lat"] * 1e-7, sdsm["refPos"]["long"] * 1e-7
    for v, obj in zip(msg.vehicles, sdsm["objects"], strict=True):
        off = obj["detObjCommon"]["pos"]
        ll = wgs84_from_enu([off["offsetX"] / 10, off["offsetY"] / 10], lat0, lon0)[0]
        d = enu_from_wgs84(ll[0], ll[1], v.lat_deg, v.lon_deg)[0]
        assert np.hypot(*d) < 0.08   # 0.1 m offset units, 1e-7 deg refPos: same conversion


def test_track_to_state_fields() -> None:
    st, frames = scene()
    tracker = Tracker()
    for s, dets in zip(st[:5], frames[:5], strict=True):
        tracks = tracker.update(int(s), dets)
    t = tracks[0]
    v = track_to_state(t)
    assert (v.track_id, v.x_m, v.vel_std_mps, v.pos_std_m, v.age) == (
        t.track_id, t.x_m, t.speed_std_mps, t.pos_std_m, t.age)


def test_tracking_and_pipeline_are_ros_free() -> None:
    files = [*sorted((RP / "tracking").glob("*.py")), RP / "pipeline.py"]
    assert len(files) >= 6
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                root = name.split(".")[0]
                assert root != "rclpy" and not root.endswith("_msgs"), (path.name, name)


def test_real_detection_type_is_accepted() -> None:
    """rp.detector.Detection (the contract type) feeds the tracker unchanged."""
    from roadside_perception.detector import Detection

    p = Perception(FakeDetector([]), Tracker(), "s", "c", include_tentative=True)
    msg = p.process_detections(5, [Detection(1.0, 2.0, 1.8, 4.5, 0.5, 0.7)])
    (v,) = msg.vehicles
    assert (v.x_m, v.y_m, v.yaw_rad, v.width_m, v.score) == (1.0, 2.0, 0.5, 1.8, 0.7)
