"""Issue 15: the heading Kalman filter [yaw, yaw rate] and the IMM's coordinated-turn mode."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from roadside_perception.errors import ConfigError
from roadside_perception.geometry import angle_diff
from roadside_perception.tracking import Tracker, TrackerConfig
from roadside_perception.tracking.heading import DetectorYawNoise, HeadingFilter, YawProbe
from roadside_perception.tracking.motion import (
    coordinated_turn,
    imm_transition_matrix,
    make_motion_filter,
)
from roadside_perception.tracking.scenarios import (
    Segment,
    VehicleTruth,
    score_tracking,
    stamps_ns,
    traffic_detections,
    trajectory,
)

CT_MODES = ("stationary", "cv", "ca", "ct")


# ---- coordinated turn ---------------------------------------------------------------------------

@pytest.mark.parametrize("omega", [0.5, -0.3, 1e-7, 0.0])
def test_coordinated_turn_jacobian_matches_central_differences(omega: float) -> None:
    x = np.array([1.0, 2.0, 5.0, -3.0, 0.2, 0.1, omega])
    _, J = coordinated_turn(x, 0.1)
    num = np.zeros((7, 7))
    for i in range(7):
        e = np.zeros(7)
        e[i] = 1e-6
        num[:, i] = (coordinated_turn(x + e, 0.1)[0] - coordinated_turn(x - e, 0.1)[0]) / 2e-6
    np.testing.assert_allclose(J, num, atol=1e-7)


def test_coordinated_turn_stays_on_the_circle() -> None:
    # 6 m/s heading East, turning left at 0.5 rad/s: centre (0, 12), radius 12
    x = np.array([0.0, 0.0, 6.0, 0.0, 0.0, 3.0, 0.5])
    for _ in range(30):
        x, _ = coordinated_turn(x, 0.1)
    assert x[:2] == pytest.approx([12 * math.sin(1.5), 12 * (1 - math.cos(1.5))], abs=1e-9)
    assert math.hypot(x[2], x[3]) == pytest.approx(6.0)
    # the acceleration is the centripetal one: 3 m/s^2 toward the centre
    assert x[4:6] == pytest.approx(3.0 * (np.array([0.0, 12.0]) - x[:2]) / 12.0, abs=1e-9)


def test_transition_matrix_with_four_modes_gates_the_standstill() -> None:
    M = imm_transition_matrix(0.1, (5.0, 4.0, 2.0, 3.0))
    np.testing.assert_allclose(M.sum(axis=1), 1.0)
    fast = imm_transition_matrix(0.1, (5.0, 4.0, 2.0, 3.0), speed_mps=8.0, entry_speed_mps=1.0)
    np.testing.assert_allclose(fast.sum(axis=1), 1.0)
    assert fast[3, 0] < 1e-6 < M[3, 0]  # a turning car at 8 m/s does not stop
    # what a fast ct mode may not give to "stationary" goes to cv and ca evenly
    assert fast[3, 1] - M[3, 1] == pytest.approx(fast[3, 2] - M[3, 2], rel=1e-6)
    # three modes: as before (the share goes to the one other moving mode)
    M3 = imm_transition_matrix(0.1, (5.0, 4.0, 2.0), speed_mps=8.0, entry_speed_mps=1.0)
    assert M3[1, 2] == pytest.approx(1 - M3[1, 1] - M3[1, 0])


def _circle_track(filt: Any, steps: int, rng: np.random.Generator, std: float) -> list[float]:
    """Signed velocity-direction error (rad) of a filter fed a 6 m/s, 0.5 rad/s circle."""
    errs = []
    for k in range(1, steps):
        t = 0.1 * k
        z = np.array([12 * math.sin(0.5 * t), 12 * (1 - math.cos(0.5 * t))])
        filt.predict(0.1)
        filt.update(z + rng.normal(0.0, std, 2))
        v = filt.velocity_mps
        errs.append(float(angle_diff(math.atan2(v[1], v[0]), 0.5 * t)))
    return errs


def test_ct_mode_removes_the_velocity_lag_in_a_steady_turn() -> None:
    """A CV/CA IMM's velocity trails a turn; with the ct mode it points along the path."""
    lags = {}
    for name, modes in (("imm3", ("stationary", "cv", "ca")), ("imm4", CT_MODES)):
        cfg = TrackerConfig(imm_modes=modes)
        f: Any = make_motion_filter(cfg, np.zeros(2), 0.0)
        errs = _circle_track(f, 200, np.random.default_rng(1), 0.05)
        lags[name] = float(np.mean(errs[100:]))  # the last 10 s
        if name == "imm4":
            assert f.mode_probabilities[3] > 0.5  # it knows it turns
            assert f.imm.filters[3].x[6, 0] == pytest.approx(0.5, abs=0.05)  # its ω
            assert f.turn_rate_rps == pytest.approx(f.mode_probabilities[3] * 0.5, abs=0.05)
            assert f.yaw_rate_rps is None  # the tracker keeps its own yaw rate
    assert lags["imm3"] < -0.02  # the velocity lags (more than 1 degree)
    assert abs(lags["imm4"]) < 0.3 * abs(lags["imm3"])


