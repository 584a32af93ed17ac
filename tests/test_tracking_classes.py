"""Tracking per road-user class: categories never associate, VRU motion model and gates,
pedestrian heading from motion, class vote, bad classes named."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from roadside_msgs_py import ObjectClass
from roadside_perception.detection import Detection
from roadside_perception.errors import ConfigError, TrackingError
from roadside_perception.tracking import Tracker, TrackerConfig
from roadside_perception.tracking.association import associate_pairwise

STEP_NS = 100_000_000  # 10 Hz


def car(x: float, y: float = 0.0, score: float = 0.9, cls: str = "car") -> Detection:
    return Detection(x, y, 1.8, 4.5, 0.0, score, object_class=cls)


def ped(x: float, y: float, yaw: float = 0.0, score: float = 0.8,
        cls: str = "pedestrian") -> Detection:
    return Detection(x, y, 0.5, 0.5, yaw, score, object_class=cls)


def test_association_mask_forbids_pairs() -> None:
    pred = np.array([[0.0, 0.0], [5.0, 0.0]])
    P = np.repeat(np.eye(2)[None] * 0.1, 2, axis=0)
    det = np.array([[0.1, 0.0], [5.1, 0.0]])
    R = np.repeat(np.eye(2)[None] * 0.1, 2, axis=0)
    assert associate_pairwise(pred, P, det, R, 9.21).matches == [(0, 0), (1, 1)]
    allowed = np.array([[False, True], [True, True]])
    out = associate_pairwise(pred, P, det, R, 9.21, allowed)
    assert out.matches == [(1, 1)] and out.unmatched_tracks == [0]
    # one gate per track: track 1's gate is too tight for its detection
    out = associate_pairwise(pred, P, det, R, np.array([9.21, 0.01]))
    assert out.matches == [(0, 0)]


def test_vehicle_track_never_takes_a_pedestrian_detection() -> None:
    """A car is missed for a frame while a pedestrian stands 1.2 m beside it (inside the
    car's gate, outside its footprint): the car coasts, the pedestrian gets its own track."""
    tracker = Tracker(TrackerConfig(motion_model="cv"))
    for k in range(6):
        tracker.update(k * STEP_NS, [car(0.5 * k)])
    car_id = tracker.tracks()[0].track_id
    out = tracker.update(6 * STEP_NS, [ped(3.0, 1.2)])
    by_id = {t.track_id: t for t in out}
    assert by_id[car_id].status == "coasting" and by_id[car_id].object_class == "car"
    assert abs(by_id[car_id].y_m) < 0.05   # not pulled toward the pedestrian
    born = [t for t in out if t.track_id != car_id]
    assert len(born) == 1 and born[0].object_class == ObjectClass.PEDESTRIAN
    # the same with the class ignored (everyone a car): the car track takes the detection
    tracker = Tracker(TrackerConfig(motion_model="cv"))
    for k in range(6):
        tracker.update(k * STEP_NS, [car(0.5 * k)])
    out = tracker.update(6 * STEP_NS, [ped(3.0, 1.2, cls="car")])
    assert len(out) == 1 and out[0].status == "confirmed" and out[0].y_m > 0.1


def test_no_pedestrian_born_inside_a_cars_footprint() -> None:
    tracker = Tracker(TrackerConfig(motion_model="cv"))
    for k in range(5):
        tracker.update(k * STEP_NS, [car(0.0)])
    out = tracker.update(5 * STEP_NS, [car(0.0), ped(1.5, 0.3)])
    assert [t.object_class for t in out] == ["car"]


def test_pedestrians_side_by_side_are_two_tracks() -> None:
    tracker = Tracker(TrackerConfig())
    for k in range(8):
        y = -5.0 + 0.14 * k
        out = tracker.update(k * STEP_NS, [ped(0.0, y), ped(0.6, y)])
    assert len(out) == 2 and {t.status for t in out} == {"confirmed"}
    # a third person joins 0.7 m beside them: born (a car there would be an outlier of a car)
    out = tracker.update(8 * STEP_NS, [ped(0.0, -3.88), ped(0.6, -3.88), ped(1.3, -3.88)])
    assert len(out) == 3
    tracker = Tracker(TrackerConfig())
    for k in range(8):
        out = tracker.update(k * STEP_NS, [car(0.0, -5.0 + 0.14 * k)])
    out = tracker.update(8 * STEP_NS, [car(0.0, -3.88), car(1.0, -3.88)])
    assert len(out) == 1


def test_pedestrian_speed_and_walking_direction() -> None:
    """1.4 m/s walk North-East with 0.1 m noise and a random footprint yaw: after 2 s the
    speed is within 0.3 m/s and the yaw is the walking direction."""
    rng = np.random.default_rng(3)
    tracker = Tracker(TrackerConfig())
    heading = math.radians(40.0)
    speeds, yaws = [], []
    for k in range(60):
        t = 0.1 * k
        x, y = 1.4 * t * math.cos(heading), 1.4 * t * math.sin(heading)
        det = ped(x + rng.normal(0, 0.1), y + rng.normal(0, 0.1), rng.uniform(-math.pi, math.pi))
        out = tracker.update(k * STEP_NS, [det])
        if k >= 20:
            speeds.append(out[0].speed_mps)
            yaws.append(out[0].yaw_rad)
    assert len(tracker.tracks()) == 1
    assert np.median(np.abs(np.array(speeds) - 1.4)) < 0.3
    assert np.max(np.abs(np.array(yaws) - heading)) < math.radians(25)
    assert tracker.tracks()[0].moving


def test_walker_speed_is_steadier_with_the_vru_acceleration_default() -> None:
    """A 1.3 m/s walk with 0.25 m detection noise at 5 Hz: the default VRU acceleration
    intensity (0.2 m/s²) gives a smaller speed-error median than the former 0.5, and the
    walker's stop is still reported within 3 s (about 2 s; 0.5: about 1.5 s)."""
    def run(cfg: TrackerConfig) -> tuple[float, float]:
        rng = np.random.default_rng(11)
        tracker = Tracker(cfg)
        errs, stopped_at = [], math.inf
        for k in range(150):   # 20 s walking, then 10 s standing
            t = 0.2 * k
            x = 1.3 * min(t, 20.0)
            out = tracker.update(k * 2 * STEP_NS, [ped(x + rng.normal(0, 0.25),
                                                       2.0 + rng.normal(0, 0.25))])
            if 5.0 <= t < 20.0:
                errs.append(abs(out[0].speed_mps - 1.3))
            if t >= 20.0 and not out[0].moving and stopped_at == math.inf:
                stopped_at = t - 20.0
        return float(np.median(errs)), stopped_at

    err, stop_s = run(TrackerConfig())
    err_05, _ = run(TrackerConfig(vru_accel_std_mps2=0.5))
    assert TrackerConfig().vru_accel_std_mps2 < 0.5
    assert err < 0.8 * err_05
    assert stop_s <= 3.0


def test_standing_pedestrian_is_stopped() -> None:
    rng = np.random.default_rng(4)
    tracker = Tracker(TrackerConfig())
    for k in range(40):
        out = tracker.update(k * STEP_NS, [ped(rng.normal(0, 0.05), 3.0 + rng.normal(0, 0.05))])
    assert out[0].moving is False and out[0].speed_mps == 0.0


def test_vru_config_and_class_vote() -> None:
    cfg = TrackerConfig()
    vru = cfg.for_vru()
    assert vru.motion_model == "cv" and vru.accel_std_mps2 == cfg.vru_accel_std_mps2
    # a cyclist keeps a larger acceleration intensity than a walker (tuning runs)
    assert cfg.for_vru("bicycle").accel_std_mps2 == cfg.vru_bicycle_accel_std_mps2 > \
        cfg.for_vru("pedestrian").accel_std_mps2 == cfg.vru_accel_std_mps2
    assert cfg.for_vru(ObjectClass.BICYCLE) == cfg.for_vru("bicycle")
    assert vru.birth_min_separation_m == cfg.vru_birth_min_separation_m < 1.0
    tracker = Tracker(cfg)
    for k in range(10):
        tracker.update(k * STEP_NS, [car(0.8 * k, cls="truck" if k % 3 else "car")])
    assert tracker.tracks()[0].object_class == ObjectClass.TRUCK
    tracker = Tracker(cfg)
    for k in range(6):   # a cyclist seen once as a pedestrian stays a cyclist (same category)
        tracker.update(k * STEP_NS, [ped(0.5 * k, 0.0, cls="pedestrian" if k == 2 else "bicycle")])
    assert [t.object_class for t in tracker.tracks()] == ["bicycle"]
    assert tracker._tracks[0].cfg.accel_std_mps2 == cfg.vru_bicycle_accel_std_mps2


def test_cyclists_have_their_own_settings() -> None:
    """A track born as a bicycle (and a bicycle detection's birth) runs with the
    ``vru_bicycle_*`` fields, a pedestrian's with the ``vru_*`` ones."""
    cfg = TrackerConfig(vru_bicycle_gate_chi2=20.0, vru_bicycle_init_speed_std_mps=5.0,
                        vru_bicycle_birth_min_separation_m=1.2, vru_bicycle_birth_min_score=0.3,
                        vru_bicycle_stop_enter_speed_mps=0.5, vru_bicycle_stop_exit_speed_mps=0.9)
    bike, walker = cfg.for_vru("bicycle"), cfg.for_vru("pedestrian")
    assert (bike.gate_chi2, bike.init_speed_std_mps, bike.birth_min_separation_m,
            bike.birth_min_score, bike.stop_enter_speed_mps, bike.stop_exit_speed_mps) == \
        (20.0, 5.0, 1.2, 0.3, 0.5, 0.9)
    assert (walker.gate_chi2, walker.init_speed_std_mps, walker.birth_min_separation_m,
            walker.birth_min_score, walker.stop_enter_speed_mps, walker.stop_exit_speed_mps) == \
        (cfg.vru_gate_chi2, cfg.vru_init_speed_std_mps, cfg.vru_birth_min_separation_m,
         cfg.vru_birth_min_score, cfg.vru_stop_enter_speed_mps, cfg.vru_stop_exit_speed_mps)
    # births: a 0.4 cyclist starts a track, a 0.4 pedestrian only continues one
    tracker = Tracker(cfg)
    tracker.update(0, [ped(0.0, 0.0, score=0.4, cls="bicycle"), ped(10.0, 0.0, score=0.4)])
    assert [t.cfg.birth_min_score for t in tracker._tracks] == [0.3]
    assert tracker._tracks[0].cfg.gate_chi2 == 20.0
    # births beside a held cyclist: within its 1.2 m a second bicycle detection is its outlier;
    # a pedestrian's own 0.4 m separation lets a walker 0.8 m from it be born
    tracker = Tracker(replace(cfg, n_confirm=1))  # confirmed at birth: held at once
    tracker.update(0, [ped(0.0, 0.0, cls="bicycle")])
    tracker.update(STEP_NS, [ped(0.0, 0.0, cls="bicycle"), ped(0.0, 0.8, cls="bicycle")])
    assert len(tracker._tracks) == 1
    tracker.update(2 * STEP_NS, [ped(0.0, 0.0, cls="bicycle"), ped(0.0, 0.8)])
    assert sorted(t.category for t in tracker._tracks) == ["vru", "vru"]
    # the default: a cyclist needs a surer detection to start than a walker (tuning runs)
    tracker = Tracker(TrackerConfig())
    tracker.update(0, [ped(0.0, 0.0, score=0.6, cls="bicycle"), ped(10.0, 0.0, score=0.6)])
    assert [t.category for t in tracker._tracks] == ["vru"] and \
        tracker._tracks[0].class_votes.keys() == {"pedestrian"}
    with pytest.raises(ConfigError, match="vru_bicycle_stop_exit_speed_mps 0.1: expected > "
                                          "vru_bicycle_stop_enter_speed_mps 0.15"):
        TrackerConfig(vru_bicycle_stop_exit_speed_mps=0.1)


def test_bad_class_is_named() -> None:
    with pytest.raises(TrackingError, match=r"detections\[1\]\.object_class: expected one of"):
        Tracker().update(0, [car(0.0), ped(5.0, 5.0, cls="horse")])


def test_vehicle_evaluation_leaves_vrus_out() -> None:
    """bag_tool eval's vehicle matching sees the vehicles only (truth is vehicles)."""
    from roadside_msgs_py import Header, TrackStatus, VehicleState, VehicleStateArray
    from roadside_perception.evaluation.offline import detections_to_objects, states_to_objects

    def state(i: int, cls: str) -> VehicleState:
        return VehicleState(i, float(i), 0.0, 0.0, 1.8, 4.5, 0.0, 0.0, 0.0, 0.0, 0.9, 0.3, 0.2,
                            3, TrackStatus.CONFIRMED, object_class=cls)

    arr = VehicleStateArray(Header(1, "intersection"), "s", "c",
                            (state(1, "car"), state(2, "pedestrian"), state(3, "truck"),
                             state(4, "bicycle")))
    assert states_to_objects(arr).ids.tolist() == [1, 3]
    dets = [car(0.0), ped(5.0, 5.0), car(9.0, cls="bus")]
    assert len(detections_to_objects(dets).xy_m) == 2


def test_pedestrian_noise_never_changes_the_vehicle_tracks() -> None:
    """The online R scale (``meas_adapt_gain``) is estimated per category: pedestrians with a
    noisy detector walking far from a car leave the car's track exactly as without them (one
    scale for all made the pedestrians' innovations inflate the car's R)."""
    rng = np.random.default_rng(3)
    car_dets = [car(1.0 * k + rng.normal(0, 0.05), rng.normal(0, 0.05)) for k in range(40)]
    ped_dets = [[ped(-20 + 0.12 * k + rng.normal(0, 0.6), 15 + rng.normal(0, 0.6)),
                 ped(-25 + rng.normal(0, 0.6), -15 + 0.12 * k + rng.normal(0, 0.6))]
                for k in range(40)]
    alone, mixed = Tracker(TrackerConfig()), Tracker(TrackerConfig())
    assert alone.config.meas_adapt_gain > 0
    for k in range(40):
        a = alone.update(k * STEP_NS, [car_dets[k]])
        m = [t for t in mixed.update(k * STEP_NS, [car_dets[k], *ped_dets[k]])
             if t.object_class == "car"]
        assert [(t.x_m, t.y_m, t.vx_mps, t.vy_mps, t.pos_std_m) for t in a] == \
            [(t.x_m, t.y_m, t.vx_mps, t.vy_mps, t.pos_std_m) for t in m]
    assert mixed.noise_scales["vru"] != pytest.approx(mixed.noise_scales["vehicle"], abs=0.05)
    assert mixed.noise_scale == alone.noise_scale


def test_low_score_vru_detection_continues_a_track_but_never_starts_one() -> None:
    """``vru_birth_min_score``: a pedestrian detection below it is offered only to the VRU
    tracks that the others left unmatched (ByteTrack's second association) and starts no
    track; with 0 every detection is treated alike."""
    cfg = TrackerConfig(vru_birth_min_score=0.3)
    tracker = Tracker(cfg)
    for k in range(5):
        tracker.update(k * STEP_NS, [ped(0.12 * k, 0.0, score=0.8)])
    (track,) = tracker.tracks()
    # a confident detection 0.25 m off and a weak one on the prediction: the confident one
    # is taken, the weak one is dropped (no birth)
    out = tracker.update(5 * STEP_NS, [ped(0.6, 0.25, score=0.8), ped(0.6, 0.0, score=0.1)])
    assert len(out) == 1 and out[0].status == "confirmed" and out[0].y_m > 0.05
    # only weak detections: they keep the track confirmed ...
    for k in range(6, 9):
        out = tracker.update(k * STEP_NS, [ped(0.12 * k, 0.0, score=0.1)])
        assert [t.status for t in out] == ["confirmed"]
    # ... but a weak detection elsewhere starts nothing, a confident one does
    out = tracker.update(9 * STEP_NS, [ped(1.08, 0.0, score=0.1), ped(8.0, 8.0, score=0.1)])
    assert len(out) == 1
    out = tracker.update(10 * STEP_NS, [ped(1.2, 0.0, score=0.1), ped(8.0, 8.0, score=0.5)])
    assert len(out) == 2
    # vehicles are untouched by the VRU threshold: a weak car detection starts a car track
    out = tracker.update(11 * STEP_NS, [car(-10.0, 0.0, score=0.1)])
    assert any(t.object_class == "car" for t in out)


def test_faint_static_vru_detections_start_no_track_by_default() -> None:
    """The defaults (ByteTrack's two thresholds for VRUs, ``vru_birth_min_score`` 0.5): a faint
    detection standing at one place (a signal pole seen as a pedestrian, score 0.3) starts no
    pedestrian track in 3 s; a walker whose first detections are confident keeps its track
    through faint ones; with 0 the faint pole is a confirmed pedestrian."""
    def run(cfg: TrackerConfig) -> list[list[str]]:
        rng = np.random.default_rng(5)
        tracker = Tracker(cfg)
        out = []
        for k in range(30):
            walker_score = 0.8 if k < 5 else 0.2
            dets = [ped(-9.2 + rng.normal(0, 0.1), 9.2 + rng.normal(0, 0.1), score=0.3),
                    ped(0.13 * k, 3.0, score=walker_score)]
            out.append([f"{t.status}@{round(t.x_m)}" for t in tracker.update(k * STEP_NS, dets)
                        if t.status != "tentative"])
        return out

    assert TrackerConfig().vru_birth_min_score == pytest.approx(0.5)
    got = run(TrackerConfig())
    assert all(not any(s.endswith("@-9") for s in frame) for frame in got)   # no pole track
    assert all(any(s.startswith("confirmed@") and not s.endswith("@-9") for s in frame)
               for frame in got[5:])                                         # the walker
    assert any(s.endswith("@-9") for s in run(TrackerConfig(vru_birth_min_score=0.0))[-1])
