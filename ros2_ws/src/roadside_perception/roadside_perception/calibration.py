"""Site calibration file: load, validate, fit the ground -> roadside-image homography.

File format (YAML, ``format: roadside-calibration``, ``version: 1``)::

    format: roadside-calibration
    version: 1
    site_id: synthetic-4way          # required string
    frame_id: intersection           # optional, default "intersection"
    camera:                          # required
      model: pinhole                 # "pinhole" (OpenCV) or "fisheye" (cv2.fisheye, equidistant)
      width: 640                     # image size in pixels (ints > 0)
      height: 480
      K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
      dist: [k1, k2, p1, p2, k3]     # pinhole: 0/4/5/8 coeffs, OpenCV order; fisheye: k1..k4
    pose:                            # optional: camera in F; else recovered from H and K
      position_m: [x, y, z]
      R_world_cam: [[...], [...], [...]]   # columns = camera axes (OpenCV) in F
    top_view:                        # optional: UAV top-view pixels <-> F similarity
      m_per_px: 0.05
      rotation_rad: 0.0
      origin_px: [u0, v0]
    geodetic:                        # optional: WGS84 origin of F (needed for latlon_deg points)
      lat0_deg: 42.30
      lon0_deg: -83.70
    control_points:                  # >= 4 non-collinear (unless homography is given)
      - {pixel: [u, v], ground_m: [x, y]}          # raw roadside pixel; ground in F metres
      - {pixel: [u, v], top_view_px: [u, v]}       # ground as top-view pixel (needs top_view)
      - {pixel: [u, v], latlon_deg: [lat, lon]}    # ground as WGS84 (needs geodetic)
    homography:                      # optional: use this H instead of fitting
      H_ground_to_cam: [[...], [...], [...]]
    fit: {ransac_reproj_threshold_px: 3.0}          # optional (default 3.0, undistorted px)
    fov: {max_range_m: 80.0}                        # optional (default 80.0)
    grid: {x_min_m: -32, x_max_m: 32, y_min_m: -32, y_max_m: 32}   # required

Unknown keys are errors (they are usually typos). Lat/lon points go through
:func:`rp.geometry.enu_from_wgs84` (local east-north tangent plane at the geodetic origin).

Fitting: pixels are undistorted first, then ``cv2.findHomography`` with RANSAC (threshold in
undistorted pixels), refined by least squares on the inliers, and the sign of H is chosen so that
w > 0 for the control points (all of them must then have w > 0, else they lie behind the
horizon). A given H is sign-normalised the same way, or, without control points, so that the
camera recovered from H and K lies above the ground. A given pose that disagrees with H by more
than ``POSE_WARN_PX`` on the control points is logged as a warning.

:class:`FitReport` gives per-point errors in raw pixels (true ground -> H -> distort vs
the measured pixel) and metres (measured pixel -> undistort -> H^-1 vs the true ground), RMS over
the inliers, and leave-one-out errors (refit without point i, error of point i).

Every problem raises :class:`~rp.errors.CalibrationError` naming the file and the key.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from . import geometry as geo
from .errors import CalibrationError, GeometryError

__all__ = ["ControlPoint", "FitReport", "Calibration", "load_calibration", "save_calibration",
           "fit_homography", "FORMAT", "VERSION"]

log = logging.getLogger(__name__)

Array = NDArray[np.float64]
FORMAT = "roadside-calibration"
VERSION = 1
COLLINEAR_RATIO = 1e-3   # smallest / largest singular value of the centred ground points
MIN_FOV_AREA_M2 = 1.0
POSE_WARN_PX = 5.0       # given pose vs H disagreement (ground control points) worth a warning
_GROUND_FORMS = ("ground_m", "top_view_px", "latlon_deg")
_TOP_KEYS = {"format", "version", "site_id", "frame_id", "camera", "pose", "top_view", "geodetic",
             "control_points", "homography", "fit", "fov", "grid"}
_MISSING: Any = object()


# --------------------------------------------------------------------------- value types
@dataclass(frozen=True)
class ControlPoint:
    """One correspondence: raw roadside pixel <-> ground point in F (as given and resolved)."""

    pixel_px: tuple[float, float]
    ground_m: tuple[float, float]
    given_as: str                      # "ground_m" | "top_view_px" | "latlon_deg"
    given_value: tuple[float, float]

    def to_dict(self) -> dict[str, list[float]]:
        return {"pixel": list(self.pixel_px), self.given_as: list(self.given_value)}


@dataclass(frozen=True, eq=False)
class FitReport:
    """Quality of H on the control points. Arrays are float64 (N,) unless noted; NaN = n/a.

    ``err_px``: |ground -> H -> distort - pixel| in raw pixels; ``err_m``: |pixel -> H^-1 -
    ground| in metres; ``inliers`` bool (N,); ``loo_err_px``/``loo_err_m``: same errors of
    point i for H refitted without it (None when H was given); RMS values over the inliers.
    """

    pixel_px: Array            # (N, 2)
    ground_m: Array            # (N, 2)
    reproj_px: Array           # (N, 2) ground -> raw pixel through H
    err_px: Array
    err_m: Array
    inliers: NDArray[np.bool_]
    loo_err_px: Array | None
    loo_err_m: Array | None
    rms_px: float
    rms_m: float
    fitted: bool
    ransac_reproj_threshold_px: float

    def to_dict(self) -> dict[str, Any]:
        def lst(a: Array | None) -> Any:
            return None if a is None else [None if not np.isfinite(v) else float(v)
                                           for v in np.ravel(a)]
        loo = {} if self.loo_err_px is None else {
            "loo_err_px": lst(self.loo_err_px), "loo_err_m": lst(self.loo_err_m),
            "loo_rms_px": _rms(self.loo_err_px[self.inliers]),
            "loo_rms_m": _rms(None if self.loo_err_m is None else self.loo_err_m[self.inliers])}
        return {"n_points": len(self.err_px), "n_inliers": int(self.inliers.sum()),
                "fitted": self.fitted,
                "ransac_reproj_threshold_px": self.ransac_reproj_threshold_px,
                "rms_px": self.rms_px, "rms_m": self.rms_m,
                "pixel_px": self.pixel_px.tolist(), "ground_m": self.ground_m.tolist(),
                "reproj_px": [[None if not np.isfinite(v) else float(v) for v in r]
                              for r in self.reproj_px],
                "err_px": lst(self.err_px), "err_m": lst(self.err_m),
                "inliers": [bool(b) for b in self.inliers], **loo}


def _rms(e: Array | None) -> float | None:
    if e is None:
        return None
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e ** 2))) if len(e) else None


# ------------------------------------------------------------------------------- fitting
def _check_conditioning(ground_m: Array, where: str) -> None:
    if len(ground_m) < 4:
        raise CalibrationError(f"{where}: {len(ground_m)} control points; need >= 4 "
                               f"(non-collinear) to fit a homography")
    s = np.linalg.svd(ground_m - ground_m.mean(axis=0), compute_uv=False)
    if s[0] <= 0 or s[1] / s[0] < COLLINEAR_RATIO:
        raise CalibrationError(f"{where}: control points are (nearly) collinear on the ground: "
                               f"singular values {s.tolist()!r}, ratio < {COLLINEAR_RATIO!r}")


def _normalise_sign(H: Array, ground_m: Array, where: str) -> Array:
    w = geo.homography_w(H, ground_m)
    if np.sum(np.sign(w)) < 0:
        H, w = -H, -w
    bad = np.flatnonzero(~(w > 0))
    if len(bad):
        raise CalibrationError(f"{where}: control points {bad.tolist()!r} are behind the camera "
                               f"/ above the horizon (w={w[bad].tolist()!r} <= 0 with H "
                               f"sign-normalised); check their pixel/ground pairing")
    return H


def _check_invertible(H: Array, where: str) -> None:
    if not np.all(np.isfinite(H)):
        raise CalibrationError(f"{where}: homography has non-finite entries {H.tolist()!r}")
    s = np.linalg.svd(H, compute_uv=False)
    if s[-1] <= 1e-12 * s[0]:
        raise CalibrationError(f"{where}: homography is not invertible (singular values "
                               f"{s.tolist()!r}): {H.tolist()!r}")


def fit_homography(ground_m: Array, undist_px: Array, threshold_px: float,
                   where: str = "fit") -> tuple[Array, NDArray[np.bool_]]:
    """RANSAC + least-squares refit: (H_ground_to_cam sign-normalised, inlier mask (N,))."""
    _check_conditioning(ground_m, where)
    H, mask = cv2.findHomography(ground_m, undist_px, cv2.RANSAC, float(threshold_px))
    if H is None:
        raise CalibrationError(f"{where}: cv2.findHomography found no homography for "
                               f"{len(ground_m)} points")
    inl = mask.ravel().astype(bool)
    for _ in range(5):  # least-squares (+LM) refit on the inliers, re-select with the refit H
        if inl.sum() < 4:
            break
        H_ls, _ = cv2.findHomography(ground_m[inl], undist_px[inl], 0)
        if H_ls is None:
            break
        q = np.c_[ground_m, np.ones(len(ground_m))] @ H_ls.T
        with np.errstate(divide="ignore", invalid="ignore"):
            res = np.linalg.norm(q[:, :2] / q[:, 2:] - undist_px, axis=1)
        H, new = H_ls, res <= threshold_px
        if np.array_equal(new, inl):
            break
        inl = new
    _check_invertible(H, where)
    return _normalise_sign(H, ground_m, where), inl


def _errors(cam: geo.CameraModel, H: Array, px: Array, gnd: Array) -> tuple[Array, Array, Array]:
    reproj = geo.ground_to_pixel(cam, H, gnd, strict=False)
    back = geo.pixel_to_ground(cam, H, px, strict=False)
    return reproj, np.linalg.norm(reproj - px, axis=1), np.linalg.norm(back - gnd, axis=1)


def _loo(cam: geo.CameraModel, px: Array, und: Array, gnd: Array,
         thr: float) -> tuple[Array, Array]:
    n = len(px)
    e_px, e_m = np.full(n, np.nan), np.full(n, np.nan)
    for i in range(n):
        keep = np.arange(n) != i
        try:
            H, _ = fit_homography(gnd[keep], und[keep], thr, where=f"leave-one-out {i}")
        except CalibrationError:
            continue
        _, a, b = _errors(cam, H, px[i:i + 1], gnd[i:i + 1])
        e_px[i], e_m[i] = a[0], b[0]
    return e_px, e_m


def make_report(cam: geo.CameraModel, H: Array, points: tuple[ControlPoint, ...],
                inliers: NDArray[np.bool_] | None, thr: float) -> FitReport:
    """Evaluate H on the control points; ``inliers`` None means H was given (no LOO)."""
    px = np.array([p.pixel_px for p in points], dtype=np.float64).reshape(-1, 2)
    gnd = np.array([p.ground_m for p in points], dtype=np.float64).reshape(-1, 2)
    reproj, e_px, e_m = _errors(cam, H, px, gnd)
    fitted = inliers is not None
    inl = np.ones(len(px), bool) if inliers is None else inliers
    loo = _loo(cam, px, cam.undistort_px(px), gnd, thr) if fitted else (None, None)
    return FitReport(px, gnd, reproj, e_px, e_m, inl, loo[0], loo[1],
                     _rms(e_px[inl]) or float("nan"), _rms(e_m[inl]) or float("nan"),
                     fitted, thr)


# ----------------------------------------------------------------------------- calibration
@dataclass(frozen=True, eq=False)
class Calibration:
    """One site's calibration (see the module docstring for the file it comes from)."""

    site_id: str
    frame_id: str
    camera: geo.CameraModel
    H_ground_to_cam: Array
    pose: geo.CameraPose | None
    top_view: geo.TopViewTransform | None
    grid: geo.GridBounds
    fov_max_range_m: float
    fit: FitReport | None = None
    control_points: tuple[ControlPoint, ...] = ()
    geodetic_deg: tuple[float, float] | None = None
    ransac_reproj_threshold_px: float = 3.0
    homography_given: bool = False
    source: str = field(default="<memory>", repr=False)

    def __post_init__(self) -> None:
        try:
            H = geo._matrix(self.H_ground_to_cam, (3, 3), "H_ground_to_cam")
        except GeometryError as err:
            raise CalibrationError(f"{self.source}: {err}") from err
        _check_invertible(H, f"{self.source}: homography")
        H.setflags(write=False)
        object.__setattr__(self, "H_ground_to_cam", H)
        if not (np.isfinite(self.fov_max_range_m) and self.fov_max_range_m > 0):
            raise CalibrationError(f"{self.source}: key 'fov.max_range_m': expected > 0, got "
                                   f"{self.fov_max_range_m!r}")

    @functools.cached_property
    def camera_pose(self) -> geo.CameraPose:
        """The given pose, else the one recovered from H and K."""
        if self.pose is not None:
            return self.pose
        try:
            return geo.CameraPose.from_homography(self.H_ground_to_cam, self.camera.K)
        except GeometryError as err:
            raise CalibrationError(f"{self.source}: cannot recover the camera pose: {err}") \
                from err

    @property
    def H_top_to_cam(self) -> Array:
        """The paper's H: top-view pixels -> undistorted roadside pixels."""
        if self.top_view is None:
            raise CalibrationError(f"{self.source}: key 'top_view' missing; H_top_to_cam "
                                   f"needs the top-view similarity")
        return np.asarray(self.H_ground_to_cam @ self.top_view.S_top_to_ground)

    def ground_to_pixel(self, xy_m: ArrayLike, strict: bool = True) -> Array:
        """(N, 2) F metres -> (N, 2) raw roadside pixels."""
        return geo.ground_to_pixel(self.camera, self.H_ground_to_cam, xy_m, strict=strict)

    def pixel_to_ground(self, uv_px: ArrayLike, strict: bool = True) -> Array:
        """(N, 2) raw pixels -> (N, 2) F metres; above the horizon GeometryError or NaN."""
        return geo.pixel_to_ground(self.camera, self.H_ground_to_cam, uv_px, strict=strict)

    def project_points(self, xyz_m: ArrayLike) -> Array:
        """(N, 3) F metres -> (N, 2) raw pixels through the pose; NaN behind the camera."""
        return self.camera.project(self.camera_pose.world_to_cam(xyz_m))

    @functools.cached_property
    def _fov(self) -> Array:
        try:
            poly = geo.fov_polygon_m(self.camera, self.H_ground_to_cam,
                                     self.camera_pose.ground_point_m, self.fov_max_range_m)
        except GeometryError as err:
            raise CalibrationError(f"{self.source}: empty field of view: {err}") from err
        area = geo.polygon_area(poly)
        if len(poly) < 3 or area < MIN_FOV_AREA_M2:
            raise CalibrationError(f"{self.source}: degenerate field of view: polygon of "
                                   f"{len(poly)} vertices, area {area!r} m^2 "
                                   f"(< {MIN_FOV_AREA_M2!r}); check H, K and fov.max_range_m")
        if not geo.polygon_is_simple(poly):
            log.warning("%s: FoV polygon self-intersects; in_fov may be unreliable", self.source)
        poly.setflags(write=False)
        return poly

    def fov_polygon_m(self) -> Array:
        """(M, 2) CCW ground polygon seen by the camera, clipped at fov.max_range_m."""
        return self._fov

    def in_fov(self, xy_m: ArrayLike) -> NDArray[np.bool_]:
        """bool (N,): ground points inside the FoV polygon."""
        return geo.point_in_polygon(xy_m, self._fov)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict in the file format; :func:`from_dict` rebuilds an equal calibration."""
        d: dict[str, Any] = {"format": FORMAT, "version": VERSION, "site_id": self.site_id,
                             "frame_id": self.frame_id, "camera": self.camera.to_dict()}
        if self.pose is not None:
            d["pose"] = {"position_m": self.pose.position_m.tolist(),
                         "R_world_cam": self.pose.R_world_cam.tolist()}
        if self.top_view is not None:
            d["top_view"] = self.top_view.to_dict()
        if self.geodetic_deg is not None:
            d["geodetic"] = {"lat0_deg": self.geodetic_deg[0], "lon0_deg": self.geodetic_deg[1]}
        if self.control_points:
            d["control_points"] = [p.to_dict() for p in self.control_points]
        if self.homography_given:
            d["homography"] = {"H_ground_to_cam": self.H_ground_to_cam.tolist()}
        d["fit"] = {"ransac_reproj_threshold_px": self.ransac_reproj_threshold_px}
        d["fov"] = {"max_range_m": self.fov_max_range_m}
        d["grid"] = self.grid.to_dict()
        return d

    @staticmethod
    def from_dict(d: Any, source: str = "<dict>") -> Calibration:
        """Validate and build (fitting H unless given); CalibrationError naming source + key."""
        return _parse(d, source)


# ------------------------------------------------------------------------------- parsing
class _Doc:
    """Typed access to a YAML mapping; every failure names the file and the dotted key."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, msg: str) -> CalibrationError:
        return CalibrationError(f"{self.source}: key {key!r}: {msg}")

    def mapping(self, d: dict[str, Any], key: str, path: str, allowed: set[str],
                required: tuple[str, ...] = (), optional: bool = False) -> dict[str, Any] | None:
        full = f"{path}{key}"
        if key not in d or d[key] is None:
            if optional:
                return None
            raise self.fail(full, "missing (required section)")
        m = d[key]
        if not isinstance(m, dict):
            raise self.fail(full, f"expected a mapping, got {m!r}")
        self.check_keys(m, full, allowed, required)
        return m

    def check_keys(self, m: dict[str, Any], path: str, allowed: set[str],
                   required: tuple[str, ...] = ()) -> None:
        unknown = sorted(str(k) for k in m if k not in allowed)
        if unknown:
            raise self.fail(f"{path}.{unknown[0]}" if path else unknown[0],
                            f"unknown key (allowed: {sorted(allowed)!r})")
        for k in required:
            if k not in m:
                raise self.fail(f"{path}.{k}" if path else k, "missing (required)")

    def number(self, m: dict[str, Any], key: str, path: str, default: Any = _MISSING) -> float:
        full = f"{path}.{key}" if path else key
        if key not in m:
            if default is _MISSING:
                raise self.fail(full, "missing (required number)")
            return float(default)
        v = m[key]
        try:
            if isinstance(v, bool) or not isinstance(v, (int, float, str)):
                raise ValueError
            f = float(v)
        except ValueError:
            raise self.fail(full, f"expected a number, got {v!r}") from None
        if not np.isfinite(f):
            raise self.fail(full, f"expected a finite number, got {v!r}")
        return f

    def integer(self, m: dict[str, Any], key: str, path: str) -> int:
        v = m.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise self.fail(f"{path}.{key}", f"expected a positive integer, got {v!r}")
        return v

    def string(self, m: dict[str, Any], key: str, path: str, default: Any = _MISSING) -> str:
        full = f"{path}.{key}" if path else key
        if key not in m and default is not _MISSING:
            return str(default)
        v = m.get(key)
        if not isinstance(v, str) or not v:
            raise self.fail(full, f"expected a non-empty string, got {v!r}")
        return v

    def array(self, m: dict[str, Any], key: str, path: str, shape: tuple[int, ...]) -> Array:
        """Numeric array of ``shape`` (-1: any length)."""
        full = f"{path}.{key}" if path else key
        v = m.get(key)
        try:
            if isinstance(v, (str, bytes, dict)) or v is None:
                raise ValueError
            a = np.array(v, dtype=np.float64)
        except (ValueError, TypeError):
            raise self.fail(full, f"expected a numeric array of shape {shape!r}, got {v!r}") \
                from None
        ok = a.ndim == len(shape) and all(s in (-1, n)
                                          for s, n in zip(shape, a.shape, strict=True))
        if not ok or not np.all(np.isfinite(a)):
            raise self.fail(full, f"expected finite numbers of shape {shape!r}, got shape "
                                  f"{a.shape!r}: {v!r}")
        return a