# ---- heading filter -----------------------------------------------------------------------------

def test_heading_filter_follows_a_turn_without_lag() -> None:
    rng = np.random.default_rng(0)
    hf = HeadingFilter(0.0, 0.05, 0.5)
    errs = []
    for k in range(1, 200):
        psi = 0.5 * 0.1 * k
        hf.predict(0.1, 0.15)
        hf.update_yaw(psi + rng.normal(0.0, 0.05), psi, 0.05, 2.0)
        errs.append(float(angle_diff(hf.yaw_rad, psi)))
    assert abs(np.mean(errs[50:])) < math.radians(0.3)  # no lag
    assert hf.yaw_rate_rps == pytest.approx(0.5, abs=0.05)


def test_heading_filter_models_the_velocity_lag() -> None:
    """Fed only a motion heading that trails the yaw by 0.4 s, it still finds the yaw."""
    for lag, bias_max in ((0.4, math.radians(0.5)), (0.0, None)):
        hf = HeadingFilter(0.0, 0.05, 0.5)
        errs = []
        for k in range(1, 200):
            t = 0.1 * k
            hf.predict(0.1, 0.15)
            hf.update_heading(0.5 * (t - 0.4), 0.02, lag)
            errs.append(float(angle_diff(hf.yaw_rad, 0.5 * t)))
        bias = float(np.mean(errs[100:]))
        if bias_max is None:
            assert bias == pytest.approx(-0.2, abs=0.01)  # without the model: ω τ behind
        else:
            assert abs(bias) < bias_max


def test_heading_filter_huber_bounds_one_outlier_and_flip_keeps_the_rate() -> None:
    moved = {}
    for huber in (0.0, 2.0):
        hf = HeadingFilter(0.0, 0.05, 0.5)
        for _ in range(30):
            hf.predict(0.1, 0.15)
            hf.update_yaw(0.0, 0.0, 0.05, huber)
        hf.predict(0.1, 0.15)
        hf.update_yaw(math.radians(60), 0.0, 0.05, huber)  # one 60-degree outlier
        moved[huber] = math.degrees(abs(hf.yaw_rad))
    assert moved[2.0] < 0.35 * moved[0.0]
    hf.kf.x[1, 0] = 0.3
    yaw = hf.yaw_rad
    hf.flip()
    assert angle_diff(hf.yaw_rad, yaw + math.pi) == pytest.approx(0.0, abs=1e-12)
    assert hf.yaw_rate_rps == 0.3
    flipped = hf.yaw_rad
    hf.predict(0.1, 0.15, standing=True)  # a standing vehicle does not turn
    assert hf.yaw_rate_rps == 0.0 and hf.yaw_rad == flipped


def test_tracker_heading_filter_beats_the_smoothing_in_a_turn() -> None:
    """A 90-degree R = 12 m turn at 6 m/s, detections with 3-degree white yaw noise: the yaw
    of the heading filter has a smaller error tail than the exponential smoothing's."""
    w = 6.0 / 12.0
    st = stamps_ns(9.2, 10.0)
    tr = trajectory([Segment(3.0), Segment(math.pi / 2 / w, 0.0, w), Segment(3.0)], st,
                    speed0_mps=6.0)
    vehicles = [VehicleTruth(1, tr, np.ones(len(st), dtype=bool))]
    p95 = {}
    for seed in range(3):
        dets = traffic_detections(st, vehicles, np.random.default_rng(seed), pos_std_m=0.3)
        for hf in (False, True):
            # the filter's structure with R known (this detector's 3 degrees), without the
            # rate measurement: a 9 s clip gives the online noise estimate too few residuals
            trk = Tracker(TrackerConfig(heading_filter=hf, det_yaw_std_rad=0.05,
                                        det_yaw_noise_adapt=False,
                                        heading_rate_from_motion=False))
            outs = [trk.update(int(s), d) for s, d in zip(st, dets, strict=True)]
            p95.setdefault(hf, []).append(score_tracking(st, vehicles, outs)["heading_p95_deg"])
    assert np.mean(p95[True]) < 0.8 * np.mean(p95[False])


