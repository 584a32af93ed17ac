"""Longitudinal motion of vehicles along their paths: IDM car-following with curve speed
limits, stop-line holds and a jerk-limited acceleration response.

Conventions
- Simulation clock ``t_s`` in seconds (the roadside clock of the run: frame 0 at t = 0; the
  simulation starts earlier so the UAV, which starts recording first, sees the same motion).
- Each vehicle moves along its :class:`~rp.synth.paths.Path`: its *centre* is at arc length s;
  its yaw is the path tangent there (``wrap_angle``), its speed v = ds/dt >= 0 (no reversing),
  velocity (vx, vy) = v (cos yaw, sin yaw), yaw rate = v * curvature.
- Model: Intelligent Driver Model (Treiber 2000) towards the desired speed, capped by the
  curve limit sqrt(a_lat_max / |kappa|) looked up ``LOOKAHEAD_M`` ahead; obstacles are other
  vehicles whose centre lies in the corridor of the path ahead, and a virtual wall at the stop
  line while a hold is active. A hold ends at ``hold_until_s`` once the intersection box holds
  no vehicle from another leg. The commanded acceleration is followed with time constant
  ``TAU_S`` and a jerk limit (larger for emergency braking).
- ``car_following="acc"`` (opt-in; the rendered training / held-out runs keep the IDM): the
  ACC model of Treiber & Kesting (*Traffic Flow Dynamics*, Springer 2013, §11.3.7; the
  "improved IDM" of §11.3.6 blended with the constant-acceleration heuristic (CAH), coolness
  c = 0.99), same parameters. The IDM brakes much harder than needed when it closes on a
  standing leader or the stop line (its s*/s term reacts to the closing speed as if the gap
  were an emergency); the CAH takes the deceleration that just stops in the gap, and the ACC
  brakes at most ~b beyond it, so queue stops stay near the comfortable deceleration b.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError
from ..geometry import wrap_angle
from .paths import DS_M, Path

__all__ = ["Plan", "Trajectory", "States", "simulate", "A_LAT_MAX", "CAR_FOLLOWING"]

Array = NDArray[np.float64]
A_LAT_MAX = 2.2          # m/s^2, comfortable lateral acceleration in turns
B_COMF = 2.0             # m/s^2, IDM comfortable deceleration
HEADWAY_S = 1.3
JAM_GAP_M = 2.0
LOOKAHEAD_M = 55.0
TAU_S = 0.4
JERK_MAX = 4.0           # m/s^3
JERK_EMERGENCY = 20.0
STOP_BEHIND_M = 0.8      # front bumper stops this far before the stop line's outer edge
V_MAX = 15.0
CAR_FOLLOWING = ("idm", "acc")
ACC_COOLNESS = 0.99  # Treiber & Kesting 2013, §11.3.7 (c = 0.99)


@dataclass(frozen=True, eq=False)
class Plan:
    """What one vehicle does in a run (inputs to :func:`simulate`)."""

    vehicle_id: int
    class_name: str
    length_m: float
    width_m: float
    path: Path
    v_des_mps: float
    s0_m: float                     # centre arc length at the simulation start
    v0_mps: float
    a_max_mps2: float = 1.8
    hold_until_s: float | None = None   # None: no hold; inf: stands for the whole run

    def __post_init__(self) -> None:
        if not 0.0 < self.v_des_mps <= V_MAX or not 0.0 <= self.v0_mps <= V_MAX:
            raise ConfigError(f"Plan vehicle {self.vehicle_id}: v_des_mps={self.v_des_mps!r}, "
                              f"v0_mps={self.v0_mps!r}; expected within (0, {V_MAX}] m/s")


class States:
    """Vehicle states at times ``t_s`` (all arrays (T,) float64)."""

    __slots__ = ("t_s", "x_m", "y_m", "yaw_rad", "speed_mps", "vx_mps", "vy_mps",
                 "yaw_rate_rps")

    def __init__(self, **kw: Array) -> None:
        for k in self.__slots__:
            setattr(self, k, kw[k])


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Simulated motion: ``t_s``, ``s_m``, ``v_mps`` (T,) on the simulation grid."""

    plan: Plan
    t_s: Array
    s_m: Array
    v_mps: Array
    a_mps2: Array

    def states(self, t_s: Array | Sequence[float]) -> States:
        """Interpolated states at times ``t_s`` (clamped to the simulated span)."""
        t = np.asarray(t_s, dtype=np.float64)
        s = np.interp(t, self.t_s, self.s_m)
        v = np.interp(t, self.t_s, self.v_mps)
        x, y, psi, kappa = self.plan.path.at(s)
        return States(t_s=t, x_m=x, y_m=y, yaw_rad=np.asarray(wrap_angle(psi)), speed_mps=v,
                      vx_mps=v * np.cos(psi), vy_mps=v * np.sin(psi), yaw_rate_rps=v * kappa)


def _curve_limits(p: Plan) -> Array:
    k = np.abs(p.path.kappa_per_m)
    return np.minimum(p.v_des_mps, np.sqrt(A_LAT_MAX / np.maximum(k, 1e-6)))