def _parse_camera(doc: _Doc, d: dict[str, Any]) -> geo.CameraModel:
    c = doc.mapping(d, "camera", "", {"model", "width", "height", "K", "dist"},
                    ("model", "width", "height", "K", "dist"))
    assert c is not None
    kind = c["model"]
    if kind not in ("pinhole", "fisheye"):
        raise doc.fail("camera.model", f"unknown camera model {kind!r}; expected 'pinhole' "
                                       f"or 'fisheye'")
    n_dist = (4,) if kind == "fisheye" else (0, 4, 5, 8)
    dist = doc.array(c, "dist", "camera", (-1,))
    if dist.size not in n_dist:
        raise doc.fail("camera.dist", f"{kind} needs {n_dist!r} coefficients, got "
                                      f"{len(dist)}: {c['dist']!r}")
    try:
        return geo.CameraModel(kind, doc.integer(c, "width", "camera"),
                               doc.integer(c, "height", "camera"),
                               doc.array(c, "K", "camera", (3, 3)), dist)
    except GeometryError as err:
        raise doc.fail("camera", str(err)) from err


def _parse_optional(doc: _Doc, d: dict[str, Any]) -> tuple[
        geo.CameraPose | None, geo.TopViewTransform | None, tuple[float, float] | None]:
    pose = top = geod = None
    p = doc.mapping(d, "pose", "", {"position_m", "R_world_cam"},
                    ("position_m", "R_world_cam"), optional=True)
    if p is not None:
        try:
            pose = geo.CameraPose(doc.array(p, "R_world_cam", "pose", (3, 3)),
                                  doc.array(p, "position_m", "pose", (3,)))
        except GeometryError as err:
            raise doc.fail("pose.R_world_cam", str(err)) from err
    t = doc.mapping(d, "top_view", "", {"m_per_px", "rotation_rad", "origin_px"},
                    ("m_per_px", "origin_px"), optional=True)
    if t is not None:
        try:
            top = geo.TopViewTransform(doc.number(t, "m_per_px", "top_view"),
                                       doc.number(t, "rotation_rad", "top_view", 0.0),
                                       tuple(doc.array(t, "origin_px", "top_view", (2,))))
        except GeometryError as err:
            raise doc.fail("top_view", str(err)) from err
    g = doc.mapping(d, "geodetic", "", {"lat0_deg", "lon0_deg"}, ("lat0_deg", "lon0_deg"),
                    optional=True)
    if g is not None:
        geod = (doc.number(g, "lat0_deg", "geodetic"), doc.number(g, "lon0_deg", "geodetic"))
        if abs(geod[0]) > 90 or abs(geod[1]) > 180:
            raise doc.fail("geodetic", f"origin {geod!r} outside lat [-90, 90], lon [-180, 180]")
    return pose, top, geod


