"""Per-track motion filters on the ground plane, built by one factory: :func:`make_motion_filter`.

Both models measure the detection's footprint centre ``z = (x_m, y_m)`` in frame F (x East,
y North), with ``H = [I2 0]`` and ``R = meas_std_m**2 * I2``; the time step ``dt_s`` comes from
the stamps and may vary per call.

- ``"cv"`` — constant velocity, ``filterpy.kalman.KalmanFilter``, state ``[x, y, vx, vy]``.
  ``F = [[I, dt I], [0, I]]``; continuous white-acceleration noise of intensity
  ``q = accel_std_mps2**2`` per axis: ``Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` (so splitting
  an interval into two predictions gives the same Q, which matters for dropped frames).
  ``P0 = diag(meas_std^2, meas_std^2, init_speed_std^2, init_speed_std^2)``, velocity 0.
- ``"imm"`` (default) — :class:`InteractingMultipleModelFilter` over ``cfg.imm_modes``
  (stationary / CV / CA, optionally a nearly-constant-acceleration smooth mode "nca", the
  path-aligned (CTRA-like) modes "nctra" / "ctra" and a coordinated-turn mode "ct"), state
  ``[x, y, vx, vy, ax, ay, ω]``.
- ``"ctrv"`` — constant turn rate and velocity, ``filterpy.kalman.UnscentedKalmanFilter``
  (Merwe points α=1, β=2, κ=0: all weights ≥ 0), state ``[x, y, v, ψ, ω]`` with *signed* speed
  ``v`` along the motion heading ψ (so a π-ambiguous initial ψ is absorbed by the sign of v).
  Q: the same white-acceleration block along the heading, and white yaw acceleration of
  intensity ``yaw_accel_std_rps2**2`` on (ψ, ω). ψ residuals and means are taken on the circle
  (``rp.geometry.wrap_angle`` / ``angle_diff``). ψ0 is the detection's yaw.

Speed and its uncertainty: ``speed = |v|``; cv: ``speed_std = sqrt(J P_v Jᵀ)`` with
``J = vᵀ/|v|`` (the Jacobian of |v|), and ``sqrt(trace(P_v)/2)`` when |v| ≈ 0; ctrv:
``sqrt(P[v, v])``. ``pos_std_m = sqrt(trace(P_xy)/2)``. Gating uses the innovation covariance
``S = H P⁻ Hᵀ + R``, exact for both models because the measurement is linear.
"""

from __future__ import annotations

import functools
import logging
import math
import sys
from collections.abc import Sequence
from typing import Protocol

import numpy as np
from filterpy.kalman import (
    IMMEstimator,
    KalmanFilter,
    MerweScaledSigmaPoints,
    UnscentedKalmanFilter,
)
from numpy.typing import NDArray

from ..geometry import angle_diff, wrap_angle
from .config import (
    IMM_MODES,
    IMM_PROB_MODES,
    PATH_ALIGNED_TWINS,
    TURNING_PATH_MODES,
    TrackerConfig,
)

__all__ = ["IMM_MODES", "InteractingMultipleModelFilter", "MotionFilter", "coordinated_turn",
           "cv_transition", "imm_transition_matrix", "make_motion_filter", "path_aligned",
           "predict_filters", "update_filters"]

log = logging.getLogger(__name__)

Array = NDArray[np.float64]
_H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
_H7 = np.hstack([np.eye(2), np.zeros((2, 5))])
_IMM_EPS_VAR = 1e-6  # per second: keeps the zeroed velocity / acceleration blocks regular
_IMM_MIN_PROB = 1e-6  # floor of a mode probability (a mode can always come back)
_EPS_SPEED = 1e-6
_MAX_YAW_VAR = 1.0  # rad^2: ψ only matters modulo π (the sign of v absorbs a flip)
_MAX_YAW_RATE_VAR = 0.25  # (rad/s)^2


def _white_accel_block(dt_s: float, q: float) -> Array:
    """Continuous white-noise (position, rate) block of intensity q over dt_s."""
    return q * np.array([[dt_s**3 / 3.0, dt_s**2 / 2.0], [dt_s**2 / 2.0, dt_s]])


def cv_transition(dt_s: float, accel_std_mps2: float) -> tuple[Array, Array]:
    """F and Q of the constant-velocity model over ``dt_s`` (state ``[x, y, vx, vy]``)."""
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt_s
    block = _white_accel_block(dt_s, accel_std_mps2**2)
    Q = np.zeros((4, 4))
    for axis in (0, 1):
        idx = np.ix_([axis, axis + 2], [axis, axis + 2])
        Q[idx] = block
    return F, Q


class MotionFilter(Protocol):
    """What the tracker needs from a motion model (all in F, SI units)."""

    def predict(self, dt_s: float) -> None: ...
    def update(self, xy_m: Array, R: Array | None = None) -> None: ...  # R: (2, 2) or default
    def innovation(self, xy_m: Array, R: Array | None = None
                   ) -> tuple[Array, Array]: ...  # (residual (2,), S (2, 2))
    @property
    def xy_m(self) -> Array: ...
    @property
    def velocity_mps(self) -> Array: ...
    @property
    def speed_mps(self) -> float: ...
    @property
    def speed_std_mps(self) -> float: ...
    @property
    def pos_std_m(self) -> float: ...
    @property
    def pos_cov_m2(self) -> Array: ...
    @property
    def yaw_rate_rps(self) -> float | None: ...  # None: the model has no turn rate
    @property
    def stationary_prob(self) -> float | None: ...  # imm: P(stationary mode); else None
    def velocity_turn_rate(self) -> tuple[float, float] | None: ...  # (ω, σ) or None


class _PositionVelocityViews:
    """Uncertainty views shared by the filters whose state starts ``[x, y, vx, vy, ...]``
    (``_P``: the state covariance); they have no turn rate."""

    velocity_mps: Array

    @property
    def _P(self) -> Array:
        raise NotImplementedError

    @property
    def speed_std_mps(self) -> float:
        v = self.velocity_mps
        Pv = self._P[2:4, 2:4]
        s = float(np.hypot(*v))
        if s < _EPS_SPEED:
            return float(np.sqrt(max(np.trace(Pv) / 2.0, 0.0)))
        J = v / s
        return float(np.sqrt(max(float(J @ Pv @ J), 0.0)))

    @property
    def pos_cov_m2(self) -> Array:
        return self._P[:2, :2].copy()

    @property
    def pos_std_m(self) -> float:
        return float(np.sqrt(np.trace(self.pos_cov_m2) / 2.0))

    @property
    def yaw_rate_rps(self) -> float | None:
        return None

    def velocity_turn_rate(self) -> tuple[float, float] | None:
        return None  # no acceleration in the state


class ConstantVelocityFilter(_PositionVelocityViews):
    """State ``[x, y, vx, vy]`` in a filterpy KalmanFilter (built by the factory)."""

    def __init__(self, kf: KalmanFilter, accel_std_mps2: float) -> None:
        self.kf = kf
        self._accel_std = accel_std_mps2

    def predict(self, dt_s: float) -> None:
        F, Q = cv_transition(dt_s, self._accel_std)
        self.kf.predict(F=F, Q=Q)

    def update(self, xy_m: Array, R: Array | None = None) -> None:
        self.kf.update(np.asarray(xy_m, dtype=np.float64).reshape(2, 1), R=R)

    def innovation(self, xy_m: Array, R: Array | None = None) -> tuple[Array, Array]:
        S = self.kf.P[:2, :2] + (self.kf.R if R is None else R)
        return np.asarray(xy_m, dtype=np.float64) - self.xy_m, S

    @property
    def xy_m(self) -> Array:
        return np.asarray(self.kf.x[:2, 0], dtype=np.float64)

    @property
    def velocity_mps(self) -> Array:
        return np.asarray(self.kf.x[2:, 0], dtype=np.float64)

    @property
    def speed_mps(self) -> float:
        return float(np.hypot(*self.velocity_mps))

    @property
    def _P(self) -> Array:
        return np.asarray(self.kf.P, dtype=np.float64)

    @property
    def stationary_prob(self) -> float | None:
        return None


