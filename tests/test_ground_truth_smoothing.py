"""Savitzky-Golay smoothing: accuracy on known motion, yaw wrap-around, short tracks, gaps."""

from __future__ import annotations

import numpy as np
import pytest
from roadside_perception.errors import ConfigError, GroundTruthError
from roadside_perception.geometry import angle_diff
from roadside_perception.ground_truth.smoothing import (
    SmoothingConfig,
    smooth_vehicle,
    window_samples,
)
from roadside_perception.ground_truth.tracks import VehicleTrack
from test_ground_truth_fakes import noisy, trajectory


def _track(tr: dict[str, np.ndarray], vid: int = 1) -> VehicleTrack:
    n = len(tr["t_s"])
    return VehicleTrack(vehicle_id=vid, source_id=str(vid), t_s=tr["t_s"], x_m=tr["x_m"],
                        y_m=tr["y_m"], yaw_rad=tr["yaw_rad"], width_m=np.full(n, 1.8),
                        length_m=np.full(n, 4.5), height_m=None, line=np.arange(n) + 2)


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def test_paper_filter_meets_accuracy_targets() -> None:
    """Done-when: 60 Hz, 5 cm / 0.5 deg noise -> speed RMSE <= 0.15 m/s, yaw RMSE <= 0.5 deg."""
    truth = trajectory(duration_s=20.0)
    veh, rep = smooth_vehicle(_track(noisy(truth, np.random.default_rng(0))))
    assert rep.dropped == () and rep.shrunk == ()
    (seg,) = veh.segments
    assert (seg.window, seg.polyorder) == (41, 2)
    speed = _rms(seg.speed_mps - truth["speed_mps"])
    yaw_deg = np.rad2deg(_rms(angle_diff(seg.yaw_rad, truth["yaw_rad"])))
    raw_speed = _rms(seg.raw_speed_mps - truth["speed_mps"])
    raw_yaw_deg = np.rad2deg(_rms(angle_diff(seg.raw_yaw_rad, truth["yaw_rad"])))
    assert speed <= 0.15, speed
    assert yaw_deg <= 0.5, yaw_deg
    assert raw_speed > 10 * speed  # raw Eq. (1) differences: ~4 m/s of noise
    assert 0.4 < raw_yaw_deg < 0.6
    assert _rms(seg.yaw_rate_rps - truth["yaw_rate_rps"]) < 0.05
    assert _rms(np.hypot(seg.vx_mps - truth["vx_mps"], seg.vy_mps - truth["vy_mps"])) < 0.15
    assert np.all((seg.yaw_rad > -np.pi) & (seg.yaw_rad <= np.pi))


def test_quadratic_motion_is_reproduced_exactly() -> None:
    t = np.arange(0, 3.0, 1 / 60)
    tr = {"t_s": t, "x_m": 1 + 2 * t + 0.5 * t**2, "y_m": 3 - t, "yaw_rad": 0.1 * t}
    (seg,) = smooth_vehicle(_track(tr))[0].segments
    assert np.allclose(seg.x_m, tr["x_m"]) and np.allclose(seg.vx_mps, 2 + t)
    assert np.allclose(seg.vy_mps, -1) and np.allclose(seg.yaw_rate_rps, 0.1)
    assert np.allclose(seg.raw_vx_mps[1:], 2 + 0.5 * (t[1:] + t[:-1]))  # backward difference


def test_yaw_crossing_pi_is_smoothed_on_the_circle() -> None:
    t = np.arange(0, 2.0, 1 / 60)
    yaw = np.pi - 0.5 + 0.5 * t  # crosses +pi at t = 1 s
    tr = {"t_s": t, "x_m": np.cos(yaw), "y_m": np.sin(yaw),
          "yaw_rad": np.asarray(angle_diff(yaw, 0.0))}
    (seg,) = smooth_vehicle(_track(tr))[0].segments
    assert np.allclose(seg.yaw_rate_rps, 0.5)
    assert np.max(np.abs(angle_diff(seg.yaw_rad, yaw))) < 1e-9
    assert np.allclose(seg.raw_yaw_rate_rps, 0.5)  # raw difference wrapped too


