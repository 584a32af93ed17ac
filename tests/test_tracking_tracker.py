"""Tracker on noisy synthetic truth (σ = 0.3 m, 10 Hz): speed accuracy, identities through a
crossing and a dropout, life cycle, time handling, heading resolution, size smoothing."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from roadside_perception.errors import ConfigError, TrackingError
from roadside_perception.geometry import angle_diff
from roadside_perception.tracking import Track, Tracker, TrackerConfig, TrackStatus
from roadside_perception.tracking.scenarios import (
    Detection,
    Segment,
    Truth,
    noisy_detections,
    stamps_ns,
    trajectory,
)


def run(tracker: Tracker, stamps: np.ndarray, frames: list[list[Detection]]) -> list[
        list[Track]]:
    return [tracker.update(int(s), dets) for s, dets in zip(stamps, frames, strict=True)]


def confirmed(tracks: list[Track]) -> list[Track]:
    return [t for t in tracks if t.status != TrackStatus.TENTATIVE]


def straight(speed: float = 10.0, yaw: float = 0.4, duration: float = 12.0,
             stamps: np.ndarray | None = None, **kw: float) -> Truth:
    st = stamps_ns(duration) if stamps is None else stamps
    return trajectory([Segment(duration)], st, yaw0_rad=yaw, speed0_mps=speed, **kw)


@pytest.mark.parametrize("model", ["cv", "ctrv"])
def test_speed_rmse_constant_speed(model: str) -> None:
    """Speed RMSE <= 0.3 m/s after 2 s of convergence, over headings and seeds."""
    rng = np.random.default_rng(0)
    errors, speed_std, yaw_err = [], [], []
    for yaw, speed in ((0.4, 10.0), (-2.5, 6.0), (math.pi / 2, 14.0)):
        truth = straight(speed, yaw)
        tracks = run(Tracker(TrackerConfig(motion_model=model)), truth.stamp_ns,
                     [[d] for d in noisy_detections(truth, rng)])
        for i in range(20, len(tracks)):
            (t,) = confirmed(tracks[i])
            errors.append(t.speed_mps - truth.speed_mps[i])
            speed_std.append(t.speed_std_mps)
            yaw_err.append(float(angle_diff(t.yaw_rad, yaw)))
    rmse = float(np.sqrt(np.mean(np.square(errors))))
    assert rmse <= 0.3, rmse
    # yaw: detections have 3 deg noise; smoothing brings it to ~1.5 deg RMS
    assert float(np.sqrt(np.mean(np.square(yaw_err)))) < math.radians(2.5)
    assert float(np.max(np.abs(yaw_err))) < math.radians(8.0)
    # the reported 1-sigma is of the right order (white-acceleration model: conservative)
    assert 0.5 * rmse < float(np.median(speed_std)) < 3.0 * rmse


def test_variable_intervals_and_dropped_frames() -> None:
    """Jittered 10 Hz stamps with 20 % of frames dropped: dt from stamps keeps speed right."""
    rng = np.random.default_rng(1)
    base = stamps_ns(12.0)
    jitter = rng.integers(-20_000_000, 20_000_000, size=len(base))
    stamps = np.sort(base + jitter)
    keep = rng.random(len(stamps)) > 0.2
    keep[:3] = True
    stamps = stamps[keep]
    truth = straight(8.0, 1.0, stamps=stamps)
    tracks = run(Tracker(), truth.stamp_ns, [[d] for d in noisy_detections(truth, rng)])
    tail = range(len(stamps) // 4, len(stamps))
    err = [confirmed(tracks[i])[0].speed_mps - truth.speed_mps[i] for i in tail]
    assert float(np.sqrt(np.mean(np.square(err)))) <= 0.35
    assert len({t.track_id for i in tail for t in confirmed(tracks[i])}) == 1


@pytest.mark.parametrize("offset_s", [0.0, 0.25])
def test_no_id_switch_on_right_angle_crossing(offset_s: float) -> None:
    """Eastbound and northbound vehicles pass the same point (offset_s apart) without swap."""
    rng = np.random.default_rng(2)
    st = stamps_ns(8.0)
    a = trajectory([Segment(8.0)], st, x0_m=-40.0, yaw0_rad=0.0, speed0_mps=10.0)
    b = trajectory([Segment(8.0)], st, y0_m=-40.0 + 10.0 * offset_s, yaw0_rad=math.pi / 2,
                   speed0_mps=10.0)
    da, db = noisy_detections(a, rng), noisy_detections(b, rng)
    tracks = run(Tracker(), st, [[db[i], da[i]] for i in range(len(st))])
    owner: dict[int, set[str]] = {}
    for i in range(5, len(st)):
        if math.hypot(a.x_m[i] - b.x_m[i], a.y_m[i] - b.y_m[i]) < 1.5:
            continue  # at the crossing point itself "nearest vehicle" is ambiguous
        for t in confirmed(tracks[i]):
            d_a = math.hypot(t.x_m - a.x_m[i], t.y_m - a.y_m[i])
            d_b = math.hypot(t.x_m - b.x_m[i], t.y_m - b.y_m[i])
            assert min(d_a, d_b) < 1.0
            owner.setdefault(t.track_id, set()).add("a" if d_a < d_b else "b")
    assert sorted(min(v) for v in owner.values()) == ["a", "b"]
    assert all(len(v) == 1 for v in owner.values()), owner
    assert len(confirmed(tracks[-1])) == 2


def test_five_frame_dropout_keeps_id() -> None:
    rng = np.random.default_rng(3)
    truth = straight(9.0, -0.7, duration=8.0)
    dets = noisy_detections(truth, rng)
    frames = [[] if 40 <= i < 45 else [d] for i, d in enumerate(dets)]
    tracks = run(Tracker(), truth.stamp_ns, frames)
    before = confirmed(tracks[39])[0].track_id
    for i in range(40, 45):
        (t,) = tracks[i]
        assert t.status == TrackStatus.COASTING and t.track_id == before
        assert math.hypot(t.x_m - truth.x_m[i], t.y_m - truth.y_m[i]) < 1.0  # prediction
    assert tracks[44][0].pos_std_m > tracks[39][0].pos_std_m
    after = tracks[45]
    assert len(after) == 1 and after[0].track_id == before
    assert after[0].status == TrackStatus.CONFIRMED


def test_birth_confirmation_and_tentative_deletion() -> None:
    tracker = Tracker(TrackerConfig(n_confirm=3))
    det = Detection(5.0, 5.0, 1.8, 4.5, 0.0, 0.9)
    statuses = [tracker.update(k * 100_000_000, [det])[0].status for k in range(1, 4)]
    assert statuses == [TrackStatus.TENTATIVE, TrackStatus.TENTATIVE, TrackStatus.CONFIRMED]
    # a one-frame false positive is born tentative, survives one miss, dies at the second
    out = tracker.update(400_000_000, [det, Detection(-20.0, 3.0, 1.8, 4.5, 0.0, 0.5)])
    assert [t.status for t in out] == [TrackStatus.CONFIRMED, TrackStatus.TENTATIVE]
    out = tracker.update(500_000_000, [det])
    assert [t.track_id for t in out] == [1, 2]
    out = tracker.update(600_000_000, [det])
    assert [t.track_id for t in out] == [1]
    assert out[0].age == 6 and out[0].hits == 6


@pytest.mark.parametrize("rate_hz", [10.0, 20.0])
def test_deletion_after_max_coast_seconds(rate_hz: float) -> None:
    """Deletion depends on seconds since the last hit, not on a frame count."""
    tracker = Tracker(TrackerConfig(max_coast_s=0.5, n_confirm=1))
    det = Detection(0.0, 0.0, 1.8, 4.5, 0.0, 0.9)
    step = int(1e9 / rate_hz)
    tracker.update(step, [det])
    alive_s = []
    for k in range(2, int(2 * rate_hz)):
        if tracker.update(k * step, []):
            alive_s.append((k - 1) * step * 1e-9)
    assert max(alive_s) == pytest.approx(0.5, abs=1e-9)
    assert tracker.tracks() == []


def test_long_gap_deletes_before_association() -> None:
    """After a 3 s gap the old track cannot grab a detection through its inflated gate."""
    tracker = Tracker()
    det = Detection(0.0, 0.0, 1.8, 4.5, 0.0, 0.9)
    for k in range(1, 6):
        old = tracker.update(k * 100_000_000, [det])[0].track_id
    out = tracker.update(3_500_000_000, [Detection(3.0, 0.0, 1.8, 4.5, 0.0, 0.9)])
    assert len(out) == 1 and out[0].track_id != old and out[0].status == TrackStatus.TENTATIVE


def test_time_backwards_raises_or_resets() -> None:
    det = [Detection(0.0, 0.0, 1.8, 4.5, 0.0, 0.9)]
    tracker = Tracker()
    tracker.update(2_000_000_000, det)
    with pytest.raises(TrackingError, match=r"stamp_ns 1500000000 is 0\.500 s before"):
        tracker.update(1_500_000_000, det)
    with pytest.raises(TrackingError, match="repeats the previous stamp"):
        tracker.update(2_000_000_000, det)
    with pytest.raises(TrackingError, match="stamp_ns: expected a non-negative integer"):
        tracker.update(2.5e9, det)  # type: ignore[arg-type]
    assert tracker.last_stamp_ns == 2_000_000_000
    resetting = Tracker(TrackerConfig(on_time_backwards="reset"))
    first = resetting.update(2_000_000_000, det)[0].track_id
    out = resetting.update(1_000_000_000, det)
    assert len(out) == 1 and out[0].track_id == first + 1 and out[0].age == 1


@pytest.mark.parametrize(
    ("det", "match"),
    [
        (Detection(math.nan, 0.0, 1.8, 4.5, 0.0, 0.9),
         r"detections\[1\]\.x_m: expected a finite"),
        (Detection(0.0, 0.0, -1.0, 4.5, 0.0, 0.9), r"detections\[1\]: expected width_m"),
        (Detection(0.0, 0.0, 1.8, 4.5, 0.0, 1.5),
         r"detections\[1\]\.score: expected a value"),
    ],
)
def test_bad_detection_is_named(det: Detection, match: str) -> None:
    good = Detection(0.0, 0.0, 1.8, 4.5, 0.0, 0.9)
    with pytest.raises(TrackingError, match=match):
        Tracker().update(1, [good, det])


def test_heading_flips_resolved_while_moving() -> None:
    """30 % of detections flipped by π: the yaw follows the direction of motion."""
    rng = np.random.default_rng(4)
    for yaw in (0.3, 3.0, -1.7):
        truth = straight(7.0, yaw, duration=8.0)
        tracks = run(Tracker(), truth.stamp_ns,
                     [[d] for d in noisy_detections(truth, rng, flip_prob=0.3)])
        errs = [abs(angle_diff(confirmed(tracks[i])[0].yaw_rad, yaw))
                for i in range(15, len(tracks))]
        assert max(errs) < math.radians(8.0), math.degrees(max(errs))


def test_always_backwards_detector_is_corrected_by_motion() -> None:
    rng = np.random.default_rng(5)
    truth = straight(8.0, 2.2, duration=6.0)
    dets = [d._replace(yaw_rad=float(angle_diff(d.yaw_rad + math.pi, 0.0)))
            for d in noisy_detections(truth, rng)]
    tracks = run(Tracker(), truth.stamp_ns, [[d] for d in dets])
    assert abs(angle_diff(tracks[-1][0].yaw_rad, 2.2)) < math.radians(5.0)
    assert abs(angle_diff(tracks[0][0].yaw_rad, 2.2 - math.pi)) < math.radians(10.0)


def test_stationary_vehicle_keeps_yaw_despite_flips() -> None:
    rng = np.random.default_rng(6)
    truth = straight(0.0, -0.5, duration=6.0)
    dets = noisy_detections(truth, rng, flip_prob=0.4)
    dets[0] = dets[0]._replace(yaw_rad=-0.5)
    tracks = run(Tracker(), truth.stamp_ns, [[d] for d in dets])
    for frame in tracks[5:]:
        (t,) = confirmed(frame)
        assert abs(angle_diff(t.yaw_rad, -0.5)) < math.radians(8.0)
    assert float(np.sqrt(np.mean([f[0].speed_mps ** 2 for f in tracks[15:]]))) < 0.5


def test_turn_keeps_id_and_yaw_rate() -> None:
    rng = np.random.default_rng(7)
    w = 0.5
    truth = trajectory([Segment(3.0), Segment(math.pi / 2 / w, 0.0, w), Segment(3.0)],
                       stamps_ns(9.0), speed0_mps=6.0)
    tracks = run(Tracker(), truth.stamp_ns, [[d] for d in noisy_detections(truth, rng)])
    assert len({t.track_id for frame in tracks[5:] for t in confirmed(frame)}) == 1
    mid = [confirmed(tracks[i])[0].yaw_rate_rps for i in range(45, 60)]
    assert float(np.mean(mid)) == pytest.approx(w, abs=0.15)
    assert abs(angle_diff(tracks[-1][0].yaw_rad, math.pi / 2)) < math.radians(6.0)


def test_size_is_a_running_median() -> None:
    rng = np.random.default_rng(8)
    truth = straight(5.0, 0.0, duration=3.0)
    dets = noisy_detections(truth, rng, size_std_m=0.05)
    dets[15] = dets[15]._replace(length_m=12.0, width_m=0.5)  # one gross size outlier
    tracks = run(Tracker(replace(TrackerConfig(), size_window=7)), truth.stamp_ns,
                 [[d] for d in dets])
    for frame in tracks[3:]:
        assert frame[0].length_m == pytest.approx(4.5, abs=0.15)
        assert frame[0].width_m == pytest.approx(1.8, abs=0.15)


def test_low_scores_ignored_and_births_gated() -> None:
    cfg = TrackerConfig(min_score=0.2, birth_min_score=0.5)
    tracker = Tracker(cfg)
    out = tracker.update(1, [Detection(0.0, 0.0, 1.8, 4.5, 0.0, 0.1),
                             Detection(10.0, 0.0, 1.8, 4.5, 0.0, 0.4)])
    assert out == []
    out = tracker.update(2, [Detection(10.0, 0.0, 1.8, 4.5, 0.0, 0.6)])
    assert len(out) == 1 and out[0].score == pytest.approx(0.6)


def test_no_birth_next_to_a_held_track() -> None:
    """A duplicate 1 m from a confirmed track is not a new vehicle; one 2.5 m away is."""
    tracker = Tracker()
    det = Detection(0.0, 0.0, 1.8, 4.5, 0.0, 0.9)
    for k in range(1, 4):
        tracker.update(k * 100_000_000, [det])
    out = tracker.update(400_000_000, [det, det._replace(y_m=1.0), det._replace(y_m=-2.5)])
    assert [(t.track_id, t.status) for t in out] == [(1, TrackStatus.CONFIRMED),
                                                     (2, TrackStatus.TENTATIVE)]
    assert out[1].y_m == pytest.approx(-2.5)
    free = Tracker(TrackerConfig(birth_min_separation_m=0.0, birth_gate_chi2=0.0))
    for k in range(1, 4):
        free.update(k * 100_000_000, [det])
    assert len(free.update(400_000_000, [det, det._replace(y_m=1.0)])) == 2


@pytest.mark.parametrize("fusion", [True, False])
def test_motion_fusion_rejects_a_burst_of_bad_detector_yaws(fusion: bool) -> None:
    """A moving vehicle whose detections say 30° off for 6 frames, then nothing for 5 frames
    (half hidden, then missed): with motion fusion the yaw stays on the driven direction; without
    it the yaw follows the bad detections and keeps rotating while coasting."""
    rng = np.random.default_rng(8)
    yaw = 0.0
    truth = straight(10.0, yaw, duration=6.0)
    dets: list[list[Detection]] = [[d] for d in noisy_detections(truth, rng, yaw_std_rad=0.01)]
    for i in range(30, 36):
        dets[i] = [dets[i][0]._replace(yaw_rad=math.radians(-30.0))]
    for i in range(36, 41):
        dets[i] = []
    tracks = run(Tracker(TrackerConfig(motion_yaw_fusion=fusion)), truth.stamp_ns, dets)
    worst = max(abs(angle_diff(confirmed(tracks[i])[0].yaw_rad, yaw)) for i in range(30, 45))
    if fusion:
        assert worst < math.radians(6.0), math.degrees(worst)
    else:
        assert worst > math.radians(12.0), math.degrees(worst)


def test_motion_fusion_flag_is_validated() -> None:
    with pytest.raises(ConfigError, match="motion_yaw_fusion: expected a bool"):
        TrackerConfig(motion_yaw_fusion="yes")  # type: ignore[arg-type]
