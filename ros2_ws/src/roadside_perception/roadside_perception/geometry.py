"""Frames, angles, homographies, camera models and the field-of-view polygon: one home for each.

Conventions (DESIGN.md, "Conventions"; nothing else in the package may re-define them)

- Frame F (``frame_id`` ``intersection``): x East, y North, z up, metres; ground plane z = 0.
- Yaw ``yaw_rad``: heading of the vehicle's front from +x, counter-clockwise, wrapped to
  (-pi, pi] by :func:`wrap_angle`. Paper label encoding: psi_hat = (wrap(psi) + pi) / (2 pi) in
  (0, 1] (:func:`yaw_to_unit`, :func:`unit_to_yaw`).
- Footprints: corners counter-clockwise starting at front-left: front-left, rear-left,
  rear-right, front-right; 3-D boxes add the same four at ``height_m`` (bottom first).
- Top-view (UAV) pixels ``uv_top_px``: u right, v down. :class:`TopViewTransform`:
  p = m_per_px * [u - u0, -(v - v0)], xy_F = R(rotation_rad) p.
- Roadside pixels ``uv_px``: raw (distorted) image pixels, u right, v down, pixel centres at
  integer coordinates (OpenCV). "Undistorted pixels" are ideal pinhole pixels with the same K.
- ``H_ground_to_cam`` maps F metres (x, y, 1) to undistorted pixels, scaled so that w > 0 for
  ground points in front of the camera (w is then the depth along the optical axis up to a
  positive factor). The third component of ``inv(H) @ (u, v, 1)`` is 1/w: positive below the
  horizon, <= 0 above it. Never rescale H by a possibly negative entry (e.g. ``H[2, 2]``).
- Camera frame: OpenCV (x right, y down, z forward). ``CameraPose(R_world_cam, position_m)``:
  columns of ``R_world_cam`` are the camera axes in F; ``position_m`` is the camera centre in F.
- Grid ``GridBounds``: x_hat = (x - x_min)/(x_max - x_min), y_hat = (y_max - y)/(y_max - y_min)
  (raster coordinates of a north-up map).
- WGS84 <-> F: exact ECEF -> local ENU rotation at the geodetic origin, heights 0, keeping (E, N)
  (:func:`enu_from_wgs84`); :func:`wgs84_from_enu` is its exact inverse (round trip well below
  1 mm within 2 km). The dropped "up" offset is d^2 / 2R (0.3 m at 2 km), so (E, N) are the
  tangent-plane coordinates that SAE J2735 offsets from a reference position use.

Batches are ``np.ndarray`` float64: points ``(N, 2)`` or ``(N, 3)``; a single ``(2,)`` point is
accepted wherever ``(N, 2)`` is and returned as ``(1, 2)``. Angle functions return a float for
scalar input and an ndarray otherwise.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import GeometryError

__all__ = [
    "wrap_angle", "angle_diff", "yaw_to_quaternion", "quaternion_to_yaw", "yaw_to_unit",
    "unit_to_yaw", "apply_homography",
    "homography_w", "footprint_corners", "box_corners_3d", "point_in_polygon", "polygon_area",
    "polygon_is_simple", "enu_from_wgs84", "image_border_px", "GridBounds", "TopViewTransform",
    "CameraModel", "CameraPose", "pixel_to_ground", "ground_to_pixel", "ground_rays",
    "fov_polygon_m", "wgs84_from_enu",
]

log = logging.getLogger(__name__)

Array = NDArray[np.float64]
TWO_PI = 2.0 * np.pi
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


# ----------------------------------------------------------------------------------- angles
def wrap_angle(a: ArrayLike) -> Any:
    """Wrap angle(s) in radians to (-pi, pi]; values already in range are returned unchanged."""
    if isinstance(a, float) or type(a) is int:  # the trackers' scalar calls (np.float64 is a
        x = float(a)                             # float): no array round trip
        if -math.pi < x <= math.pi or x != x:
            return x
        x = (x + math.pi) % TWO_PI - math.pi   # Python's float % is numpy's np.mod
        return math.pi if x <= -math.pi else x
    arr = np.asarray(a, dtype=np.float64)
    out = np.where((arr > -np.pi) & (arr <= np.pi), arr, np.mod(arr + np.pi, TWO_PI) - np.pi)
    out = np.where(out <= -np.pi, np.pi, out)
    return float(out) if out.ndim == 0 else out


def yaw_to_quaternion(yaw_rad: float) -> tuple[float, float, float, float]:
    """Rotation by ``yaw_rad`` about +z (frame F) as a unit quaternion ``(x, y, z, w)``."""
    half = 0.5 * float(yaw_rad)
    return 0.0, 0.0, math.sin(half), math.cos(half)


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw about +z of the quaternion ``(x, y, z, w)`` (its z-rotation part; exact for pure
    yaw), in (−π, π]."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def angle_diff(a: ArrayLike, b: ArrayLike) -> Any:
    """Signed smallest difference a - b, wrapped to (-pi, pi]."""
    if (isinstance(a, float) or type(a) is int) and (isinstance(b, float) or type(b) is int):
        return wrap_angle(float(a) - float(b))  # scalars: the same IEEE difference
    return wrap_angle(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))


def yaw_to_unit(yaw_rad: ArrayLike) -> Any:
    """Paper yaw label: (wrap_angle(yaw) + pi) / (2 pi) in (0, 1]."""
    out = (np.asarray(wrap_angle(yaw_rad)) + np.pi) / TWO_PI
    return float(out) if out.ndim == 0 else out


def unit_to_yaw(u: ArrayLike) -> Any:
    """Inverse of :func:`yaw_to_unit`: 2 pi u - pi, wrapped to (-pi, pi]."""
    return wrap_angle(TWO_PI * np.asarray(u, dtype=np.float64) - np.pi)


# ------------------------------------------------------------------------------ homographies
def _points(pts: ArrayLike, dim: int, name: str = "pts") -> Array:
    arr = np.asarray(pts, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == dim:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise GeometryError(f"{name}: expected shape (N, {dim}), got {arr.shape!r}")
    return arr


def _matrix(m: ArrayLike, shape: tuple[int, ...], name: str) -> Array:
    arr = np.array(m, dtype=np.float64)
    if arr.shape != shape:
        raise GeometryError(f"{name}: expected shape {shape!r}, got {arr.shape!r}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name}: non-finite entries in {arr.tolist()!r}")
    return arr


def homography_w(H: ArrayLike, pts: ArrayLike) -> Array:
    """Third homogeneous component of ``H @ (x, y, 1)`` for each point, shape (N,)."""
    Hm = _matrix(H, (3, 3), "H")
    p = _points(pts, 2)
    return np.asarray(p @ Hm[2, :2] + Hm[2, 2], dtype=np.float64)


def apply_homography(H: ArrayLike, pts: ArrayLike, *, strict: bool = True,
                     eps: float = 1e-12) -> Array:
    """Map (N, 2) points through the 3x3 homography ``H``.

    Where w <= eps (behind the camera / above the horizon): GeometryError if ``strict``,
    else NaN rows.
    """
    Hm = _matrix(H, (3, 3), "H")
    p = _points(pts, 2)
    q = p @ Hm[:, :2].T + Hm[:, 2]
    w = q[:, 2]
    bad = ~(w > eps)
    if np.any(bad) and strict:
        i = int(np.flatnonzero(bad)[0])
        raise GeometryError(
            f"apply_homography: w={float(w[i])!r} <= {eps!r} for point {i} {p[i].tolist()!r} "
            f"({int(bad.sum())} of {len(p)} points behind the camera / above the horizon)")
    with np.errstate(divide="ignore", invalid="ignore"):
        out = q[:, :2] / w[:, None]
    out[bad] = np.nan
    return out


# ------------------------------------------------------------------------------ footprints
def footprint_corners(x_m: ArrayLike, y_m: ArrayLike, yaw_rad: ArrayLike, width_m: ArrayLike,
                      length_m: ArrayLike) -> Array:
    """Footprint corners CCW from front-left: (4, 2) for scalars, (N, 4, 2) for arrays."""
    x, y, yaw, w, ln = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64)
                                             for v in (x_m, y_m, yaw_rad, width_m, length_m)))
    scalar = x.ndim == 0
    x, y, yaw, w, ln = (np.atleast_1d(v).ravel() for v in (x, y, yaw, w, ln))
    c, s = np.cos(yaw), np.sin(yaw)
    fwd = np.stack([c, s], axis=-1) * (ln / 2)[:, None]
    left = np.stack([-s, c], axis=-1) * (w / 2)[:, None]
    ctr = np.stack([x, y], axis=-1)
    out = np.stack([ctr + fwd + left, ctr - fwd + left, ctr - fwd - left, ctr + fwd - left],
                   axis=1)
    return out[0] if scalar else out


def box_corners_3d(x_m: ArrayLike, y_m: ArrayLike, yaw_rad: ArrayLike, width_m: ArrayLike,
                   length_m: ArrayLike, height_m: ArrayLike) -> Array:
    """3-D box on the ground: 4 footprint corners at z=0 then the same 4 at z=height_m.

    (8, 3) for scalars, (N, 8, 3) for arrays.
    """
    fp = footprint_corners(x_m, y_m, yaw_rad, width_m, length_m)
    scalar = fp.ndim == 2
    fp = fp[None] if scalar else fp
    h = np.broadcast_to(np.atleast_1d(np.asarray(height_m, dtype=np.float64)).ravel(),
                        (fp.shape[0],))
    bottom = np.concatenate([fp, np.zeros(fp.shape[:2] + (1,))], axis=2)
    top = np.concatenate([fp, np.broadcast_to(h[:, None, None], fp.shape[:2] + (1,))], axis=2)
    out = np.concatenate([bottom, top], axis=1)
    return out[0] if scalar else out


# -------------------------------------------------------------------------------- polygons
def point_in_polygon(xy: ArrayLike, poly: ArrayLike) -> NDArray[np.bool_]:
    """bool (N,): whether each point lies inside the polygon (M, 2) (``matplotlib.path.Path``).

    Points exactly on an edge may go either way. NaN points are outside.
    """
    from matplotlib.path import Path  # imported on first use: matplotlib is heavy to import

    p = _points(xy, 2, "xy")
    v = _points(poly, 2, "poly")
    if len(v) < 3 or len(p) == 0:
        return np.zeros(len(p), dtype=bool)
    return np.asarray(Path(v).contains_points(p), dtype=bool)


def polygon_area(poly: ArrayLike, *, signed: bool = False) -> float:
    """Shoelace area of a polygon (M, 2); ``signed``: positive for counter-clockwise."""
    v = _points(poly, 2, "poly")
    if len(v) < 3:
        return 0.0
    v = v - v.mean(axis=0)  # centred: no cancellation far from the origin
    x, y = v[:, 0], v[:, 1]
    a = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
    return a if signed else abs(a)


def polygon_is_simple(poly: ArrayLike) -> bool:
    """True if no two non-adjacent edges of the closed polygon (M, 2) intersect."""
    v = _points(poly, 2, "poly")
    m = len(v)
    if m < 3:
        return False
    a, b = v, np.roll(v, -1, axis=0)
    i, j = np.triu_indices(m, k=2)
    keep = ~((i == 0) & (j == m - 1))
    i, j = i[keep], j[keep]

    def orient(p: Array, q: Array, r: Array) -> Array:
        return np.sign((q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1])
                       - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0]))

    o1, o2 = orient(a[i], b[i], a[j]), orient(a[i], b[i], b[j])
    o3, o4 = orient(a[j], b[j], a[i]), orient(a[j], b[j], b[i])
    return not bool(np.any((o1 * o2 < 0) & (o3 * o4 < 0)))


# ------------------------------------------------------------------------------- geodesy
def _ecef(lat_rad: Array, lon_rad: Array) -> Array:
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * np.sin(lat_rad) ** 2)
    return np.stack([n * np.cos(lat_rad) * np.cos(lon_rad), n * np.cos(lat_rad) * np.sin(lon_rad),
                     n * (1.0 - WGS84_E2) * np.sin(lat_rad)], axis=-1)


def _enu_axes(lat0_deg: float, lon0_deg: float) -> tuple[Array, Array, Array, Array]:
    """(ECEF origin, east, north, up) unit axes of the tangent plane at (lat0, lon0), h = 0."""
    if not (np.isfinite(lat0_deg) and np.isfinite(lon0_deg)) or abs(lat0_deg) > 90.0:
        raise GeometryError(f"geodetic origin ({lat0_deg!r}, {lon0_deg!r}): expected a finite "
                            f"latitude in [-90, 90] deg and a finite longitude")
    p0, q0 = np.radians(lat0_deg), np.radians(lon0_deg)
    east = np.array([-np.sin(q0), np.cos(q0), 0.0])
    north = np.array([-np.sin(p0) * np.cos(q0), -np.sin(p0) * np.sin(q0), np.cos(p0)])
    up = np.array([np.cos(p0) * np.cos(q0), np.cos(p0) * np.sin(q0), np.sin(p0)])
    return _ecef(np.array(p0), np.array(q0)), east, north, up


def enu_from_wgs84(lat_deg: ArrayLike, lon_deg: ArrayLike, lat0_deg: float,
                   lon0_deg: float) -> Array:
    """(N, 2) east/north metres of WGS84 points (h = 0) in the tangent plane at (lat0, lon0).

    The ECEF offset from the origin is rotated into (east, north); "up" is dropped.
    :func:`wgs84_from_enu` is the exact inverse.
    """
    lat = np.radians(np.atleast_1d(np.asarray(lat_deg, dtype=np.float64)).ravel())
    lon = np.radians(np.atleast_1d(np.asarray(lon_deg, dtype=np.float64)).ravel())
    if lat.shape != lon.shape:
        raise GeometryError(f"enu_from_wgs84: {lat.shape!r} latitudes vs {lon.shape!r} longitudes")
    if np.any(~(np.abs(lat) <= np.pi / 2)) or abs(lat0_deg) > 90.0:
        raise GeometryError(f"enu_from_wgs84: latitude outside [-90, 90] deg (lat0={lat0_deg!r})")
    o, east, north, _ = _enu_axes(lat0_deg, lon0_deg)
    d = _ecef(lat, lon) - o
    return np.stack([d @ east, d @ north], axis=-1)


def wgs84_from_enu(xy_m: ArrayLike, lat0_deg: float, lon0_deg: float) -> Array:
    """(N, 2) [lat, lon] degrees of tangent-plane points (east, north) at (lat0, lon0).

    Exact inverse of :func:`enu_from_wgs84`: the point of the ellipsoid (h = 0) on the line
    through origin + east x + north y along "up" (the root of a quadratic nearest the plane),
    then the closed-form geodetic latitude of an ellipsoid point, tan(lat) = z / ((1 - e2) p).
    GeometryError for points so far away that the line misses the ellipsoid.
    """
    p = _points(xy_m, 2, "xy_m")
    o, east, north, up = _enu_axes(lat0_deg, lon0_deg)
    a = o + p[:, :1] * east + p[:, 1:] * north                  # (N, 3) on the tangent plane
    w = np.array([1.0, 1.0, 1.0 / (1.0 - WGS84_E2)]) / WGS84_A_M ** 2   # ellipsoid x^T D x = 1
    alpha = float(up @ (w * up))
    beta = (a * w) @ up
    c = np.einsum("ij,ij->i", a * w, a) - 1.0
    disc = beta ** 2 - alpha * c
    if np.any(~(disc >= 0)):
        raise GeometryError(f"wgs84_from_enu: points {np.flatnonzero(~(disc >= 0)).tolist()!r} "
                            f"are too far from the origin to lie on the ellipsoid")
    t = -c / (beta + np.sqrt(disc))                             # root nearest 0 (beta > 0)
    e = a + t[:, None] * up
    lat = np.arctan2(e[:, 2], (1.0 - WGS84_E2) * np.hypot(e[:, 0], e[:, 1]))
    lon = np.arctan2(e[:, 1], e[:, 0])
    return np.degrees(np.stack([lat, lon], axis=-1))


# ---------------------------------------------------------------------------- grid, top view
@dataclass(frozen=True)
class GridBounds:
    """Rectangle of F covered by the detector's normalised (x_hat, y_hat) in [0, 1]."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float

    def __post_init__(self) -> None:
        vals = (self.x_min_m, self.x_max_m, self.y_min_m, self.y_max_m)
        if not all(np.isfinite(vals)) or self.x_max_m <= self.x_min_m \
                or self.y_max_m <= self.y_min_m:
            raise GeometryError(f"GridBounds: need finite x_min < x_max and y_min < y_max, "
                                f"got {vals!r}")

    @property
    def width_m(self) -> float:
        return self.x_max_m - self.x_min_m

    @property
    def height_m(self) -> float:
        return self.y_max_m - self.y_min_m

    def normalize(self, xy_m: ArrayLike) -> Array:
        """(N, 2) F metres -> (N, 2) (x_hat, y_hat); values outside the grid leave [0, 1]."""
        p = _points(xy_m, 2, "xy_m")
        return np.stack([(p[:, 0] - self.x_min_m) / self.width_m,
                         (self.y_max_m - p[:, 1]) / self.height_m], axis=-1)

    def denormalize(self, xy_hat: ArrayLike) -> Array:
        """(N, 2) (x_hat, y_hat) -> (N, 2) F metres."""
        p = _points(xy_hat, 2, "xy_hat")
        return np.stack([self.x_min_m + p[:, 0] * self.width_m,
                         self.y_max_m - p[:, 1] * self.height_m], axis=-1)

    def contains(self, xy_m: ArrayLike) -> NDArray[np.bool_]:
        """bool (N,): inside the closed rectangle."""
        p = _points(xy_m, 2, "xy_m")
        return np.asarray((p[:, 0] >= self.x_min_m) & (p[:, 0] <= self.x_max_m)
                          & (p[:, 1] >= self.y_min_m) & (p[:, 1] <= self.y_max_m))

    def to_dict(self) -> dict[str, float]:
        return {"x_min_m": self.x_min_m, "x_max_m": self.x_max_m,
                "y_min_m": self.y_min_m, "y_max_m": self.y_max_m}