def _parse_point(doc: _Doc, m: Any, i: int, top: geo.TopViewTransform | None,
                 geod: tuple[float, float] | None) -> ControlPoint:
    path = f"control_points[{i}]"
    if not isinstance(m, dict):
        raise doc.fail(path, f"expected a mapping {{pixel: [u, v], ground_m: [x, y]}}, got {m!r}")
    doc.check_keys(m, path, {"pixel", *_GROUND_FORMS}, ("pixel",))
    forms = [k for k in _GROUND_FORMS if k in m]
    if len(forms) != 1:
        raise doc.fail(path, f"give the ground side in exactly one of {_GROUND_FORMS!r}, "
                             f"got {forms!r}")
    form = forms[0]
    px = doc.array(m, "pixel", path, (2,))
    val = doc.array(m, form, path, (2,))
    if form == "ground_m":
        gnd = val
    elif form == "top_view_px":
        if top is None:
            raise doc.fail(f"{path}.top_view_px", "needs the 'top_view' section (missing)")
        gnd = top.to_ground(val)[0]
    else:
        if geod is None:
            raise doc.fail(f"{path}.latlon_deg", "needs the 'geodetic' section (missing)")
        try:
            gnd = geo.enu_from_wgs84(val[0], val[1], *geod)[0]
        except GeometryError as err:
            raise doc.fail(f"{path}.latlon_deg", str(err)) from err
    return ControlPoint((float(px[0]), float(px[1])), (float(gnd[0]), float(gnd[1])), form,
                        (float(val[0]), float(val[1])))


