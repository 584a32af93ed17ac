"""Synthetic vehicle trajectories and noisy detections for tracker tests and benchmarks.

A trajectory is built from piecewise-constant (longitudinal acceleration, yaw rate) segments,
integrated with a 1 ms step (no side slip: velocity along the yaw) and sampled at the given
stamps. Frames are F conventions (x East, y North, yaw CCW from East, wrapped).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..detection import Detection
from ..geometry import wrap_angle

__all__ = ["Segment", "Truth", "Detection", "trajectory", "stamps_ns", "noisy_detections"]

Array = NDArray[np.float64]


class Segment(NamedTuple):
    duration_s: float
    accel_mps2: float = 0.0
    yaw_rate_rps: float = 0.0


@dataclass(frozen=True)
class Truth:
    """Exact states at ``stamp_ns`` (all arrays shape (N,), float64 except stamps int64)."""

    stamp_ns: NDArray[np.int64]
    x_m: Array
    y_m: Array
    yaw_rad: Array
    speed_mps: Array
    vx_mps: Array
    vy_mps: Array
    yaw_rate_rps: Array
    width_m: float = 1.8
    length_m: float = 4.5


def stamps_ns(duration_s: float, rate_hz: float = 10.0, t0_ns: int = 1_000_000_000) -> NDArray[
        np.int64]:
    """Regular stamps from ``t0_ns`` covering ``duration_s`` (inclusive of t0)."""
    n = int(round(duration_s * rate_hz)) + 1
    return t0_ns + np.round(np.arange(n) * 1e9 / rate_hz).astype(np.int64)


def trajectory(segments: list[Segment], stamps: NDArray[np.int64], *, x0_m: float = 0.0,
               y0_m: float = 0.0, yaw0_rad: float = 0.0, speed0_mps: float = 10.0,
               t_start_ns: int | None = None) -> Truth:
    """Integrate ``segments`` from ``t_start_ns`` (default: first stamp); sample at ``stamps``.

    After the last segment the vehicle keeps its speed and yaw rate 0.
    """
    t0 = int(stamps[0]) if t_start_ns is None else t_start_ns
    t_end = (int(stamps[-1]) - t0) * 1e-9
    step = 1e-3
    n = int(np.ceil(t_end / step)) + 2
    t = np.arange(n) * step
    accel = np.zeros(n)
    omega = np.zeros(n)
    start = 0.0
    for seg in segments:
        sel = (t >= start) & (t < start + seg.duration_s)
        accel[sel], omega[sel] = seg.accel_mps2, seg.yaw_rate_rps
        start += seg.duration_s
    speed = np.maximum(speed0_mps + np.concatenate([[0.0], np.cumsum(accel[:-1]) * step]), 0.0)
    yaw = yaw0_rad + np.concatenate([[0.0], np.cumsum(omega[:-1]) * step])
    x = x0_m + np.concatenate([[0.0], np.cumsum(speed[:-1] * np.cos(yaw[:-1])) * step])
    y = y0_m + np.concatenate([[0.0], np.cumsum(speed[:-1] * np.sin(yaw[:-1])) * step])
    ts = (stamps.astype(np.int64) - t0) * 1e-9
    s = np.interp(ts, t, speed)
    psi = np.interp(ts, t, yaw)
    return Truth(stamp_ns=stamps.astype(np.int64), x_m=np.interp(ts, t, x),
                 y_m=np.interp(ts, t, y), yaw_rad=np.asarray(wrap_angle(psi)), speed_mps=s,
                 vx_mps=s * np.cos(psi), vy_mps=s * np.sin(psi),
                 yaw_rate_rps=np.interp(ts, t, omega))


def noisy_detections(truth: Truth, rng: np.random.Generator, *, pos_std_m: float = 0.3,
                     yaw_std_rad: float = np.deg2rad(3.0), size_std_m: float = 0.15,
                     flip_prob: float = 0.0, score: float = 0.9) -> list[Detection]:
    """One detection per truth sample: Gaussian noise, yaw flipped by π with ``flip_prob``."""
    out = []
    for i in range(len(truth.stamp_ns)):
        yaw = truth.yaw_rad[i] + rng.normal(0.0, yaw_std_rad)
        if rng.random() < flip_prob:
            yaw += np.pi
        out.append(Detection(
            x_m=float(truth.x_m[i] + rng.normal(0.0, pos_std_m)),
            y_m=float(truth.y_m[i] + rng.normal(0.0, pos_std_m)),
            width_m=float(max(truth.width_m + rng.normal(0.0, size_std_m), 0.1)),
            length_m=float(max(truth.length_m + rng.normal(0.0, size_std_m), 0.1)),
            yaw_rad=float(wrap_angle(yaw)), score=score))
    return out