@dataclass(frozen=True)
class TopViewTransform:
    """Similarity between UAV top-view pixels and F: xy = R(rot) * m_per_px * [u-u0, -(v-v0)]."""

    m_per_px: float
    rotation_rad: float
    origin_px: tuple[float, float]

    def __post_init__(self) -> None:
        o = tuple(float(c) for c in np.asarray(self.origin_px, dtype=np.float64).ravel())
        if len(o) != 2 or not np.all(np.isfinite(o)):
            raise GeometryError(f"TopViewTransform.origin_px: expected [u0, v0], got "
                                f"{self.origin_px!r}")
        if not (np.isfinite(self.m_per_px) and self.m_per_px > 0):
            raise GeometryError(f"TopViewTransform.m_per_px: expected > 0, got {self.m_per_px!r}")
        object.__setattr__(self, "origin_px", o)
        object.__setattr__(self, "m_per_px", float(self.m_per_px))
        object.__setattr__(self, "rotation_rad", float(self.rotation_rad))

    @property
    def S_top_to_ground(self) -> Array:
        """3x3 matrix mapping (u, v, 1) top-view pixels to (x, y, 1) F metres."""
        c, s = np.cos(self.rotation_rad), np.sin(self.rotation_rad)
        A = self.m_per_px * np.array([[c, s], [s, -c]])  # R(rot) @ diag(1, -1)
        S = np.eye(3)
        S[:2, :2] = A
        S[:2, 2] = -A @ np.asarray(self.origin_px)
        return S

    def to_ground(self, uv_top_px: ArrayLike) -> Array:
        """(N, 2) top-view pixels -> (N, 2) F metres."""
        S = self.S_top_to_ground
        return _points(uv_top_px, 2, "uv_top_px") @ S[:2, :2].T + S[:2, 2]

    def to_top(self, xy_m: ArrayLike) -> Array:
        """(N, 2) F metres -> (N, 2) top-view pixels."""
        S = self.S_top_to_ground
        return (_points(xy_m, 2, "xy_m") - S[:2, 2]) @ np.linalg.inv(S[:2, :2]).T

    def to_dict(self) -> dict[str, Any]:
        return {"m_per_px": self.m_per_px, "rotation_rad": self.rotation_rad,
                "origin_px": list(self.origin_px)}


