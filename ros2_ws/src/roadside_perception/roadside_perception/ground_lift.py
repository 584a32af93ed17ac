"""Two-stage pipeline, stage 2: image boxes -> vehicle footprints on the ground plane (ROS-free).

The pipeline people run at intersections today detects vehicles as 2-D boxes in the image and
maps each box to the ground through the site homography. :class:`GroundLifter` does that for
:class:`Box2D` boxes (raw image pixels, any 2-D detector or the renderer's exact boxes) with one
of two methods (``GROUND_METHODS``):

``bottom_center`` (a)
    The box's bottom-centre pixel ``((u_min + u_max) / 2, v_max)`` through the calibration
    (``Calibration.pixel_to_ground``: undistortion, then ``H_ground_to_cam⁻¹``) is taken as the
    vehicle's position, exactly as ultralytics' SpeedEstimator / supervision's speed example do.
    That pixel is the vehicle's *nearest* footprint edge, not its centre: the error grows with
    the vehicle's depth seen from the camera (up to half a truck's length).

``ray_corrected`` (b)
    The bottom-centre ground point ``g`` lies on the near edge of the footprint, so the centre is
    further along the ground ray from the camera: ``c = g + h · r̂``, ``r̂ = (g − c_cam) / |g −
    c_cam|`` with ``c_cam`` the camera's ground point (the calibrated pose), and ``h`` half the
    footprint's depth along ``r̂`` — the support function of a ``length x width`` rectangle at
    yaw ``ψ``: ``h = (l/2)|cos(ψ − φ)| + (w/2)|sin(ψ − φ)|``, ``φ = atan2(r̂)``. Only the axis
    of ``ψ`` matters (a π flip gives the same ``h``). While the yaw is unknown (a vehicle never
    seen moving) ``h`` is its mean over all yaws, ``(l + w) / π``.

Sizes come from class priors (:data:`CLASS_PRIOR_SIZES_M`; the box's class label). Yaw comes
from the track's motion: each box is matched (Hungarian, ``match_gate_m``) to the tracker's
tracks of the previous frame predicted to this stamp (constant velocity); a track that moves
(the tracker's test: speed above ``min_speed_mps`` and ``min_speed_sigmas`` of its 1 σ, the
tracker's defaults 1 m/s and 3) gives ``ψ = atan2(vy, vx)``; one that has moved before and is
standing now keeps its track yaw (the tracker's, velocity-fused); otherwise the yaw is unknown.
The detection handed to the tracker then carries the viewing direction ``φ`` as a placeholder
yaw: the tracker aligns it to the driven direction as soon as the track moves
(:mod:`rp.tracking.heading`), and every output yaw is, in effect, the velocity direction.

Boxes whose bottom-centre is above the horizon (no ground intersection), behind the camera or
with a label without a size prior are dropped and counted in :attr:`GroundLifter.dropped`.

Road users: the priors include ``pedestrian`` and ``bicycle`` (COCO person / bicycle when the
2-D detector keeps them, ``BoxDetector(classes=COCO_ROAD_USER_CLASSES)``). A cyclist gives a
COCO detector two boxes, the rider (person) and the bicycle; :func:`merge_riders` keeps one
road user per rider: a person box whose horizontal centre lies over a bicycle / motorcycle box
and whose bottom edge is inside that box, clearly above its ground contact (by more than
``RIDER_LIFT`` of the bike box's height), is the rider; it is dropped and the bike box, whose
bottom is on the ground, stays (with the higher of the two scores). A pedestrian walking past a
parked bicycle has its feet on the ground, not on the bicycle, and stays a pedestrian.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from .detection import Detection
from .errors import CalibrationError, ConfigError, GeometryError
from .geometry import wrap_angle
from .road_users import ObjectClass
from .tracking.heading import is_moving

_CLASS_NAMES = frozenset(c.value for c in ObjectClass)

__all__ = ["CLASS_PRIOR_SIZES_M", "GROUND_METHODS", "RIDER_LIFT", "Box2D", "GroundLifter",
           "half_depth_m", "merge_riders"]

GROUND_METHODS = ("bottom_center", "ray_corrected")

# (width_m, length_m) priors per class, typical of the vehicles on European/US roads (not fitted
# to any test data): a mid-size car, a 12 m city bus, a rigid box truck, a motorcycle with rider,
# a walking adult (shoulder width and stride), an adult bicycle with rider.
CLASS_PRIOR_SIZES_M: dict[str, tuple[float, float]] = {
    "car": (1.8, 4.5),
    "bus": (2.55, 12.0),
    "truck": (2.5, 8.0),
    "motorcycle": (0.8, 2.2),
    "pedestrian": (0.5, 0.5),
    "bicycle": (0.6, 1.8),
}
RIDER_LIFT = 0.15  # a rider's feet are above the bike's bottom by this share of its height


def _object_class(label: str) -> str:
    """The road-user class of a box label (``rp.road_users``; other labels: ``unknown``)."""
    return label if label in _CLASS_NAMES else "unknown"


class Box2D(NamedTuple):
    """One axis-aligned box in raw (distorted) image pixels, with score and class label."""

    u_min_px: float
    v_min_px: float
    u_max_px: float
    v_max_px: float
    score: float
    label: str


def merge_riders(boxes: Sequence[Box2D]) -> list[Box2D]:
    """One box per cyclist / motorcyclist: riders (person boxes on a bike box) dropped, the
    bike box kept with the higher score (module docstring); order otherwise kept."""
    bikes = [i for i, b in enumerate(boxes) if b.label in ("bicycle", "motorcycle")]
    if not bikes:
        return list(boxes)
    score = {i: boxes[i].score for i in bikes}
    riders: set[int] = set()
    for i, p in enumerate(boxes):
        if p.label != "pedestrian":
            continue
        uc = 0.5 * (p.u_min_px + p.u_max_px)
        on = [j for j in bikes if boxes[j].u_min_px <= uc <= boxes[j].u_max_px
              and boxes[j].v_min_px < p.v_max_px < boxes[j].v_max_px
              - RIDER_LIFT * (boxes[j].v_max_px - boxes[j].v_min_px)]
        if on:   # the bike whose centre is nearest the rider's
            j = min(on, key=lambda k: abs(0.5 * (boxes[k].u_min_px + boxes[k].u_max_px) - uc))
            riders.add(i)
            score[j] = max(score[j], p.score)
    return [b._replace(score=score[i]) if i in score else b
            for i, b in enumerate(boxes) if i not in riders]


def half_depth_m(width_m: Any, length_m: Any, yaw_rad: Any, ray_angle_rad: Any) -> Any:
    """Half the depth of a ``length x width`` footprint at ``yaw_rad`` seen along
    ``ray_angle_rad`` (support function); NaN yaw -> the mean over all yaws, (l + w) / π."""
    d = np.asarray(yaw_rad, float) - np.asarray(ray_angle_rad, float)
    known = 0.5 * (np.asarray(length_m) * np.abs(np.cos(d)) + np.asarray(width_m)
                   * np.abs(np.sin(d)))
    mean = (np.asarray(length_m, float) + np.asarray(width_m, float)) / math.pi
    return np.where(np.isfinite(d), known, mean)


class _Hint(NamedTuple):
    track_id: int
    yaw_rad: float  # NaN: unknown


class GroundLifter:
    """Boxes -> :class:`rp.detection.Detection` in frame F (see the module docstring)."""

    def __init__(self, calibration: Any, method: str = "ray_corrected", *,
                 sizes_m: Mapping[str, tuple[float, float]] | None = None,
                 match_gate_m: float = 3.0, min_speed_mps: float = 1.0,
                 min_speed_sigmas: float = 3.0) -> None:
        if method not in GROUND_METHODS:
            raise ConfigError(f"ground method {method!r}: expected one of {GROUND_METHODS}")
        if not match_gate_m > 0 or not min_speed_mps >= 0:
            raise ConfigError(f"GroundLifter: match_gate_m {match_gate_m!r} (> 0) / "
                              f"min_speed_mps {min_speed_mps!r} (>= 0)")
        self.calibration = calibration
        self.method = method
        self.sizes_m = dict(CLASS_PRIOR_SIZES_M if sizes_m is None else sizes_m)
        for name, wl in self.sizes_m.items():
            if len(wl) != 2 or not all(v > 0 for v in wl):
                raise ConfigError(f"size prior {name!r}: {wl!r}, expected (width_m, length_m)"
                                  " > 0")
        self.match_gate_m = float(match_gate_m)
        self.min_speed_mps = float(min_speed_mps)
        self.min_speed_sigmas = float(min_speed_sigmas)
        try:
            self.camera_ground_m = np.asarray(calibration.camera_pose.position_m[:2], float)
        except (CalibrationError, GeometryError) as err:
            raise CalibrationError(f"two-stage ground method needs the camera pose: {err}") \
                from err
        self.dropped: Counter[str] = Counter()
        self._moved: set[int] = set()  # track ids seen moving (their yaw is the driven one)

    def reset(self) -> None:
        self._moved.clear()

    def lift(self, stamp_ns: int, boxes: Sequence[Box2D],
             tracks: Sequence[Any] = ()) -> list[Detection]:
        """Ground detections of one frame's ``boxes``; ``tracks`` = the tracker's tracks after
        the previous frame (``rp.tracking.Track``: stamp_ns, x_m, y_m, vx_mps, vy_mps,
        speed_mps, yaw_rad, track_id), used for the yaw."""
        known = [b for b in boxes if b.label in self.sizes_m]
        self.dropped["unknown_label"] += len(boxes) - len(known)
        if not known:
            return []
        foot = np.array([[(b.u_min_px + b.u_max_px) * 0.5, b.v_max_px] for b in known])
        g = np.asarray(self.calibration.pixel_to_ground(foot, strict=False), float)
        ok = np.all(np.isfinite(g), axis=1)
        self.dropped["above_horizon"] += int((~ok).sum())
        known = [b for b, k in zip(known, ok, strict=True) if k]
        g = g[ok]
        if not known:
            return []
        ray = g - self.camera_ground_m
        dist = np.linalg.norm(ray, axis=1)
        phi = np.arctan2(ray[:, 1], ray[:, 0])
        wl = np.array([self.sizes_m[b.label] for b in known])
        yaw = self._yaw_hints(int(stamp_ns), g, phi, wl, tracks)
        if self.method == "ray_corrected":
            h = half_depth_m(wl[:, 0], wl[:, 1], yaw, phi)
            unit = ray / np.maximum(dist, 1e-9)[:, None]
            centre = g + h[:, None] * unit
        else:
            centre = g
        out_yaw = np.where(np.isfinite(yaw), yaw, phi)
        return [Detection(float(c[0]), float(c[1]), float(s[0]), float(s[1]),
                          float(wrap_angle(y)), float(min(max(b.score, 0.0), 1.0)),
                          object_class=_object_class(b.label))
                for c, s, y, b in zip(centre, wl, out_yaw, known, strict=True)]

    # ---- yaw from the tracks -----------------------------------------------------------------
    def _moving(self, t: Any) -> bool:
        """The tracker's own test (rp.tracking.heading.is_moving): fast and significant."""
        return is_moving(t.speed_mps, float(getattr(t, "speed_std_mps", 0.0)),
                         self.min_speed_mps, self.min_speed_sigmas)

    def _yaw_hints(self, stamp_ns: int, g: np.ndarray, phi: np.ndarray, wl: np.ndarray,
                   tracks: Sequence[Any]) -> np.ndarray:
        """Per box the yaw of its track (NaN: unknown); see the module docstring."""
        yaw = np.full(len(g), np.nan)
        live = [t for t in tracks if t.stamp_ns < stamp_ns]
        alive_ids = {t.track_id for t in tracks}
        self._moved &= alive_ids
        moving = {t.track_id for t in live if self._moving(t)}
        self._moved |= moving
        if not live:
            return yaw
        hints = []
        pred = np.empty((len(live), 2))
        for k, t in enumerate(live):
            dt = (stamp_ns - t.stamp_ns) * 1e-9
            pred[k] = (t.x_m + t.vx_mps * dt, t.y_m + t.vy_mps * dt)
            if t.track_id in moving:
                hints.append(_Hint(t.track_id, math.atan2(t.vy_mps, t.vx_mps)))
            elif t.track_id in self._moved:
                hints.append(_Hint(t.track_id, float(t.yaw_rad)))
            else:
                hints.append(_Hint(t.track_id, math.nan))
        # the box's centre if it were this track's vehicle (its yaw), compared with the track
        hint_yaw = np.array([h.yaw_rad for h in hints])
        h = half_depth_m(wl[:, None, 0], wl[:, None, 1], hint_yaw[None, :], phi[:, None])
        if self.method == "bottom_center":
            h = np.zeros_like(h)  # tracks follow the uncorrected points
        unit = np.stack([np.cos(phi), np.sin(phi)], axis=1)
        cand = g[:, None, :] + h[..., None] * unit[:, None, :]
        cost = np.linalg.norm(cand - pred[None], axis=-1)
        big = 1e6
        rows, cols = linear_sum_assignment(np.where(cost <= self.match_gate_m, cost, big))
        for i, j in zip(rows, cols, strict=True):
            if cost[i, j] <= self.match_gate_m:
                yaw[i] = hint_yaw[j]
        return yaw
