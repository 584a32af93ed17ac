"""Which ground-truth vehicles the roadside camera actually sees (paper Sec. II-E and II-F).

Spatial filter: a label is kept only if its centre (x, y) lies inside the camera's field of view,
:meth:`Calibration.in_fov` (the image border pulled back to the ground, clipped at
``fov.max_range_m``). Reason ``outside_fov`` otherwise.

Occlusion filter: each vehicle is a 3-D box (footprint from the UAV, height from the CSV's height
column, else :func:`default_height_m`: length ≥ 7 m → 3.2 m (truck/bus), else 1.6 m). Its 8
corners are projected with :meth:`Calibration.project_points`; the convex hull of the projected
corners is the vehicle's outline in the image (exact silhouette of a box for a pinhole camera,
close for mild distortion). Vehicles are taken in order of increasing distance from the camera
centre to the box centre (x, y, h/2); the outlines are rasterised at image resolution with
``cv2.fillPoly`` (1/16-pixel vertex precision) and the occluded fraction of a vehicle is the
number of its outline pixels (inside the image) already covered by the union of nearer vehicles'
outlines, divided by its outline pixel count. The label is dropped (``occluded``) when this
fraction exceeds ``occlusion_threshold`` (default 0.5). All vehicles with a state occlude,
including those whose own label is dropped as outside the FoV or the grid. A vehicle whose box
cannot be projected (fewer than 3 corners in front of the camera) or whose outline has no pixel
inside the image gets fraction 1 (``occluded`` is not used then: reason ``no_outline``).

Reasons are checked in this order: ``outside_fov``, ``outside_grid`` (centre outside the
detector grid, see :mod:`.labels`), ``no_outline``, ``occluded``; the first that applies is the
label's reason. ``outside_uav_time`` (no UAV sample at that frame) is decided earlier, by the
alignment.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from ..errors import ConfigError, GroundTruthError
from ..geometry import box_corners_3d, polygon_area
from .align import FrameStates

__all__ = ["VisibilityConfig", "VisibilityResult", "default_height_m", "box_outlines_px",
           "occluded_fractions", "classify_frame", "check_fov", "REASONS"]

REASONS = ("outside_uav_time", "outside_fov", "outside_grid", "no_outline", "occluded")
_SHIFT = 4  # fillPoly fractional bits: vertices with 1/16 px precision
_CLIP_PX = 1.0e6  # outline vertices are clipped to +-this before fixed-point conversion


@dataclass(frozen=True)
class VisibilityConfig:
    occlusion_threshold: float = 0.5
    truck_min_length_m: float = 7.0
    truck_height_m: float = 3.2
    car_height_m: float = 1.6

    def __post_init__(self) -> None:
        if not 0.0 <= self.occlusion_threshold <= 1.0:
            raise ConfigError(f"occlusion_threshold {self.occlusion_threshold!r}: expected a "
                              "fraction in [0, 1]")
        if min(self.truck_height_m, self.car_height_m, self.truck_min_length_m) <= 0:
            raise ConfigError("VisibilityConfig: default heights and truck length must be > 0, "
                              f"got {self.truck_height_m!r}, {self.car_height_m!r}, "
                              f"{self.truck_min_length_m!r}")


@dataclass(frozen=True)
class VisibilityResult:
    """Per vehicle of a :class:`FrameStates` (arrays of shape (N,))."""

    keep: np.ndarray  # bool
    reason: np.ndarray  # object: "" where kept, else one of REASONS
    in_fov: np.ndarray  # bool
    occluded_fraction: np.ndarray  # float in [0, 1]
    outlines_px: tuple[np.ndarray | None, ...]  # convex hulls (K, 2) in raw pixels


def default_height_m(length_m: np.ndarray, cfg: VisibilityConfig | None = None) -> np.ndarray:
    """Documented default height by length: >= 7 m -> 3.2 m, else 1.6 m."""
    cfg = cfg or VisibilityConfig()
    ln = np.asarray(length_m, dtype=np.float64)
    return np.where(ln >= cfg.truck_min_length_m, cfg.truck_height_m, cfg.car_height_m)


def _heights(states: FrameStates, cfg: VisibilityConfig) -> np.ndarray:
    h = states.height_m
    return np.where(np.isfinite(h) & (h > 0), h, default_height_m(states.length_m, cfg))


def box_outlines_px(cal: Any, states: FrameStates, heights_m: np.ndarray
                    ) -> list[np.ndarray | None]:
    """Convex hull (K, 2) float of each vehicle's projected 3-D box; None if not projectable."""
    if len(states) == 0:
        return []
    corners = box_corners_3d(states.x_m, states.y_m, states.yaw_rad, states.width_m,
                             states.length_m, heights_m).reshape(-1, 8, 3)
    uv = np.asarray(cal.project_points(corners.reshape(-1, 3)), dtype=np.float64)
    uv = uv.reshape(-1, 8, 2)
    out: list[np.ndarray | None] = []
    for pts in uv:
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) < 3:
            out.append(None)
            continue
        hull = cv2.convexHull(np.clip(pts, -_CLIP_PX, _CLIP_PX).astype(np.float32))
        out.append(hull.reshape(-1, 2).astype(np.float64))
    return out