# ---------------------------------------------------------------------------- camera model
def _cv_pts(p: Array) -> Array:
    return np.ascontiguousarray(p.reshape(-1, 1, p.shape[-1]), dtype=np.float64)


@dataclass(frozen=True, eq=False)
class CameraModel:
    """Intrinsics + lens distortion of the roadside camera.

    ``kind``: "pinhole" (OpenCV ``dist`` order k1, k2, p1, p2[, k3[, k4, k5, k6]]: 4, 5 or 8
    coefficients, or 0 for none) or "fisheye" (cv2.fisheye equidistant, exactly k1..k4:
    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8), raw pixel =
    K (theta_d cos phi, theta_d sin phi, 1) for a ray at theta off the optical axis and azimuth
    phi). All-zero fisheye coefficients are the pure equidistant lens r = f theta: it is *not*
    the identity on pixels (only the zero-coefficient pinhole is).
    ``K`` (3, 3) float64, ``dist`` (k,) float64; both stored read-only.

    Field of view of the model (:attr:`max_theta_rad`): the largest off-axis angle up to which
    the lens mapping is monotonic (fisheye: d theta_d / d theta > 0, at most pi, so a 180 deg
    lens has rays 90 deg off-axis and beyond, behind the image plane; pinhole: the distorted
    radius grows with the ideal one, at most 89.5 deg). Beyond it the mapping folds back and
    has no unique inverse, so every method returns NaN rows there (never a folded value):
    :meth:`project` for rays beyond it (or behind a pinhole), :meth:`rays` and
    :meth:`undistort_px` for raw pixels beyond its image radius. :meth:`undistort_px` is also
    NaN for fisheye pixels whose ray is >= 90 deg off-axis (no ideal pinhole pixel exists);
    :meth:`rays` is defined there.
    """

    kind: str
    width: int
    height: int
    K: Array
    dist: Array

    def __post_init__(self) -> None:
        if self.kind not in ("pinhole", "fisheye"):
            raise GeometryError(f"CameraModel.kind: expected 'pinhole' or 'fisheye', "
                                f"got {self.kind!r}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise GeometryError(f"CameraModel: image size must be positive, got "
                                f"{self.width!r}x{self.height!r}")
        K = _matrix(self.K, (3, 3), "CameraModel.K")
        if not np.allclose(K[2], [0, 0, 1]) or K[0, 0] <= 0 or K[1, 1] <= 0 or K[1, 0] != 0:
            raise GeometryError(f"CameraModel.K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
                                f"with fx, fy > 0, got {K.tolist()!r}")
        d = np.array(self.dist, dtype=np.float64).ravel()
        allowed = (4,) if self.kind == "fisheye" else (0, 4, 5, 8)
        if d.size not in allowed or not np.all(np.isfinite(d)):
            raise GeometryError(f"CameraModel.dist: {self.kind} needs {allowed!r} finite "
                                f"coefficients, got {d.tolist()!r}")
        K.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", d)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CameraModel):
            return NotImplemented
        return (self.kind, self.width, self.height) == (other.kind, other.width, other.height) \
            and np.array_equal(self.K, other.K) and np.array_equal(self.dist, other.dist)

    __hash__ = None  # type: ignore[assignment]

    def describe(self) -> str:
        """One line naming the lens model and its coefficients (for error messages)."""
        f = f"f=({self.K[0, 0]:.1f}, {self.K[1, 1]:.1f}) px, c=({self.K[0, 2]:.1f}, " \
            f"{self.K[1, 2]:.1f}) px"
        lens = "equidistant fisheye (cv2.fisheye)" if self.kind == "fisheye" else \
            "pinhole (OpenCV)"
        return f"{lens} {self.width}x{self.height}, {f}, dist={self.dist.tolist()!r}"

    # ------------------------------------------------------------------ lens mapping
    @functools.cached_property
    def _K2_inv_T(self) -> Array:
        """``inv(K[:2, :2]).T`` (read-only), once per camera: pixels -> normalised coordinates
        on every projection (the tracker's per-detection noise projects each frame)."""
        out = np.linalg.inv(self.K[:2, :2]).T
        out.setflags(write=False)
        return out

    @functools.cached_property
    def _limit(self) -> tuple[float, float]:
        """(max_theta_rad, normalised distorted radius there): end of the monotonic range."""
        if self.kind == "fisheye":
            th = np.linspace(0.0, np.pi, 20001)
            k1, k2, k3, k4 = self.dist
            slope = 1 + 3 * k1 * th**2 + 5 * k2 * th**4 + 7 * k3 * th**6 + 9 * k4 * th**8
            bad = np.flatnonzero(slope <= 0)
            t_max = float(th[bad[0] - 1]) if len(bad) else float(np.pi)
            return t_max, float(_fisheye_thd(np.array([t_max]), self.dist)[0])
        cap = np.radians(89.5)
        if not np.any(self.dist):
            return cap, float(np.tan(cap))
        r = np.tan(np.linspace(0.0, cap, 20001))
        rho, den = _pinhole_radial(r, self.dist)
        bad = np.flatnonzero((np.diff(rho, prepend=-1.0) <= 0) | (den <= 0))
        i = int(bad[0] - 1) if len(bad) else len(r) - 1
        return float(np.arctan(r[i])), float(rho[i])

    @property
    def max_theta_rad(self) -> float:
        """Largest off-axis ray angle the lens model maps one-to-one (class docstring)."""
        return self._limit[0]

    def _normalised(self, uv: Array) -> Array:
        """Raw pixels -> normalised distorted coordinates K^-1 (u, v, 1)."""
        y = (uv[:, 1] - self.K[1, 2]) / self.K[1, 1]
        x = (uv[:, 0] - self.K[0, 2] - self.K[0, 1] * y) / self.K[0, 0]
        return np.stack([x, y], axis=1)

    def _fisheye_theta(self, uv: Array) -> tuple[Array, Array]:
        """(theta (N,), unit azimuth (N, 2)) of raw fisheye pixels; theta NaN beyond the lens."""
        xd = self._normalised(uv)
        thd = np.hypot(xd[:, 0], xd[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            az = np.where(thd[:, None] > 0, xd / thd[:, None], np.array([1.0, 0.0]))
        t_max, thd_max = self._limit
        ok = thd <= thd_max * (1 + 1e-12)
        th = np.full(len(thd), np.nan)
        th[ok] = _fisheye_inverse(thd[ok], self.dist, t_max)
        return th, az

    def undistort_px(self, uv_px: ArrayLike) -> Array:
        """(N, 2) raw pixels -> (N, 2) undistorted (ideal pinhole, same K) pixels.

        NaN rows beyond the lens model's field of view, and for fisheye rays >= 90 deg off-axis.
        """
        p = _points(uv_px, 2, "uv_px")
        if len(p) == 0:
            return p.copy()
        if self.kind == "fisheye":
            th, az = self._fisheye_theta(p)
            with np.errstate(invalid="ignore"):
                ok = th < np.pi / 2
            xn = np.full((len(p), 2), np.nan)
            xn[ok] = np.tan(th[ok])[:, None] * az[ok]
            return np.asarray(xn @ self.K[:2, :2].T + self.K[:2, 2])
        if not np.any(self.dist):
            return p.copy()
        out = cv2.undistortPoints(_cv_pts(p), self.K, self.dist, R=np.eye(3), P=self.K,
                                  criteria=_CRITERIA)
        out = np.asarray(out, dtype=np.float64).reshape(-1, 2)
        # OpenCV's fixed-point iteration diverges under strong distortion and knows nothing
        # of the fold: where it did not map back to p, solve again (radial bisection inside
        # the monotonic range, then Newton), and keep only what maps back
        tol = 1e-6 * max(1.0, float(self.K[0, 0]))
        bad = ~(np.linalg.norm(self.distort_px(out) - p, axis=1) <= tol)
        if np.any(bad):
            xn = _pinhole_inverse(self._normalised(p[bad]), self.dist, np.tan(self._limit[0]))
            out[bad] = xn @ self.K[:2, :2].T + self.K[:2, 2]
            still = ~(np.linalg.norm(self.distort_px(out[bad]) - p[bad], axis=1) <= tol)
            out[np.flatnonzero(bad)[still]] = np.nan
        return out

    def distort_px(self, uv_undist_px: ArrayLike) -> Array:
        """(N, 2) undistorted pixels -> (N, 2) raw pixels (NaN beyond the lens's FoV)."""
        p = _points(uv_undist_px, 2, "uv_undist_px")
        if len(p) == 0 or (self.kind == "pinhole" and not np.any(self.dist)):
            return p.copy()
        xn = (p - self.K[:2, 2]) @ self._K2_inv_T
        return self.project(np.concatenate([xn, np.ones((len(p), 1))], axis=1))

    def project(self, xyz_cam: ArrayLike) -> Array:
        """(N, 3) points in the camera frame -> (N, 2) raw pixels.

        NaN rows for the zero vector, beyond :attr:`max_theta_rad` and (pinhole) where z <= 0.
        A fisheye projects rays behind the image plane (z <= 0) within its field of view.
        """
        p = _points(xyz_cam, 3, "xyz_cam")
        out = np.full((len(p), 2), np.nan)
        rho = np.hypot(p[:, 0], p[:, 1])
        if self.kind == "fisheye":
            th = np.arctan2(rho, p[:, 2])
            ok = (th <= self.max_theta_rad) & ((rho > 0) | (p[:, 2] > 0))
            if not np.any(ok):
                return out
            thd = _fisheye_thd(th[ok], self.dist)
            with np.errstate(divide="ignore", invalid="ignore"):
                s = np.where(rho[ok] > 0, thd / rho[ok], 0.0)
            xd = p[ok, :2] * s[:, None]
            out[ok] = xd @ self.K[:2, :2].T + self.K[:2, 2]
            return out
        ok = p[:, 2] > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            ok &= np.arctan2(rho, p[:, 2]) <= self.max_theta_rad
        if not np.any(ok):
            return out
        z = np.zeros(3)
        uv, _ = cv2.projectPoints(_cv_pts(p[ok]), z, z, self.K, self.dist)
        out[ok] = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        return out

    def rays(self, uv_px: ArrayLike) -> Array:
        """(N, 2) raw pixels -> (N, 3) unit viewing rays in the camera frame.

        Pinhole rays have z > 0; fisheye rays may point behind the image plane (theta >= 90
        deg). NaN rows beyond the lens model's field of view.
        """
        p = _points(uv_px, 2, "uv_px")
        if self.kind == "fisheye":
            th, az = self._fisheye_theta(p)
            st = np.sin(th)
            return np.column_stack([st * az[:, 0], st * az[:, 1], np.cos(th)])
        u = self.undistort_px(p)
        xn = (u - self.K[:2, 2]) @ self._K2_inv_T
        r = np.concatenate([xn, np.ones((len(u), 1))], axis=1)
        return np.asarray(r / np.linalg.norm(r, axis=1, keepdims=True))

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.kind, "width": self.width, "height": self.height,
                "K": self.K.tolist(), "dist": self.dist.tolist()}


def _fisheye_thd(th: Array, d: Array) -> Array:
    t2 = th * th
    return np.asarray(th * (1 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3])))))