def _ctrv_fx(x: Array, dt: float) -> Array:
    px, py, v, psi, omega = x
    out = np.array(x, dtype=np.float64)
    if abs(omega) > 1e-4:
        out[0] = px + v / omega * (np.sin(psi + omega * dt) - np.sin(psi))
        out[1] = py + v / omega * (np.cos(psi) - np.cos(psi + omega * dt))
    else:
        out[0] = px + v * np.cos(psi) * dt
        out[1] = py + v * np.sin(psi) * dt
    out[3] = wrap_angle(psi + omega * dt)
    return out


def _ctrv_hx(x: Array) -> Array:
    return np.asarray(x[:2], dtype=np.float64)


def _ctrv_residual(a: Array, b: Array) -> Array:
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    d[3] = angle_diff(a[3], b[3])
    return d


def _ctrv_mean(sigmas: Array, weights: Array) -> Array:
    x = np.dot(weights, sigmas)
    x[3] = np.arctan2(np.dot(weights, np.sin(sigmas[:, 3])), np.dot(weights, np.cos(sigmas[:, 3])))
    return np.asarray(x, dtype=np.float64)


def ctrv_process_noise(x: Array, dt_s: float, accel_std_mps2: float,
                       yaw_accel_std_rps2: float) -> Array:
    """Q of the CTRV model at state ``x`` over ``dt_s`` (white accel. along ψ, white yaw acc.)."""
    c, s = np.cos(x[3]), np.sin(x[3])
    a = _white_accel_block(dt_s, accel_std_mps2**2)
    g = np.array([c, s])
    Q = np.zeros((5, 5))
    Q[:2, :2] = a[0, 0] * np.outer(g, g)
    Q[:2, 2] = Q[2, :2] = a[0, 1] * g
    Q[2, 2] = a[1, 1]
    Q[3:, 3:] = _white_accel_block(dt_s, yaw_accel_std_rps2**2)
    return Q + 1e-9 * np.eye(5)


def _cap_variance(P: Array, i: int, cap: float) -> None:
    """Scale row and column i of P in place so that P[i, i] <= cap (keeps P PSD); ``P`` one
    (n, n) matrix or a stack (..., n, n), each capped on its own (row and column i times
    ``sqrt(cap / P[i, i])`` where over the cap, times 1 — exact — elsewhere).

    A stopped vehicle gives no information on ψ and ω, whose variance would otherwise grow
    without bound (and ψ's sigma points would wrap around the circle several times).
    """
    var = P[..., i, i]
    over = var > cap
    if not over.any():
        return
    s = np.where(over, np.sqrt(cap / np.where(over, var, cap)), 1.0)
    P[..., i, :] *= s[..., None]
    P[..., :, i] *= s[..., None]


class ConstantTurnRateFilter:
    """State ``[x, y, v, ψ, ω]`` in a filterpy UnscentedKalmanFilter (built by the factory)."""

    def __init__(self, ukf: UnscentedKalmanFilter, cfg: TrackerConfig) -> None:
        self.ukf = ukf
        self._cfg = cfg

    def predict(self, dt_s: float) -> None:
        self.ukf.Q = ctrv_process_noise(self.ukf.x, dt_s, self._cfg.accel_std_mps2,
                                        self._cfg.yaw_accel_std_rps2)
        try:
            self.ukf.predict(dt=dt_s)
        except np.linalg.LinAlgError:
            # P lost positive definiteness (round-off): keep its diagonal and go on
            log.warning("ctrv covariance not positive definite; resetting to its diagonal")
            self.ukf.P = np.diag(np.maximum(np.diag(self.ukf.P), 1e-6))
            self.ukf.predict(dt=dt_s)
        _cap_variance(self.ukf.P, 3, _MAX_YAW_VAR)
        _cap_variance(self.ukf.P, 4, _MAX_YAW_RATE_VAR)

    def update(self, xy_m: Array, R: Array | None = None) -> None:
        self.ukf.update(np.asarray(xy_m, dtype=np.float64), R=R)
        self.ukf.x[3] = wrap_angle(self.ukf.x[3])
        self.ukf.P = 0.5 * (self.ukf.P + self.ukf.P.T)

    def innovation(self, xy_m: Array, R: Array | None = None) -> tuple[Array, Array]:
        S = self.ukf.P[:2, :2] + (self.ukf.R if R is None else R)
        return np.asarray(xy_m, dtype=np.float64) - self.xy_m, S

    @property
    def xy_m(self) -> Array:
        return np.asarray(self.ukf.x[:2], dtype=np.float64)

    @property
    def velocity_mps(self) -> Array:
        v, psi = self.ukf.x[2], self.ukf.x[3]
        return np.array([v * np.cos(psi), v * np.sin(psi)])

    @property
    def speed_mps(self) -> float:
        return float(abs(self.ukf.x[2]))

    @property
    def speed_std_mps(self) -> float:
        return float(np.sqrt(max(self.ukf.P[2, 2], 0.0)))

    @property
    def pos_cov_m2(self) -> Array:
        return np.asarray(self.ukf.P[:2, :2], dtype=np.float64)

    @property
    def pos_std_m(self) -> float:
        return float(np.sqrt(np.trace(self.pos_cov_m2) / 2.0))

    @property
    def yaw_rate_rps(self) -> float | None:
        return float(self.ukf.x[4])

    @property
    def stationary_prob(self) -> float | None:
        return None

    def velocity_turn_rate(self) -> tuple[float, float] | None:
        return None  # its turn rate is the state's ω (yaw_rate_rps)


_IMM_DIM = 7  # [x, y, vx, vy, ax, ay, omega]
_W = 6  # index of the turn rate omega in the IMM state
#: the IMM modes whose acceleration follows a manoeuvre, in the order
#: InteractingMultipleModelFilter.velocity_turn_rate picks the first present
_MANOEUVRE_MODES = ("ca", "ctra", "nca", "nctra", "lnca")


