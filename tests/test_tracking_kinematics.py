"""Issue 15: IMM kinematics, the stopped state, FoV-aware lifetime, detector-following noise."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from roadside_msgs_py import TrackStatus
from roadside_perception.calibration import load_calibration
from roadside_perception.detection import Detection
from roadside_perception.tracking import SensorModel, Tracker, TrackerConfig, build_tracker
from roadside_perception.tracking.motion import imm_transition_matrix, path_aligned
from roadside_perception.tracking.scenarios import (
    Segment,
    intersection_traffic,
    noisy_detections,
    score_tracking,
    stamps_ns,
    traffic_detections,
    trajectory,
)

ROOT = Path(__file__).resolve().parents[1]
CAL = ROOT / "models" / "default.calibration.yaml"


def _run(tracker: Tracker, stamps: np.ndarray, dets: list[list[Detection]]) -> list:
    return [tracker.update(int(s), d) for s, d in zip(stamps, dets, strict=True)]


def test_transition_matrix_is_stochastic_and_speed_gated() -> None:
    M = imm_transition_matrix(0.1, (5.0, 4.0, 2.0))
    np.testing.assert_allclose(M.sum(axis=1), 1.0)
    assert M[0, 0] == pytest.approx(np.exp(-0.1 / 5.0))
    fast = imm_transition_matrix(0.1, (5.0, 4.0, 2.0), speed_mps=8.0, entry_speed_mps=1.0)
    np.testing.assert_allclose(fast.sum(axis=1), 1.0)
    assert fast[1, 0] < 1e-6 < M[1, 0]  # a car at 8 m/s does not stop within one frame
    # rates, not per-frame probabilities: three 1/30 s steps switch like one 0.1 s step
    M30 = imm_transition_matrix(0.1 / 3, (5.0, 4.0, 2.0))
    assert np.linalg.matrix_power(M30, 3)[0, 0] == pytest.approx(M[0, 0], abs=2e-3)


@pytest.mark.parametrize("rate_hz", [10.0, 30.0])
def test_brake_stand_pull_away(rate_hz: float) -> None:
    """Stopped reads exactly 0 without flicker; the IMM lags less than CV when braking."""
    segs = [Segment(3.0), Segment(4.0, -2.5), Segment(8.0), Segment(5.0, 2.0)]
    st = stamps_ns(20.0, rate_hz)
    truth = trajectory(segs, st, speed0_mps=10.0)
    errs: dict[str, list[float]] = {"imm": [], "cv": []}
    for model in errs:
        for seed in range(3):
            dets = [[d] for d in noisy_detections(truth, np.random.default_rng(seed))]
            out = _run(Tracker(TrackerConfig(motion_model=model)), st, dets)
            t_s = (st - st[0]) * 1e-9
            braking = (t_s > 3.5) & (t_s < 7.0)
            errs[model] += [abs(o[0].speed_mps - truth.speed_mps[i])
                            for i, o in enumerate(out) if braking[i]]
            if model != "imm":
                continue
            standing = (t_s > 9.0) & (t_s < 15.0)
            states = [o[0] for i, o in enumerate(out) if standing[i]]
            stopped = [s for s in states if not s.moving]
            assert len(stopped) >= 0.97 * len(states)
            assert all(s.speed_mps == 0.0 and s.vx_mps == 0.0 and s.vy_mps == 0.0
                       and s.yaw_rate_rps == 0.0 for s in stopped)
            toggles = sum(a.moving != b.moving for a, b in zip(states, states[1:], strict=False))
            assert toggles <= 2
            # moving again within ~2 s of pulling away (1 m/s² · 2 s: 4 m, 4 m/s), for good
            go = [i for i, o in enumerate(out) if t_s[i] >= 15.0 and o[0].moving]
            assert go and t_s[go[0]] < 17.2
            assert all(out[i][0].moving for i in range(go[0], len(out)))
    assert np.mean(errs["imm"]) < 0.8 * np.mean(errs["cv"])


def test_track_ends_when_its_prediction_leaves_the_view() -> None:
    """A car driving out of a square view: at most one published frame outside it."""
    cfg = TrackerConfig()
    view = SensorModel.from_polygon(cfg, [(-20, -20), (20, -20), (20, 20), (-20, 20)])
    st = stamps_ns(6.0)
    truth = trajectory([Segment(6.0)], st, x0_m=-10.0, speed0_mps=10.0)
    dets = [[d] if abs(truth.x_m[i]) < 20 else []
            for i, d in enumerate(noisy_detections(truth, np.random.default_rng(0)))]
    out = _run(Tracker(cfg, view), st, dets)
    outside = [i for i in range(len(st)) if truth.x_m[i] >= 20]
    published = [i for i in outside if any(t.status != TrackStatus.TENTATIVE for t in out[i])]
    assert len(published) <= 1
    # without the view the same track coasts (and is published) for max_coast_s
    out = _run(Tracker(cfg), st, dets)
    assert sum(1 for i in outside if out[i]) >= 5


def test_measurement_covariance_follows_range_angle_and_score() -> None:
    cal = load_calibration(CAL)
    cfg = TrackerConfig(meas_pixel_std_px=0.3)
    sm = SensorModel.from_calibration(cfg, cal)
    off = SensorModel.from_calibration(TrackerConfig(meas_pixel_std_px=0.0), cal)
    np.testing.assert_allclose(off.measurement_cov(np.array([30.0, 30.0]), 0.5), 0.09 * np.eye(2))
    near = sm.measurement_cov(np.array([0.0, 0.0]), 0.9)
    far = sm.measurement_cov(np.array([30.0, 30.0]), 0.9)
    assert np.trace(far) > 4 * np.trace(near)
    # elongated along the line of sight from the camera
    w, v = np.linalg.eigh(far)
    cam = cal.camera_pose.position_m[:2]
    los = (np.array([30.0, 30.0]) - cam) / np.linalg.norm(np.array([30.0, 30.0]) - cam)
    assert w[1] > 4 * w[0] and abs(float(v[:, 1] @ los)) > 0.95
    assert np.trace(sm.measurement_cov(np.array([30.0, 30.0]), 0.3)) > np.trace(far)
    assert not sm.contains(np.array([[-60.0, -60.0]]))[0] and sm.contains(np.zeros((1, 2)))[0]
    assert build_tracker(cfg, cal).sensor is not None and build_tracker(cfg).sensor is None


def test_noise_scale_adapts_to_the_detector() -> None:
    """R set for 0.3 m, detections at 0.5 m: the tracker's R scale moves to ~(0.5/0.3)²."""
    st = stamps_ns(30.0)
    a = trajectory([Segment(30.0)], st, y0_m=0.0, x0_m=-150, speed0_mps=10.0)
    b = trajectory([Segment(30.0)], st, y0_m=3.5, x0_m=-140, speed0_mps=10.0)
    rng = np.random.default_rng(3)
    da = noisy_detections(a, rng, pos_std_m=0.5)
    db = noisy_detections(b, rng, pos_std_m=0.5)
    tracker = Tracker(TrackerConfig(meas_std_m=0.3))
    out = _run(tracker, st, [[x, y] for x, y in zip(da, db, strict=True)])
    assert 1.8 < tracker.noise_scale < 4.5
    assert len({t.track_id for o in out[20:] for t in o}) == 2  # no duplicate, no switch
    fixed = Tracker(TrackerConfig(meas_std_m=0.3, meas_adapt_gain=0.0))
    _run(fixed, st, [[x, y] for x, y in zip(da, db, strict=True)])
    assert fixed.noise_scale == 1.0