def _fisheye_inverse(thd: Array, d: Array, t_max: float) -> Array:
    """theta in [0, t_max] with theta_d(theta) = thd (monotonic there): safeguarded Newton."""
    if not np.any(d):
        return thd.copy()
    lo, hi = np.zeros_like(thd), np.full_like(thd, t_max)
    th = np.clip(thd, 0.0, t_max)
    for _ in range(60):
        t2 = th * th
        f = _fisheye_thd(th, d) - thd
        df = 1 + t2 * (3 * d[0] + t2 * (5 * d[1] + t2 * (7 * d[2] + t2 * 9 * d[3])))
        lo, hi = np.where(f < 0, th, lo), np.where(f > 0, th, hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = th - f / df
        bisect = ~((step > lo) & (step < hi))
        new = np.where(bisect, 0.5 * (lo + hi), step)
        if np.all(np.abs(new - th) <= 1e-15 * np.maximum(1.0, th)):
            return new
        th = new
    return th


def _pinhole_distort(xn: Array, d: Array) -> Array:
    """The OpenCV pinhole distortion of normalised points (N, 2)."""
    k = np.zeros(8)
    k[:len(d)] = d
    x, y = xn[:, 0], xn[:, 1]
    r2 = x * x + y * y
    rad = (1 + r2 * (k[0] + r2 * (k[1] + r2 * k[4]))) / (1 + r2 * (k[5] + r2 * (k[6] + r2 * k[7])))
    return np.stack([x * rad + 2 * k[2] * x * y + k[3] * (r2 + 2 * x * x),
                     y * rad + k[2] * (r2 + 2 * y * y) + 2 * k[3] * x * y], axis=1)


def _pinhole_inverse(xd: Array, d: Array, r_max: float) -> Array:
    """Normalised ideal points whose distortion is ``xd``: radial-only bisection on
    [0, r_max] (monotonic there), then Newton steps on the full model (numeric Jacobian)."""
    rho_d = np.hypot(xd[:, 0], xd[:, 1])
    lo, hi = np.zeros_like(rho_d), np.full_like(rho_d, r_max)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        small = _pinhole_radial(mid, d)[0] < rho_d
        lo, hi = np.where(small, mid, lo), np.where(small, hi, mid)
    r = 0.5 * (lo + hi)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(rho_d[:, None] > 0, xd * (r / rho_d)[:, None], 0.0)
    h = 1e-7
    for _ in range(8):
        f = _pinhole_distort(x, d) - xd
        jx = (_pinhole_distort(x + [h, 0.0], d) - _pinhole_distort(x - [h, 0.0], d)) / (2 * h)
        jy = (_pinhole_distort(x + [0.0, h], d) - _pinhole_distort(x - [0.0, h], d)) / (2 * h)
        det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            dx = (jy[:, 1] * f[:, 0] - jy[:, 0] * f[:, 1]) / det
            dy = (-jx[:, 1] * f[:, 0] + jx[:, 0] * f[:, 1]) / det
        x = x - np.stack([dx, dy], axis=1)
    return np.asarray(x)


def _pinhole_radial(r: Array, d: Array) -> tuple[Array, Array]:
    """(distorted radius, rational denominator) of the OpenCV radial model at radius r."""
    k = np.zeros(8)
    k[:len(d)] = d
    r2 = r * r
    num = 1 + r2 * (k[0] + r2 * (k[1] + r2 * k[4]))
    den = 1 + r2 * (k[5] + r2 * (k[6] + r2 * k[7]))
    return r * num / den, den


def image_border_px(width: int, height: int, n_per_edge: int = 50) -> Array:
    """(4 n, 2) samples of the image border through the outer pixel centres, clockwise on
    screen from the top-left corner (top edge, right edge, bottom edge, left edge)."""
    t = np.linspace(0.0, 1.0, n_per_edge, endpoint=False)
    u1, v1 = float(width - 1), float(height - 1)
    top = np.stack([t * u1, np.zeros_like(t)], axis=1)
    right = np.stack([np.full_like(t, u1), t * v1], axis=1)
    bottom = np.stack([u1 - t * u1, np.full_like(t, v1)], axis=1)
    left = np.stack([np.zeros_like(t), v1 - t * v1], axis=1)
    return np.concatenate([top, right, bottom, left], axis=0)


# ----------------------------------------------------------------------------- camera pose
@dataclass(frozen=True, eq=False)
class CameraPose:
    """Camera in F: columns of ``R_world_cam`` (3, 3) are the camera axes (OpenCV) in F,
    ``position_m`` (3,) the camera centre in F."""

    R_world_cam: Array
    position_m: Array

    def __post_init__(self) -> None:
        R = _matrix(self.R_world_cam, (3, 3), "CameraPose.R_world_cam")
        c = _matrix(np.asarray(self.position_m, dtype=np.float64).ravel(), (3,),
                    "CameraPose.position_m")
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
            raise GeometryError(f"CameraPose.R_world_cam: expected a rotation matrix, got "
                                f"{R.tolist()!r}")
        R.setflags(write=False)
        c.setflags(write=False)
        object.__setattr__(self, "R_world_cam", R)
        object.__setattr__(self, "position_m", c)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CameraPose):
            return NotImplemented
        return bool(np.array_equal(self.R_world_cam, other.R_world_cam)
                    and np.array_equal(self.position_m, other.position_m))

    __hash__ = None  # type: ignore[assignment]

    @staticmethod
    def from_look_at(position_m: ArrayLike, target_m: ArrayLike) -> CameraPose:
        """Camera at ``position_m`` looking at ``target_m`` with zero roll (image x horizontal)."""
        c = np.asarray(position_m, dtype=np.float64).ravel()
        z = np.asarray(target_m, dtype=np.float64).ravel() - c
        z /= np.linalg.norm(z)
        x = np.cross(z, [0.0, 0.0, 1.0])
        if np.linalg.norm(x) < 1e-9:
            raise GeometryError(f"CameraPose.from_look_at: view direction {z.tolist()!r} is "
                                f"vertical; roll undefined")
        x /= np.linalg.norm(x)
        return CameraPose(np.stack([x, np.cross(z, x), z], axis=1), c)

    @property
    def ground_point_m(self) -> Array:
        """(2,) the camera's nadir (x, y) on the ground."""
        return np.array(self.position_m[:2])

    def world_to_cam(self, xyz_m: ArrayLike) -> Array:
        """(N, 3) F metres -> (N, 3) camera frame."""
        return np.asarray((_points(xyz_m, 3, "xyz_m") - self.position_m) @ self.R_world_cam)

    def cam_to_world(self, xyz_cam: ArrayLike) -> Array:
        """(N, 3) camera frame -> (N, 3) F metres."""
        return np.asarray(_points(xyz_cam, 3, "xyz_cam") @ self.R_world_cam.T + self.position_m)

    def H_ground_to_cam(self, K: ArrayLike) -> Array:
        """K [r1 r2 t] (R_cam_world = R_world_cam^T, t = -R^T c); w = depth > 0 in front."""
        Rcw = self.R_world_cam.T
        t = -Rcw @ self.position_m
        return np.asarray(_matrix(K, (3, 3), "K") @ np.column_stack([Rcw[:, 0], Rcw[:, 1], t]))

    @staticmethod
    def from_homography(H_ground_to_cam: ArrayLike, K: ArrayLike) -> CameraPose:
        """Recover the pose from a sign-normalised ground->undistorted-pixel homography and K.

        B = K^-1 H = lambda [r1 r2 t] with lambda > 0 (w > 0 in front); r3 = r1 x r2; the
        rotation is projected onto SO(3) by SVD. GeometryError if the result is degenerate
        or the camera is not above the ground (z <= 0).
        """
        B = np.linalg.solve(_matrix(K, (3, 3), "K"), _matrix(H_ground_to_cam, (3, 3), "H"))
        n1, n2 = np.linalg.norm(B[:, 0]), np.linalg.norm(B[:, 1])
        if min(n1, n2) < 1e-12 * max(1.0, np.abs(B).max()):
            raise GeometryError(f"CameraPose.from_homography: degenerate H {B.tolist()!r}")
        lam = 2.0 / (n1 + n2)
        r1, r2, t = lam * B[:, 0], lam * B[:, 1], lam * B[:, 2]
        U, _, Vt = np.linalg.svd(np.column_stack([r1, r2, np.cross(r1, r2)]))
        Rcw = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
        c = -Rcw.T @ t
        if not c[2] > 0:
            raise GeometryError(f"CameraPose.from_homography: recovered camera centre "
                                f"{c.tolist()!r} is not above the ground (check the sign of H)")
        return CameraPose(Rcw.T, c)