def _axis_blocks(dt_s: float, cfg: TrackerConfig) -> dict[str, tuple[Array, Array]]:
    """Per-axis (F, Q) over the (position, velocity, acceleration) of the linear IMM modes."""
    d = dt_s
    eps = _IMM_EPS_VAR * d
    f_stop = np.diag([1.0, 0.0, 0.0])
    q_stop = np.diag([cfg.stationary_pos_std_m**2 * d, eps, eps])
    f_cv = np.array([[1.0, d, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    q_cv = np.zeros((3, 3))
    q_cv[:2, :2] = _white_accel_block(d, cfg.accel_std_mps2**2)
    q_cv[2, 2] = eps
    f_ca = np.array([[1.0, d, 0.5 * d * d], [0.0, 1.0, d], [0.0, 0.0, 1.0]])
    jerk = np.array([[d**5 / 20, d**4 / 8, d**3 / 6],
                     [d**4 / 8, d**3 / 3, d**2 / 2],
                     [d**3 / 6, d**2 / 2, d]])  # white jerk of unit intensity
    return {"stationary": (f_stop, q_stop), "cv": (f_cv, q_cv),
            "nca": (f_ca, cfg.nca_jerk_std_mps3**2 * jerk),
            "ca": (f_ca, cfg.jerk_std_mps3**2 * jerk)}


def _expand(block: Array) -> Array:
    """(3, 3) per-axis block -> (7, 7) over ``[x, y, vx, vy, ax, ay, ω]`` (axes independent;
    ω carried unchanged: F = 1, Q = ε)."""
    out = np.zeros((_IMM_DIM, _IMM_DIM))
    out[0:6:2, 0:6:2] = block
    out[1:6:2, 1:6:2] = block
    out[_W, _W] = 1.0
    return out


def coordinated_turn(x: Array, dt_s: float) -> tuple[Array, Array]:
    """The nearly-coordinated-turn transition of the IMM state ``[x, y, vx, vy, ax, ay, ω]``:
    ``(f(x), ∂f/∂x)``.

    The velocity rotates at the turn rate ω (speed constant), the position follows the arc
    exactly, ω is constant, and the acceleration is the centripetal one of the new velocity,
    ``a = ω (−vy, vx)`` (so that a "ca" mode mixed from a turning "ct" continues the curve).
    Near ω = 0 the Taylor limits are used (the straight line).
    """
    x = np.asarray(x, dtype=np.float64).reshape(_IMM_DIM)
    vx, vy, w = x[2], x[3], x[_W]
    T = dt_s
    wT = w * T
    s, c = math.sin(wT), math.cos(wT)
    if abs(wT) > 1e-4:
        a_ = s / w  # sin(ωT)/ω
        b_ = (1.0 - c) / w  # (1 − cos(ωT))/ω
        da = (T * c - a_) / w  # ∂a_/∂ω
        db = (T * s - b_) / w  # ∂b_/∂ω
    else:
        a_ = T * (1.0 - wT * wT / 6.0)
        b_ = 0.5 * T * wT
        da = -w * T**3 / 3.0
        db = 0.5 * T * T
    vx1, vy1 = c * vx - s * vy, s * vx + c * vy
    out = np.array([x[0] + a_ * vx - b_ * vy, x[1] + b_ * vx + a_ * vy, vx1, vy1,
                    -w * vy1, w * vx1, w])
    J = np.zeros((_IMM_DIM, _IMM_DIM))
    J[0, 0] = J[1, 1] = 1.0
    J[0, 2], J[0, 3], J[0, _W] = a_, -b_, da * vx - db * vy
    J[1, 2], J[1, 3], J[1, _W] = b_, a_, db * vx + da * vy
    J[2, 2], J[2, 3], J[2, _W] = c, -s, -T * vy1  # ∂v'/∂ω = T (−vy', vx')
    J[3, 2], J[3, 3], J[3, _W] = s, c, T * vx1
    # a' = ω (−vy', vx'): ∂a'/∂v = ω Jrot ∂v'/∂v, ∂a'/∂ω = (−vy', vx') − ω T v'
    J[4, 2], J[4, 3], J[4, _W] = -w * s, -w * c, -vy1 - w * T * vx1
    J[5, 2], J[5, 3], J[5, _W] = w * c, -w * s, vx1 - w * T * vy1
    J[_W, _W] = 1.0
    return out, J


def coordinated_turn_noise(dt_s: float, cfg: TrackerConfig) -> Array:
    """Q of the "ct" mode: white acceleration ``accel_std_mps2`` on each axis (speed changes
    and any unmodelled lateral motion) and white turn acceleration ``yaw_accel_std_rps2`` on ω
    (turns are entered and left)."""
    Q = np.zeros((_IMM_DIM, _IMM_DIM))
    block = _white_accel_block(dt_s, cfg.accel_std_mps2**2)
    for axis in (0, 1):
        idx = np.ix_([axis, axis + 2], [axis, axis + 2])
        Q[idx] = block
    Q[4, 4] = Q[5, 5] = _IMM_EPS_VAR * dt_s
    Q[_W, _W] = cfg.yaw_accel_std_rps2**2 * dt_s
    return Q


class _CoordinatedTurnKF(KalmanFilter):
    """filterpy KalmanFilter whose prediction is the (extended) coordinated-turn model; the
    update (positions: linear) is filterpy's. ``dt`` is set before each prediction."""

    dt = 0.1

    def predict(self, u: Array | None = None, B: Array | None = None, F: Array | None = None,
                Q: Array | None = None) -> None:
        x, J = coordinated_turn(self.x, self.dt)
        self.F = J
        self.x = x.reshape(_IMM_DIM, 1)
        self.P = J @ self.P @ J.T + (self.Q if Q is None else Q)
        self.x_prior = self.x.copy()
        self.P_prior = self.P.copy()


_SERIES_MAX_THETA = 0.5  # |ωT| below: the G_n integrals by their power series
_SERIES_TERMS = 16  # 0.5**16 / 16! < 1e-17


def _arc_integrals(w: Array, T: float) -> tuple[Array, Array, Array]:
    """``G_n = ∫_0^T t^n e^{iωt} dt`` for n = 0, 1, 2 (complex, per element of ``w``): closed
    form ``G_0 = (e^{iωT} − 1)/(iω)``, ``G_n = (T^n e^{iωT} − n G_{n−1})/(iω)`` where
    ``|ωT| >= 0.5``, the power series ``T^{n+1} Σ_k (iωT)^k / (k! (k + n + 1))`` below (no
    cancellation near the straight line)."""
    theta = w * T
    small = np.abs(theta) < _SERIES_MAX_THETA
    e = np.exp(1j * theta)
    iw = 1j * np.where(small, 1.0, w)  # no division by zero in the unused branch
    c0 = (e - 1.0) / iw
    c1 = (T * e - c0) / iw
    c2 = (T * T * e - 2.0 * c1) / iw
    s0 = np.zeros_like(e)
    s1 = np.zeros_like(e)
    s2 = np.zeros_like(e)
    term = np.ones_like(e)  # (iθ)^k / k!
    for k in range(_SERIES_TERMS):
        s0 += term / (k + 1)
        s1 += term / (k + 2)
        s2 += term / (k + 3)
        term = term * (1j * theta) / (k + 1)
    return (np.where(small, T * s0, c0), np.where(small, T * T * s1, c1),
            np.where(small, T**3 * s2, c2))


def _turn_rate(vx: Array | float, vy: Array | float, ax: Array | float, ay: Array | float,
               s0_sq: float = 0.0) -> tuple[Array | float, Array]:
    """The rate at which the velocity turns, ``ω = (v × a) / (|v|² + s0_sq)`` (elementwise),
    and its gradient in ``(vx, vy, ax, ay)`` along a new last axis."""
    n = vx * vx + vy * vy + s0_sq
    w = (vx * ay - vy * ax) / n
    return w, np.stack([(ay - 2.0 * vx * w) / n, (-ax - 2.0 * vy * w) / n, -vy / n, vx / n],
                       axis=-1)


def path_aligned(x: Array, dt_s: float, turn_speed_mps: float,
                 turn: bool = True) -> tuple[Array, Array]:
    """The path-aligned (CTRA-like) transition of IMM states ``x`` (T, 7[, 1]) ``[x, y, vx,
    vy, ax, ay, ω]`` over ``dt_s``: ``(f(x) (T, 7), ∂f/∂x (T, 7, 7))``.

    The Cartesian acceleration ``a`` is read in the path frame of the velocity ``v``: the turn
    rate ``ω_a = (v × a) / (|v|² + s₀²)`` (s₀ = ``turn_speed_mps``; ``v × a / |v|²`` is the
    exact turn rate of a path, s₀ fades it out at a crawl, where the heading is unknown) and
    the tangential part ``a_t = a − ω_a J v`` (J: the rotation by +90°). Over the step the
    tangential acceleration and the turn rate stay constant (constant turn rate and
    acceleration): in complex numbers ``V(t) = (V + t A_t) e^{iω_a t}``, the position its
    integral ``X + V G_0 + A_t G_1`` (:func:`_arc_integrals`), the acceleration ``A' = A_t
    e^{iω_a T} + iω_a V'`` (its path-frame components unchanged). So the velocity turns with
    the path instead of growing along a straight line, as a Cartesian CA extrapolating a
    centripetal acceleration does (which reads a turn as speeding up); with ``ω_a = 0`` it is
    the Cartesian CA exactly. ``turn=False`` (the "lnca" mode): the normal part ``ω_a J v``
    of the acceleration is dropped and the rest, the acceleration along the heading, is
    extrapolated along a straight line (``X + V T + A_t T²/2``, ``V + A_t T``, ``A' = A_t``):
    a CV that keeps a braking's or a pull-away's acceleration, as "nca" does, but not the
    lateral acceleration that position noise makes up on a straight path. The state's own ω
    slot (the "ct" mode's) is carried unchanged. The Jacobian is analytic (checked against
    finite differences in the tests).
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1, _IMM_DIM)
    T = float(dt_s)
    V = x[:, 2] + 1j * x[:, 3]
    A = x[:, 4] + 1j * x[:, 5]
    w, dw = _turn_rate(x[:, 2], x[:, 3], x[:, 4], x[:, 5], turn_speed_mps**2)
    At = A - 1j * w * V
    # the turn rate the step turns with (0: straight), and its derivatives below
    wt = w if turn else np.zeros_like(w)
    G0, G1, G2 = _arc_integrals(wt, T)
    e = np.exp(1j * wt * T)
    Xd = V * G0 + At * G1
    V1 = (V + T * At) * e
    A1 = At * e + 1j * wt * V1
    out = x.copy()
    out[:, 0] += Xd.real
    out[:, 1] += Xd.imag
    out[:, 2], out[:, 3] = V1.real, V1.imag
    out[:, 4], out[:, 5] = A1.real, A1.imag
    # derivatives by vx, vy, ax, ay (columns 2..5; dw from _turn_rate)
    dV = np.array([1.0, 1j, 0.0, 0.0])[None, :]
    dA = np.array([0.0, 0.0, 1.0, 1j])[None, :]
    dAt = dA - 1j * (dw * V[:, None] + w[:, None] * dV)
    dwt = dw if turn else np.zeros_like(dw)
    dX = dV * G0[:, None] + (1j * V * G1)[:, None] * dwt + dAt * G1[:, None] \
        + (1j * At * G2)[:, None] * dwt
    dV1 = (dV + T * dAt) * e[:, None] + (1j * T * V1)[:, None] * dwt
    dA1 = dAt * e[:, None] + (1j * T * At * e)[:, None] * dwt + (1j * V1)[:, None] * dwt \
        + 1j * wt[:, None] * dV1
    J = np.zeros((len(x), _IMM_DIM, _IMM_DIM))
    J[:, 0, 0] = J[:, 1, 1] = J[:, _W, _W] = 1.0
    J[:, 0, 2:6], J[:, 1, 2:6] = dX.real, dX.imag
    J[:, 2, 2:6], J[:, 3, 2:6] = dV1.real, dV1.imag
    J[:, 4, 2:6], J[:, 5, 2:6] = dA1.real, dA1.imag
    return out, J


class _PathAlignedKF(KalmanFilter):
    """filterpy KalmanFilter whose prediction is the (extended) path-aligned model
    (:func:`path_aligned`); the update (positions: linear) is filterpy's. ``dt`` and
    ``turn_speed`` are set before each prediction."""

    dt = 0.1
    turn_speed = 1.0
    turn = True

    def predict(self, u: Array | None = None, B: Array | None = None, F: Array | None = None,
                Q: Array | None = None) -> None:
        x, J = path_aligned(self.x, self.dt, self.turn_speed, self.turn)
        self.F = J[0]
        self.x = x.reshape(_IMM_DIM, 1)
        self.P = self.F @ self.P @ self.F.T + (self.Q if Q is None else Q)
        self.x_prior = self.x.copy()
        self.P_prior = self.P.copy()


def imm_transition_matrix(dt_s: float, sojourn_s: tuple[float, ...],
                          speed_mps: float = 0.0, entry_speed_mps: float = math.inf) -> Array:
    """Markov mode-switch matrix over ``dt_s``; mode 0 is *stationary*, the others move
    (e.g. :data:`IMM_MODES`).

    ``M[i, j]`` = P(mode j at k | mode i at k−1) (filterpy's convention). Mode i is kept with
    probability ``exp(−dt/τ_i)`` (τ = mean sojourn times, so the switching *rates* do not depend
    on the frame rate) and otherwise left for the other modes evenly, except that a vehicle
    comes to a standstill only through low speed: the share of a moving mode that goes to
    *stationary* is scaled by ``exp(−½ (speed/entry_speed)²)`` (``speed_mps``: the current
    combined estimate) and the rest goes to the other moving modes evenly. Without that, a 2σ
    detection error of a car at 8 m/s makes "stationary" as likely as "moving".
    """
    return _transition_matrices(float(dt_s), tuple(sojourn_s),
                                np.array([speed_mps], dtype=np.float64), entry_speed_mps)[0]


def _transition_matrices(dt_s: float, sojourn_s: tuple[float, ...], speeds_mps: Array,
                         entry_speed_mps: float) -> Array:
    """:func:`imm_transition_matrix` for T speeds at once: (T, N, N)."""
    M0, off_diag = _transition_base(dt_s, sojourn_s)
    n = len(M0)
    M = np.repeat(M0[None], len(speeds_mps), axis=0)
    if n > 2:  # per moving row i: M[i, 0] -= leave; M[i, j] += leave / (n - 2), j != 0, i
        g = np.exp(-0.5 * (speeds_mps / entry_speed_mps) ** 2) \
            if math.isfinite(entry_speed_mps) else np.ones(len(speeds_mps))
        leave = M0[None, 1:, 0] * (1.0 - g)[:, None]  # (T, n - 1)
        M[:, 1:, 0] -= leave
        M[:, 1:, 1:] += (leave / (n - 2))[:, :, None] * off_diag  # + 0.0 on the diagonal
    M = np.maximum(M, _IMM_MIN_PROB * 1e-3)  # no exact zero: c̄ = μ M stays > 0
    return np.asarray(M / M.sum(axis=2, keepdims=True))


@functools.lru_cache(maxsize=64)
def _transition_base(dt_s: float, sojourn_s: tuple[float, ...]) -> tuple[Array, Array]:
    """The speed-independent part of :func:`imm_transition_matrix` (read-only): the matrix
    before the stationary entry scaling, and ``1 − I`` over the moving modes."""
    stay = np.exp(-dt_s / np.asarray(sojourn_s, dtype=np.float64))
    n = len(stay)
    M = np.repeat(((1.0 - stay) / (n - 1))[:, None], n, axis=1)
    M[np.arange(n), np.arange(n)] = stay
    off_diag = 1.0 - np.eye(n - 1)
    M.flags.writeable = off_diag.flags.writeable = False
    return M, off_diag


@functools.lru_cache(maxsize=16)
def _imm_step(dt_s: float, cfg: TrackerConfig) -> tuple[tuple[Array | None, Array], ...]:
    """Per mode of ``cfg.imm_modes``, the (F, Q) of one prediction over ``dt_s`` (F None for
    "ct" and the path-aligned modes, whose Jacobians depend on the state). A pure function of
    ``dt_s`` and the (frozen) config, so every track of a frame shares one set (constant frame
    rate: one set per run); read-only arrays."""
    blocks = _axis_blocks(dt_s, cfg)
    eps = _IMM_EPS_VAR * dt_s
    out: list[tuple[Array | None, Array]] = []
    for mode in cfg.imm_modes:
        if mode == "ct":
            F, Q = None, coordinated_turn_noise(dt_s, cfg)
        elif mode in PATH_ALIGNED_TWINS:  # the twin's noise, its own (extended) prediction
            F, Q = None, _expand(blocks[PATH_ALIGNED_TWINS[mode]][1])
            Q[_W, _W] = eps
        else:
            F, Q = _expand(blocks[mode][0]), _expand(blocks[mode][1])
            Q[_W, _W] = eps
            F.flags.writeable = False
        Q.flags.writeable = False
        out.append((F, Q))
    return tuple(out)


@functools.lru_cache(maxsize=16)
def _imm_step_stacked(dt_s: float, cfg: TrackerConfig) -> tuple[Array, Array]:
    """:func:`_imm_step` stacked over the modes: (F (N, 7, 7), Q (N, 7, 7)), read-only; the
    "ct" and path-aligned modes' F is the identity placeholder (their predictions are their
    own). Built directly
    (the same blocks as :func:`_imm_step`): with a jittering frame interval every frame has
    its own dt, so this runs once a frame."""
    blocks = _axis_blocks(dt_s, cfg)
    n = len(cfg.imm_modes)
    F = np.zeros((n, _IMM_DIM, _IMM_DIM))
    Q = np.zeros((n, _IMM_DIM, _IMM_DIM))
    for i, mode in enumerate(cfg.imm_modes):
        if mode == "ct":
            F[i] = np.eye(_IMM_DIM)
            Q[i] = coordinated_turn_noise(dt_s, cfg)
            continue
        f, q = blocks[mode] if mode not in PATH_ALIGNED_TWINS else (
            np.eye(3), blocks[PATH_ALIGNED_TWINS[mode]][1])
        F[i, 0:6:2, 0:6:2] = F[i, 1:6:2, 1:6:2] = f
        Q[i, 0:6:2, 0:6:2] = Q[i, 1:6:2, 1:6:2] = q
        F[i, _W, _W] = 1.0
        Q[i, _W, _W] = _IMM_EPS_VAR * dt_s
    F.flags.writeable = Q.flags.writeable = False
    return F, Q


def _mixing(mu: Array, M: Array) -> tuple[Array, Array]:
    """filterpy's ``IMMEstimator._compute_mixing_probabilities`` for T filters at once (the
    same operations per element): ``c̄ = μ M``, ``ω[i, j] = M[i, j] μ[i] / c̄[j]``; ``mu``
    (T, N), ``M`` (T, N, N) -> (c̄ (T, N), ω (T, N, N))."""
    cbar = (mu[:, None, :] @ M)[:, 0]
    return cbar, (M * mu[:, :, None]) / cbar[:, None, :]


def _mix(xs: Array, Ps: Array, w: Array) -> tuple[Array, Array]:
    """Gaussian mixtures of the N mode estimates ``xs`` (..., N, n, 1), ``Ps`` (..., N, n, n),
    one per column of the weights ``w`` (..., N, K): ``x_k = Σ_j w[j, k] x_j``, ``P_k = Σ_j
    w[j, k] ((x_j − x_k)(x_j − x_k)ᵀ + P_j)``, summed over j in order from zero as filterpy's
    loops do (so the results are bit for bit theirs), the K mixtures (and any leading batch
    axes: all tracks) at once."""
    w4 = w[..., None, None]  # (..., N, K, 1, 1)
    x = (xs[..., :, None, :, :] * w4).sum(axis=-4)  # reduction over j (N < 8: in order)
    y = xs[..., :, None, :, :] - x[..., None, :, :, :]  # (..., N, K, n, 1)
    P = (w4 * (y * np.swapaxes(y, -1, -2) + Ps[..., :, None, :, :])).sum(axis=-4)
    return x, P


def _state_estimate(imm: IMMEstimator) -> None:
    """filterpy's ``IMMEstimator._compute_state_estimate`` (``imm.x``, ``imm.P`` in place)
    through :func:`_mix` (the reference path)."""
    x, P = _mix(np.stack([f.x for f in imm.filters]), np.stack([f.P for f in imm.filters]),
                np.asarray(imm.mu, dtype=np.float64)[:, None])
    imm.x[...] = x[0]
    imm.P[...] = P[0]


class InteractingMultipleModelFilter(_PositionVelocityViews):
    """Interacting multiple model over the modes ``cfg.imm_modes`` (filterpy ``IMMEstimator``).

    All modes share the state ``[x, y, vx, vy, ax, ay, ω]`` (one filterpy KalmanFilter each):
    *stationary* zeroes velocity and acceleration (position random walk of
    ``stationary_pos_std_m`` per √s), *cv* keeps the velocity (white acceleration
    ``accel_std_mps2``) with zero acceleration, *ca* integrates the acceleration (white jerk
    ``jerk_std_mps3``), *nca* is the same model with a low white jerk ``nca_jerk_std_mps3``
    (a smooth mode that, unlike *cv*, keeps the acceleration of a braking or a pull-away
    instead of zeroing it at every mixing; opt-in, see ``rp.tracking.config``), *ct* turns
    the velocity at the turn rate ω (:func:`coordinated_turn`, an extended-Kalman
    prediction; white turn acceleration ``yaw_accel_std_rps2``). The path-aligned modes
    *ctra* / *nctra* (the ca / nca noise) predict along a curve with constant tangential
    acceleration and turn rate read from (v, a), *lnca* (nca's noise) along a straight line
    with the acceleration along the heading only (:func:`path_aligned`; extended-Kalman
    predictions, all tracks at once in the stacked path). The linear and path-aligned modes
    carry ω unchanged. Mode switches follow :func:`imm_transition_matrix` with the mean
    sojourn times ``*_sojourn_s``, re-evaluated for each ``dt`` (so 10 Hz and 30 Hz behave
    alike).

    Why a turn mode: a Cartesian CV (or CA) velocity trails the heading in a turn by ω τ
    (τ: the filter's velocity lag, ~0.5 s at 10 Hz, i.e. 13° at 0.5 rad/s), and the tracker
    pulls the yaw toward the velocity direction; the ct mode's velocity rotates with the turn
    and has no such lag, and its ω comes from the positions alone (the detector's heavy-tailed
    yaw never enters it). :attr:`turn_rate_rps` is the ct mode's ω weighted by its
    probability (the other moving modes do not turn, a stationary vehicle neither).

    Between a prediction and an update the mode probabilities are the predicted ones
    (``c̄ = μ M``), and the combined prior (used by gating and by a coasting track) is weighted
    by them; an unmatched frame keeps ``μ = c̄`` for the next step.
    """

    def __init__(self, imm: IMMEstimator, cfg: TrackerConfig) -> None:
        self.imm = imm
        self._cfg = cfg
        self._modes = cfg.imm_modes
        sojourn = {"stationary": cfg.stationary_sojourn_s, "cv": cfg.cv_sojourn_s,
                   "nca": cfg.nca_sojourn_s, "ca": cfg.ca_sojourn_s, "ct": cfg.ct_sojourn_s}
        self._sojourn = tuple(sojourn[PATH_ALIGNED_TWINS.get(m, m)] for m in self._modes)
        self._ct = self._modes.index("ct") if "ct" in self._modes else None
        self._path = tuple(i for i, m in enumerate(self._modes) if m in PATH_ALIGNED_TWINS)
        self._rate_mode = next((self._modes.index(m) for m in _MANOEUVRE_MODES
                                if m in self._modes), None)

    #: True: every mode's Kalman prediction and update at once on the modes' stacked arrays
    #: (:func:`predict_filters` / :func:`update_filters`, which do all the tracks of a frame
    #: in one array pass; the same products in the same order as filterpy's ``KalmanFilter``);
    #: False: each mode through filterpy's own ``predict`` / ``update``, the reference the
    #: stacked path is pinned to (tests/test_tracking_fastpath.py: same tracks, states to 1e-9)
    stacked = True

    def predict(self, dt_s: float) -> None:
        """``IMMEstimator.predict`` step for step (mixing with ω, each mode's prediction), the
        mixing vectorised over the modes (:func:`_mix`, the same sums) and without filterpy's
        state estimate under the *old* μ, which was overwritten right after: the estimate is
        formed once, with the predicted probabilities c̄."""
        if self.stacked:
            _predict_imm([self], dt_s)
            return
        imm = self.imm
        imm.M = imm_transition_matrix(dt_s, self._sojourn, self.speed_mps,
                                      self._cfg.stationary_entry_speed_mps)
        cbar, omega = _mixing(np.asarray(imm.mu)[None], imm.M[None])
        imm.cbar, imm.omega = cbar[0], omega[0]
        xs, Ps = _mix(np.stack([f.x for f in imm.filters]),
                      np.stack([f.P for f in imm.filters]), imm.omega)
        for i, (f, (F, Q)) in enumerate(zip(imm.filters, _imm_step(dt_s, self._cfg),
                                            strict=True)):
            if F is None:  # ct, path-aligned: their own (extended) predictions
                f.dt = dt_s
            else:
                f.F = F
            f.Q = Q
            f.x, f.P = xs[i], Ps[i]
            f.predict()
            _cap_variance(f.P, _W, _MAX_YAW_RATE_VAR)
        imm.mu = imm.cbar.copy()
        _state_estimate(imm)

    def update(self, xy_m: Array, R: Array | None = None) -> None:
        """``IMMEstimator.update`` step for step, with each mode's likelihood N(y; 0, S) in
        closed form (:func:`_likelihood_2d`) instead of filterpy's scipy ``logpdf`` (an
        eigendecomposition per call: a fifth of the tracker's time)."""
        z = np.asarray(xy_m, dtype=np.float64).reshape(2, 1)
        Rm = self.R if R is None else np.asarray(R, dtype=np.float64)
        if self.stacked:
            _update_imm([self], z.reshape(1, 2), Rm.reshape(1, 2, 2))
            return
        imm = self.imm
        for i, f in enumerate(imm.filters):
            f.R = Rm
            f.update(z)
            imm.likelihood[i] = _likelihood_2d(f)
        mu = imm.cbar * imm.likelihood
        imm.mu = mu / np.sum(mu)
        cbar, omega = _mixing(imm.mu[None], imm.M[None])  # from the unfloored posterior,
        imm.cbar, imm.omega = cbar[0], omega[0]            # as filterpy
        mu = np.maximum(imm.mu, _IMM_MIN_PROB)   # then the floor, and one state estimate
        imm.mu = mu / mu.sum()
        _state_estimate(imm)
        imm.x_post, imm.P_post = imm.x.copy(), imm.P.copy()

    @property
    def R(self) -> Array:
        return np.asarray(self._cfg.meas_std_m**2 * np.eye(2))

    def innovation(self, xy_m: Array, R: Array | None = None) -> tuple[Array, Array]:
        S = self.imm.P[:2, :2] + (self.R if R is None else R)
        return np.asarray(xy_m, dtype=np.float64) - self.xy_m, S

    @property
    def modes(self) -> tuple[str, ...]:
        return self._modes

    @property
    def mode_probabilities(self) -> Array:
        """Current probabilities of :attr:`modes` (predicted ones after a prediction)."""
        return np.asarray(self.imm.mu, dtype=np.float64).copy()

    @property
    def stationary_prob(self) -> float | None:
        return float(self.imm.mu[0])

    @property
    def xy_m(self) -> Array:
        return np.asarray(self.imm.x[:2, 0], dtype=np.float64)

    @property
    def velocity_mps(self) -> Array:
        return np.asarray(self.imm.x[2:4, 0], dtype=np.float64)

    @property
    def acceleration_mps2(self) -> Array:
        return np.asarray(self.imm.x[4:6, 0], dtype=np.float64)

    @property
    def turn_rate_rps(self) -> float | None:
        """P(ct) · ω_ct, the turn rate from the positions alone (None without a ct mode).

        Not :attr:`yaw_rate_rps` (None: the tracker keeps deriving its yaw rate from the yaw):
        predicting the smoothed yaw with it gave a worse heading (p95 6.1° vs 4.5° on the
        benchmark traffic), because the ct mode's ω builds up only ~1 s into a turn."""
        if self._ct is None:
            return None
        f = self.imm.filters[self._ct]
        return float(self.imm.mu[self._ct] * f.x[_W, 0])

    def velocity_turn_rate(self) -> tuple[float, float] | None:
        """(ω, σ_ω): the rate at which the velocity turns, ``ω = (v × a) / |v|²``, and its
        1 σ through the Jacobian of ω in (v, a), both from the *manoeuvre* mode (the first of
        ca, ctra, nca, nctra, lnca in ``imm_modes``: the mode whose acceleration follows a
        turn's centripetal acceleration; the combined estimate's is pulled toward 0 by
        the cv mode's a = 0 whenever cv dominates). None without such a mode or below
        ``ctra_turn_speed_mps``. A vehicle that does not slip turns at this rate: it is the
        heading filter's kinematic yaw-rate measurement (``rp.tracking.heading``)."""
        if self._rate_mode is None:
            return None
        f = self.imm.filters[self._rate_mode]
        vx, vy, ax, ay = (float(c) for c in f.x[2:6, 0])
        if vx * vx + vy * vy < self._cfg.ctra_turn_speed_mps**2:
            return None
        w, J = _turn_rate(vx, vy, ax, ay)
        return float(w), float(np.sqrt(max(float(J @ f.P[2:6, 2:6] @ J), 0.0)))

    @property
    def speed_mps(self) -> float:
        return float(np.hypot(*self.velocity_mps))

    @property
    def _P(self) -> Array:
        return np.asarray(self.imm.P, dtype=np.float64)


_LOG_2PI = math.log(2.0 * math.pi)


def _likelihood_2d(kf: KalmanFilter) -> float:
    """``kf.likelihood`` of its last 2-D update, N(y; 0, S) = exp(-(yᵀS⁻¹y + ln|S| + 2 ln 2π)/2)
    from the filter's own innovation ``y``, ``S`` and ``SI = S⁻¹``, floored at the smallest
    positive float like filterpy's; filterpy's own (scipy) path where S is not positive
    definite."""
    S, y = kf.S, kf.y.reshape(2)
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    if not (det > 0.0 and S[0, 0] > 0.0 and math.isfinite(det)):
        return float(kf.likelihood)
    maha = float(y @ kf.SI @ y)
    return max(math.exp(-0.5 * (maha + math.log(det) + 2.0 * _LOG_2PI)), sys.float_info.min)


def _groups(filters: Sequence[MotionFilter]) -> tuple[list[list[InteractingMultipleModelFilter]],
                                                      list[int]]:
    """The stacked IMM filters grouped by their config (one set of modes, F, Q, sojourn
    times per group), and the indices of the others (each on its own)."""
    groups: dict[int, list[InteractingMultipleModelFilter]] = {}
    alone = []
    for i, f in enumerate(filters):
        if isinstance(f, InteractingMultipleModelFilter) and f.stacked:
            groups.setdefault(id(f._cfg), []).append(f)
        else:
            alone.append(i)
    return list(groups.values()), alone


def predict_filters(filters: Sequence[MotionFilter], dt_s: float) -> None:
    """``f.predict(dt_s)`` for every filter: the IMMs (:attr:`InteractingMultipleModelFilter.
    stacked`) of one config in one array pass over all their tracks and modes, stacked
    ``(tracks, modes, 7, 7)``, the others one by one. The same result as predicting each
    alone (the same products per track and mode)."""
    groups, alone = _groups(filters)
    for group in groups:
        _predict_imm(group, dt_s)
    for i in alone:
        filters[i].predict(dt_s)


def update_filters(filters: Sequence[MotionFilter], xy_m: Array, R: Array) -> None:
    """``filters[k].update(xy_m[k], R[k])`` for every k (``xy_m`` (T, 2), ``R`` (T, 2, 2)),
    the stacked IMMs of one config in one array pass (:func:`predict_filters`)."""
    xy_m = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    R = np.asarray(R, dtype=np.float64).reshape(-1, 2, 2)
    index = {id(f): k for k, f in enumerate(filters)}
    groups, alone = _groups(filters)
    for group in groups:
        rows = [index[id(f)] for f in group]
        _update_imm(group, xy_m[rows], R[rows])
    for i in alone:
        filters[i].update(xy_m[i], R[i])


def _stack_modes(imms: list[IMMEstimator]) -> tuple[Array, Array]:
    """The modes' states of T estimators: x (T, N, 7, 1), P (T, N, 7, 7)."""
    return (np.array([[f.x for f in imm.filters] for imm in imms], dtype=np.float64),
            np.array([[f.P for f in imm.filters] for imm in imms], dtype=np.float64))


def _predict_imm(fs: Sequence[InteractingMultipleModelFilter], dt_s: float) -> None:
    """The stacked IMM prediction of T filters of one config (:meth:`InteractingMultiple
    ModelFilter.predict`'s steps on (T, N, ...) arrays): mode-switch matrices from each
    track's speed, mixing, F x and F P Fᵀ + Q per mode (the ct mode's extended prediction),
    the ω-variance cap, the estimate under the predicted probabilities c̄."""
    f0 = fs[0]
    cfg = f0._cfg
    imms = [f.imm for f in fs]
    est = np.array([imm.x for imm in imms], dtype=np.float64)  # (T, 7, 1)
    speeds = np.hypot(est[:, 2, 0], est[:, 3, 0])
    M = _transition_matrices(float(dt_s), f0._sojourn, speeds, cfg.stationary_entry_speed_mps)
    mu = np.array([imm.mu for imm in imms], dtype=np.float64)
    cbar, omega = _mixing(mu, M)
    xs0, Ps0 = _stack_modes(imms)
    xs, Ps = _mix(xs0, Ps0, omega)
    F, Q = _imm_step_stacked(dt_s, cfg)
    x = F @ xs  # filterpy: x = F x, P = (F P) Fᵀ + Q, per mode
    P = F @ Ps @ F.transpose(0, 2, 1) + Q
    ct = f0._ct
    if ct is not None:  # the coordinated turn: its extended prediction, per track
        for k, imm in enumerate(imms):
            x_ct, J = coordinated_turn(xs[k, ct], dt_s)
            x[k, ct] = x_ct.reshape(_IMM_DIM, 1)
            P[k, ct] = J @ Ps[k, ct] @ J.T + Q[ct]
            imm.filters[ct].F, imm.filters[ct].dt = J, dt_s
    for i in f0._path:  # the path-aligned modes: their extended predictions, all tracks at once
        x_pa, J = path_aligned(xs[:, i], dt_s, cfg.ctra_turn_speed_mps,
                               cfg.imm_modes[i] in TURNING_PATH_MODES)
        x[:, i] = x_pa[:, :, None]
        P[:, i] = J @ Ps[:, i] @ np.swapaxes(J, -1, -2) + Q[i]
        for imm, Jk in zip(imms, J, strict=True):
            imm.filters[i].F, imm.filters[i].dt = Jk, dt_s
    _cap_variance(P, _W, _MAX_YAW_RATE_VAR)
    ex, eP = _mix(x, P, cbar[:, :, None])
    for imm, Mk, cbk, omk, xk, Pk, exk, ePk in zip(imms, M, cbar, omega, x, P, ex, eP,
                                                  strict=True):
        imm.M, imm.cbar, imm.omega, imm.mu = Mk, cbk, omk, cbk.copy()
        for f, xi, Pi in zip(imm.filters, xk, Pk, strict=True):
            f.x, f.P = xi, Pi
        imm.x[...] = exk[0]
        imm.P[...] = ePk[0]


def _update_imm(fs: Sequence[InteractingMultipleModelFilter], z: Array, R: Array) -> None:
    """The stacked IMM update of T filters with ``z`` (T, 2), ``R`` (T, 2, 2): filterpy's
    ``KalmanFilter.update`` for every track and mode at once (they share ``H = [I2 0]``, so
    ``H x`` and ``P Hᵀ`` are slices), the same products in the same order: ``y = z − H x``,
    ``S = H P Hᵀ + R``, ``K = P Hᵀ S⁻¹``, ``x += K y``, Joseph-form ``P = (I − K H) P (I −
    K H)ᵀ + K R Kᵀ``; each mode's likelihood N(y; 0, S) in closed form (:func:`_likelihood_2d`),
    then ``IMMEstimator.update``'s probabilities, mixing and estimate (the floored μ).
    Writes each mode's x, P, y, S, SI, K, R, z (and clears its cached likelihood, as filterpy
    does)."""
    imms = [f.imm for f in fs]
    xs, Ps = _stack_modes(imms)
    n_modes = xs.shape[1]
    zc = z.reshape(-1, 1, 2, 1)
    Rm = R.reshape(-1, 1, 2, 2)
    y = zc - xs[:, :, :2]  # (T, N, 2, 1)
    PHT = Ps[:, :, :, :2]
    S = PHT[:, :, :2] + Rm
    SI = np.linalg.inv(S)
    K = PHT @ SI
    x = xs + K @ y
    I_KH = np.repeat(np.eye(_IMM_DIM)[None, None], len(fs), axis=0).repeat(n_modes, axis=1)
    I_KH[:, :, :, :2] -= K
    P = I_KH @ Ps @ np.swapaxes(I_KH, -1, -2) + K @ Rm @ np.swapaxes(K, -1, -2)
    lik = _likelihoods_2d(y[..., 0], S, SI)  # (T, N), NaN where S is not positive definite
    for imm, Rk, zk, yk, Sk, SIk, Kk, xk, Pk in zip(imms, R, zc[:, 0], y, S, SI, K, x, P,
                                                 strict=True):
        for f, yi, Si, SIi, Ki, xi, Pi in zip(imm.filters, yk, Sk, SIk, Kk, xk, Pk,
                                              strict=True):
            f._log_likelihood = f._likelihood = f._mahalanobis = None
            f.R, f.y, f.S, f.SI, f.K, f.x, f.P, f.z = Rk, yi, Si, SIi, Ki, xi, Pi, zk
    for k, i in zip(*np.nonzero(np.isnan(lik)), strict=True):  # filterpy's own (scipy) path
        lik[k, i] = float(imms[k].filters[i].likelihood)
    cbar0 = np.array([imm.cbar for imm in imms], dtype=np.float64)
    mu = cbar0 * lik
    mu = mu / mu.sum(axis=1, keepdims=True)
    cbar, omega = _mixing(mu, np.array([imm.M for imm in imms], dtype=np.float64))
    mu_floor = np.maximum(mu, _IMM_MIN_PROB)  # from the unfloored posterior, as filterpy;
    mu_floor = mu_floor / mu_floor.sum(axis=1, keepdims=True)  # then the floor, one estimate
    ex, eP = _mix(x, P, mu_floor[:, :, None])
    for imm, lk, cbk, omk, muk, exk, ePk in zip(imms, lik, cbar, omega, mu_floor, ex, eP,
                                               strict=True):
        imm.likelihood[:] = lk
        imm.cbar, imm.omega, imm.mu = cbk, omk, muk
        imm.x[...] = exk[0]
        imm.P[...] = ePk[0]
        imm.x_post, imm.P_post = imm.x.copy(), imm.P.copy()


def _likelihoods_2d(y: Array, S: Array, SI: Array) -> Array:
    """:func:`_likelihood_2d` of (..., 2) innovations ``y`` with (..., 2, 2) ``S``, ``SI = S⁻¹``
    at once; NaN where S is not positive definite (the caller takes filterpy's value)."""
    det = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
    ok = (det > 0.0) & (S[..., 0, 0] > 0.0) & np.isfinite(det)
    maha = ((y[..., None, :] @ SI)[..., 0, :] * y).sum(axis=-1)  # (yᵀ S⁻¹) y, as 1-D @
    # where S is not positive definite: log 1 and maha 0 (no warnings), NaN in the result
    lik = np.maximum(np.exp(-0.5 * (np.where(ok, maha, 0.0) + np.log(np.where(ok, det, 1.0))
                                    + 2.0 * _LOG_2PI)), sys.float_info.min)
    return np.where(ok, lik, np.nan)


def make_motion_filter(cfg: TrackerConfig, xy_m: Array, yaw_rad: float,
                       R: Array | None = None,
                       velocity_prior: tuple[Array, Array] | None = None) -> MotionFilter:
    """The one factory: H, R, P0 (and F, Q per step) of ``cfg.motion_model`` at a new track.

    ``xy_m`` is the birth detection's position, ``yaw_rad`` its yaw (used by ctrv only), ``R``
    its (2, 2) measurement covariance (default ``meas_std_m² I``), which is also P0 of the
    position. ``velocity_prior`` (mean (2,), covariance (2, 2); e.g. the site's flow,
    :mod:`.flow`) replaces the velocity 0 ± ``init_speed_std_mps`` of imm and cv (ctrv
    ignores it: its polar state has no Gaussian counterpart).
    """
    r = cfg.meas_std_m**2
    R0 = r * np.eye(2) if R is None else np.asarray(R, dtype=np.float64).reshape(2, 2)
    v0, Pv = (None, None) if velocity_prior is None else (
        np.asarray(velocity_prior[0], dtype=np.float64).reshape(2),
        np.asarray(velocity_prior[1], dtype=np.float64).reshape(2, 2))
    if cfg.motion_model == "imm":
        p0 = np.diag([r, r, cfg.init_speed_std_mps**2, cfg.init_speed_std_mps**2,
                      cfg.init_accel_std_mps2**2, cfg.init_accel_std_mps2**2,
                      cfg.init_yaw_rate_std_rps**2])
        p0[:2, :2] = R0
        if Pv is not None:
            p0[2:4, 2:4] = Pv
        vx, vy = (0.0, 0.0) if v0 is None else v0
        filters = []
        for mode in cfg.imm_modes:
            kind = (_CoordinatedTurnKF if mode == "ct" else _PathAlignedKF
                    if mode in PATH_ALIGNED_TWINS else KalmanFilter)
            kf = kind(dim_x=_IMM_DIM, dim_z=2)
            if mode in PATH_ALIGNED_TWINS:
                kf.turn_speed = cfg.ctra_turn_speed_mps
                kf.turn = mode in TURNING_PATH_MODES
            kf.x = np.array([[xy_m[0]], [xy_m[1]], [vx], [vy], [0.0], [0.0], [0.0]])
            kf.H = _H7.copy()
            kf.R = R0.copy()
            kf.P = p0.copy()
            filters.append(kf)
        mu0 = np.array([cfg.imm_initial_probs[IMM_PROB_MODES.index(
            PATH_ALIGNED_TWINS.get(m, m))] for m in cfg.imm_modes])
        mu0 = np.maximum(mu0, _IMM_MIN_PROB)
        imm = IMMEstimator(filters, mu0 / mu0.sum(), np.full((len(filters),) * 2,
                                                               1.0 / len(filters)))
        return InteractingMultipleModelFilter(imm, cfg)
    if cfg.motion_model == "cv":
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x = np.array([[xy_m[0]], [xy_m[1]], [0.0], [0.0]])
        kf.H = _H.copy()
        kf.R = R0.copy()
        kf.P = np.diag([r, r, cfg.init_speed_std_mps**2, cfg.init_speed_std_mps**2])
        kf.P[:2, :2] = R0
        if v0 is not None:
            kf.x[2:4, 0] = v0
            kf.P[2:4, 2:4] = Pv
        return ConstantVelocityFilter(kf, cfg.accel_std_mps2)
    points = MerweScaledSigmaPoints(5, alpha=1.0, beta=2.0, kappa=0.0, subtract=_ctrv_residual)
    ukf = UnscentedKalmanFilter(dim_x=5, dim_z=2, dt=0.1, hx=_ctrv_hx, fx=_ctrv_fx,
                                points=points, x_mean_fn=_ctrv_mean, residual_x=_ctrv_residual)
    ukf.x = np.array([xy_m[0], xy_m[1], 0.0, wrap_angle(yaw_rad), 0.0])
    ukf.R = R0.copy()
    ukf.P = np.diag([r, r, cfg.init_speed_std_mps**2, cfg.init_yaw_std_rad**2,
                     cfg.init_yaw_rate_std_rps**2])
    ukf.P[:2, :2] = R0
    return ConstantTurnRateFilter(ukf, cfg)