def _lead(i: int, plans: Sequence[Plan], s: Array, v: Array, xy: Array,
          psi: Array, a: Array | None = None) -> tuple[float, float, float]:
    """(gap to the nearest obstacle vehicle ahead in i's corridor, its speed along the path,
    its acceleration along the path (0 without ``a``))."""
    p = plans[i]
    i0 = int(s[i] / DS_M)
    idx = np.arange(i0, min(i0 + int(LOOKAHEAD_M / DS_M), len(p.path.s_m)), 5)
    if len(idx) < 2:
        return np.inf, 0.0, 0.0
    win = p.path.xy_m[idx]
    best = (np.inf, 0.0, 0.0)
    # a vehicle this far away cannot be in the corridor ahead (the window lies within
    # LOOKAHEAD_M of vehicle i, a footprint reaches < 10 m): skipping it changes nothing
    near = np.hypot(xy[:, 0] - xy[i, 0], xy[:, 1] - xy[i, 1]) <= LOOKAHEAD_M + 20.0
    near[i] = False
    js = np.flatnonzero(near)
    if len(js) == 0:
        return best
    d = np.hypot(win[None, :, 0] - xy[js, 0, None], win[None, :, 1] - xy[js, 1, None])
    k = np.argmin(d, axis=1)
    dk = d[np.arange(len(js)), k]
    dpsi = psi[js] - p.path.psi_rad[idx[k]]
    c, sn = np.abs(np.cos(dpsi)), np.abs(np.sin(dpsi))
    half_l = np.array([plans[j].length_m for j in js]) / 2
    half_w = np.array([plans[j].width_m for j in js]) / 2
    lat = half_l * sn + half_w * c
    ok = (k != 0) & ~(dk > p.width_m / 2 + lat + 0.4)
    if not ok.any():
        return best
    along = half_l * c + half_w * sn
    gap = p.path.s_m[idx[k]] - s[i] - p.length_m / 2 - along
    gap = np.where(ok, gap, np.inf)
    m = int(np.argmin(gap))
    if gap[m] < best[0]:
        a_lead = 0.0 if a is None else float(a[js[m]] * np.cos(dpsi[m]))
        best = (float(gap[m]), float(v[js[m]] * np.cos(dpsi[m])), a_lead)
    return best


def _idm(p: Plan, v: float, v0: float, gap: float, v_lead: float) -> float:
    free = 1.0 - (v / max(v0, 0.1)) ** 4
    if not np.isfinite(gap):
        return p.a_max_mps2 * free
    s_star = JAM_GAP_M + max(0.0, v * HEADWAY_S + v * (v - v_lead)
                             / (2 * np.sqrt(p.a_max_mps2 * B_COMF)))
    return p.a_max_mps2 * (free - (s_star / max(gap, 0.05)) ** 2)


def _iidm(p: Plan, v: float, v0: float, gap: float, v_lead: float) -> float:
    """Improved IDM (Treiber & Kesting 2013, eq. 11.23-11.26, δ = 4): no over-acceleration
    near the desired speed and no braking below it beyond what the gap asks for."""
    a_max, v0 = p.a_max_mps2, max(v0, 0.1)
    if v <= v0:
        free = a_max * (1.0 - (v / v0) ** 4)
    else:
        free = -B_COMF * (1.0 - (v0 / v) ** (a_max * 4 / B_COMF))
    if not np.isfinite(gap):
        return free
    s_star = JAM_GAP_M + max(0.0, v * HEADWAY_S + v * (v - v_lead)
                             / (2 * np.sqrt(a_max * B_COMF)))
    z = s_star / max(gap, 0.05)
    if v <= v0:
        if z >= 1.0:
            return a_max * (1.0 - z * z)
        return free * (1.0 - z ** (2 * a_max / free)) if free > 1e-9 else 0.0
    return free + a_max * (1.0 - z * z) if z >= 1.0 else free


def _cah(v: float, gap: float, v_lead: float, a_lead: float, a_max: float) -> float:
    """Constant-acceleration heuristic (Treiber & Kesting 2013, eq. 11.27): the acceleration
    that avoids a crash if the leader keeps its acceleration (capped at ``a_max``) and the
    follower reacts at once; toward a standing obstacle: −v²/(2 gap)."""
    a_l = min(a_lead, a_max)
    dvp = max(v - v_lead, 0.0)
    denom = v_lead * v_lead - 2.0 * gap * a_l
    if v_lead * dvp < -2.0 * gap * a_l and denom != 0.0:
        return v * v * a_l / denom
    return a_l - 0.5 * dvp * dvp / max(gap, 1e-4)