# -------------------------------------------------------------------- pixel <-> ground, FoV
def _beyond_lens(camera: CameraModel, uv: Array, bad: NDArray[np.bool_], where: str) -> None:
    i = int(np.flatnonzero(bad)[0])
    raise GeometryError(
        f"{where}: pixel {i} {uv[i].tolist()!r} is beyond the field of view of the lens model "
        f"({int(bad.sum())} of {len(uv)} pixels; max {np.degrees(camera.max_theta_rad):.1f} deg "
        f"off-axis for {camera.describe()})")


def ground_rays(camera: CameraModel, H_ground_to_cam: ArrayLike, uv_px: ArrayLike) -> Array:
    """(N, 3) ``H^-1 K ray(uv)``: homogeneous ground points (X, Y, s) of raw pixels.

    The ray through a pixel meets the ground at (X / s, Y / s) when s > 0; s <= 0 is above the
    horizon. Unlike undistorted pixels this covers fisheye rays behind the image plane (for a
    pinhole it equals ``H^-1 (undistorted u, v, 1)`` up to a positive factor). NaN rows beyond
    the lens's field of view.
    """
    Hinv = np.linalg.inv(_matrix(H_ground_to_cam, (3, 3), "H_ground_to_cam"))
    return np.asarray(camera.rays(uv_px) @ (Hinv @ camera.K).T)