def test_heading_filter_rate_measurement_sets_the_yaw_rate() -> None:
    hf = HeadingFilter(0.0, 0.05, 0.5)
    for _ in range(30):
        hf.predict(0.1, 0.15)
        hf.update_rate(0.4, 0.02)
    assert hf.yaw_rate_rps == pytest.approx(0.4, abs=0.01)
    assert hf.yaw_rad > 0.5  # ψ integrates the rate


def _straight_passes(yaw_noise: np.ndarray, rng: np.random.Generator, est: DetectorYawNoise,
                     speed: float = 8.0, n_per_pass: int = 60) -> None:
    """Vehicles driving straight at ``speed`` (10 Hz, 0.3 m position noise), detector yaw =
    heading + ``yaw_noise`` (consumed in order), each pass its own track probe."""
    k = 0
    for p in range(len(yaw_noise) // n_per_pass):
        heading = 0.7 * p
        probe = YawProbe()
        for i in range(n_per_pass):
            t = 100.0 * p + 0.1 * i
            x = speed * 0.1 * i * math.cos(heading) + rng.normal(0, 0.3)
            y = speed * 0.1 * i * math.sin(heading) + rng.normal(0, 0.3)
            est.observe(probe, t, x, y, heading + yaw_noise[k] + math.pi * (i % 7 == 0), 0.1)
            k += 1


def _estimator(prior: float = 0.12, prior_samples: float = 50.0) -> DetectorYawNoise:
    c = TrackerConfig()
    return DetectorYawNoise(prior, prior_samples, c.det_yaw_noise_memory,
                            c.det_yaw_probe_window_s, c.det_yaw_probe_min_speed_mps,
                            c.det_yaw_probe_max_turn_rps, c.yaw_gate_rad)


def test_detector_yaw_noise_learns_a_white_detector() -> None:
    rng = np.random.default_rng(1)
    est = _estimator()
    assert est.effective_std_rad == pytest.approx(0.12)  # the prior before any residual
    _straight_passes(rng.normal(0.0, math.radians(3.0), 3000), rng, est)
    assert est.samples > 1000  # π flips aligned, not lost
    assert est.rho < 0.1
    assert est.effective_std_rad == pytest.approx(math.radians(3.0), rel=0.15)


def test_detector_yaw_noise_inflates_a_correlated_detector() -> None:
    """AR(1) yaw errors, ρ = 0.7 per frame, marginal σ 3°: the same marginal spread as the
    white detector, but worth fewer independent samples: σ √((1 + ρ)/(1 − ρ)) ≈ 2.4 σ."""
    rng = np.random.default_rng(2)
    sigma, rho = math.radians(3.0), 0.7
    e = np.zeros(3000)
    for i in range(1, len(e)):
        e[i] = rho * e[i - 1] + rng.normal(0.0, sigma * math.sqrt(1 - rho * rho))
    est = _estimator(prior=0.05)
    _straight_passes(e, rng, est)
    assert est.rho == pytest.approx(rho, abs=0.12)
    assert est.effective_std_rad == pytest.approx(sigma * math.sqrt((1 + rho) / (1 - rho)),
                                                  rel=0.25)
    assert est.effective_std_rad > 1.8 * sigma


def test_detector_yaw_noise_skips_slow_and_turning_tracks() -> None:
    est = _estimator()
    probe = YawProbe()
    for i in range(100):  # a slow vehicle (2 m/s): its chord is too short to be a reference
        est.observe(probe, 0.1 * i, 0.2 * i, 0.0, 0.3, 0.1)
    probe = YawProbe()
    for i in range(100):  # an R = 12 m turn at 8 m/s, the yaw off its path by 0.3 rad
        a = 8.0 / 12.0 * 0.1 * i
        est.observe(probe, 100.0 + 0.1 * i, 12.0 * math.sin(a), 12.0 * (1 - math.cos(a)),
                    a + 0.3, 0.1)
    assert est.samples == 0 and est.effective_std_rad == pytest.approx(0.12)


def test_tracker_learns_the_detectors_yaw_noise() -> None:
    """The default tracker on straight traffic with a white 3° detector: its estimate
    leaves the prior (the bundled model's 0.12 rad) for the detector's own noise."""
    st = stamps_ns(60.0, 10.0)
    vehicles = []
    for i in range(6):
        tr = trajectory([Segment(60.0)], st, x0_m=-240.0 + 40.0 * i, y0_m=3.5 * (i % 2),
                        speed0_mps=8.0)
        vehicles.append(VehicleTruth(i + 1, tr, np.ones(len(st), dtype=bool)))
    dets = traffic_detections(st, vehicles, np.random.default_rng(3), pos_std_m=0.3)
    trk = Tracker(TrackerConfig())
    for s, d in zip(st, dets, strict=True):
        trk.update(int(s), d)
    est = trk.yaw_noise["vehicle"]
    assert est.samples > 500
    assert est.effective_std_rad == pytest.approx(math.radians(3.0), rel=0.2)
    fixed = Tracker(TrackerConfig(det_yaw_noise_adapt=False))
    fixed.update(int(st[0]), dets[0])
    assert fixed.yaw_noise == {}


def test_velocity_turn_rate_of_the_imm_manoeuvre_mode() -> None:
    """On a circle (R = 12 m, 6 m/s, exact positions) the ca mode's (v × a)/|v|² is ~v/R;
    filters without an acceleration give None."""
    cfg = TrackerConfig()
    f: Any = make_motion_filter(cfg, np.array([12.0, 0.0]), 0.0)
    w = 0.5
    for k in range(1, 80):
        f.predict(0.1)
        a = w * 0.1 * k
        f.update(np.array([12.0 * math.cos(a), 12.0 * math.sin(a)]))
    rate, std = f.velocity_turn_rate()
    # a Cartesian CA follows the turning centripetal acceleration with a lag, and the
    # mixing pulls it toward cv's a = 0: 0.43 rad/s here; the sign and magnitude hold
    assert rate == pytest.approx(w, rel=0.2) and 0 < std < 0.5
    f.update(np.array([12.0, 5.0]))  # ... and it is the state's: it moves with an update
    assert f.velocity_turn_rate()[0] != rate
    assert make_motion_filter(TrackerConfig(motion_model="cv"), np.zeros(2),
                              0.0).velocity_turn_rate() is None


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"imm_modes": ("cv", "stationary")}, "imm_modes: expected a subset"),
        ({"imm_modes": ("stationary", "ca")}, "imm_modes: expected a subset"),
        ({"imm_modes": ("stationary", "cv", "turn")}, "imm_modes: expected a subset"),
        ({"imm_initial_probs": (0.1, 0.9)}, "imm_initial_probs: expected 5 numbers"),
        ({"imm_modes": ("stationary", "ca")}, "with 'stationary' and at least one smooth mode"),
        ({"imm_modes": ("nca", "ca")}, "with 'stationary' and at least one smooth mode"),
        ({"imm_modes": ("stationary", "ca", "nca")}, "imm_modes: expected a subset"),
        ({"nca_jerk_std_mps3": 0.0}, "nca_jerk_std_mps3: expected > 0"),
        ({"heading_filter": 1}, "heading_filter: expected a bool"),
        ({"det_yaw_std_rad": 0.0}, "det_yaw_std_rad: expected > 0"),
        ({"motion_heading_lag_s": -0.1}, "motion_heading_lag_s: expected >= 0"),
        ({"det_yaw_noise_adapt": 1}, "det_yaw_noise_adapt: expected a bool"),
        ({"heading_rate_from_motion": "yes"}, "heading_rate_from_motion: expected a bool"),
        ({"det_yaw_noise_memory": 0.0}, "det_yaw_noise_memory: expected > 0"),
        ({"det_yaw_probe_window_s": -1.0}, "det_yaw_probe_window_s: expected > 0"),
    ],
)
def test_heading_config_validation(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        TrackerConfig(**kwargs)


def test_three_initial_probabilities_mean_no_ct() -> None:
    # the older forms (stationary, cv, ca[, ct]): nca weighs as cv (both are smooth modes)
    assert TrackerConfig(imm_initial_probs=(0.1, 0.8, 0.1)).imm_initial_probs == (
        0.1, 0.8, 0.8, 0.1, 0.0)
    assert TrackerConfig(imm_initial_probs=(0.1, 0.7, 0.1, 0.1)).imm_initial_probs == (
        0.1, 0.7, 0.7, 0.1, 0.1)
    f: Any = make_motion_filter(TrackerConfig(imm_modes=CT_MODES,
                                              imm_initial_probs=(0.1, 0.8, 0.1)),
                                np.zeros(2), 0.0)
    assert f.mode_probabilities[3] < 1e-5
