"""Savitzky–Golay smoothing of UAV tracks and the derived kinematics (paper Sec. II-C).

Per vehicle, as in the paper: a Savitzky–Golay filter of polynomial order 2 and window 41
samples (≈ 0.68 s at 60 Hz) is applied to x, y and the *unwrapped* yaw (``np.unwrap``, so a
heading crossing ±π is a smooth curve); the smoothed yaw is wrapped back to (−π, π] with
:func:`~roadside_perception.geometry.wrap_angle`.

Derivatives: vx, vy and the yaw rate are the *analytic derivative of the same local polynomial*
(``savgol_filter(..., deriv=1, delta=dt)``), not finite differences of the smoothed signal.
Both are linear filters of the raw samples; the SG derivative is centred (no half-sample lag),
exact for motion that is quadratic over the window, and its noise gain is known in closed form.
Smoothing-then-differencing would add a half-sample delay (backward difference) and a second,
narrower noise-amplifying step. Speed = hypot(vx, vy).

Raw values are kept beside the smoothed ones, with the paper's Eq. (1) backward differences
(``v_i = (x_i − x_{i−1}) / (t_i − t_{i−1})``, yaw difference wrapped with
:func:`~roadside_perception.geometry.angle_diff`; the first sample repeats the second).

Sampling: SG assumes uniform steps; the step is the track's median dt. A step larger than
``gap_factor`` × median dt splits the track into *segments* smoothed separately (the alignment
never interpolates across a gap). Segments shorter than the window: with ``short_track='shrink'``
the window shrinks to the largest odd number ≤ the segment length and the order to
≤ window − 1; segments with fewer than ``min_samples`` samples are dropped and reported in
:attr:`SmoothingReport.dropped`. ``short_track='refuse'`` raises instead.

Sizes: width, length (and height) are per-vehicle medians of the UAV measurements.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from ..errors import ConfigError, GroundTruthError
from ..geometry import angle_diff, wrap_angle
from .tracks import UavTracks, VehicleTrack

__all__ = ["SmoothingConfig", "SmoothedSegment", "SmoothedVehicle", "SmoothingReport",
           "smooth_vehicle", "smooth_tracks"]


@dataclass(frozen=True)
class SmoothingConfig:
    """Savitzky–Golay parameters (paper: order 2, window 41)."""

    window: int = 41
    polyorder: int = 2
    short_track: str = "shrink"  # "shrink" | "refuse"
    min_samples: int = 3
    gap_factor: float = 2.5

    def __post_init__(self) -> None:
        if self.window < 3 or self.window % 2 == 0:
            raise ConfigError(f"smoothing window {self.window!r}: expected an odd number >= 3")
        if not 1 <= self.polyorder < self.window:
            raise ConfigError(f"smoothing polyorder {self.polyorder!r}: expected 1 <= order < "
                              f"window ({self.window})")
        if self.short_track not in ("shrink", "refuse"):
            raise ConfigError(f"short_track {self.short_track!r}: expected 'shrink' or 'refuse'")
        if self.min_samples < 2:
            raise ConfigError(f"min_samples {self.min_samples!r}: expected >= 2")
        if self.gap_factor <= 1.0:
            raise ConfigError(f"gap_factor {self.gap_factor!r}: expected > 1")


@dataclass(frozen=True)
class SmoothedSegment:
    """A gap-free piece of one vehicle's track. All arrays float64, shape (n,)."""

    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_unwrapped_rad: np.ndarray  # continuous; interpolate this, then wrap
    yaw_rad: np.ndarray  # wrapped to (-pi, pi]
    vx_mps: np.ndarray
    vy_mps: np.ndarray
    speed_mps: np.ndarray
    yaw_rate_rps: np.ndarray
    raw_x_m: np.ndarray
    raw_y_m: np.ndarray
    raw_yaw_rad: np.ndarray
    raw_vx_mps: np.ndarray  # paper Eq. (1) backward differences
    raw_vy_mps: np.ndarray
    raw_speed_mps: np.ndarray
    raw_yaw_rate_rps: np.ndarray
    window: int  # SG window actually used
    polyorder: int  # SG order actually used


@dataclass(frozen=True)
class SmoothedVehicle:
    vehicle_id: int
    segments: tuple[SmoothedSegment, ...]
    width_m: float
    length_m: float
    height_m: float | None

    def concat(self, name: str) -> np.ndarray:
        """One field over all segments, concatenated in time order ((0,) when none)."""
        if not self.segments:
            return np.zeros(0)
        return np.concatenate([getattr(s, name) for s in self.segments])


@dataclass(frozen=True)
class SmoothingReport:
    dropped: tuple[tuple[int, int], ...] = ()  # (vehicle_id, n_samples) of dropped segments
    shrunk: tuple[tuple[int, int], ...] = ()  # (vehicle_id, window used) where shrunk