@pytest.mark.slow  # ~25 s: two trackers over whole traffic scenarios
def test_intersection_traffic_imm_vs_cv() -> None:
    """Queues, stops, pull-aways and turns at 10 Hz, σ 0.3 m, 5 % flips and misses."""
    cfg = TrackerConfig()
    view = SensorModel.from_calibration(cfg, load_calibration(CAL))
    stamps, vehicles = intersection_traffic(0, 16, 10.0, region=view)
    assert any(v.truth.speed_mps.min() == 0.0 for v in vehicles)  # someone stands
    assert any(np.abs(v.truth.yaw_rate_rps).max() > 0.3 for v in vehicles)  # someone turns
    dets = traffic_detections(stamps, vehicles, np.random.default_rng(1))
    scores = {}
    for model in ("imm", "cv"):
        tr = Tracker(TrackerConfig(motion_model=model), view)
        outs = [[t for t in tr.update(int(s), d) if t.status != TrackStatus.TENTATIVE]
                for s, d in zip(stamps, dets, strict=True)]
        scores[model] = score_tracking(stamps, vehicles, outs)
    imm, cv = scores["imm"], scores["cv"]
    assert imm["speed_rmse"] < cv["speed_rmse"]
    assert imm["stopped_mean_speed"] < 0.5 * cv["stopped_mean_speed"]
    assert imm["stopped_mean_speed"] <= 0.1
    assert imm["ghost_frames_max"] <= 1 and imm["id_switches"] <= 2
    assert imm["heading_p95_deg"] < 6.0
    assert imm["coverage"] > 0.95