def pixel_to_ground(camera: CameraModel, H_ground_to_cam: ArrayLike, uv_px: ArrayLike, *,
                    strict: bool = True) -> Array:
    """(N, 2) raw pixels -> (N, 2) F metres: the pixel's ray (:meth:`CameraModel.rays`)
    through H^-1 (pinhole: undistort, then H^-1).

    Above the horizon or beyond the lens's field of view: GeometryError if ``strict``, else
    NaN rows.
    """
    uv = _points(uv_px, 2, "uv_px")
    if camera.kind == "pinhole":
        und = camera.undistort_px(uv)
        nan = ~np.all(np.isfinite(und), axis=1)
        if strict and np.any(nan):
            _beyond_lens(camera, uv, nan, "pixel_to_ground")
        Hinv = np.linalg.inv(_matrix(H_ground_to_cam, (3, 3), "H_ground_to_cam"))
        out = np.full((len(uv), 2), np.nan)
        out[~nan] = apply_homography(Hinv, und[~nan], strict=strict)
        return out
    q = ground_rays(camera, H_ground_to_cam, uv)
    nan = ~np.all(np.isfinite(q), axis=1)
    if strict and np.any(nan):
        _beyond_lens(camera, uv, nan, "pixel_to_ground")
    s = q[:, 2]
    with np.errstate(invalid="ignore"):
        bad = ~nan & ~(s > 1e-12 * np.abs(q[:, :2]).max(axis=1))
    if strict and np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise GeometryError(f"pixel_to_ground: pixel {i} {uv[i].tolist()!r} is above the "
                            f"horizon ({int(bad.sum())} of {len(uv)} pixels)")
    out = np.full((len(uv), 2), np.nan)
    ok = ~nan & ~bad
    out[ok] = q[ok, :2] / s[ok, None]
    return out


