"""Savitzky-Golay smoothing: accuracy on known motion, yaw wrap-around, short tracks, gaps."""

from __future__ import annotations

import numpy as np
import pytest
from roadside_perception.errors import ConfigError, GroundTruthError
from roadside_perception.geometry import angle_diff
from roadside_perception.ground_truth.smoothing import SmoothingConfig, smooth_vehicle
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
    t = np.arange(10) / 60
    tr = _track({"t_s": t, "x_m": 2 * t, "y_m": 0 * t, "yaw_rad": 0 * t})
    veh, rep = smooth_vehicle(tr)
    assert rep.shrunk == ((1, 9),) and veh.segments[0].window == 9
    assert np.allclose(veh.segments[0].vx_mps, 2.0)
    with pytest.raises(GroundTruthError, match=r"vehicle '1' has a segment of 10 samples, "
                                               r"shorter than the smoothing window 41"):
        smooth_vehicle(tr, SmoothingConfig(short_track="refuse"), source="x.csv")
    tiny = _track({"t_s": t[:2], "x_m": t[:2], "y_m": t[:2], "yaw_rad": t[:2]})
    veh, rep = smooth_vehicle(tiny)
    assert veh.segments == () and rep.dropped == ((1, 2),)


def test_gap_splits_track_into_segments() -> None:
    t = np.concatenate([np.arange(60), np.arange(120, 200)]) / 60
    tr = _track({"t_s": t, "x_m": t, "y_m": 0 * t, "yaw_rad": 0 * t})
    veh, _ = smooth_vehicle(tr)
    assert [len(s.t_s) for s in veh.segments] == [60, 80]
    assert np.allclose(veh.concat("vx_mps"), 1.0)


@pytest.mark.parametrize("kw", [{"window": 40}, {"window": 1}, {"polyorder": 41},
                                {"polyorder": 0}, {"short_track": "skip"}])
def test_bad_config(kw: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        SmoothingConfig(**kw)  # type: ignore[arg-type]