def _parse_points(doc: _Doc, d: dict[str, Any], top: geo.TopViewTransform | None,
                  geod: tuple[float, float] | None) -> tuple[ControlPoint, ...]:
    raw = d.get("control_points") or []
    if not isinstance(raw, list):
        raise doc.fail("control_points", f"expected a list of mappings, got {raw!r}")
    return tuple(_parse_point(doc, m, i, top, geod) for i, m in enumerate(raw))


def _check_header(doc: _Doc, d: Any) -> None:
    if not isinstance(d, dict):
        raise CalibrationError(f"{doc.source}: expected a YAML mapping at top level, got "
                               f"{type(d).__name__}")
    doc.check_keys(d, "", _TOP_KEYS, ("format", "version", "site_id", "camera", "grid"))
    if d["format"] != FORMAT:
        raise doc.fail("format", f"expected {FORMAT!r}, got {d['format']!r}")
    if d["version"] != VERSION or isinstance(d["version"], bool):
        raise doc.fail("version", f"expected {VERSION!r}, got {d['version']!r}")


def _parse(d: Any, source: str) -> Calibration:
    doc = _Doc(source)
    _check_header(doc, d)
    camera = _parse_camera(doc, d)
    pose, top, geod = _parse_optional(doc, d)
    points = _parse_points(doc, d, top, geod)
    fit = doc.mapping(d, "fit", "", {"ransac_reproj_threshold_px"}, optional=True) or {}
    thr = doc.number(fit, "ransac_reproj_threshold_px", "fit", 3.0)
    fov = doc.mapping(d, "fov", "", {"max_range_m"}, optional=True) or {}
    max_range = doc.number(fov, "max_range_m", "fov", 80.0)
    if thr <= 0 or max_range <= 0:
        raise doc.fail("fit" if thr <= 0 else "fov", f"threshold {thr!r} px and max range "
                                                    f"{max_range!r} m must be > 0")
    g = doc.mapping(d, "grid", "", {"x_min_m", "x_max_m", "y_min_m", "y_max_m"},
                    ("x_min_m", "x_max_m", "y_min_m", "y_max_m"))
    assert g is not None
    try:
        grid = geo.GridBounds(*(doc.number(g, k, "grid") for k in
                                ("x_min_m", "x_max_m", "y_min_m", "y_max_m")))
    except GeometryError as err:
        raise doc.fail("grid", str(err)) from err
    H, report = _homography(doc, d, camera, points, thr)
    cal = Calibration(doc.string(d, "site_id", ""), doc.string(d, "frame_id", "", "intersection"),
                      camera, H, pose, top, grid, max_range, report, points, geod, thr,
                      "homography" in d and d["homography"] is not None, source)
    if cal.camera_pose.position_m[2] <= 0:
        raise doc.fail("pose.position_m", f"camera centre {cal.camera_pose.position_m.tolist()!r}"
                                          f" is not above the ground (z > 0 expected)")
    cal.fov_polygon_m()  # validates: raises on an empty / degenerate field of view
    if pose is not None and points:
        gnd = np.array([p.ground_m for p in points])
        gap = np.abs(cal.project_points(np.c_[gnd, np.zeros(len(gnd))])
                     - cal.ground_to_pixel(gnd, strict=False))
        if not np.nanmax(gap) <= POSE_WARN_PX:
            log.warning("%s: the given pose and H disagree by up to %.1f px on the control "
                        "points", source, float(np.nanmax(gap)))
    return cal


