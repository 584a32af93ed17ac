"""The calibration YAML file: a declarative JSON Schema (:data:`SCHEMA`), loading and saving.

File format (YAML, ``format: roadside-calibration``, ``version: 1``)::

    format: roadside-calibration
    version: 1
    site_id: synthetic-4way          # required string
    frame_id: intersection           # optional, default "intersection"
    camera:                          # required
      model: fisheye                 # "pinhole" (OpenCV) or "fisheye" (cv2.fisheye, equidistant)
      width: 1280                    # image size in pixels (ints > 0)
      height: 960
      K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
      dist: [0, 0, 0, 0]             # fisheye: k1..k4 (all zero: pure equidistant r = f theta);
                                     # pinhole: 0/4/5/8 coeffs, OpenCV order k1 k2 p1 p2 [k3 ...]
    pose:                            # optional: camera in F; else recovered from H and K
      position_m: [x, y, z]
      R_world_cam: [[...], [...], [...]]   # columns = camera axes (OpenCV) in F
    top_view:                        # optional: UAV top-view pixels <-> F similarity
      m_per_px: 0.05
      rotation_rad: 0.0
      origin_px: [u0, v0]
    geodetic:                        # optional: WGS84 origin of F (needed for latlon_deg points,
      lat0_deg: 42.30                #  and for WGS84 positions in the output messages)
      lon0_deg: -83.70
    control_points:                  # >= 4 non-collinear (unless homography is given)
      - {pixel: [u, v], ground_m: [x, y]}          # raw roadside pixel; ground in F metres
      - {pixel: [u, v], top_view_px: [u, v]}       # ground as top-view pixel (needs top_view)
      - {pixel: [u, v], latlon_deg: [lat, lon]}    # ground as WGS84 (needs geodetic)
    homography:                      # optional: use this H instead of fitting
      H_ground_to_cam: [[...], [...], [...]]
    fit:                             # optional; all thresholds in RAW pixels / ground metres
      method: auto                   # auto (default) | lsq | ransac | lmeds
      ransac_reproj_threshold_px: 3.0   # robust inlier threshold (raw px)
      max_loo_median_m: 1.0          # refuse fits whose leave-one-out median is larger
      max_loo_median_px: 5.0         # optional, the same in raw pixels
    fov: {max_range_m: 80.0}                        # optional (default 80.0)
    grid: {x_min_m: -32, x_max_m: 32, y_min_m: -32, y_max_m: 32}   # required

Structure, types, ranges and unknown keys (usually typos) are checked by :data:`SCHEMA` with
``jsonschema``; each failure becomes one :class:`~rp.errors.CalibrationError` naming the file,
the dotted key and what was expected. Cross-field rules (a lat/lon point needs ``geodetic``,
the number of ``dist`` coefficients per model, a usable fit) are checked while building.
Lat/lon points go through :func:`rp.geometry.enu_from_wgs84`.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import yaml
from jsonschema.exceptions import ValidationError, best_match

from .. import geometry as geo
from ..errors import CalibrationError, GeometryError
from .fit import (
    FitOptions,
    FitReport,
    check_invertible,
    check_usable,
    evaluate,
    fit_homography,
)
from .site import FORMAT, VERSION, Calibration, ControlPoint

__all__ = ["SCHEMA", "parse", "check_calibration", "load_calibration", "save_calibration",
           "POSE_WARN_PX"]

log = logging.getLogger(__name__)

POSE_WARN_PX = 5.0       # given pose vs H disagreement (ground control points) worth a warning
GROUND_FORMS = ("ground_m", "top_view_px", "latlon_deg")
MAX_SITE_RADIUS_M = 5000.0   # a lat/lon control point farther from the origin is a typo


def _num(expected: str = "a number", **kw: Any) -> dict[str, Any]:
    return {"type": "number", "x-expected": expected, **kw}


def _vec(n: int, what: str) -> dict[str, Any]:
    return {"type": "array", "minItems": n, "maxItems": n, "items": {"type": "number"},
            "x-expected": what}


def _mat(what: str) -> dict[str, Any]:
    row = {"type": "array", "minItems": 3, "maxItems": 3, "items": {"type": "number"}}
    return {"type": "array", "minItems": 3, "maxItems": 3, "items": row, "x-expected": what}


def _section(props: dict[str, Any], required: list[str], null: bool = True) -> dict[str, Any]:
    return {"type": ["object", "null"] if null else "object", "properties": props,
            "required": required, "additionalProperties": False}


_POINT = {
    "type": "object", "required": ["pixel"], "additionalProperties": False,
    "minProperties": 2, "maxProperties": 2,
    "x-message": "give the ground side in exactly one of " + repr(GROUND_FORMS) +
                 ", got {keys!r}",
    "properties": {"pixel": _vec(2, "a raw pixel [u, v]"),
                   "ground_m": _vec(2, "F metres [x, y]"),
                   "top_view_px": _vec(2, "a top-view pixel [u, v]"),
                   "latlon_deg": _vec(2, "WGS84 degrees [lat, lon]")},
}

SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "roadside-calibration, version 1",
    "type": "object", "additionalProperties": False,
    "required": ["format", "version", "site_id", "camera", "grid"],
    "properties": {
        "format": {"const": FORMAT},
        "version": {"const": VERSION},
        "site_id": {"type": "string", "minLength": 1, "x-expected": "a non-empty string"},
        "frame_id": {"type": "string", "minLength": 1, "x-expected": "a non-empty string"},
        "camera": _section({
            "model": {"enum": ["pinhole", "fisheye"],
                      "x-message": "unknown camera model {value!r}; expected 'pinhole' or "
                                   "'fisheye'"},
            "width": {"type": "integer", "minimum": 1, "x-expected": "a positive integer"},
            "height": {"type": "integer", "minimum": 1, "x-expected": "a positive integer"},
            "K": _mat("a 3x3 matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] of shape (3, 3)"),
            "dist": {"type": "array", "maxItems": 8, "items": {"type": "number"},
                     "x-expected": "a list of numbers (pinhole: 0/4/5/8, fisheye: 4)"},
        }, ["model", "width", "height", "K", "dist"], null=False),
        "pose": _section({"position_m": _vec(3, "[x, y, z] metres of shape (3,)"),
                          "R_world_cam": _mat("a rotation matrix of shape (3, 3)")},
                         ["position_m", "R_world_cam"]),
        "top_view": _section({"m_per_px": _num("a number > 0", exclusiveMinimum=0),
                              "rotation_rad": _num(),
                              "origin_px": _vec(2, "[u0, v0]")}, ["m_per_px", "origin_px"]),
        "geodetic": _section({"lat0_deg": _num("a latitude in [-90, 90]", minimum=-90,
                                               maximum=90),
                              "lon0_deg": _num("a longitude in [-180, 180]", minimum=-180,
                                               maximum=180)}, ["lat0_deg", "lon0_deg"]),
        "control_points": {"type": ["array", "null"], "items": _POINT,
                           "x-expected": "a list of {pixel: [u, v], ground_m: [x, y]} mappings"},
        "homography": _section({"H_ground_to_cam": _mat("a 3x3 matrix of shape (3, 3)")},
                               ["H_ground_to_cam"]),
        "fit": _section({
            "method": {"enum": ["auto", "lsq", "ransac", "lmeds"],
                       "x-message": "expected one of 'auto', 'lsq', 'ransac', 'lmeds', got "
                                    "{value!r}"},
            "ransac_reproj_threshold_px": _num("a number of raw pixels > 0", exclusiveMinimum=0),
            "max_loo_median_m": _num("a number of metres > 0", exclusiveMinimum=0),
            "max_loo_median_px": {"type": ["number", "null"], "exclusiveMinimum": 0,
                                  "x-expected": "a number of raw pixels > 0"},
            "pixel_sigma_px": _num("a number of raw pixels > 0", exclusiveMinimum=0),
            "ground_sigma_m": _num("a number of metres >= 0", minimum=0),
        }, []),
        "fov": _section({"max_range_m": _num("a number of metres > 0", exclusiveMinimum=0)}, []),
        "grid": _section({k: _num() for k in ("x_min_m", "x_max_m", "y_min_m", "y_max_m")},
                         ["x_min_m", "x_max_m", "y_min_m", "y_max_m"], null=False),
    },
}
_VALIDATOR = jsonschema.Draft202012Validator(SCHEMA)


# ------------------------------------------------------------------------------ validation
def _key(path: list[Any]) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def _subschema(path: list[Any]) -> tuple[dict[str, Any], int]:
    """Deepest schema along the instance ``path`` that says what it expects, and its depth."""
    node: dict[str, Any] | None = SCHEMA
    best, depth = SCHEMA, 0
    for i, p in enumerate(path):
        if node is None:
            break
        node = node.get("items") if isinstance(p, int) else node.get("properties", {}).get(p)
        if node is not None and ("x-expected" in node or "x-message" in node):
            best, depth = node, i + 1
    return best, depth


def _message(err: ValidationError, doc: Any) -> tuple[str, str]:
    """(dotted key, what was expected) of one schema violation of ``doc``."""
    path = list(err.absolute_path)
    if err.validator == "required":
        missing = [k for k in err.validator_value if k not in err.instance][0]
        return _key([*path, missing]), "missing (required)"
    if err.validator == "additionalProperties":
        allowed = sorted(err.schema.get("properties", {}))
        extra = sorted(str(k) for k in err.instance if k not in allowed)[0]
        return _key([*path, extra]), f"unknown key (allowed: {allowed!r})"
    if err.validator == "const":
        return _key(path), f"expected {err.validator_value!r}, got {err.instance!r}"
    sub, depth = _subschema(path)
    value = doc
    for p in path[:depth]:  # the whole documented value, not one element of it
        value = value[p]
    if "x-message" in sub:
        keys = sorted(value) if isinstance(value, dict) else value
        return _key(path[:depth]), sub["x-message"].format(value=value, keys=keys)
    expected = sub.get("x-expected", err.message)
    return _key(path[:depth]), f"expected {expected}, got {value!r}"


def _non_finite(d: Any, path: list[Any]) -> list[Any] | None:
    if isinstance(d, float) and not math.isfinite(d):
        return path
    if isinstance(d, dict):
        items: Any = d.items()
    elif isinstance(d, list):
        items = enumerate(d)
    else:
        return None
    for k, v in items:
        found = _non_finite(v, [*path, k])
        if found is not None:
            return found
    return None


def validate(d: Any, source: str) -> None:
    """CalibrationError naming ``source`` and the key, for the first (best) schema violation."""
    if not isinstance(d, dict):
        raise CalibrationError(f"{source}: expected a YAML mapping at top level, got "
                               f"{type(d).__name__}")
    err = best_match(_VALIDATOR.iter_errors(d))
    if err is not None:
        key, msg = _message(err, d)
        raise CalibrationError(f"{source}: key {key!r}: {msg}")
    bad = _non_finite(d, [])
    if bad is not None:
        raise CalibrationError(f"{source}: key {_key(bad)!r}: expected a finite number")


# -------------------------------------------------------------------------------- building
def _fail(source: str, key: str, msg: str) -> CalibrationError:
    return CalibrationError(f"{source}: key {key!r}: {msg}")


def _camera(d: dict[str, Any], source: str) -> geo.CameraModel:
    c = d["camera"]
    n = len(c["dist"])
    allowed = (4,) if c["model"] == "fisheye" else (0, 4, 5, 8)
    if n not in allowed:
        raise _fail(source, "camera.dist", f"{c['model']} needs {allowed!r} coefficients, got "
                                           f"{n}: {c['dist']!r}")
    try:
        return geo.CameraModel(c["model"], c["width"], c["height"], c["K"], c["dist"])
    except GeometryError as err:
        raise _fail(source, "camera", str(err)) from err


def _point(m: dict[str, Any], i: int, top: geo.TopViewTransform | None,
           geod: tuple[float, float] | None, source: str) -> ControlPoint:
    path = f"control_points[{i}]"
    form = next(k for k in GROUND_FORMS if k in m)
    px, val = np.asarray(m["pixel"], float), np.asarray(m[form], float)
    if form == "ground_m":
        gnd = val
    elif form == "top_view_px":
        if top is None:
            raise _fail(source, f"{path}.top_view_px", "needs the 'top_view' section (missing)")
        gnd = top.to_ground(val)[0]
    else:
        if geod is None:
            raise _fail(source, f"{path}.latlon_deg", "needs the 'geodetic' section (missing)")
        try:
            gnd = geo.enu_from_wgs84(val[0], val[1], *geod)[0]
        except GeometryError as err:
            raise _fail(source, f"{path}.latlon_deg", str(err)) from err
        far = float(np.hypot(*gnd))
        if far > MAX_SITE_RADIUS_M:
            raise _fail(source, f"{path}.latlon_deg", f"{m[form]!r} is {far / 1000:.0f} km from "
                        f"the geodetic origin {list(geod)!r}; expected [lat, lon] of a point "
                        f"of the site (latitude and longitude swapped?)")
    return ControlPoint((float(px[0]), float(px[1])), (float(gnd[0]), float(gnd[1])), form,
                        (float(val[0]), float(val[1])))


def _optional(d: dict[str, Any], source: str) -> tuple[
        geo.CameraPose | None, geo.TopViewTransform | None, tuple[float, float] | None]:
    pose = top = geod = None
    if d.get("pose") is not None:
        try:
            pose = geo.CameraPose(d["pose"]["R_world_cam"], d["pose"]["position_m"])
        except GeometryError as err:
            raise _fail(source, "pose.R_world_cam", str(err)) from err
    if d.get("top_view") is not None:
        t = d["top_view"]
        top = geo.TopViewTransform(float(t["m_per_px"]), float(t.get("rotation_rad", 0.0)),
                                   tuple(t["origin_px"]))
    if d.get("geodetic") is not None:
        geod = (float(d["geodetic"]["lat0_deg"]), float(d["geodetic"]["lon0_deg"]))
    return pose, top, geod


def _fit_options(d: dict[str, Any]) -> FitOptions:
    f = d.get("fit") or {}
    base = FitOptions()
    return FitOptions(f.get("method", base.method),
                      float(f.get("ransac_reproj_threshold_px", base.threshold_px)),
                      float(f.get("max_loo_median_m", base.max_loo_median_m)),
                      None if f.get("max_loo_median_px") is None else
                      float(f["max_loo_median_px"]),
                      float(f.get("pixel_sigma_px", base.pixel_sigma_px)),
                      float(f.get("ground_sigma_m", base.ground_sigma_m)))


def _sign_from_camera(H: np.ndarray, camera: geo.CameraModel) -> np.ndarray:
    """Of +-H exactly one puts the camera above the ground (w > 0 in front): take it."""
    B = np.linalg.solve(camera.K, H)
    Rcw = np.column_stack([B[:, 0], B[:, 1], np.cross(B[:, 0], B[:, 1])])
    return -H if float(-(Rcw.T @ B[:, 2])[2]) < 0 else H


def _homography(d: dict[str, Any], camera: geo.CameraModel, points: tuple[ControlPoint, ...],
                opts: FitOptions, source: str) -> tuple[np.ndarray, FitReport | None]:
    gnd = np.array([p.ground_m for p in points], dtype=np.float64).reshape(-1, 2)
    px = np.array([p.pixel_px for p in points], dtype=np.float64).reshape(-1, 2)
    if d.get("homography") is not None:
        where = f"{source}: key 'homography.H_ground_to_cam'"
        H = np.array(d["homography"]["H_ground_to_cam"], dtype=np.float64)
        check_invertible(H, where)
        H = _sign_from_camera(H, camera)
        if not len(points):
            return H, None
        return H, evaluate(camera, H, px, gnd, None, opts)
    where = f"{source}: key 'control_points'"
    H, inl = fit_homography(camera, px, gnd, opts, where=where)
    rep = evaluate(camera, H, px, gnd, inl, opts)
    if not inl.all():
        log.warning("%s: %d of %d control points are %s outliers (> %g raw px): %s", source,
                    int((~inl).sum()), len(inl), rep.method, opts.threshold_px,
                    np.flatnonzero(~inl).tolist())
    return H, rep


def parse(d: Any, source: str = "<dict>", *, check: bool = True) -> Calibration:
    """Validate ``d`` (a decoded YAML document) and build the calibration, fitting H.

    ``check`` (default) also refuses an unusable result (:func:`check_calibration`);
    ``check=False`` returns it anyway, e.g. to draw what is wrong before saying so.
    """
    validate(d, source)
    camera = _camera(d, source)
    pose, top, geod = _optional(d, source)
    points = tuple(_point(m, i, top, geod, source)
                   for i, m in enumerate(d.get("control_points") or []))
    opts = _fit_options(d)
    max_range = float((d.get("fov") or {}).get("max_range_m", 80.0))
    g = d["grid"]
    try:
        grid = geo.GridBounds(*(float(g[k]) for k in ("x_min_m", "x_max_m", "y_min_m",
                                                       "y_max_m")))
    except GeometryError as err:
        raise _fail(source, "grid", str(err)) from err
    H, report = _homography(d, camera, points, opts, source)
    cal = Calibration(d["site_id"], d.get("frame_id", "intersection"), camera, H, pose, top,
                      grid, max_range, report, points, geod, opts,
                      d.get("homography") is not None, source)
    if check:
        check_calibration(cal)
    return cal


def check_calibration(cal: Calibration) -> None:
    """CalibrationError (one sentence, naming the likely cause) unless ``cal`` is usable: the
    fit (:func:`rp.calibration.fit.check_usable`), a camera above the ground, a non-degenerate
    field of view; a given pose far from H is logged as a warning."""
    source = cal.source
    if cal.fit is not None:
        key = "homography.H_ground_to_cam" if cal.homography_given else "control_points"
        check_usable(cal.camera, cal.H_ground_to_cam, cal.fit, f"{source}: key {key!r}")
    if cal.camera_pose.position_m[2] <= 0:
        raise _fail(source, "pose.position_m", f"camera centre "
                    f"{cal.camera_pose.position_m.tolist()!r} is not above the ground "
                    f"(z > 0 expected)")
    cal.fov_polygon_m()  # validates: raises on an empty / degenerate field of view
    if cal.pose is not None and cal.control_points:
        gnd = np.array([p.ground_m for p in cal.control_points])
        gap = np.abs(cal.project_points(np.c_[gnd, np.zeros(len(gnd))])
                     - cal.ground_to_pixel(gnd, strict=False))
        if not np.nanmax(gap) <= POSE_WARN_PX:
            log.warning("%s: the given pose and H disagree by up to %.1f px on the control "
                        "points", source, float(np.nanmax(gap)))


# ------------------------------------------------------------------------------ file I/O
def load_calibration(path: str | Path, *, check: bool = True) -> Calibration:
    """Read, validate and fit a calibration YAML file (``check``: see :func:`parse`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise CalibrationError(f"{p}: cannot read calibration file: {err}") from err
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise CalibrationError(f"{p}: not valid YAML: {err}") from err
    return parse(d, source=str(p), check=check)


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
