"""How a track's yaw is resolved and smoothed (a box's yaw is ambiguous by π).

Per matched frame, with the track's yaw already predicted by ``yaw += yaw_rate * dt``:

1. Reference direction. If the track is *moving* — Kalman speed above ``heading_min_speed_mps``
   and above ``heading_min_speed_sigmas`` times its standard deviation — the reference is the
   direction of the Kalman velocity, ``atan2(vy, vx)``; if the track's own yaw is more than 90°
   from it, the track's yaw is flipped by π first (the vehicle's front is where it drives;
   reversing vehicles are reported as driving forward). Otherwise the reference is the track's
   current yaw (at birth: the first detection's yaw, as the detector decoded it).
2. The detection's yaw is flipped by π if ``|angle_diff(det_yaw, reference)| > 90°``.
3. Exponential smoothing on the circle: ``yaw += yaw_alpha * angle_diff(det_yaw, yaw)``,
   wrapped by ``rp.geometry.wrap_angle``.
By default (``TrackerConfig.heading_filter = True``) steps 3 and 4 are a Kalman filter on
``[ψ, ω]`` (:class:`HeadingFilter`); steps 1, 2 and the ``yaw_gate_rad`` rule stay. Its
detector-yaw ``R`` follows the detector's *effective* yaw noise, estimated online per
category (:class:`DetectorYawNoise`: white noise keeps its σ, noise that persists over frames
weighs as the fewer independent samples it gives), and the rate at which the motion filter's
velocity turns is a yaw-rate measurement (``MotionFilter.velocity_turn_rate``), which keeps
a detector's persistent yaw offset from being read, through the lag model, as a turn.
``heading_filter = False``: the exponential smoothing of steps 3 and 4 (the default before).

4. Motion fusion (every frame, matched or coasting, while moving): a vehicle that drives points
   along its velocity up to a small sideslip angle (a few degrees at the centre in tight turns), so
   the smoothed yaw is pulled toward the Kalman velocity direction with the inverse-variance
   weight ``w = σ_yaw² / (σ_yaw² + σ_heading² + σ_slip²)``, ``σ_heading = σ_speed / speed``
   (:func:`fuse_motion_heading`). This removes the detector's occasional large yaw errors (a
   vehicle half hidden behind a truck) and stops a coasting track from rotating on a stale yaw
   rate. While moving, a detection yaw more than ``yaw_gate_rad`` from the velocity direction
   (after the π alignment) is treated as an outlier and skipped in step 3, so it neither turns the
   track nor pollutes the yaw-rate estimate. ``motion_yaw_fusion=False`` turns both off.

All angle arithmetic goes through ``rp.geometry.wrap_angle`` / ``angle_diff``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..geometry import angle_diff, wrap_angle
from .flow import least_squares_velocity

__all__ = ["DetectorYawNoise", "HeadingFilter", "YawProbe", "is_moving", "align_to",
           "resolve_yaw", "fuse_motion_heading"]

_HALF_PI = 0.5 * math.pi


def is_moving(speed_mps: float, speed_std_mps: float, min_speed_mps: float,
              min_sigmas: float) -> bool:
    """True when the speed is both large and significant (its direction can be trusted)."""
    return speed_mps > min_speed_mps and speed_mps > min_sigmas * speed_std_mps


def align_to(yaw_rad: float, reference_rad: float) -> float:
    """``yaw_rad`` or ``yaw_rad + π``, whichever is within 90° of ``reference_rad``."""
    if abs(angle_diff(yaw_rad, reference_rad)) > _HALF_PI:
        return float(wrap_angle(yaw_rad + math.pi))
    return float(wrap_angle(yaw_rad))


def resolve_yaw(track_yaw_rad: float, det_yaw_rad: float, motion_heading_rad: float | None,
                alpha: float) -> float:
    """The track's new yaw after one matched detection (steps 1–3 of the module docstring).

    ``motion_heading_rad`` is None when the track is not moving.
    """
    if motion_heading_rad is not None:
        track_yaw_rad = align_to(track_yaw_rad, motion_heading_rad)
    reference = track_yaw_rad if motion_heading_rad is None else motion_heading_rad
    det = align_to(det_yaw_rad, reference)
    return float(wrap_angle(track_yaw_rad + alpha * angle_diff(det, track_yaw_rad)))


def fuse_motion_heading(yaw_rad: float, heading_rad: float, heading_std_rad: float,
                        yaw_std_rad: float, sideslip_std_rad: float) -> float:
    """Step 4: ``yaw_rad`` pulled toward the motion heading by inverse-variance weighting."""
    yaw_var = yaw_std_rad * yaw_std_rad
    w = yaw_var / (yaw_var + heading_std_rad * heading_std_rad
                   + sideslip_std_rad * sideslip_std_rad)
    return float(wrap_angle(yaw_rad + w * angle_diff(heading_rad, yaw_rad)))


class HeadingFilter:
    """Kalman filter of a vehicle's yaw and yaw rate, state ``[ψ, ω]`` (filterpy
    ``KalmanFilter``): the yaw model of ``TrackerConfig.heading_filter = True``.

    - Predict: ``ψ += ω dt``, white yaw acceleration of intensity
      ``heading_yaw_accel_std_rps2²`` (``Q = q [[dt³/3, dt²/2], [dt²/2, dt]]``); a vehicle
      that stands does not turn (``standing=True``: ω = 0 exactly, ψ kept).
    - Detector yaw (:meth:`update_yaw`): ``z = ψ`` with ``R = det_yaw_std_rad²``, π-aligned to
      a reference first (the velocity direction while moving, else ψ: as :func:`resolve_yaw`),
      the residual taken on the circle. Robust (Huber): an innovation of ``d`` standard
      deviations beyond ``det_yaw_huber`` gets ``R · d / det_yaw_huber``, which bounds what
      one detection can do to ψ. The tracker's ``yaw_gate_rad`` rule still applies first.
    - Motion heading (:meth:`update_heading`, every frame while moving): the velocity
      direction, which *trails* the yaw in a turn by the velocity filter's lag τ
      (``motion_heading_lag_s``): ``z = ψ − τ ω``, ``H = [1, −τ]``,
      ``R = σ_h² + sideslip_std_rad²`` with ``σ_h = σ_speed / speed``. Modelling the lag
      (instead of treating the velocity direction as the yaw, as the exponential smoothing
      does) is what removes the turn error.
    A rotation of ψ by π (:meth:`flip`: the front is where the vehicle drives) keeps ω.

    - Yaw rate (:meth:`update_rate`, each matched frame while moving): ``z = ω`` from the
      velocity's turn rate ``(v × a)/|v|²`` of the IMM's manoeuvre mode with its own σ.

    Measured (``benchmarks/bench_kinematics.py``, ``bench_tracker_replay.py``): with a fixed
    ``R`` no setting suits both detectors — a white 3° detector wants ``det_yaw_std_rad``
    0.05 (heading p95 4.7° → 3.5° on the benchmark traffic), the bundled model, whose yaw
    errors are heavy-tailed and persist over frames (the same vehicle seen from the same
    place), fails the accuracy gate with it (``bags/sample`` tracked yaw p95 6.7° → 15°) and
    with every ``R`` tried together with the lag model (0.12–0.25: the persistent offsets
    become a spurious ω). Hence the online ``R`` and the rate measurement (the README's
    *Tracking*; the figures in ``benchmarks/results/bench_kinematics_yaw_noise.txt``).
    """

    def __init__(self, yaw_rad: float, yaw_std_rad: float, yaw_rate_std_rps: float) -> None:
        from filterpy.kalman import KalmanFilter

        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.x = np.array([[float(wrap_angle(yaw_rad))], [0.0]])
        kf.P = np.diag([yaw_std_rad**2, yaw_rate_std_rps**2])
        kf.H = np.array([[1.0, 0.0]])
        self.kf = kf

    @property
    def yaw_rad(self) -> float:
        return float(self.kf.x[0, 0])

    @property
    def yaw_rate_rps(self) -> float:
        return float(self.kf.x[1, 0])

    @property
    def yaw_std_rad(self) -> float:
        return float(math.sqrt(max(self.kf.P[0, 0], 0.0)))

    def flip(self) -> None:
        self.kf.x[0, 0] = wrap_angle(self.kf.x[0, 0] + math.pi)

    def face(self, heading_rad: float | None) -> None:
        """Flip ψ by π when it points more than 90° from the driven direction ``heading_rad``
        (the front is where the vehicle drives); None (not moving): unchanged."""
        if heading_rad is not None and abs(angle_diff(self.yaw_rad, heading_rad)) > _HALF_PI:
            self.flip()

    def predict(self, dt_s: float, yaw_accel_std_rps2: float, standing: bool = False) -> None:
        if standing:  # ω = 0 exactly (a standing vehicle cannot turn), ψ kept
            self.kf.x[1, 0] = 0.0
            self.kf.P[1, :] = self.kf.P[:, 1] = 0.0
            self.kf.predict(F=np.array([[1.0, 0.0], [0.0, 0.0]]), Q=np.zeros((2, 2)))
            return
        F = np.array([[1.0, dt_s], [0.0, 1.0]])
        q = yaw_accel_std_rps2**2
        Q = q * np.array([[dt_s**3 / 3.0, dt_s**2 / 2.0], [dt_s**2 / 2.0, dt_s]])
        self.kf.predict(F=F, Q=Q)
        self.kf.x[0, 0] = wrap_angle(self.kf.x[0, 0])

    def _update(self, residual: float, var: float, H: np.ndarray | None = None) -> None:
        """One scalar measurement with innovation ``residual`` (taken on the circle by the
        caller) and variance ``var``: filterpy's ``KalmanFilter.update`` (gain, Joseph-form
        covariance) written out for a (1, 2) ``H``, without its matrix inverse and
        bookkeeping (a tracker runs two or three of these per track and frame)."""
        kf = self.kf
        h = (kf.H if H is None else H)[0]
        ph = kf.P @ h
        k = ph / (float(h @ ph) + var)
        kf.x[:, 0] += k * residual
        ikh = np.eye(2) - np.outer(k, h)
        kf.P = ikh @ kf.P @ ikh.T + var * np.outer(k, k)
        kf.x[0, 0] = wrap_angle(kf.x[0, 0])

    def update_yaw(self, det_yaw_rad: float, reference_rad: float, std_rad: float,
                   huber: float) -> None:
        """One detector yaw, π-aligned to ``reference_rad`` (class docstring)."""
        r = float(angle_diff(align_to(det_yaw_rad, reference_rad), self.yaw_rad))
        var = std_rad * std_rad
        d = abs(r) / math.sqrt(self.kf.P[0, 0] + var)
        if huber > 0 and d > huber:
            var *= d / huber
        self._update(r, var)

    def update_heading(self, heading_rad: float, std_rad: float, lag_s: float = 0.0) -> None:
        """The motion heading (velocity direction) with its 1 σ ``std_rad``, which trails the
        yaw by ``lag_s`` (the velocity filter's lag): ``z = ψ − lag ω``, ``H = [1, −lag]``."""
        pred = self.yaw_rad - lag_s * self.yaw_rate_rps
        self._update(float(angle_diff(heading_rad, pred)), std_rad * std_rad,
                     np.array([[1.0, -lag_s]]))

    def update_rate(self, rate_rps: float, std_rps: float) -> None:
        """A yaw-rate measurement ``z = ω`` of 1 σ ``std_rps`` (the rate at which the
        velocity turns: a vehicle that does not slip turns with its path)."""
        self._update(float(rate_rps - self.yaw_rate_rps), std_rps * std_rps,
                     np.array([[0.0, 1.0]]))


@dataclass
class YawProbe:
    """One track's recent matched detections for :class:`DetectorYawNoise`: entries
    ``(t_s, x, y, yaw, frame_dt_s)`` and the last residual sampled ``(t_s, e)``."""

    entries: deque[tuple[float, float, float, float, float]] = field(default_factory=deque)
    last: tuple[float, float] | None = None


class DetectorYawNoise:
    """Online estimate of the detector's yaw noise, as a filter that treats it as white
    must take it (the heading filter's ``R``; ``TrackerConfig.det_yaw_noise_adapt``).

    Residual: a matched detection's yaw (π-aligned) minus the direction of the least-squares
    line through the track's own detections within ``± window_s`` of it (a delayed,
    symmetric reference: its direction error is a few tenths of a degree where the
    velocity filter's is as large as a good detector's yaw error; on a path of constant
    curvature the symmetric chord is the tangent at the centre). Sampled only where that
    line is fast (``min_speed_mps``), both sides of the window are covered, the two halves
    turn slower than ``max_turn_rps`` (no sideslip) and the residual is inside the tracker's
    ``gate_rad`` (the filter skips the others too).

    From the residuals ``e`` and their frame-to-frame differences ``d`` (consecutive frames
    of one track): ``σ² = E[e²]``, the lag-1 correlation ``ρ = 1 − E[d²] / (2 σ²)`` (clipped
    to [0, 0.9]) and the effective standard deviation
    ``σ_eff = σ √((1 + ρ) / (1 − ρ))``, the long-run variance of an AR(1) error: a white
    3° detector keeps ~3°; a detector whose errors persist over frames (the bundled model:
    ρ ≈ 0.6–0.7) weighs as the fewer independent samples it gives. Starts from the prior
    ``prior_std_rad`` (white) worth ``prior_samples`` residuals; the sums forget with an
    exponential memory of ``memory`` residuals (a detector, a site, lighting change).
    """

    def __init__(self, prior_std_rad: float, prior_samples: float, memory: float,
                 window_s: float, min_speed_mps: float, max_turn_rps: float,
                 gate_rad: float) -> None:
        self.window_s = float(window_s)
        self.min_speed_mps = float(min_speed_mps)
        self.max_turn_rps = float(max_turn_rps)
        self.gate_rad = float(gate_rad)
        self.memory = float(memory)
        n0 = float(prior_samples)
        self.n, self.sum_e2 = n0, n0 * prior_std_rad**2
        self.n_pairs, self.sum_d2 = n0, 2.0 * n0 * prior_std_rad**2  # white: E[d²] = 2σ²
        self.samples = 0  # residuals taken (not counting the prior)

    @property
    def std_rad(self) -> float:
        return math.sqrt(self.sum_e2 / self.n)

    @property
    def rho(self) -> float:
        var = self.sum_e2 / self.n
        return min(max(1.0 - (self.sum_d2 / self.n_pairs) / (2.0 * var), 0.0), 0.9)

    @property
    def effective_std_rad(self) -> float:
        rho = self.rho
        return self.std_rad * math.sqrt((1.0 + rho) / (1.0 - rho))

    def observe(self, probe: YawProbe, t_s: float, x: float, y: float, yaw: float,
                frame_dt_s: float) -> None:
        """Add one matched detection of a track; samples every entry now ``window_s`` old."""
        w = self.window_s
        probe.entries.append((t_s, x, y, yaw, frame_dt_s))
        while probe.entries[0][0] < t_s - 2.0 * w - 1e-6:
            probe.entries.popleft()
        entries = list(probe.entries)
        for i, entry in enumerate(entries):
            tc, dtc = entry[0], entry[4]
            if tc > t_s - w + 1e-6:
                break
            if probe.last is not None and tc <= probe.last[0]:
                continue
            e = self._residual(entries, i)
            if e is None:
                probe.last = (tc, math.nan)  # no pair across a skipped sample
                continue
            self._add(e, probe.last, tc, dtc)
            probe.last = (tc, e)

    def _residual(self, entries: list, i: int) -> float | None:
        tc, w = entries[i][0], self.window_s
        win = np.array([e[:3] for e in entries if abs(e[0] - tc) <= w + 1e-6])
        before, after = win[win[:, 0] <= tc], win[win[:, 0] >= tc]
        if len(before) < 3 or len(after) < 3 or tc - before[0, 0] < 0.8 * w \
                or after[-1, 0] - tc < 0.8 * w:
            return None
        v = least_squares_velocity(win[:, 0], win[:, 1:])
        vb = least_squares_velocity(before[:, 0], before[:, 1:])
        va = least_squares_velocity(after[:, 0], after[:, 1:])
        if v is None or vb is None or va is None or float(np.hypot(*v)) < self.min_speed_mps:
            return None
        turn = float(angle_diff(math.atan2(va[1], va[0]), math.atan2(vb[1], vb[0])))
        if abs(turn) > self.max_turn_rps * w:
            return None
        ref = math.atan2(v[1], v[0])
        e = float(angle_diff(align_to(entries[i][3], ref), ref))
        return e if abs(e) <= self.gate_rad else None

    def _add(self, e: float, last: tuple[float, float] | None, tc: float, dtc: float) -> None:
        keep = 1.0 - 1.0 / self.memory  # the prior fades as the oldest residuals do
        self.n = self.n * keep + 1.0
        self.sum_e2 = self.sum_e2 * keep + e * e
        self.samples += 1
        if last is not None and math.isfinite(last[1]) and tc - last[0] <= 1.5 * dtc:
            self.n_pairs = self.n_pairs * keep + 1.0
            self.sum_d2 = self.sum_d2 * keep + (e - last[1]) ** 2