def test_score_tracking_records_one_row_per_matched_frame() -> None:
    """The per-frame records (error budgets) agree with the summary scores they came from."""
    from types import SimpleNamespace

    from roadside_perception.tracking.scenarios import VehicleTruth

    st = stamps_ns(3.0, 10.0)
    truth = trajectory([Segment(1.0), Segment(2.0, -2.0)], st, speed0_mps=5.0)
    inside = np.ones(len(st), dtype=bool)
    inside[-5:] = False  # left the view
    veh = VehicleTruth(1, truth, inside)
    outs = [[SimpleNamespace(track_id=7, x_m=truth.x_m[k] + 0.1, y_m=truth.y_m[k],
                             speed_mps=truth.speed_mps[k] + (0.5 if k == 3 else 0.0),
                             yaw_rad=truth.yaw_rad[k], moving=k > 0)]
            if 2 <= k < len(st) - 5 else [] for k in range(len(st))]
    recs: list[dict] = []
    sc = score_tracking(st, [veh], outs, records=recs)
    assert [r["frame"] for r in recs] == list(range(2, len(st) - 5))
    dv = np.array([r["dv"] for r in recs])
    assert np.isclose(np.sqrt(np.mean(dv**2)), sc["speed_rmse"])
    assert recs[1]["dv"] == pytest.approx(0.5) and recs[0]["young"]
    assert all(r["track_id"] == 7 and r["vehicle"] == 0 and r["row"] == r["frame"]
               for r in recs)
    assert recs[-1]["accel"] == pytest.approx(-2.0, abs=0.05)


def test_batched_measurement_covariances_equal_the_per_detection_formula() -> None:
    """One projection for all detections of a frame gives each detection's own R from
    ``J = ∂ground/∂pixel`` at the detection: R = s² J Jᵀ + floor, J the pixel -> ground
    mapping's own derivative (its central differences at ±0.01 px) to 1e-6 — closer than the
    ±0.5 px differences it replaced (1e-5 .. 1e-4 off); a point off the lens model gets the
    floor."""
    cal = load_calibration(CAL)
    cfg = TrackerConfig(meas_pixel_std_px=0.3, meas_score_gain=1.5)
    sm = SensorModel.from_calibration(cfg, cal)
    cam = cal.camera_pose.position_m[:2]
    behind = cam + 20.0 * cam / np.linalg.norm(cam)  # behind the camera, looking at F's origin
    xy = np.array([[0.0, 0.0], [30.0, 30.0], [-10.0, 12.0], behind])
    scores = np.array([0.9, 0.5, 0.3, 0.8])
    R = sm.measurement_covs(xy, scores)
    assert R.shape == (4, 2, 2)
    probe = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])

    def pixel_differences(uv: np.ndarray, h: float) -> np.ndarray:
        g = cal.pixel_to_ground(uv + h * probe, strict=False)
        return np.column_stack([g[0] - g[1], g[2] - g[3]]) / (2 * h)

    for k in range(3):
        uv = cal.ground_to_pixel(xy[k:k + 1], strict=False)[0]
        J_ref = pixel_differences(uv, 0.01)
        J = sm._jacobian(xy[k:k + 1])[0]
        scale = np.abs(J_ref).max()
        assert np.abs(J - J_ref).max() < 1e-6 * scale
        assert np.abs(pixel_differences(uv, 0.5) - J_ref).max() > 5e-6 * scale  # the old one
        s = 0.3 * (1.0 + 1.5 * (1.0 - scores[k]))
        np.testing.assert_allclose(R[k], s * s * J @ J.T + cfg.meas_floor_std_m**2 * np.eye(2),
                                   rtol=1e-12)
        np.testing.assert_array_equal(sm.measurement_cov(xy[k], scores[k]), R[k])
    assert not np.any(np.isfinite(cal.ground_to_pixel(xy[3:], strict=False)))  # unseen
    np.testing.assert_array_equal(R[3], cfg.meas_std_m**2 * np.eye(2))
    assert sm.measurement_covs(np.zeros((0, 2)), np.zeros(0)).shape == (0, 2, 2)