def _raw_rates(t: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    dt = np.diff(t)
    vx = np.diff(x) / dt
    vy = np.diff(y) / dt
    w = np.asarray(angle_diff(yaw[1:], yaw[:-1])) / dt
    pad = lambda a: np.concatenate([a[:1], a])  # noqa: E731  first sample repeats the second
    return pad(vx), pad(vy), pad(w)


def _segment(tr: VehicleTrack, sl: slice, window: int, order: int) -> SmoothedSegment:
    t, x, y, yaw = tr.t_s[sl], tr.x_m[sl], tr.y_m[sl], tr.yaw_rad[sl]
    dt = float(np.median(np.diff(t)))
    yaw_u = np.unwrap(yaw)
    sg = lambda a, d: savgol_filter(a, window, order, deriv=d, delta=dt)  # noqa: E731
    xs, ys, yaws = sg(x, 0), sg(y, 0), sg(yaw_u, 0)
    vx, vy, w = sg(x, 1), sg(y, 1), sg(yaw_u, 1)
    rvx, rvy, rw = _raw_rates(t, x, y, yaw)
    return SmoothedSegment(
        t_s=t, x_m=xs, y_m=ys, yaw_unwrapped_rad=yaws,
        yaw_rad=np.asarray(wrap_angle(yaws), dtype=np.float64), vx_mps=vx, vy_mps=vy,
        speed_mps=np.hypot(vx, vy), yaw_rate_rps=w, raw_x_m=x, raw_y_m=y, raw_yaw_rad=yaw,
        raw_vx_mps=rvx, raw_vy_mps=rvy, raw_speed_mps=np.hypot(rvx, rvy), raw_yaw_rate_rps=rw,
        window=window, polyorder=order)


def _segment_slices(t: np.ndarray, gap_factor: float) -> list[slice]:
    if t.size < 2:
        return [slice(0, t.size)]
    dt = np.diff(t)
    cuts = np.flatnonzero(dt > gap_factor * float(np.median(dt))) + 1
    edges = [0, *cuts.tolist(), t.size]
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def smooth_vehicle(tr: VehicleTrack, cfg: SmoothingConfig | None = None,
                   source: str = "") -> tuple[SmoothedVehicle, SmoothingReport]:
    """Smooth one vehicle; segments too short to smooth are left out and reported.

    A vehicle whose every segment was dropped has ``segments == ()``: it stays known (so the
    alignment counts its frames as ``outside_uav_time``) but never has a state.
    """
    cfg = cfg or SmoothingConfig()
    segments: list[SmoothedSegment] = []
    dropped: list[tuple[int, int]] = []
    shrunk: list[tuple[int, int]] = []
    for sl in _segment_slices(tr.t_s, cfg.gap_factor):
        n = sl.stop - sl.start
        window, order = cfg.window, cfg.polyorder
        if n < window:
            if cfg.short_track == "refuse":
                line = int(tr.line[sl.start]) if n else 0
                raise GroundTruthError(
                    f"{source or 'tracks'}:{line}: vehicle {tr.source_id!r} has a segment of "
                    f"{n} samples, shorter than the smoothing window {window}; expected >= "
                    f"{window} samples (or short_track='shrink')")
            if n < cfg.min_samples:
                dropped.append((tr.vehicle_id, n))
                continue
            window = n if n % 2 else n - 1
            order = min(order, window - 1)
            shrunk.append((tr.vehicle_id, window))
        segments.append(_segment(tr, sl, window, order))
    report = SmoothingReport(dropped=tuple(dropped), shrunk=tuple(shrunk))
    med = lambda a: None if a is None else float(np.median(a))  # noqa: E731
    veh = SmoothedVehicle(vehicle_id=tr.vehicle_id, segments=tuple(segments),
                          width_m=float(np.median(tr.width_m)),
                          length_m=float(np.median(tr.length_m)), height_m=med(tr.height_m))
    return veh, report


def smooth_tracks(tracks: UavTracks, cfg: SmoothingConfig | None = None
                  ) -> tuple[dict[int, SmoothedVehicle], SmoothingReport]:
    """Smooth every vehicle of ``tracks``; the report lists dropped / shrunk segments."""
    out: dict[int, SmoothedVehicle] = {}
    dropped: list[tuple[int, int]] = []
    shrunk: list[tuple[int, int]] = []
    for vid, tr in tracks.vehicles.items():
        veh, rep = smooth_vehicle(tr, cfg, source=str(tracks.path))
        dropped += rep.dropped
        shrunk += rep.shrunk
        out[vid] = veh
    return out, SmoothingReport(dropped=tuple(dropped), shrunk=tuple(shrunk))