def _homography(doc: _Doc, d: dict[str, Any], camera: geo.CameraModel,
                points: tuple[ControlPoint, ...], thr: float) -> tuple[Array, FitReport | None]:
    gnd = np.array([p.ground_m for p in points], dtype=np.float64).reshape(-1, 2)
    px = np.array([p.pixel_px for p in points], dtype=np.float64).reshape(-1, 2)
    h = doc.mapping(d, "homography", "", {"H_ground_to_cam"}, ("H_ground_to_cam",),
                    optional=True)
    if h is not None:
        H = doc.array(h, "H_ground_to_cam", "homography", (3, 3))
        _check_invertible(H, f"{doc.source}: key 'homography.H_ground_to_cam'")
        if not len(points):
            return _sign_from_camera(H, camera), None
        H = _normalise_sign(H, gnd, f"{doc.source}: key 'homography.H_ground_to_cam'")
        return H, make_report(camera, H, points, None, thr)
    H, inl = fit_homography(gnd, camera.undistort_px(px), thr,
                            where=f"{doc.source}: key 'control_points'")
    if inl.sum() < len(points):
        log.warning("%s: %d of %d control points are RANSAC outliers: %s", doc.source,
                    len(points) - int(inl.sum()), len(points), np.flatnonzero(~inl).tolist())
    return H, make_report(camera, H, points, inl, thr)