def test_intersection_traffic_has_no_two_vehicles_in_one_place() -> None:
    """Waves are simulated apart; a vehicle that would drive through another is dropped."""
    stamps, vehicles = intersection_traffic(0, 16, 10.0)
    assert [v.vehicle_id for v in vehicles] == list(range(1, 17))
    index = {int(s): k for k, s in enumerate(stamps)}
    at: dict[int, list[tuple[float, float, float]]] = {}
    for v in vehicles:
        assert all(int(s) in index for s in v.truth.stamp_ns)
        for r in np.flatnonzero(v.in_view):
            at.setdefault(int(v.truth.stamp_ns[r]), []).append(
                (v.truth.x_m[r], v.truth.y_m[r], v.truth.width_m))
    closest = min((np.hypot(a[0] - b[0], a[1] - b[1]) - 0.5 * (a[2] + b[2])
                   for frame in at.values() for i, a in enumerate(frame) for b in frame[i + 1:]),
                  default=np.inf)
    assert closest >= 0.0


def test_nca_smooth_mode_keeps_a_sustained_acceleration() -> None:
    """The opt-in "nca" smooth mode (nearly constant acceleration) lags less than "cv" in a
    long pull-away: cv zeroes the acceleration whenever it dominates the mixing, nca keeps it."""
    segs = [Segment(3.0), Segment(5.0, 2.0), Segment(4.0)]
    st = stamps_ns(12.0, 10.0)
    truth = trajectory(segs, st, speed0_mps=2.0)
    t_s = (st - st[0]) * 1e-9
    accelerating = (t_s > 4.5) & (t_s < 8.0)
    bias: dict[str, list[float]] = {"cv": [], "nca": []}
    for smooth in bias:
        cfg = TrackerConfig(imm_modes=("stationary", smooth, "ca"))
        for seed in range(3):
            dets = [[d] for d in noisy_detections(truth, np.random.default_rng(seed))]
            out = _run(Tracker(cfg), st, dets)
            bias[smooth] += [out[i][0].speed_mps - truth.speed_mps[i]
                             for i in np.flatnonzero(accelerating)]
    assert np.mean(bias["cv"]) < -0.2  # the constant-velocity mode trails the pull-away
    assert abs(np.mean(bias["nca"])) < 0.5 * abs(np.mean(bias["cv"]))


