"""Smoothed trajectories: fixed-interval (RTS) offline, fixed-lag online (ROS-free).

Input: a tracker's *history* (``Tracker(..., record_history=True).history``): per track id, one
:class:`HistoryEntry` per frame the track was alive — the published snapshot and, when the
track was matched, the detection position and its measurement covariance R.

Model: constant acceleration per axis, state ``[x, y, vx, vy, ax, ay]``, white jerk of intensity
``smooth_jerk_std_mps3²`` (``rp.tracking.motion``'s "ca" mode), the true
stamp intervals, the matched detections with their own R (times the tracker's adaptive scale at
that frame), P0 from the first detection and ``init_speed_std_mps`` /
``init_accel_std_mps2``. A forward Kalman pass (filterpy ``KalmanFilter``) is followed by
filterpy's Rauch–Tung–Striebel smoother with the per-step F and Q. Per track:

- only tracks that were ever confirmed are output, from their first to their *last matched*
  frame (offline, the end of a track is known: no coasting tail, no ghost), tentative frames
  included (the smoother knows they became a vehicle);
- speed = |v| of the smoothed velocity; *stopped* (speed, velocity and yaw rate 0,
  ``moving = False``) with the tracker's hysteresis thresholds ``stop_enter_speed_mps`` /
  ``stop_exit_speed_mps`` applied to the smoothed speed;
- yaw: the direction of the smoothed velocity while the vehicle moves faster than
  ``heading_min_speed_mps`` (aligned with the tracker's π-resolved yaw), else the tracker's yaw;
  yaw rate from the smoothed velocity (``(vx ay − vy ax) / |v|²``) while moving;
- sizes and score: the tracker's.

:func:`smooth_history` smooths whole tracks (``bag_tool eval --smooth``, ``bag_tool tracks``).
:class:`FixedLagSmoother` gives, at each new frame ``t``, the smoothed states at the latest
frame ``≤ t − lag_s`` using the history so far (the same RTS over the window since the
track's birth, truncated at ``t``): a delay of ``lag_s`` for accuracy close to offline.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import replace
from typing import NamedTuple

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray
from roadside_msgs_py import TrackStatus

from ..errors import ConfigError
from ..geometry import angle_diff, wrap_angle
from .config import TrackerConfig
from .heading import align_to

__all__ = ["HistoryEntry", "smooth_track", "smooth_history", "FixedLagSmoother"]

Array = NDArray[np.float64]
_H6 = np.hstack([np.eye(2), np.zeros((2, 4))])


class HistoryEntry(NamedTuple):
    """One frame of one track: its snapshot and the matched measurement (None: not matched)."""

    track: object  # rp.tracking.Track
    z_xy_m: Array | None
    R: Array | None


def _ca(dt: float, jerk_std: float) -> tuple[Array, Array]:
    f = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    q = jerk_std**2 * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6],
                                [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                                [dt**3 / 6, dt**2 / 2, dt]])
    F, Q = np.zeros((6, 6)), np.zeros((6, 6))
    for a in (0, 1):
        F[a::2, a::2] = f
        Q[a::2, a::2] = q
    return F, Q


def smooth_track(entries: list[HistoryEntry], cfg: TrackerConfig) -> list[object]:
    """Smoothed snapshots (``rp.tracking.Track``) of one track (see the module docstring)."""
    hit = [i for i, e in enumerate(entries) if e.z_xy_m is not None]
    if not hit or not any(e.track.status != TrackStatus.TENTATIVE  # type: ignore[attr-defined]
                          for e in entries):
        return []
    entries = entries[hit[0]:hit[-1] + 1]
    first = entries[0]
    kf = KalmanFilter(dim_x=6, dim_z=2)
    kf.H = _H6.copy()
    kf.x = np.array([[first.z_xy_m[0]], [first.z_xy_m[1]], [0.0], [0.0], [0.0], [0.0]])
    kf.P = np.diag([1.0, 1.0, cfg.init_speed_std_mps**2, cfg.init_speed_std_mps**2,
                    cfg.init_accel_std_mps2**2, cfg.init_accel_std_mps2**2])
    kf.P[:2, :2] = first.R
    n = len(entries)
    xs, Ps = np.zeros((n, 6, 1)), np.zeros((n, 6, 6))
    Fs, Qs = [np.eye(6)] * n, [np.zeros((6, 6))] * n
    for k, e in enumerate(entries):
        if k:
            dt = (e.track.stamp_ns - entries[k - 1].track.stamp_ns) * 1e-9  # type: ignore
            Fs[k], Qs[k] = _ca(dt, cfg.smooth_jerk_std_mps3)
            kf.predict(F=Fs[k], Q=Qs[k])
            if e.z_xy_m is not None:
                kf.update(np.asarray(e.z_xy_m).reshape(2, 1), R=e.R)
        xs[k], Ps[k] = kf.x, kf.P
    sx, _, _, _ = kf.rts_smoother(xs, Ps, Fs, Qs)
    out = []
    stopped = False
    for e, x in zip(entries, sx[:, :, 0], strict=True):
        t = e.track
        v, a = x[2:4], x[4:6]
        speed = float(np.hypot(*v))
        if stopped and speed > cfg.stop_exit_speed_mps:
            stopped = False
        elif not stopped and speed < cfg.stop_enter_speed_mps:
            stopped = True
        yaw, rate = float(t.yaw_rad), 0.0  # type: ignore[attr-defined]
        if not stopped and speed > cfg.heading_min_speed_mps:
            yaw = align_to(float(np.arctan2(v[1], v[0])), yaw)
            if abs(angle_diff(yaw, float(np.arctan2(v[1], v[0])))) > 0.5 * math.pi:
                yaw = float(np.arctan2(v[1], v[0]))  # the front is where it drives
            rate = float((v[0] * a[1] - v[1] * a[0]) / (speed * speed))
        status = t.status if t.status != TrackStatus.TENTATIVE else TrackStatus.CONFIRMED  # type: ignore
        if e.z_xy_m is not None:
            status = TrackStatus.CONFIRMED
        out.append(replace(
            t, status=status, x_m=float(x[0]), y_m=float(x[1]),  # type: ignore[type-var]
            vx_mps=0.0 if stopped else float(v[0]), vy_mps=0.0 if stopped else float(v[1]),
            speed_mps=0.0 if stopped else speed, yaw_rad=float(wrap_angle(yaw)),
            yaw_rate_rps=0.0 if stopped else rate, moving=not stopped))
    return out


def smooth_history(history: dict[int, list[HistoryEntry]], cfg: TrackerConfig
                   ) -> dict[int, list[object]]:
    """Every track smoothed: ``{stamp_ns: [Track, ...] sorted by id}``."""
    by_stamp: dict[int, list[object]] = {}
    for tid in sorted(history):
        for t in smooth_track(history[tid], cfg):
            by_stamp.setdefault(int(t.stamp_ns), []).append(t)  # type: ignore[attr-defined]
    return by_stamp


class FixedLagSmoother:
    """Online smoothing with a delay: :meth:`push` a frame's history, get states ``lag_s`` back.

    ``push(stamp_ns, history)`` (the tracker's live history after that frame) returns
    ``(stamp_ns_out, tracks)`` for the newest earlier frame at least ``lag_s`` old, or None
    while no frame is that old yet. Tracks whose history ended before the output frame are
    forgotten. Each call re-smooths the live tracks over their recent ``window_s`` (≥ lag_s):
    cost grows with the window, not with the run.
    """

    def __init__(self, cfg: TrackerConfig, lag_s: float, window_s: float | None = None) -> None:
        if not (isinstance(lag_s, (int, float)) and math.isfinite(lag_s) and lag_s > 0):
            raise ConfigError(f"smoothing_lag_s {lag_s!r}: expected a number > 0 seconds")
        self.cfg = cfg
        self.lag_ns = int(round(lag_s * 1e9))
        self.window_ns = int(round((window_s if window_s is not None else max(4.0, 3 * lag_s))
                                   * 1e9))
        self._stamps: list[int] = []

    def push(self, stamp_ns: int, history: dict[int, list[HistoryEntry]]
             ) -> tuple[int, list[object]] | None:
        self._stamps.append(int(stamp_ns))
        ready = [s for s in self._stamps if s <= stamp_ns - self.lag_ns]
        if not ready:
            return None
        out_ns = ready[-1]
        self._stamps = [s for s in self._stamps if s > out_ns]
        tracks = []
        for tid in sorted(history):
            entries = [e for e in _recent(history[tid], stamp_ns - self.window_ns)]
            for t in smooth_track(entries, self.cfg):
                if int(t.stamp_ns) == out_ns:  # type: ignore[attr-defined]
                    tracks.append(t)
        return out_ns, tracks


def _recent(entries: Iterable[HistoryEntry], since_ns: int) -> list[HistoryEntry]:
    return [e for e in entries if int(e.track.stamp_ns) >= since_ns]  # type: ignore
