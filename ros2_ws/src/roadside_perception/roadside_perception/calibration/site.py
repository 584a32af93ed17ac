"""The site calibration value object: camera, H_ground_to_cam, pose, grid, FoV, fit report.

Built by :func:`rp.calibration.schema.parse` (from a YAML file) or directly; immutable. Every
mapping goes through :mod:`rp.geometry` (raw pixels in, raw pixels out).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import geometry as geo
from ..errors import CalibrationError, GeometryError
from .fit import FitOptions, FitReport, check_invertible

__all__ = ["ControlPoint", "Calibration", "fit_options_dict", "FORMAT", "VERSION"]

log = logging.getLogger(__name__)

Array = NDArray[np.float64]
FORMAT = "roadside-calibration"
VERSION = 1
MIN_FOV_AREA_M2 = 1.0


@dataclass(frozen=True)
class ControlPoint:
    """One correspondence: raw roadside pixel <-> ground point in F (as given and resolved)."""

    pixel_px: tuple[float, float]
    ground_m: tuple[float, float]
    given_as: str                      # "ground_m" | "top_view_px" | "latlon_deg"
    given_value: tuple[float, float]

    def to_dict(self) -> dict[str, list[float]]:
        return {"pixel": list(self.pixel_px), self.given_as: list(self.given_value)}


def fit_options_dict(o: FitOptions) -> dict[str, Any]:
    """The ``fit:`` section: the threshold always (files always had it), the rest if changed."""
    d: dict[str, Any] = {"ransac_reproj_threshold_px": o.threshold_px}
    base = FitOptions()
    if o.method != base.method:
        d["method"] = o.method
    if o.max_loo_median_m != base.max_loo_median_m:
        d["max_loo_median_m"] = o.max_loo_median_m
    if o.max_loo_median_px is not None:
        d["max_loo_median_px"] = o.max_loo_median_px
    if o.pixel_sigma_px != base.pixel_sigma_px:
        d["pixel_sigma_px"] = o.pixel_sigma_px
    if o.ground_sigma_m != base.ground_sigma_m:
        d["ground_sigma_m"] = o.ground_sigma_m
    return d


@dataclass(frozen=True, eq=False)
class Calibration:
    """One site's calibration (file format: :mod:`rp.calibration.schema`)."""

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
    fit_options: FitOptions = FitOptions()
    homography_given: bool = False
    source: str = field(default="<memory>", repr=False)

    def __post_init__(self) -> None:
        try:
            H = geo._matrix(self.H_ground_to_cam, (3, 3), "H_ground_to_cam")
        except GeometryError as err:
            raise CalibrationError(f"{self.source}: {err}") from err
        check_invertible(H, f"{self.source}: homography")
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

    @property
    def ransac_reproj_threshold_px(self) -> float:
        return self.fit_options.threshold_px

    def ground_to_wgs84(self, xy_m: ArrayLike) -> Array:
        """(N, 2) F metres -> (N, 2) [lat, lon] degrees (needs the ``geodetic`` origin)."""
        if self.geodetic_deg is None:
            raise CalibrationError(f"{self.source}: key 'geodetic' missing; WGS84 positions "
                                   f"need the geodetic origin of F")
        return geo.wgs84_from_enu(xy_m, *self.geodetic_deg)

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
        d["fit"] = fit_options_dict(self.fit_options)
        d["fov"] = {"max_range_m": self.fov_max_range_m}
        d["grid"] = self.grid.to_dict()
        return d

    @staticmethod
    def from_dict(d: Any, source: str = "<dict>") -> Calibration:
        """Validate and build (fitting H unless given); CalibrationError naming source + key."""
        from .schema import parse

        return parse(d, source)