def test_path_aligned_transition_follows_the_arc_and_its_jacobian() -> None:
    """``path_aligned`` (the "nctra" / "ctra" modes' prediction) moves a vehicle along its
    circle exactly, is the Cartesian CA where it does not turn, and its analytic Jacobian is
    the finite-difference one (also for long coasting steps, and through the series branch
    of small turns)."""
    # 10 m/s with a 5 m/s² centripetal acceleration: R = 20 m, ω = 0.5 rad/s; a quarter turn
    x = np.array([[0.0, 0.0, 10.0, 0.0, 0.0, 5.0, 0.3]])
    out, _ = path_aligned(x, np.pi, turn_speed_mps=0.0)
    np.testing.assert_allclose(out[0], [20.0, 20.0, 0.0, 10.0, -5.0, 0.0, 0.3], atol=1e-9)
    straight = np.array([[1.0, 2.0, 10.0, 0.0, 1.0, 0.0, 0.0]])
    np.testing.assert_allclose(path_aligned(straight, 2.0, 1.0)[0][0],
                               [23.0, 2.0, 12.0, 0.0, 1.0, 0.0, 0.0], atol=1e-12)
    rng = np.random.default_rng(0)
    xs = rng.normal(size=(40, 7)) * np.array([10, 10, 5, 5, 2, 2, 0.3])
    xs[:5, 4:6] = 1e-4 * xs[:5, 2:4]  # nearly straight: the series branch
    for dt in (0.1, 1.0, 3.0):
        _, J = path_aligned(xs, dt, 1.0)
        h = 1e-6
        for j in range(7):
            d = np.zeros(7)
            d[j] = h
            col = (path_aligned(xs + d, dt, 1.0)[0] - path_aligned(xs - d, dt, 1.0)[0]) / (2 * h)
            np.testing.assert_allclose(J[:, :, j], col, atol=1e-6)


def test_path_aligned_modes_read_a_turn_as_a_turn() -> None:
    """A Cartesian CA-type mode extrapolates the stale direction of a turn's centripetal
    acceleration along a straight line and reads the turn as speeding up; the path-aligned
    modes turn the velocity (and the acceleration) with the path: on a constant-speed
    half turn (R = 12 m at 6 m/s) their speed bias is a fraction of the Cartesian ones'."""
    w = 0.5
    segs = [Segment(3.0), Segment(np.pi / w, 0.0, w), Segment(3.0)]
    st = stamps_ns(6.0 + np.pi / w, 10.0)
    truth = trajectory(segs, st, speed0_mps=6.0)
    t_s = (st - st[0]) * 1e-9
    turning = np.flatnonzero((t_s > 4.0) & (t_s < 3.0 + np.pi / w))
    bias: dict[tuple[str, ...], float] = {}
    for modes in (("stationary", "cv", "ca"), ("stationary", "nca", "ca"),
                  ("stationary", "nctra", "ctra")):
        errs = []
        for seed in range(3):
            dets = [[d] for d in noisy_detections(truth, np.random.default_rng(seed))]
            out = _run(Tracker(TrackerConfig(imm_modes=modes)), st, dets)
            errs += [out[i][0].speed_mps - truth.speed_mps[i] for i in turning]
        bias[modes] = float(np.mean(errs))
    cartesian = min(bias[("stationary", "cv", "ca")], bias[("stationary", "nca", "ca")])
    assert cartesian > 0.15  # both Cartesian sets overestimate the speed in the turn
    assert abs(bias[("stationary", "nctra", "ctra")]) < 0.4 * cartesian


def test_lnca_drops_the_lateral_acceleration_and_keeps_the_longitudinal() -> None:
    """``path_aligned(turn=False)`` (the "lnca" mode): the acceleration along the heading is
    extrapolated on a straight line, the normal part (a made-up turn on a straight path) is
    dropped; at a standstill (no heading) the whole acceleration is kept, as "nca" does."""
    out, _ = path_aligned(np.array([[0.0, 0.0, 10.0, 0.0, 1.0, 3.0, 0.0]]), 1.0, 0.0, turn=False)
    np.testing.assert_allclose(out[0], [10.5, 0.0, 11.0, 0.0, 1.0, 0.0, 0.0], atol=1e-12)
    still, _ = path_aligned(np.array([[0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 0.0]]), 1.0, 1.0, turn=False)
    np.testing.assert_allclose(still[0], [0.5, 1.0, 1.0, 2.0, 1.0, 2.0, 0.0], atol=1e-12)
    xs = np.random.default_rng(1).normal(size=(20, 7)) * np.array([10, 10, 5, 5, 2, 2, 0.3])
    _, J = path_aligned(xs, 0.5, 1.0, turn=False)
    for j in range(7):
        d = np.zeros(7)
        d[j] = 1e-6
        col = (path_aligned(xs + d, 0.5, 1.0, False)[0] - path_aligned(xs - d, 0.5, 1.0, False)[0]
               ) / 2e-6
        np.testing.assert_allclose(J[:, :, j], col, atol=1e-6)