def ground_to_pixel(camera: CameraModel, H_ground_to_cam: ArrayLike, xy_m: ArrayLike, *,
                    strict: bool = True) -> Array:
    """(N, 2) F metres -> (N, 2) raw pixels (pinhole: H, then distort; fisheye: the camera-
    frame direction K^-1 H (x, y, 1) through the lens, so points behind the image plane but
    inside a fisheye's field of view project too). Unseen points: GeometryError / NaN rows."""
    if camera.kind == "pinhole":
        und = apply_homography(H_ground_to_cam, xy_m, strict=strict)
        out = np.full_like(und, np.nan)
        ok = np.all(np.isfinite(und), axis=1)
        out[ok] = camera.distort_px(und[ok])
    else:
        Hm = _matrix(H_ground_to_cam, (3, 3), "H_ground_to_cam")
        p = _points(xy_m, 2, "xy_m")
        d = np.linalg.solve(camera.K, (p @ Hm[:, :2].T + Hm[:, 2]).T).T
        out = camera.project(d)
    bad = ~np.all(np.isfinite(out), axis=1)
    if strict and np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise GeometryError(f"ground_to_pixel: ground point {i} is behind the camera or beyond "
                            f"the field of view of the lens ({int(bad.sum())} points; "
                            f"{camera.describe()})")
    return out


