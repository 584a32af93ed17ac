"""Savitzky–Golay smoothing of UAV tracks and the derived kinematics (paper Sec. II-C).

Per vehicle, as in the paper: a Savitzky–Golay filter of polynomial order 2 and window 41
samples at 60 Hz is applied to x, y and the *unwrapped* yaw (``np.unwrap``, so a heading crossing
±π is a smooth curve); the smoothed yaw is wrapped back to (−π, π] with
:func:`~roadside_perception.geometry.wrap_angle`. The window is a *duration*: ``window_s``
(default 41/60 s, the paper's 41 samples at 60 Hz) becomes the odd number of samples nearest to
``window_s / dt`` for each segment (41 at 60 Hz, 21 at 30 Hz, 7 at 10 Hz); an explicit
``window`` (samples) overrides it.

Heading flips: a UAV detector's yaw can be off by π for a sample. Before unwrapping, each yaw is
aligned to the previous (aligned) one — a change of more than 90° between consecutive samples is
a π flip, not a rotation (no vehicle turns 90° in one UAV frame) — so an isolated flip cannot
make ``np.unwrap`` spin the smoothed yaw through 360°. Flipped samples are counted in
:attr:`SmoothingReport.flipped`.

Derivatives: vx, vy and the yaw rate are the *analytic derivative of the same local polynomial*
(``savgol_filter(..., deriv=1, delta=dt)``), not finite differences of the smoothed signal.
Both are linear filters of the raw samples; the SG derivative is centred (no half-sample lag),
exact for motion that is quadratic over the window, and its noise gain is known in closed form.
Smoothing-then-differencing would add a half-sample delay (backward difference) and a second,
narrower noise-amplifying step. Speed = hypot(vx, vy).

Raw values are kept beside the smoothed ones, with the paper's Eq. (1) backward differences
(``v_i = (x_i − x_{i−1}) / (t_i − t_{i−1})``, yaw difference wrapped with
:func:`~roadside_perception.geometry.angle_diff`; the first sample repeats the second).

Sampling: SG assumes uniform steps. A step larger than ``gap_factor`` × median dt splits the
track into *segments* smoothed separately (the alignment never interpolates across a gap).
Inside a segment the *true* stamps are used: when the steps are not uniform (dropped frames,
jitter) the samples are linearly resampled onto a uniform grid at the median step, smoothed
there, and the smoothed values and derivatives are interpolated back to the true stamps
(uniform segments are smoothed directly, bit-identical to before). Segments shorter than the
window: with ``short_track='shrink'`` the window shrinks to the largest odd number ≤ the segment
length and the order to ≤ window − 1; segments with fewer than ``min_samples`` samples (default
12: below that a shrunk SG derivative is noisier than the raw differences) get no derived
speeds — they are dropped and counted in :attr:`SmoothingReport.dropped`.
``short_track='refuse'`` raises instead.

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
           "deflip_yaw", "smooth_vehicle", "smooth_tracks", "window_samples"]


@dataclass(frozen=True)
class SmoothingConfig:
    """Savitzky–Golay parameters (paper: order 2, window 41)."""

    window: int | None = None  # samples (odd); None: from window_s
    polyorder: int = 2
    short_track: str = "shrink"  # "shrink" | "refuse"
    min_samples: int = 12
    gap_factor: float = 2.5
    window_s: float = 41.0 / 60.0  # the paper's 41 samples at 60 Hz

    def __post_init__(self) -> None:
        if self.window is not None and (self.window < 3 or self.window % 2 == 0):
            raise ConfigError(f"smoothing window {self.window!r}: expected an odd number >= 3")
        if not self.window_s > 0:
            raise ConfigError(f"smoothing window_s {self.window_s!r}: expected > 0 seconds")
        if not 1 <= self.polyorder < (self.window or 3):
            raise ConfigError(f"smoothing polyorder {self.polyorder!r}: expected 1 <= order < "
                              f"window ({self.window or 3})")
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
    flipped: tuple[tuple[int, int], ...] = ()  # (vehicle_id, n) yaw samples realigned by π
    resampled: tuple[tuple[int, int], ...] = ()  # (vehicle_id, n_samples) non-uniform segments
    windows: tuple[tuple[int, int], ...] = ()  # (vehicle_id, window) of every smoothed segment

    def to_dict(self) -> dict[str, object]:
        """Counts and per-vehicle lists (``metrics.json`` ``truth_smoothing``)."""
        return {"segments": len(self.windows), "windows": sorted({w for _, w in self.windows}),
                "dropped_segments": len(self.dropped),
                "dropped_samples": sum(n for _, n in self.dropped),
                "shrunk_segments": len(self.shrunk),
                "flipped_yaw_samples": sum(n for _, n in self.flipped),
                "resampled_segments": len(self.resampled),
                "dropped": [list(x) for x in self.dropped],
                "flipped": [list(x) for x in self.flipped]}


def _raw_rates(t: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    dt = np.diff(t)
    vx = np.diff(x) / dt
    vy = np.diff(y) / dt
    w = np.asarray(angle_diff(yaw[1:], yaw[:-1])) / dt
    pad = lambda a: np.concatenate([a[:1], a])  # noqa: E731  first sample repeats the second
    return pad(vx), pad(vy), pad(w)


def deflip_yaw(yaw: np.ndarray) -> tuple[np.ndarray, int]:
    """Each yaw aligned to the previous aligned one (± π); returns it and the number flipped."""
    out = np.array(yaw, dtype=np.float64)
    n = 0
    for i in range(1, len(out)):
        if abs(float(angle_diff(out[i], out[i - 1]))) > 0.5 * np.pi:
            out[i] = float(wrap_angle(out[i] + np.pi))
            n += 1
    return out, n


def _segment(tr: VehicleTrack, sl: slice, window: int, order: int
             ) -> tuple[SmoothedSegment, int, bool]:
    t, x, y, yaw = tr.t_s[sl], tr.x_m[sl], tr.y_m[sl], tr.yaw_rad[sl]
    dt = float(np.median(np.diff(t)))
    yaw_fixed, n_flipped = deflip_yaw(yaw)
    yaw_u = np.unwrap(yaw_fixed)
    steps = np.diff(t)
    uniform = bool(np.all(np.abs(steps - dt) <= 1e-3 * dt))
    if uniform:
        sg = lambda a, d: savgol_filter(a, window, order, deriv=d, delta=dt)  # noqa: E731
    else:  # true stamps: smooth on a uniform grid, read back at the samples
        grid = t[0] + dt * np.arange(int(round((t[-1] - t[0]) / dt)) + 1)
        grid = grid[grid <= t[-1] + 1e-9 * dt]
        w = min(window, len(grid) if len(grid) % 2 else len(grid) - 1)

        def sg(a: np.ndarray, d: int) -> np.ndarray:
            on_grid = savgol_filter(np.interp(grid, t, a), w, min(order, w - 1), deriv=d,
                                    delta=dt)
            return np.asarray(np.interp(t, grid, on_grid))
    xs, ys, yaws = sg(x, 0), sg(y, 0), sg(yaw_u, 0)
    vx, vy, w_rate = sg(x, 1), sg(y, 1), sg(yaw_u, 1)
    rvx, rvy, rw = _raw_rates(t, x, y, yaw)
    seg = SmoothedSegment(
        t_s=t, x_m=xs, y_m=ys, yaw_unwrapped_rad=yaws,
        yaw_rad=np.asarray(wrap_angle(yaws), dtype=np.float64), vx_mps=vx, vy_mps=vy,
        speed_mps=np.hypot(vx, vy), yaw_rate_rps=w_rate, raw_x_m=x, raw_y_m=y, raw_yaw_rad=yaw,
        raw_vx_mps=rvx, raw_vy_mps=rvy, raw_speed_mps=np.hypot(rvx, rvy), raw_yaw_rate_rps=rw,
        window=window, polyorder=order)
    return seg, n_flipped, not uniform


def window_samples(cfg: SmoothingConfig, dt_s: float) -> int:
    """The SG window in samples at step ``dt_s``: ``cfg.window`` or odd round(window_s/dt)."""
    if cfg.window is not None:
        return cfg.window
    n = max(3, int(round(cfg.window_s / dt_s + 1e-9)))
    return n if n % 2 else n + 1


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
    flipped: list[tuple[int, int]] = []
    resampled: list[tuple[int, int]] = []
    windows: list[tuple[int, int]] = []
    for sl in _segment_slices(tr.t_s, cfg.gap_factor):
        n = sl.stop - sl.start
        dt = float(np.median(np.diff(tr.t_s[sl]))) if n > 1 else 1.0
        window, order = window_samples(cfg, dt), cfg.polyorder
        if n < window:
            if cfg.short_track == "refuse":
                line = int(tr.line[sl.start]) if n else 0
                raise GroundTruthError(
                    f"{source or 'tracks'}:{line}: vehicle {tr.source_id!r} has a segment of "
                    f"{n} samples, shorter than the smoothing window {window}; expected >= "
                    f"{window} samples (or short_track='shrink')")
        if n < min(cfg.min_samples, window):
            dropped.append((tr.vehicle_id, n))
            continue
        if n < window:
            window = n if n % 2 else n - 1
            shrunk.append((tr.vehicle_id, window))
        order = min(order, window - 1)
        seg, n_flip, resampled_seg = _segment(tr, sl, window, order)
        segments.append(seg)
        windows.append((tr.vehicle_id, window))
        if n_flip:
            flipped.append((tr.vehicle_id, n_flip))
        if resampled_seg:
            resampled.append((tr.vehicle_id, n))
    report = SmoothingReport(dropped=tuple(dropped), shrunk=tuple(shrunk),
                             flipped=tuple(flipped), resampled=tuple(resampled),
                             windows=tuple(windows))
    med = lambda a: None if a is None else float(np.median(a))  # noqa: E731
    veh = SmoothedVehicle(vehicle_id=tr.vehicle_id, segments=tuple(segments),
                          width_m=float(np.median(tr.width_m)),
                          length_m=float(np.median(tr.length_m)), height_m=med(tr.height_m))
    return veh, report


def smooth_tracks(tracks: UavTracks, cfg: SmoothingConfig | None = None
                  ) -> tuple[dict[int, SmoothedVehicle], SmoothingReport]:
    """Smooth every vehicle of ``tracks``; the report lists dropped / shrunk segments."""
    out: dict[int, SmoothedVehicle] = {}
    parts: list[SmoothingReport] = []
    for vid, tr in tracks.vehicles.items():
        veh, rep = smooth_vehicle(tr, cfg, source=str(tracks.path))
        parts.append(rep)
        out[vid] = veh
    cat = lambda name: tuple(x for r in parts for x in getattr(r, name))  # noqa: E731
    return out, SmoothingReport(dropped=cat("dropped"), shrunk=cat("shrunk"),
                                flipped=cat("flipped"), resampled=cat("resampled"),
                                windows=cat("windows"))