def _sign_from_camera(H: Array, camera: geo.CameraModel) -> Array:
    """Without control points: of +-H exactly one puts the camera above the ground; take it."""
    B = np.linalg.solve(camera.K, H)
    Rcw = np.column_stack([B[:, 0], B[:, 1], np.cross(B[:, 0], B[:, 1])])
    return -H if float(-(Rcw.T @ B[:, 2])[2]) < 0 else H


def load_calibration(path: str | Path) -> Calibration:
    """Read, validate and fit a calibration YAML file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise CalibrationError(f"{p}: cannot read calibration file: {err}") from err
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise CalibrationError(f"{p}: not valid YAML: {err}") from err
    return Calibration.from_dict(d, source=str(p))


class _FlowListDumper(yaml.SafeDumper):
    """Writes lists of scalars (vectors, matrix rows) in flow style: ``[1.0, 2.0]``."""


def _represent_list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
    flow = all(not isinstance(v, (list, dict)) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_FlowListDumper.add_representer(list, _represent_list)


def save_calibration(cal: Calibration, path: str | Path) -> None:
    """Write ``cal.to_dict()`` as YAML."""
    text = yaml.dump(cal.to_dict(), Dumper=_FlowListDumper, sort_keys=False)
    try:
        Path(path).write_text(text, encoding="utf-8")
    except OSError as err:
        raise CalibrationError(f"{path}: cannot write calibration file: {err}") from err
