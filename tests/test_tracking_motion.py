"""Motion filters: the factory's matrices, Q consistency under split intervals, CTRV transition,
speed uncertainty from P, association and heading helpers, configuration validation."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from roadside_perception.errors import ConfigError
from roadside_perception.geometry import angle_diff
from roadside_perception.tracking import TrackerConfig, make_motion_filter
from roadside_perception.tracking.association import associate, mahalanobis_sq
from roadside_perception.tracking.heading import align_to, is_moving, resolve_yaw
from roadside_perception.tracking.motion import _ctrv_fx, cv_transition

CFG = TrackerConfig(motion_model="cv")


def test_cv_factory_matrices() -> None:
    f: Any = make_motion_filter(CFG, np.array([3.0, -4.0]), 0.0)
    kf = f.kf
    np.testing.assert_array_equal(kf.H, [[1, 0, 0, 0], [0, 1, 0, 0]])
    np.testing.assert_allclose(kf.R, 0.09 * np.eye(2))
    np.testing.assert_allclose(np.diag(kf.P), [0.09, 0.09, 64.0, 64.0])
    np.testing.assert_allclose(f.xy_m, [3.0, -4.0])
    F, Q = cv_transition(0.1, 2.0)
    np.testing.assert_allclose(F[0, 2], 0.1)
    np.testing.assert_allclose(Q[0, 0], 4.0 * 0.1**3 / 3)
    np.testing.assert_allclose(Q[0, 2], 4.0 * 0.1**2 / 2)
    np.testing.assert_allclose(Q[2, 2], 4.0 * 0.1)
    assert Q[0, 1] == 0.0 and Q[0, 3] == 0.0


def test_cv_q_is_consistent_when_an_interval_is_split() -> None:
    """Two predictions of dt/2 give the same covariance as one of dt (dropped frames)."""
    F1, Q1 = cv_transition(0.3, 0.75)
    Fh, Qh = cv_transition(0.15, 0.75)
    np.testing.assert_allclose(Fh @ Qh @ Fh.T + Qh, Q1, atol=1e-15)
    np.testing.assert_allclose(Fh @ Fh, F1)


def test_cv_speed_std_matches_monte_carlo() -> None:
    f: Any = make_motion_filter(CFG, np.zeros(2), 0.0)
    f.kf.x[2:, 0] = [6.0, 8.0]
    f.kf.P[2:, 2:] = [[0.09, 0.02], [0.02, 0.04]]
    rng = np.random.default_rng(0)
    v = rng.multivariate_normal([6.0, 8.0], f.kf.P[2:, 2:], size=200_000)
    assert f.speed_mps == pytest.approx(10.0)
    assert f.speed_std_mps == pytest.approx(np.linalg.norm(v, axis=1).std(), rel=0.02)
    f.kf.x[2:, 0] = 0.0
    assert f.speed_std_mps == pytest.approx(math.sqrt((0.09 + 0.04) / 2))


@pytest.mark.parametrize("omega", [0.0, 0.5, -0.8])
def test_ctrv_transition_stays_on_circle(omega: float) -> None:
    x = np.array([1.0, 2.0, 5.0, 0.3, omega])
    y = x
    for _ in range(10):
        y = _ctrv_fx(y, 0.1)
    direct = _ctrv_fx(x, 1.0)
    np.testing.assert_allclose(y, direct, atol=1e-9)
    assert abs(y[3] - (0.3 + omega)) < 1e-9
    if omega == 0.0:
        np.testing.assert_allclose(y[:2], [1 + 5 * math.cos(0.3), 2 + 5 * math.sin(0.3)])


def test_ctrv_filter_learns_turn_rate() -> None:
    cfg = replace(CFG, motion_model="ctrv")
    r, w, v = 15.0, 0.4, 6.0
    f = make_motion_filter(cfg, np.array([r, 0.0]), math.pi / 2)
    for k in range(1, 80):
        f.predict(0.1)
        a = w * 0.1 * k
        f.update(np.array([r * math.cos(a), r * math.sin(a)]))
    assert f.yaw_rate_rps == pytest.approx(w, abs=0.02)
    assert f.speed_mps == pytest.approx(v, abs=0.05)
    vel = f.velocity_mps
    a = w * 0.1 * 79
    assert abs(angle_diff(math.atan2(vel[1], vel[0]), a + math.pi / 2)) < 0.02


def test_ctrv_heading_variance_is_capped_at_standstill() -> None:
    f: Any = make_motion_filter(replace(CFG, motion_model="ctrv"), np.zeros(2), 0.0)
    for _ in range(600):
        f.predict(0.1)
        f.update(np.zeros(2))
    P = f.ukf.P
    assert P[3, 3] <= 1.0 + 1e-9 and P[4, 4] <= 0.25 + 1e-9
    assert np.all(np.linalg.eigvalsh(0.5 * (P + P.T)) > -1e-12)


def test_ctrv_recovers_from_indefinite_covariance(caplog: pytest.LogCaptureFixture) -> None:
    f: Any = make_motion_filter(replace(CFG, motion_model="ctrv"), np.zeros(2), 0.0)
    f.ukf.P[0, 1] = f.ukf.P[1, 0] = 5.0  # |corr| > 1: not positive definite
    f.predict(0.1)
    assert "not positive definite" in caplog.text
    assert np.all(np.linalg.eigvalsh(f.ukf.P) > 0)


def test_innovation_covariance_is_hph_plus_r() -> None:
    f = make_motion_filter(CFG, np.zeros(2), 0.0)
    f.predict(0.5)
    resid, S = f.innovation(np.array([1.0, 0.0]))
    np.testing.assert_allclose(resid, [1.0, 0.0])
    np.testing.assert_allclose(S, f.pos_cov_m2 + 0.09 * np.eye(2))


# ---- association -------------------------------------------------------------------------

def test_mahalanobis_uses_covariance() -> None:
    S = np.array([np.diag([1.0, 4.0])])
    d2 = mahalanobis_sq(np.zeros((1, 2)), S, np.array([[2.0, 0.0], [0.0, 2.0]]))
    np.testing.assert_allclose(d2, [[4.0, 1.0]])


def test_hungarian_beats_greedy_and_gates() -> None:
    """Greedy nearest-first would pair track 0 with det 0 and leave track 1 gated out."""
    S = np.tile(np.eye(2), (2, 1, 1))
    pred = np.array([[0.0, 0.0], [1.0 + math.sqrt(1.5), 0.0]])
    det = np.array([[1.0, 0.0], [-math.sqrt(2.0), 0.0], [50.0, 0.0]])
    result = associate(pred, S, det, gate_chi2=9.21)
    assert sorted(result.matches) == [(0, 1), (1, 0)]  # total d2 = 2 + 1.5
    assert result.unmatched_detections == [2] and result.unmatched_tracks == []
    tight = associate(pred, S, det, gate_chi2=1.2)
    assert tight.matches == [(0, 0)] and tight.unmatched_tracks == [1]


def test_associate_empty() -> None:
    r = associate(np.zeros((0, 2)), np.zeros((0, 2, 2)), np.ones((2, 2)), 9.21)
    assert r.matches == [] and r.unmatched_detections == [0, 1]


# ---- heading ---------------------------------------------------------------------------------

@given(st.floats(-10, 10), st.floats(-math.pi, math.pi))
def test_align_to_is_within_90_deg(yaw: float, ref: float) -> None:
    out = align_to(yaw, ref)
    assert -math.pi < out <= math.pi
    assert abs(angle_diff(out, ref)) <= math.pi / 2 + 1e-9
    assert min(abs(angle_diff(out, yaw)), abs(abs(angle_diff(out, yaw)) - math.pi)) < 1e-9


def test_resolve_yaw_flips_track_and_detection_to_motion() -> None:
    # track yaw points backwards, detection too: both flipped to the motion heading 0
    assert resolve_yaw(math.pi, math.pi - 0.1, 0.0, 1.0) == pytest.approx(-0.1)
    # not moving: the detection is aligned with the track's own yaw
    assert resolve_yaw(1.0, 1.0 + math.pi, None, 1.0) == pytest.approx(1.0)
    # smoothing across the ±π seam
    out = resolve_yaw(math.pi - 0.05, -math.pi + 0.05, None, 0.5)
    assert abs(angle_diff(out, math.pi)) < 1e-9
    assert is_moving(5.0, 0.5, 1.0, 3.0) and not is_moving(5.0, 2.0, 1.0, 3.0)
    assert not is_moving(0.8, 0.01, 1.0, 3.0)


# ---- config ------------------------------------------------------------------------------------

@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"motion_model": "kalman"}, "motion_model: expected one of"),
        ({"gate_chi2": 0.0}, "gate_chi2: expected > 0"),
        ({"max_coast_s": math.nan}, "max_coast_s: expected a finite number"),
        ({"n_confirm": 0}, "n_confirm: expected an integer >= 1"),
        ({"size_window": 2.5}, "size_window: expected an integer >= 1"),
        ({"yaw_alpha": 1.5}, r"yaw_alpha: expected a gain in \(0, 1\]"),
        ({"min_score": -0.1}, "min_score: expected >= 0"),
        ({"on_time_backwards": "ignore"}, "on_time_backwards: expected one of"),
        ({"meas_std_m": True}, "meas_std_m: expected a finite number"),
    ],
)
def test_config_validation(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        TrackerConfig(**kwargs)


def test_imm_update_matches_filterpy_with_the_closed_form_likelihood() -> None:
    """The IMM update (closed-form 2-D Gaussian likelihood) gives filterpy's own
    ``IMMEstimator.update`` (scipy logpdf) to rounding, step after step."""
    import copy

    cfg = TrackerConfig(motion_model="imm")
    f: Any = make_motion_filter(cfg, np.array([2.0, -1.0]), 0.0)
    rng = np.random.default_rng(3)
    for k in range(25):
        f.predict(0.1)
        ref = copy.deepcopy(f.imm)
        z = np.array([2.0 + 0.8 * k, -1.0 + 0.1 * k]) + rng.normal(0.0, 0.3, 2)
        R = np.diag(rng.uniform(0.02, 0.5, 2))
        f.update(z, R)
        for kf in ref.filters:
            kf.R = R
        ref.update(z.reshape(2, 1))
        ref.mu = np.maximum(ref.mu, 1e-6) / np.maximum(ref.mu, 1e-6).sum()
        ref._compute_state_estimate()
        np.testing.assert_allclose(f.imm.likelihood, ref.likelihood, rtol=1e-9)
        np.testing.assert_allclose(f.imm.mu, ref.mu, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(f.imm.x, ref.x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(f.imm.P, ref.P, rtol=1e-9, atol=1e-12)
    assert f.speed_mps > 4.0  # it followed the 8 m/s target


def test_wrap_angle_scalar_path_equals_the_array_path() -> None:
    from roadside_perception.geometry import wrap_angle

    vals = [0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 7, -7, 1e9, -1e-300,
            *np.random.default_rng(0).normal(0.0, 30.0, 500).tolist()]
    for v in vals:
        assert wrap_angle(v) == float(wrap_angle(np.array(v)))  # 0-d array: the numpy path
    assert wrap_angle(-math.pi) == math.pi and math.isnan(wrap_angle(math.nan))