def fov_polygon_m(camera: CameraModel, H_ground_to_cam: ArrayLike, camera_ground_m: ArrayLike,
                  max_range_m: float, n_per_edge: int = 50) -> Array:
    """Ground polygon (M, 2), counter-clockwise, seen by the camera within ``max_range_m``.

    The raw image border (:func:`image_border_px`) is pulled back with H^-1 (pinhole: its
    undistorted pixels; fisheye: its rays, :func:`ground_rays`; samples beyond the lens's field
    of view are dropped).
    Each border ray's horizontal direction from the camera's ground point c is
    (X - s c_x, Y - s c_y) for (X, Y, s) = H^-1 (u, v, 1), valid above the horizon too. A
    sample above the horizon or beyond the range is moved to ``max_range_m`` along that
    direction; where consecutive samples straddle the range the segment/circle intersection is
    inserted; each run of vertices on the circle is then redrawn as one monotonic arc (1 degree
    steps) with the run's net turning, which removes the zero-area folds a curved (distorted)
    border would leave. GeometryError if no border sample sees the ground.
    """
    if not (np.isfinite(max_range_m) and max_range_m > 0):
        raise GeometryError(f"fov_polygon_m: max_range_m must be > 0, got {max_range_m!r}")
    c = np.asarray(camera_ground_m, dtype=np.float64).ravel()[:2]
    Hinv = np.linalg.inv(_matrix(H_ground_to_cam, (3, 3), "H_ground_to_cam"))
    border = image_border_px(camera.width, camera.height, n_per_edge)
    if camera.kind == "pinhole":
        und = camera.undistort_px(border)
        q = np.concatenate([und, np.ones((len(und), 1))], axis=1) @ Hinv.T
    else:  # rays: a fisheye border may look behind the image plane
        q = ground_rays(camera, H_ground_to_cam, border)
    q = q[np.all(np.isfinite(q), axis=1)]  # border samples beyond the lens's field of view
    if len(q) == 0:
        raise GeometryError(f"fov_polygon_m: the whole image border is beyond the field of "
                            f"view of the lens model ({camera.describe()})")
    s = q[:, 2]
    ground = s > 1e-12 * np.abs(q[:, :2]).max(axis=1)
    if not np.any(ground):
        raise GeometryError("fov_polygon_m: the whole image border is above the horizon; "
                            "no ground visible")
    d = q[:, :2] - s[:, None] * c
    dn = np.linalg.norm(d, axis=1)
    keep = dn > 1e-12
    d = d[keep] / dn[keep, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        rng = np.where(ground, dn / np.where(ground, s, 1.0), np.inf)[keep]
    poly, on_circle = _clip_samples(c, d, rng, float(max_range_m))
    poly = _redraw_arcs(poly, on_circle, c, float(max_range_m))
    if polygon_area(poly, signed=True) < 0:
        poly = poly[::-1]
    return _dedup(poly)


def _clip_samples(c: Array, d: Array, rng: Array, r: float) -> tuple[Array, NDArray[np.bool_]]:
    """Clamp samples c + d * rng to radius r, inserting exact crossings: (points, on_circle)."""
    inside = rng <= r
    pts = c + d * np.minimum(rng, r)[:, None]
    out: list[Array] = []
    flag: list[bool] = []
    for k in range(len(pts)):
        out.append(pts[k])
        flag.append(not inside[k])
        k1 = (k + 1) % len(pts)
        if inside[k] != inside[k1] and np.isfinite(rng[k]) and np.isfinite(rng[k1]):
            a, b = c + d[k] * rng[k], c + d[k1] * rng[k1]
            out.append(_segment_circle(a, b, c, r, from_inside=bool(inside[k])))
            flag.append(True)
    return np.array(out), np.array(flag)


def _redraw_arcs(poly: Array, on_circle: NDArray[np.bool_], c: Array, r: float) -> Array:
    """Replace each cyclic run of on-circle vertices by a monotonic arc with the same ends."""
    n = len(poly)
    if np.all(on_circle):
        start, runs = 0, [(0, n)]
    elif not np.any(on_circle):
        return poly
    else:
        start = int(np.flatnonzero(~on_circle)[0])  # rotate so that index 0 is off the circle
        flags = np.roll(on_circle, -start)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], flags.astype(int), [0]])))
        runs = list(zip(edges[::2], edges[1::2], strict=True))
    p = np.roll(poly, -start, axis=0)
    az = np.arctan2(p[:, 1] - c[1], p[:, 0] - c[0])
    pieces: list[Array] = []
    prev = 0
    for a, b in runs:
        pieces.append(p[prev:a])
        if b - a == n:  # the whole border on the circle: full turn (disk) or nothing
            net = float(np.sum(angle_diff(np.roll(az, -1), az)))
        else:
            net = float(np.sum(angle_diff(az[a + 1:b], az[a:b - 1]))) if b - a > 1 else 0.0
        steps = max(int(np.ceil(abs(net) / np.radians(1.0))), 1)
        t = az[a] + net * np.linspace(0.0, 1.0, steps + 1)
        pieces.append(c + r * np.stack([np.cos(t), np.sin(t)], axis=1))
        prev = b
    pieces.append(p[prev:])
    return np.concatenate(pieces, axis=0)
def _segment_circle(a: Array, b: Array, c: Array, r: float, *, from_inside: bool) -> Array:
    """Point where segment a->b crosses the circle (c, r); one end inside, one outside."""
    da, db = a - c, b - c
    e = db - da
    qa, qb, qc = e @ e, 2 * da @ e, da @ da - r * r
    disc = max(qb * qb - 4 * qa * qc, 0.0)
    t = ((-qb + np.sqrt(disc)) if from_inside else (-qb - np.sqrt(disc))) / (2 * qa)
    return np.asarray(c + da + np.clip(t, 0.0, 1.0) * e)


def _dedup(poly: Array, tol: float = 1e-9) -> Array:
    step = np.linalg.norm(poly - np.roll(poly, 1, axis=0), axis=1)
    return poly[step > tol] if np.any(step > tol) else poly[:1]