def test_short_tracks_shrink_refuse_or_drop() -> None:
    t = np.arange(14) / 60
    tr = _track({"t_s": t, "x_m": 2 * t, "y_m": 0 * t, "yaw_rad": 0 * t})
    veh, rep = smooth_vehicle(tr)
    assert rep.shrunk == ((1, 13),) and veh.segments[0].window == 13
    assert np.allclose(veh.segments[0].vx_mps, 2.0)
    with pytest.raises(GroundTruthError, match=r"vehicle '1' has a segment of 14 samples, "
                                               r"shorter than the smoothing window 41"):
        smooth_vehicle(tr, SmoothingConfig(short_track="refuse"), source="x.csv")
    # below min_samples (12) no speed is derived: the segment is dropped and counted
    short = _track({"t_s": t[:11], "x_m": t[:11], "y_m": t[:11], "yaw_rad": t[:11]})
    veh, rep = smooth_vehicle(short)
    assert veh.segments == () and rep.dropped == ((1, 11),)
    assert rep.to_dict()["dropped_samples"] == 11


def test_gap_splits_track_into_segments() -> None:
    t = np.concatenate([np.arange(60), np.arange(120, 200)]) / 60
    tr = _track({"t_s": t, "x_m": t, "y_m": 0 * t, "yaw_rad": 0 * t})
    veh, _ = smooth_vehicle(tr)
    assert [len(s.t_s) for s in veh.segments] == [60, 80]
    assert np.allclose(veh.concat("vx_mps"), 1.0)


@pytest.mark.parametrize("kw", [{"window": 40}, {"window": 1}, {"window": 41, "polyorder": 41},
                                {"polyorder": 0}, {"short_track": "skip"}, {"window_s": 0.0}])
def test_bad_config(kw: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        SmoothingConfig(**kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(("hz", "expected"), [(60.0, 41), (30.0, 21), (10.0, 7)])
def test_window_is_a_duration(hz: float, expected: int) -> None:
    truth = trajectory(duration_s=20.0, hz=hz)
    (seg,) = smooth_vehicle(_track(noisy(truth, np.random.default_rng(0))))[0].segments
    assert seg.window == expected
    assert window_samples(SmoothingConfig(window=41), 1 / hz) == 41  # explicit samples win


@pytest.mark.parametrize("hz", [60.0, 10.0])
def test_dropped_frames_use_true_stamps(hz: float) -> None:
    """10 % of the frames dropped at random: speed bias < 0.05 m/s (median dt alone: ~+0.4)."""
    truth = trajectory(duration_s=30.0, hz=hz)
    rng = np.random.default_rng(1)
    keep = rng.random(len(truth["t_s"])) > 0.1
    keep[[0, -1]] = True
    tr = {k: v[keep] for k, v in noisy(truth, rng).items()}
    veh, rep = smooth_vehicle(_track(tr))
    speed = veh.concat("speed_mps")
    bias = float(np.mean(speed - np.interp(veh.concat("t_s"), truth["t_s"], truth["speed_mps"])))
    assert abs(bias) < 0.05, bias
    assert rep.resampled  # the non-uniform segment was noticed


@pytest.mark.parametrize("hz", [60.0, 30.0, 10.0])
def test_isolated_pi_flip_does_not_spin_the_yaw(hz: float) -> None:
    truth = trajectory(duration_s=10.0, hz=hz)
    base = noisy(truth, np.random.default_rng(2))
    flipped = {k: v.copy() for k, v in base.items()}
    k = len(flipped["t_s"]) // 2
    flipped["yaw_rad"][k] = np.asarray(angle_diff(flipped["yaw_rad"][k] + np.pi, 0.0))
    (ref,) = smooth_vehicle(_track(base))[0].segments
    veh, rep = smooth_vehicle(_track(flipped))
    (seg,) = veh.segments
    moved = np.rad2deg(np.max(np.abs(angle_diff(seg.yaw_rad, ref.yaw_rad))))
    assert moved < 2.0, moved
    assert rep.flipped == ((1, 1),)
    assert rep.to_dict()["flipped_yaw_samples"] == 1
