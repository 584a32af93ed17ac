"""Sites as data: a YAML site description (layout, camera, look) -> the synthetic scene.

File format (``format: roadside-site``, ``version: 1``; every key but ``format``, ``version``
and ``site_id`` optional, with the default shown: the paper's site, shipped as
``rp/synth/sites/synthetic-4way.yaml``)::

    format: roadside-site
    version: 1
    site_id: synthetic-4way          # name written into calibration.yaml and run.json
    layout:
      kind: 4way                     # "4way" or "T" (three legs)
      missing_leg: null              # T: the leg that does not exist, "N", "E", "S" or "W"
      skew_deg: 0.0                  # approach angles: legs E at 0 deg and W at 180 deg; legs N
                                     # and S at +-90 deg + skew_deg (-40..40; CCW positive)
      east_west:   {lanes_per_direction: 2, lane_width_m: 3.5, median_m: 0.0}
      north_south: {lanes_per_direction: 2, lane_width_m: 3.5, median_m: 0.0}
      curb_radius_m: 5.0             # corner fillets
      verge_m: 1.2                   # grass strip between curb and sidewalk
      sidewalk_width_m: 2.0
      crosswalks: true
      crosswalk_m: [8.0, 11.0]       # zebra bars from .. to this distance from the centre
      stop_line_m: 12.0              # near edge of the 0.5 m stop lines, from the centre
    camera:
      width: 640                     # resolution, pixels
      height: 480
      fps: 10.0                      # frame rate of the roadside stream
      lens: pinhole                  # "pinhole" (OpenCV plumb-bob) or "fisheye" (equidistant)
      hfov_deg: 75.0                 # horizontal field of view (pinhole 10..120, fisheye 60..170)
      position_m: [-16.0, -14.0, 8.0]   # pose: camera centre in F (x East, y North, height)
      look_at_m: [3.0, 3.0, 0.0]     # ... and the ground point at the image centre
      distortion: [-0.05, 0.01, 0.0, 0.0, 0.0]  # pinhole k1 k2 p1 p2 k3 | fisheye k1..k4
    look:
      texture_seed: 7                # ground texture (asphalt noise, repairs, tree line)
      props: true                    # signal poles at the corners and a few trees
    grid_m: [-24.0, 40.0, -24.0, 40.0]   # the detector's top-view grid: x_min x_max y_min y_max

The layout must be drivable: the crossing road's curb (measured along each leg) lies before
the crosswalks, which lie before the stop lines; a U-turn needs two lanes. A camera from a real
calibration (``synth --site FILE --calibration CAL``) replaces ``camera`` by the calibration's
intrinsics, distortion, resolution and pose (given, or recovered from the homography) and the
grid by the calibration's grid.

Every problem raises :class:`~rp.errors.ConfigError` naming the file and the dotted key.
Loading today's site file gives exactly the default :class:`SceneConfig` and
:class:`CameraConfig`, so its runs are byte-identical to the built-in defaults.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..calibration import Calibration
from ..errors import ConfigError, RoadsideError
from .camera import CameraConfig
from .scene import SceneConfig

__all__ = ["Site", "load_site", "site_from_dict", "with_calibration", "SITE_FORMAT",
           "BUNDLED_SITES", "bundled_sites", "resolve_site"]

#: directory of the site files shipped with the package (``synth --site NAME``)
BUNDLED_SITES = Path(__file__).resolve().parent / "sites"

SITE_FORMAT = "roadside-site"
_ROAD_KEYS = {"lanes_per_direction", "lane_width_m", "median_m"}
_LAYOUT_KEYS = {"kind", "missing_leg", "skew_deg", "east_west", "north_south", "curb_radius_m",
                "verge_m", "sidewalk_width_m", "crosswalks", "crosswalk_m", "stop_line_m"}
_CAMERA_KEYS = {"width", "height", "fps", "lens", "hfov_deg", "position_m", "look_at_m",
                "distortion"}
_LOOK_KEYS = {"texture_seed", "props"}
_TOP_KEYS = {"format", "version", "site_id", "layout", "camera", "look", "grid_m"}
_MISSING = object()


@dataclass(frozen=True)
class Site:
    """A parsed site file: the scene, the camera, its frame rate, props, grid and id."""

    site_id: str
    scene: SceneConfig
    camera: CameraConfig
    fps: float = 10.0
    props: bool = True
    grid_m: tuple[float, float, float, float] = (-24.0, 40.0, -24.0, 40.0)
    source: str = "<dict>"


class _Doc:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, msg: str) -> ConfigError:
        return ConfigError(f"{self.source}: key {key!r}: {msg}")

    def section(self, d: dict[str, Any], key: str, path: str, allowed: set[str]
                ) -> dict[str, Any]:
        full = f"{path}.{key}" if path else key
        m = d.get(key, {})
        if m is None:
            m = {}
        if not isinstance(m, dict):
            raise self.fail(full, f"expected a mapping, got {m!r}")
        unknown = sorted(str(k) for k in m if k not in allowed)
        if unknown:
            raise self.fail(f"{full}.{unknown[0]}", f"unknown key (allowed: {sorted(allowed)!r})")
        return m

    def number(self, m: dict[str, Any], key: str, path: str, default: float,
               lo: float = -np.inf, hi: float = np.inf) -> float:
        v = m.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise self.fail(f"{path}.{key}", f"expected a number, got {v!r}")
        if not lo <= v <= hi:
            raise self.fail(f"{path}.{key}", f"expected {lo:g}..{hi:g}, got {v!r}")
        return float(v)

    def integer(self, m: dict[str, Any], key: str, path: str, default: int, lo: int,
                hi: int) -> int:
        v = m.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise self.fail(f"{path}.{key}", f"expected an integer {lo}..{hi}, got {v!r}")
        return v

    def boolean(self, m: dict[str, Any], key: str, path: str, default: bool) -> bool:
        v = m.get(key, default)
        if not isinstance(v, bool):
            raise self.fail(f"{path}.{key}", f"expected true or false, got {v!r}")
        return v

    def choice(self, m: dict[str, Any], key: str, path: str, default: Any,
               choices: tuple[Any, ...]) -> Any:
        v = m.get(key, default)
        if v not in choices:
            raise self.fail(f"{path}.{key}", f"expected one of {list(choices)!r}, got {v!r}")
        return v

    def numbers(self, m: dict[str, Any], key: str, path: str, default: tuple[float, ...],
                lengths: tuple[int, ...]) -> tuple[float, ...]:
        v = m.get(key, default)
        ok = isinstance(v, (list, tuple)) and len(v) in lengths and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x)
            for x in v)
        if not ok:
            raise self.fail(f"{path}.{key}", f"expected a list of {' or '.join(map(str, lengths))}"
                                             f" numbers, got {v!r}")
        return tuple(float(x) for x in v)


def _road(doc: _Doc, layout: dict[str, Any], key: str) -> tuple[int, float, float]:
    r = doc.section(layout, key, "layout", _ROAD_KEYS)
    path = f"layout.{key}"
    return (doc.integer(r, "lanes_per_direction", path, 2, 1, 4),
            doc.number(r, "lane_width_m", path, 3.5, 2.5, 5.0),
            doc.number(r, "median_m", path, 0.0, 0.0, 10.0))


def site_from_dict(d: Any, source: str = "<dict>") -> Site:
    """Validate a parsed site document (see the module docstring)."""
    doc = _Doc(source)
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: expected a YAML mapping at the top level, got "
                          f"{type(d).__name__}")
    unknown = sorted(str(k) for k in d if k not in _TOP_KEYS)
    if unknown:
        raise doc.fail(unknown[0], f"unknown key (allowed: {sorted(_TOP_KEYS)!r})")
    if d.get("format") != SITE_FORMAT or d.get("version") != 1:
        raise doc.fail("format", f"expected format {SITE_FORMAT!r} and version 1, got "
                                 f"{d.get('format')!r} version {d.get('version')!r}")
    site_id = d.get("site_id")
    if not isinstance(site_id, str) or not site_id:
        raise doc.fail("site_id", f"expected a non-empty string, got {site_id!r}")
    lay = doc.section(d, "layout", "", _LAYOUT_KEYS)
    kind = doc.choice(lay, "kind", "layout", "4way", ("4way", "T"))
    missing = doc.choice(lay, "missing_leg", "layout", None, (None, "N", "E", "S", "W"))
    if (kind == "T") != (missing is not None):
        raise doc.fail("layout.missing_leg", f"a T layout needs missing_leg (N/E/S/W), a 4way "
                                             f"none; got kind {kind!r}, missing_leg {missing!r}")
    ew, ns = _road(doc, lay, "east_west"), _road(doc, lay, "north_south")
    cw = doc.numbers(lay, "crosswalk_m", "layout", (8.0, 11.0), (2,))
    try:
        scene = SceneConfig(
            lane_width_m=ew[1], lanes_per_direction=ew[0], median_m=ew[2],
            curb_radius_m=doc.number(lay, "curb_radius_m", "layout", 5.0, 1.0, 20.0),
            verge_m=doc.number(lay, "verge_m", "layout", 1.2, 0.0, 10.0),
            sidewalk_width_m=doc.number(lay, "sidewalk_width_m", "layout", 2.0, 0.5, 10.0),
            crosswalk_m=(cw[0], cw[1]),
            stop_line_m=doc.number(lay, "stop_line_m", "layout", 12.0, 3.0, 60.0),
            texture_seed=0,
            ns_lanes_per_direction=None if ns[0] == ew[0] else ns[0],
            ns_lane_width_m=None if ns[1] == ew[1] else ns[1],
            ns_median_m=None if ns[2] == ew[2] else ns[2],
            skew_deg=doc.number(lay, "skew_deg", "layout", 0.0, -40.0, 40.0),
            missing_leg=missing,
            crosswalks=doc.boolean(lay, "crosswalks", "layout", True))
    except ConfigError as err:
        raise ConfigError(f"{source}: key 'layout': {err}") from None
    cam = doc.section(d, "camera", "", _CAMERA_KEYS)
    lens = doc.choice(cam, "lens", "camera", "pinhole", ("pinhole", "fisheye"))
    base = CameraConfig()
    fisheye = lens == "fisheye"
    hfov = doc.number(cam, "hfov_deg", "camera",
                      base.fisheye_hfov_deg if fisheye else base.hfov_deg, 10.0, 170.0)
    dist = doc.numbers(cam, "distortion", "camera",
                       base.dist_fisheye if fisheye else base.dist_pinhole,
                       (4,) if fisheye else (4, 5, 8))
    pos = doc.numbers(cam, "position_m", "camera", base.position_m, (3,))
    target = doc.numbers(cam, "look_at_m", "camera",
                         base.fisheye_look_at_m if fisheye else base.look_at_m, (3,))
    try:
        camera = replace(base, width=doc.integer(cam, "width", "camera", 640, 16, 8192),
                         height=doc.integer(cam, "height", "camera", 480, 16, 8192),
                         position_m=pos, fisheye=fisheye)
        if fisheye:
            camera = replace(camera, fisheye_hfov_deg=hfov, fisheye_look_at_m=target,
                             dist_fisheye=dist)  # type: ignore[arg-type]
        else:
            camera = replace(camera, hfov_deg=hfov, look_at_m=target, dist_pinhole=dist)
        camera.pose()
    except RoadsideError as err:
        raise ConfigError(f"{source}: key 'camera': {err}") from None
    look = doc.section(d, "look", "", _LOOK_KEYS)
    seed = doc.integer(look, "texture_seed", "look", 7, 0, 2**31 - 1)
    grid = doc.numbers(d, "grid_m", "", (-24.0, 40.0, -24.0, 40.0), (4,))
    if not (grid[0] < grid[1] and grid[2] < grid[3]):
        raise doc.fail("grid_m", f"expected x_min < x_max and y_min < y_max, got {list(grid)!r}")
    return Site(site_id, replace(scene, texture_seed=seed), camera,
                doc.number(cam, "fps", "camera", 10.0, 0.1, 120.0),
                doc.boolean(look, "props", "look", True), grid, source)  # type: ignore[arg-type]


def bundled_sites() -> list[str]:
    """Names of the shipped site files (``synthetic-4way``, ``t-junction``, ...)."""
    return sorted(p.stem for p in BUNDLED_SITES.glob("*.yaml"))


def resolve_site(spec: str | Path) -> Path:
    """A site file path, or the name of a shipped one."""
    path = Path(spec)
    if path.is_file():
        return path
    if path.parent == Path(".") and (BUNDLED_SITES / f"{path.name}.yaml").is_file():
        return BUNDLED_SITES / f"{path.name}.yaml"
    raise ConfigError(f"site {str(spec)!r}: no such file and not a shipped site (shipped: "
                      f"{bundled_sites()!r})")


def load_site(path: str | Path) -> Site:
    """Read and validate a site file (a path, or the name of a shipped site)."""
    path = resolve_site(path)
    try:
        d = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the site file: {err}") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None
    return site_from_dict(d, str(path))


def with_calibration(site: Site, cal: Calibration) -> Site:
    """The site seen by a calibrated camera: its intrinsics, distortion, resolution and pose
    (given, or recovered from the homography), and its grid."""
    cam = cal.camera
    pose = cal.camera_pose
    K = tuple(tuple(float(v) for v in row) for row in cam.K)
    R = tuple(tuple(float(v) for v in row) for row in pose.R_world_cam)
    fisheye = cam.kind == "fisheye"
    dist = tuple(float(v) for v in cam.dist)
    camera = replace(site.camera, width=cam.width, height=cam.height, fisheye=fisheye,
                     position_m=tuple(float(v) for v in pose.position_m),  # type: ignore
                     K=K, R_world_cam=R)
    camera = replace(camera, dist_fisheye=dist) if fisheye else \
        replace(camera, dist_pinhole=dist)  # type: ignore[arg-type]
    g = cal.grid
    return replace(site, camera=camera, site_id=cal.site_id,
                   grid_m=(g.x_min_m, g.x_max_m, g.y_min_m, g.y_max_m),
                   source=f"{site.source} + {cal.source}")
