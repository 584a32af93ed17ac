"""Time alignment of the smoothed UAV ground truth with the roadside frames.

Clock model (DESIGN.md): ``t_uav_s = (stamp_ns − uav_t0_stamp_ns) · 1e-9``; ``uav_t0_stamp_ns``
is the roadside stamp at UAV time zero. The subtraction is done in integers (stamps are ~1e18 ns,
beyond float64's exact range) before the conversion to seconds.

Resampling (:class:`GroundTruthInterpolator`): position, velocity, speed and yaw rate are
interpolated linearly between the two UAV samples around ``t_uav_s``; the yaw on the circle by
interpolating the smoothed *unwrapped* yaw (continuous within a segment, consecutive samples
differ by far less than π, so this equals stepping along the wrapped difference) and wrapping
the result with :func:`~roadside_perception.geometry.wrap_angle`. A vehicle has no state at a
frame whose ``t_uav_s`` falls outside all of its segments (before its first sample, after its
last, or inside a gap): it is counted in :attr:`FrameStates.outside_ids`, never guessed.

Offset estimation (:func:`estimate_uav_t0`): given roadside observations of ground positions
with stamps (detector output in F, or points clicked in the image and mapped to the ground) and
the smoothed tracks, the offset minimising the *median* over observed points of the distance to
the nearest ground-truth vehicle (each capped at ``gate_m``, so false detections and vehicles
missing from one side cost a constant) is found by a coarse grid search over
``center_ns ± half_range_ns`` followed by finer grids around the best candidate, each
``refine_factor`` times finer, down to ``fine_step_ns``. The median makes the estimate robust
to up to ~50 % outlier points; moving vehicles carry the information (stationary ones give a
flat cost).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, GroundTruthError
from ..geometry import wrap_angle
from .smoothing import SmoothedVehicle

__all__ = ["uav_time_s", "FrameStates", "GroundTruthInterpolator", "GroundObservation",
           "OffsetSearch", "OffsetEstimate", "estimate_uav_t0"]

_LINEAR = ("x_m", "y_m", "yaw_unwrapped_rad", "vx_mps", "vy_mps", "speed_mps", "yaw_rate_rps")


def uav_time_s(stamp_ns: int | np.ndarray, uav_t0_stamp_ns: int) -> float | np.ndarray:
    """UAV clock seconds of roadside stamp(s); integer subtraction first."""
    if isinstance(stamp_ns, np.ndarray):
        return (stamp_ns.astype(np.int64) - np.int64(uav_t0_stamp_ns)).astype(np.float64) * 1e-9
    return (int(stamp_ns) - int(uav_t0_stamp_ns)) * 1e-9


@dataclass(frozen=True)
class FrameStates:
    """Ground-truth states of the vehicles present at one roadside frame; arrays of shape (N,)."""

    stamp_ns: int
    t_uav_s: float
    vehicle_id: np.ndarray  # int64
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray  # wrapped to (-pi, pi]
    width_m: np.ndarray
    length_m: np.ndarray
    height_m: np.ndarray  # NaN where the CSV had no height (visibility picks a default)
    vx_mps: np.ndarray
    vy_mps: np.ndarray
    speed_mps: np.ndarray
    yaw_rate_rps: np.ndarray
    outside_ids: tuple[int, ...] = ()  # vehicles without a UAV sample around t_uav_s

    def __len__(self) -> int:
        return int(self.vehicle_id.shape[0])

    @property
    def xy_m(self) -> np.ndarray:
        """(N, 2) centres in F."""
        return np.stack([self.x_m, self.y_m], axis=1)

    def subset(self, keep: np.ndarray) -> FrameStates:
        """The same frame restricted to a boolean mask / index array over vehicles."""
        f = {k: getattr(self, k)[keep] for k in ("vehicle_id", "x_m", "y_m", "yaw_rad",
             "width_m", "length_m", "height_m", "vx_mps", "vy_mps", "speed_mps",
             "yaw_rate_rps")}
        return FrameStates(stamp_ns=self.stamp_ns, t_uav_s=self.t_uav_s,
                           outside_ids=self.outside_ids, **f)


class GroundTruthInterpolator:
    """Resample smoothed vehicles at roadside stamps (see the module docstring)."""

    def __init__(self, vehicles: dict[int, SmoothedVehicle], uav_t0_stamp_ns: int) -> None:
        self.vehicles = dict(sorted(vehicles.items()))
        self.uav_t0_stamp_ns = int(uav_t0_stamp_ns)
        self._segs = [(vid, seg) for vid, veh in self.vehicles.items() for seg in veh.segments]

    def time_range_s(self) -> tuple[float, float]:
        """UAV-time span covered by any vehicle."""
        if not self._segs:
            return (np.inf, -np.inf)
        return (min(float(s.t_s[0]) for _, s in self._segs),
                max(float(s.t_s[-1]) for _, s in self._segs))

    def sample(self, t_s: np.ndarray) -> dict[int, dict[str, np.ndarray]]:
        """Per vehicle, each linear field at UAV times ``t_s`` (F,); NaN where not covered."""
        t_s = np.asarray(t_s, dtype=np.float64)
        out: dict[int, dict[str, np.ndarray]] = {
            vid: {k: np.full(t_s.shape, np.nan) for k in _LINEAR} for vid in self.vehicles}
        for vid, seg in self._segs:
            inside = (t_s >= seg.t_s[0]) & (t_s <= seg.t_s[-1])
            if not np.any(inside):
                continue
            for k in _LINEAR:
                out[vid][k][inside] = np.interp(t_s[inside], seg.t_s, getattr(seg, k))
        return out

    def positions(self, t_s: np.ndarray) -> np.ndarray:
        """(F, V, 2) positions of all vehicles at UAV times ``t_s``; NaN where not covered."""
        s = self.sample(t_s)
        if not s:
            return np.full((len(t_s), 0, 2), np.nan)
        return np.stack([np.stack([v["x_m"], v["y_m"]], axis=-1) for v in s.values()], axis=1)

    def states_at(self, stamp_ns: int) -> FrameStates:
        """All vehicle states at one roadside stamp."""
        t = float(uav_time_s(int(stamp_ns), self.uav_t0_stamp_ns))
        s = self.sample(np.array([t]))
        have = [vid for vid in self.vehicles if np.isfinite(s[vid]["x_m"][0])]
        missing = tuple(vid for vid in self.vehicles if vid not in have)
        col = lambda k: np.array([s[v][k][0] for v in have], dtype=np.float64)  # noqa: E731
        veh = self.vehicles
        return FrameStates(
            stamp_ns=int(stamp_ns), t_uav_s=t, vehicle_id=np.array(have, dtype=np.int64),
            x_m=col("x_m"), y_m=col("y_m"),
            yaw_rad=np.asarray(wrap_angle(col("yaw_unwrapped_rad")), dtype=np.float64),
            width_m=np.array([veh[v].width_m for v in have], dtype=np.float64),
            length_m=np.array([veh[v].length_m for v in have], dtype=np.float64),
            height_m=np.array([np.nan if veh[v].height_m is None else veh[v].height_m
                               for v in have], dtype=np.float64),
            vx_mps=col("vx_mps"), vy_mps=col("vy_mps"), speed_mps=col("speed_mps"),
            yaw_rate_rps=col("yaw_rate_rps"), outside_ids=missing)


# --------------------------------------------------------------------------- offset search
@dataclass(frozen=True)
class GroundObservation:
    """Ground positions seen by the roadside camera at one stamp: ``xy_m`` (K, 2) in F."""

    stamp_ns: int
    xy_m: np.ndarray


@dataclass(frozen=True)
class OffsetSearch:
    """Search window and steps for :func:`estimate_uav_t0` (all integer nanoseconds)."""

    center_ns: int
    half_range_ns: int = 10_000_000_000
    coarse_step_ns: int = 100_000_000
    fine_step_ns: int = 1_000_000
    refine_factor: int = 10
    gate_m: float = 5.0

    def __post_init__(self) -> None:
        if not 0 < self.fine_step_ns <= self.coarse_step_ns <= max(self.half_range_ns, 1) * 2:
            raise ConfigError(f"OffsetSearch: need 0 < fine_step_ns ({self.fine_step_ns!r}) <= "
                              f"coarse_step_ns ({self.coarse_step_ns!r}) <= 2 * half_range_ns "
                              f"({self.half_range_ns!r})")
        if self.refine_factor < 2:
            raise ConfigError(f"OffsetSearch.refine_factor {self.refine_factor!r}: expected >= 2")
        if not self.gate_m > 0:
            raise ConfigError(f"OffsetSearch.gate_m {self.gate_m!r}: expected > 0")


@dataclass(frozen=True)
class OffsetEstimate:
    uav_t0_stamp_ns: int
    median_distance_m: float
    n_points: int
    n_matched: int  # points within gate_m of a ground-truth vehicle at the estimate
    coarse_offsets_ns: np.ndarray  # (C,) the coarse grid
    coarse_costs_m: np.ndarray  # (C,) median capped distance at each coarse offset


def _flatten(observations: Iterable[GroundObservation]) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray]:
    stamps, pts, frame = [], [], []
    for i, ob in enumerate(observations):
        xy = np.asarray(ob.xy_m, dtype=np.float64).reshape(-1, 2)
        stamps.append(int(ob.stamp_ns))
        pts.append(xy)
        frame.append(np.full(len(xy), i))
    if not stamps or sum(len(p) for p in pts) == 0:
        raise GroundTruthError("estimate_uav_t0: no observed ground points; expected at least "
                               "one observation with a position")
    return (np.array(stamps, dtype=np.int64), np.concatenate(pts), np.concatenate(frame))


def _distances(interp: GroundTruthInterpolator, stamps: np.ndarray, pts: np.ndarray,
               frame: np.ndarray, offset_ns: int, gate_m: float) -> np.ndarray:
    """(P,) distance of each observed point to the nearest GT vehicle, capped at gate_m."""
    gt = interp.positions(np.asarray(uav_time_s(stamps, offset_ns)))  # (F, V, 2)
    if gt.shape[1] == 0:
        return np.full(len(pts), gate_m)
    d = np.linalg.norm(gt[frame] - pts[:, None, :], axis=2)  # (P, V)
    d = np.where(np.isfinite(d), d, np.inf).min(axis=1)
    return np.minimum(d, gate_m)


def estimate_uav_t0(observations: Sequence[GroundObservation],
                    vehicles: dict[int, SmoothedVehicle], search: OffsetSearch
                    ) -> OffsetEstimate:
    """Coarse-to-fine search of ``uav_t0_stamp_ns`` (see the module docstring)."""
    stamps, pts, frame = _flatten(observations)
    interp = GroundTruthInterpolator(vehicles, 0)
    cost = lambda o: float(np.median(_distances(interp, stamps, pts, frame, int(o),  # noqa: E731
                                                search.gate_m)))
    step, half = search.coarse_step_ns, search.half_range_ns
    grid = search.center_ns + np.arange(-half, half + 1, step, dtype=np.int64)
    coarse = np.array([cost(o) for o in grid])
    best = int(grid[int(np.argmin(coarse))])
    while step > search.fine_step_ns:
        half, step = step, max(step // search.refine_factor, search.fine_step_ns)
        cand = best + np.arange(-half, half + 1, step, dtype=np.int64)
        costs = np.array([cost(o) for o in cand])
        best = int(cand[int(np.argmin(costs))])
    d = _distances(interp, stamps, pts, frame, best, search.gate_m)
    return OffsetEstimate(uav_t0_stamp_ns=best, median_distance_m=float(np.median(d)),
                          n_points=int(len(pts)), n_matched=int(np.sum(d < search.gate_m)),
                          coarse_offsets_ns=grid, coarse_costs_m=coarse)
