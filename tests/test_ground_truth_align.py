"""Time alignment: UAV clock, resampling at roadside stamps, offset estimation."""

from __future__ import annotations

import numpy as np
import pytest
from roadside_perception.errors import ConfigError, GroundTruthError
from roadside_perception.geometry import angle_diff
from roadside_perception.ground_truth.align import (
    GroundObservation,
    GroundTruthInterpolator,
    OffsetSearch,
    estimate_uav_t0,
    uav_time_s,
)
from roadside_perception.ground_truth.smoothing import smooth_vehicle
from roadside_perception.ground_truth.tracks import VehicleTrack
from test_ground_truth_fakes import noisy, trajectory

T0 = 1_700_000_000_123_456_789  # realistic epoch stamp: beyond float64's exact integers


def _smoothed(tr: dict[str, np.ndarray], vid: int, length_m: float = 4.5):
    n = len(tr["t_s"])
    track = VehicleTrack(vehicle_id=vid, source_id=str(vid), t_s=tr["t_s"], x_m=tr["x_m"],
                         y_m=tr["y_m"], yaw_rad=tr["yaw_rad"], width_m=np.full(n, 1.8),
                         length_m=np.full(n, length_m), height_m=None, line=np.arange(n))
    return smooth_vehicle(track)[0]


def test_uav_time_uses_integer_subtraction() -> None:
    assert uav_time_s(T0 + 1, T0) == 1e-9
    assert uav_time_s(T0 + 2_500_000_000, T0) == 2.5
    arr = uav_time_s(np.array([T0 - 1_000_000, T0 + 3]), T0)
    assert np.allclose(arr, [-1e-3, 3e-9], rtol=0, atol=1e-15)


def test_resampling_between_uav_samples_and_outside_range() -> None:
    t = np.arange(0, 2.0, 1 / 60)
    yaw = np.pi - 0.2 + 0.4 * t / 2  # crosses pi at t = 1 s
    lin = {"t_s": t, "x_m": 3 * t, "y_m": 1 - t, "yaw_rad": np.asarray(angle_diff(yaw, 0))}
    late = {"t_s": t + 5, "x_m": 0 * t, "y_m": 0 * t, "yaw_rad": 0 * t}
    interp = GroundTruthInterpolator({1: _smoothed(lin, 1), 2: _smoothed(late, 2, 12.0)}, T0)
    fs = interp.states_at(T0 + 1_008_333_333)  # between UAV samples 60 and 61
    assert list(fs.vehicle_id) == [1] and fs.outside_ids == (2,)
    assert np.allclose(fs.x_m, 3 * 1.008333333) and np.allclose(fs.vx_mps, 3.0)
    assert np.allclose(fs.speed_mps, np.hypot(3, 1)) and np.allclose(fs.length_m, 4.5)
    assert abs(angle_diff(fs.yaw_rad[0], np.pi - 0.2 + 0.2 * 1.008333333)) < 1e-9
    assert -np.pi < fs.yaw_rad[0] <= np.pi and np.isnan(fs.height_m[0])
    before = interp.states_at(T0 - 1)
    assert len(before) == 0 and before.outside_ids == (1, 2)
    fs2 = interp.states_at(T0 + 6_000_000_000)
    assert list(fs2.vehicle_id) == [2] and fs2.length_m[0] == 12.0
    assert list(fs.subset(np.array([True])).vehicle_id) == [1]


def _observations(vehicles, offset_ns: int, rng: np.random.Generator, fps: float = 10.0,
                  n: int = 60, outlier_fraction: float = 0.2) -> list[GroundObservation]:
    interp = GroundTruthInterpolator(vehicles, offset_ns)
    obs = []
    for i in range(n):
        stamp = offset_ns + 1_000_000_000 + int(i * 1e9 / fps)
        fs = interp.states_at(stamp)
        xy = fs.xy_m + rng.normal(0, 0.3, (len(fs), 2))  # detector noise
        k = rng.binomial(len(fs) + 1, outlier_fraction)
        xy = np.concatenate([xy, rng.uniform(-30, 30, (k, 2))])  # false detections
        obs.append(GroundObservation(stamp, xy))
    return obs


def test_offset_estimation_recovers_known_offset() -> None:
    rng = np.random.default_rng(0)
    vehicles = {1: _smoothed(noisy(trajectory(8.0, x0=20, y0=-2, v0=4, v1=6), rng), 1),
                2: _smoothed(noisy(trajectory(8.0, x0=2, y0=-25, yaw0=1.57, turn=0, v0=5,
                                              v1=5), rng), 2)}
    true_ns = T0 + 1_234_567_890
    obs = _observations(vehicles, true_ns, rng)
    est = estimate_uav_t0(obs, vehicles, OffsetSearch(center_ns=T0, half_range_ns=3_000_000_000))
    assert abs(est.uav_t0_stamp_ns - true_ns) < 20_000_000, est.uav_t0_stamp_ns - true_ns
    assert est.median_distance_m < 0.6 and est.n_matched >= 0.7 * est.n_points
    i = int(np.argmin(est.coarse_costs_m))
    assert abs(int(est.coarse_offsets_ns[i]) - true_ns) <= 100_000_000
    assert est.coarse_costs_m.max() > 3.0  # wrong offsets cost clearly more


def test_offset_estimation_bad_input() -> None:
    veh = {1: _smoothed(trajectory(3.0), 1)}
    with pytest.raises(GroundTruthError, match="no observed ground points"):
        estimate_uav_t0([GroundObservation(T0, np.zeros((0, 2)))], veh, OffsetSearch(T0))
    with pytest.raises(ConfigError, match="fine_step_ns"):
        OffsetSearch(T0, coarse_step_ns=10, fine_step_ns=100)