def _acc(p: Plan, v: float, v0: float, gap: float, v_lead: float, a_lead: float) -> float:
    """ACC model (Treiber & Kesting 2013, eq. 11.28): the IIDM where it brakes less than the
    CAH, otherwise the CAH plus at most ~``B_COMF`` (tanh blend, coolness ``ACC_COOLNESS``)."""
    a_iidm = _iidm(p, v, v0, gap, v_lead)
    if not np.isfinite(gap):
        return a_iidm
    a_cah = _cah(v, gap, v_lead, a_lead, p.a_max_mps2)
    if a_iidm >= a_cah:
        return a_iidm
    c = ACC_COOLNESS
    return (1.0 - c) * a_iidm + c * (a_cah + B_COMF * np.tanh((a_iidm - a_cah) / B_COMF))


def _box_busy(i: int, plans: Sequence[Plan], xy: Array, half_m: float) -> bool:
    leg = plans[i].path.movement.frm
    inside = (np.abs(xy[:, 0]) < half_m) & (np.abs(xy[:, 1]) < half_m)
    return any(inside[j] and plans[j].path.movement.frm != leg
               for j in range(len(plans)) if j != i)


def _command(i: int, plans: Sequence[Plan], s: Array, v: Array, xy: Array, psi: Array,
             vlim: list[Array], holding: bool, a: Array | None = None) -> float:
    """Commanded acceleration of vehicle i: the IDM (``a`` None) or the ACC model (``a``: every
    vehicle's current acceleration, the leader's enters the CAH)."""
    p = plans[i]
    k = int(s[i] / DS_M)
    ahead = vlim[i][k:k + int(LOOKAHEAD_M / DS_M):5]
    dist = np.maximum(np.arange(len(ahead)) * 5 * DS_M, 2.0)
    a_curve = float(np.min((ahead ** 2 - v[i] ** 2) / (2 * dist))) if len(ahead) else 0.0
    gap, v_lead, a_lead = _lead(i, plans, s, v, xy, psi, a)
    if holding:
        wall = p.path.stop_s_m - STOP_BEHIND_M + JAM_GAP_M - (s[i] + p.length_m / 2)
        if wall < gap:
            gap, v_lead, a_lead = wall, 0.0, 0.0
    if a is None:
        cmd = _idm(p, v[i], float(vlim[i][k]), gap, v_lead)
    else:
        cmd = _acc(p, v[i], float(vlim[i][k]), gap, v_lead, a_lead)
    return min(cmd, a_curve) if a_curve < 0 else cmd


def simulate(plans: Sequence[Plan], t0_s: float, t1_s: float, dt_s: float = 0.02,
             box_half_m: float = 12.5, car_following: str = "idm") -> list[Trajectory]:
    """Integrate all vehicles together from t0_s to t1_s (explicit Euler, step dt_s) with the
    ``car_following`` model (``CAR_FOLLOWING``; module docstring)."""
    if car_following not in CAR_FOLLOWING:
        raise ConfigError(f"simulate: car_following={car_following!r}; expected one of "
                          f"{CAR_FOLLOWING}")
    acc = car_following == "acc"
    n_steps = int(np.ceil((t1_s - t0_s) / dt_s)) + 1
    t = t0_s + dt_s * np.arange(n_steps)
    n = len(plans)
    s = np.array([p.s0_m for p in plans], dtype=np.float64)
    v = np.array([p.v0_mps for p in plans], dtype=np.float64)
    a = np.zeros(n)
    released = [p.hold_until_s is None for p in plans]
    vlim = [_curve_limits(p) for p in plans]
    out_s, out_v, out_a = (np.empty((n_steps, n)) for _ in range(3))
    for step, now in enumerate(t):
        out_s[step], out_v[step], out_a[step] = s, v, a
        pos = [p.path.at(s[i]) for i, p in enumerate(plans)]
        xy = np.array([[q[0], q[1]] for q in pos], dtype=np.float64)
        psi = np.array([q[2] for q in pos], dtype=np.float64)
        for i, p in enumerate(plans):
            if released[i]:
                continue
            past = s[i] + p.length_m / 2 > p.path.stop_s_m - STOP_BEHIND_M + 1.0
            if past or (now >= float(p.hold_until_s or 0.0)
                        and not _box_busy(i, plans, xy, box_half_m)):
                released[i] = True
        a_now = a.copy() if acc else None  # every vehicle sees the others' current a
        for i, p in enumerate(plans):
            cmd = float(np.clip(_command(i, plans, s, v, xy, psi, vlim, not released[i], a_now),
                                -7.0, p.a_max_mps2))
            jerk = JERK_EMERGENCY if cmd < -3.5 else JERK_MAX
            a[i] += float(np.clip((cmd - a[i]) * dt_s / TAU_S, -jerk * dt_s, jerk * dt_s))
        v_new = np.clip(v + a * dt_s, 0.0, V_MAX)
        a = np.where((v_new <= 0.0) & (a < 0), 0.0, a)
        s = np.minimum(s + 0.5 * (v + v_new) * dt_s,
                       np.array([p.path.length_m - 1.0 for p in plans]))
        v = v_new
    return [Trajectory(p, t, out_s[:, i].copy(), out_v[:, i].copy(), out_a[:, i].copy())
            for i, p in enumerate(plans)]