def _raster(hull: np.ndarray, shape: tuple[int, int]) -> tuple[tuple[slice, slice],
                                                               np.ndarray] | None:
    """Mask of ``hull`` on its bounding box clipped to the image; None if none of it inside."""
    h, w = shape
    lo = np.floor(hull.min(axis=0)).astype(int)
    hi = np.ceil(hull.max(axis=0)).astype(int) + 1
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], w), min(hi[1], h)
    if x1 <= x0 or y1 <= y0:
        return None
    sub = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
    fixed = np.round((hull - [x0, y0]) * (1 << _SHIFT)).astype(np.int32)
    cv2.fillPoly(sub, [fixed.reshape(-1, 1, 2)], 1, lineType=cv2.LINE_8, shift=_SHIFT)
    return (slice(y0, y1), slice(x0, x1)), sub


def occluded_fractions(outlines: list[np.ndarray | None], distances_m: np.ndarray,
                       image_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Fraction of each outline (inside the image) covered by nearer outlines.

    ``image_size`` is ``(width, height)`` in pixels. Returns ``(fraction (N,), has_pixels (N,))``;
    the fraction is 1 where the outline has no pixel inside the image.
    """
    w, h = int(image_size[0]), int(image_size[1])
    union = np.zeros((h, w), dtype=np.uint8)
    frac = np.ones(len(outlines))
    has_pixels = np.zeros(len(outlines), dtype=bool)
    for i in np.argsort(np.asarray(distances_m), kind="stable"):
        hull = outlines[i]
        r = None if hull is None else _raster(hull, (h, w))
        if r is None:
            continue
        roi, sub = r
        area = int(np.count_nonzero(sub))
        if area == 0:
            continue
        has_pixels[i] = True
        frac[i] = int(np.count_nonzero(sub & union[roi])) / area
        union[roi] |= sub
    return frac, has_pixels


def classify_frame(cal: Any, states: FrameStates, grid_ok: np.ndarray,
                   cfg: VisibilityConfig | None = None) -> VisibilityResult:
    """Keep / drop each vehicle of a frame; ``grid_ok`` (N,) from :func:`.labels.in_grid`."""
    cfg = cfg or VisibilityConfig()
    n = len(states)
    if n == 0:
        e = np.zeros(0)
        return VisibilityResult(e.astype(bool), e.astype(object), e.astype(bool), e, ())
    heights = _heights(states, cfg)
    outlines = box_outlines_px(cal, states, heights)
    centre = np.stack([states.x_m, states.y_m, heights / 2], axis=1)
    dist = np.linalg.norm(centre - np.asarray(cal.camera_pose.position_m)[None, :], axis=1)
    frac, has_pixels = occluded_fractions(outlines, dist, (cal.camera.width, cal.camera.height))
    in_fov = np.asarray(cal.in_fov(states.xy_m), dtype=bool)
    reason = np.full(n, "", dtype=object)
    for mask, name in ((frac > cfg.occlusion_threshold, "occluded"), (~has_pixels, "no_outline"),
                       (~np.asarray(grid_ok, dtype=bool), "outside_grid"),
                       (~in_fov, "outside_fov")):
        reason[mask] = name  # later assignments win: highest priority last
    return VisibilityResult(keep=reason == "", reason=reason, in_fov=in_fov,
                            occluded_fraction=frac, outlines_px=tuple(outlines))


def check_fov(cal: Any, source: str = "calibration", min_area_m2: float = 1.0) -> np.ndarray:
    """The FoV polygon; an empty one is an error (nothing could ever be labelled).

    The calibration raises CalibrationError itself when the image border never meets the
    ground; a polygon of less than ``min_area_m2`` raises GroundTruthError here.
    """
    poly = np.asarray(cal.fov_polygon_m(), dtype=np.float64).reshape(-1, 2)
    area = polygon_area(poly) if len(poly) >= 3 else 0.0
    if area < min_area_m2:
        raise GroundTruthError(f"{source}: the camera's field of view polygon has area "
                               f"{area!r} m^2 ({len(poly)} vertices); expected >= {min_area_m2} "
                               "m^2 (check pose, homography and fov.max_range_m)")
    return poly
