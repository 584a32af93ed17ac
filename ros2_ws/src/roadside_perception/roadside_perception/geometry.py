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
- WGS84 -> F: exact ECEF -> local ENU rotation at the geodetic origin, heights 0, keeping (E, N).
  Accurate to millimetres over a few hundred metres (the dropped "up" offset is d^2 / 2R).

Batches are ``np.ndarray`` float64: points ``(N, 2)`` or ``(N, 3)``; a single ``(2,)`` point is
accepted wherever ``(N, 2)`` is and returned as ``(1, 2)``. Angle functions return a float for
scalar input and an ndarray otherwise.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import GeometryError

__all__ = [
    "wrap_angle", "angle_diff", "yaw_to_unit", "unit_to_yaw", "apply_homography",
    "homography_w", "footprint_corners", "box_corners_3d", "point_in_polygon", "polygon_area",
    "polygon_is_simple", "enu_from_wgs84", "image_border_px", "GridBounds", "TopViewTransform",
    "CameraModel", "CameraPose", "pixel_to_ground", "ground_to_pixel", "fov_polygon_m",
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
    arr = np.asarray(a, dtype=np.float64)
    out = np.where((arr > -np.pi) & (arr <= np.pi), arr, np.mod(arr + np.pi, TWO_PI) - np.pi)
    out = np.where(out <= -np.pi, np.pi, out)
    return float(out) if out.ndim == 0 else out


def angle_diff(a: ArrayLike, b: ArrayLike) -> Any:
    """Signed smallest difference a - b, wrapped to (-pi, pi]."""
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
    """Even-odd rule: bool (N,) whether each point lies inside the polygon (M, 2).

    Points exactly on an edge may go either way. NaN points are outside.
    """
    p = _points(xy, 2, "xy")
    v = _points(poly, 2, "poly")
    if len(v) < 3:
        return np.zeros(len(p), dtype=bool)
    x0, y0 = v[:, 0], v[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    px, py = p[:, 0:1], p[:, 1:2]
    straddle = (y0 > py) != (y1 > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
    hits = straddle & (px < x_cross)
    return np.asarray(np.count_nonzero(hits, axis=1) % 2 == 1)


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


def enu_from_wgs84(lat_deg: ArrayLike, lon_deg: ArrayLike, lat0_deg: float,
                   lon0_deg: float) -> Array:
    """(N, 2) east/north metres of WGS84 points in the tangent plane at (lat0, lon0), h = 0."""
    lat = np.radians(np.atleast_1d(np.asarray(lat_deg, dtype=np.float64)).ravel())
    lon = np.radians(np.atleast_1d(np.asarray(lon_deg, dtype=np.float64)).ravel())
    if lat.shape != lon.shape:
        raise GeometryError(f"enu_from_wgs84: {lat.shape!r} latitudes vs {lon.shape!r} longitudes")
    if np.any(np.abs(lat) > np.pi / 2) or abs(lat0_deg) > 90.0:
        raise GeometryError(f"enu_from_wgs84: latitude outside [-90, 90] deg (lat0={lat0_deg!r})")
    p0, q0 = np.radians(lat0_deg), np.radians(lon0_deg)
    d = _ecef(lat, lon) - _ecef(np.array(p0), np.array(q0))
    east = np.array([-np.sin(q0), np.cos(q0), 0.0])
    north = np.array([-np.sin(p0) * np.cos(q0), -np.sin(p0) * np.sin(q0), np.cos(p0)])
    return np.stack([d @ east, d @ north], axis=-1)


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
    coefficients, or 0 for none) or "fisheye" (cv2.fisheye equidistant, exactly k1..k4).
    ``K`` (3, 3) float64, ``dist`` (k,) float64; both stored read-only.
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

    def undistort_px(self, uv_px: ArrayLike) -> Array:
        """(N, 2) raw pixels -> (N, 2) undistorted pixels (same K), iterative inversion."""
        p = _points(uv_px, 2, "uv_px")
        if len(p) == 0 or not np.any(self.dist):
            return p.copy()
        if self.kind == "fisheye":
            out = cv2.fisheye.undistortPoints(_cv_pts(p), self.K, self.dist, R=np.eye(3),
                                              P=self.K, criteria=_CRITERIA)
        else:
            out = cv2.undistortPoints(_cv_pts(p), self.K, self.dist, R=np.eye(3), P=self.K,
                                      criteria=_CRITERIA)
        return np.asarray(out, dtype=np.float64).reshape(-1, 2)

    def distort_px(self, uv_undist_px: ArrayLike) -> Array:
        """(N, 2) undistorted pixels -> (N, 2) raw pixels."""
        p = _points(uv_undist_px, 2, "uv_undist_px")
        if len(p) == 0 or not np.any(self.dist):
            return p.copy()
        xn = (p - self.K[:2, 2]) @ np.linalg.inv(self.K[:2, :2]).T
        return self.project(np.concatenate([xn, np.ones((len(p), 1))], axis=1))

    def project(self, xyz_cam: ArrayLike) -> Array:
        """(N, 3) points in the camera frame -> (N, 2) raw pixels; NaN where z <= 0."""
        p = _points(xyz_cam, 3, "xyz_cam")
        out = np.full((len(p), 2), np.nan)
        ok = p[:, 2] > 0
        if not np.any(ok):
            return out
        z = np.zeros(3)
        if self.kind == "fisheye":
            uv, _ = cv2.fisheye.projectPoints(_cv_pts(p[ok]), z, z, self.K, self.dist)
        else:
            uv, _ = cv2.projectPoints(_cv_pts(p[ok]), z, z, self.K, self.dist)
        out[ok] = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        return out

    def rays(self, uv_px: ArrayLike) -> Array:
        """(N, 2) raw pixels -> (N, 3) unit viewing rays in the camera frame (z > 0)."""
        u = self.undistort_px(uv_px)
        xn = (u - self.K[:2, 2]) @ np.linalg.inv(self.K[:2, :2]).T
        r = np.concatenate([xn, np.ones((len(u), 1))], axis=1)
        return np.asarray(r / np.linalg.norm(r, axis=1, keepdims=True))

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.kind, "width": self.width, "height": self.height,
                "K": self.K.tolist(), "dist": self.dist.tolist()}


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
def pixel_to_ground(camera: CameraModel, H_ground_to_cam: ArrayLike, uv_px: ArrayLike, *,
                    strict: bool = True) -> Array:
    """(N, 2) raw pixels -> undistort -> H^-1 -> (N, 2) F metres.

    Above the horizon: GeometryError if ``strict``, else NaN rows.
    """
    Hinv = np.linalg.inv(_matrix(H_ground_to_cam, (3, 3), "H_ground_to_cam"))
    return apply_homography(Hinv, camera.undistort_px(uv_px), strict=strict)


def ground_to_pixel(camera: CameraModel, H_ground_to_cam: ArrayLike, xy_m: ArrayLike, *,
                    strict: bool = True) -> Array:
    """(N, 2) F metres -> H -> distort -> (N, 2) raw pixels (behind the camera: error / NaN)."""
    und = apply_homography(H_ground_to_cam, xy_m, strict=strict)
    out = np.full_like(und, np.nan)
    ok = np.all(np.isfinite(und), axis=1)
    out[ok] = camera.distort_px(und[ok])
    return out


def fov_polygon_m(camera: CameraModel, H_ground_to_cam: ArrayLike, camera_ground_m: ArrayLike,
                  max_range_m: float, n_per_edge: int = 50) -> Array:
    """Ground polygon (M, 2), counter-clockwise, seen by the camera within ``max_range_m``.

    The raw image border (:func:`image_border_px`) is undistorted and pulled back with H^-1.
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
    und = camera.undistort_px(image_border_px(camera.width, camera.height, n_per_edge))
    q = np.concatenate([und, np.ones((len(und), 1))], axis=1) @ Hinv.T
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
