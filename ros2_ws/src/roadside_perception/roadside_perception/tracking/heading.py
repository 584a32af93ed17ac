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
With ``TrackerConfig.heading_filter = True`` steps 3 and 4 are replaced by a Kalman filter
on ``[ψ, ω]`` (:class:`HeadingFilter`); steps 1, 2 and the ``yaw_gate_rad`` rule stay.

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

import numpy as np

from ..geometry import angle_diff, wrap_angle

__all__ = ["HeadingFilter", "is_moving", "align_to", "resolve_yaw", "fuse_motion_heading"]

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

    Measured (``benchmarks/bench_kinematics.py``, ``bench_tracker_replay.py``): with a
    detector whose yaw error is white, 3°, the heading p95 drops from 4.4° to 3.5°; with the
    bundled model, whose yaw errors are heavy-tailed and correlated over many frames (the same
    vehicle seen from the same place), a filter that trusts ``det_yaw_std_rad = 0.05`` follows
    them (tracked yaw p95 on ``bags/sample`` 6.7° → 15°), hence opt-in.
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
        H = self.kf.H if H is None else H
        hx = float((H @ self.kf.x)[0, 0])
        self.kf.update(np.array([[hx + residual]]), R=np.array([[var]]), H=H)
        self.kf.x[0, 0] = wrap_angle(self.kf.x[0, 0])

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
