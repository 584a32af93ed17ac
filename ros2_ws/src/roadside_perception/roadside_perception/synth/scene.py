"""The synthetic four-way intersection in frame F: road geometry and its ground texture.

Conventions
- Frame F: x East, y North, metres, origin at the intersection centre (``rp.geometry``).
- Two straight roads cross at the origin: the east-west road along y = 0 and the north-south
  road along x = 0, each ``lanes_per_direction`` lanes of ``lane_width_m`` per direction,
  right-hand traffic (eastbound lanes at y < 0, northbound lanes at x > 0).
- Lane index 0 is the inner lane (next to the centre line), 1 the next one outwards.
- Everything is defined analytically in metres and rasterised with box-filter coverage, so a
  texture can be rendered at any resolution (``m_per_px``) without aliasing the markings.
- Texture pixels follow the top-view convention of :class:`rp.geometry.TopViewTransform`
  (u right, v down, rotation 0, origin pixel at the image centre).
- Colours are OpenCV BGR.

The texture is a pure function of (:class:`SceneConfig`, ``m_per_px``, ``half_extent_m``);
:func:`ground_texture` caches it per process.

Other layouts (site files, :mod:`rp.synth.site`): each road may have its own lane count, lane
width and painted median (:class:`Road`, :func:`road_of`); the north-south road may be rotated
by ``skew_deg`` (a skewed four-way: its legs N and S point at 90 + skew and -90 + skew degrees);
``missing_leg`` removes one leg (a T-junction). At the defaults every function here computes
exactly what it computed before these options existed (same floats, same bytes).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError
from ..geometry import TopViewTransform

__all__ = ["SceneConfig", "GroundTexture", "ground_texture", "curb_distance_m",
           "control_point_candidates", "lane_offset_m", "Road", "road_of", "road_frame",
           "from_road_frame"]

F32 = NDArray[np.float32]

ASPHALT_BGR = (88.0, 91.0, 94.0)
GRASS_BGR = (62.0, 122.0, 84.0)
SIDEWALK_BGR = (168.0, 172.0, 175.0)
CURB_BGR = (196.0, 199.0, 201.0)
WHITE_BGR = (224.0, 227.0, 229.0)
YELLOW_BGR = (40.0, 185.0, 228.0)


@dataclass(frozen=True)
class SceneConfig:
    """Road geometry of the intersection (all distances in metres from the centre)."""

    lane_width_m: float = 3.5
    lanes_per_direction: int = 2
    curb_radius_m: float = 5.0
    verge_m: float = 1.2            # grass strip between curb and sidewalk
    sidewalk_width_m: float = 2.0
    curb_width_m: float = 0.2
    crosswalk_m: tuple[float, float] = (8.0, 11.0)   # distance range of the zebra bars
    stop_line_m: float = 12.0                       # near edge of the 0.5 m stop line
    texture_seed: int = 7
    # site layout (east-west road = the fields above; None: the same as the east-west road)
    median_m: float = 0.0                 # painted median of the east-west road
    ns_lanes_per_direction: int | None = None
    ns_lane_width_m: float | None = None
    ns_median_m: float | None = None
    skew_deg: float = 0.0                 # north-south road rotated counter-clockwise
    missing_leg: str | None = None        # "N", "E", "S" or "W": a T-junction
    crosswalks: bool = True

    def __post_init__(self) -> None:
        for rd in (road_of(self, "E"), road_of(self, "N")):
            if rd.lane_width_m <= 0 or rd.lanes < 1 or rd.median_m < 0:
                raise ConfigError(f"SceneConfig: {rd.name} road lane_width_m="
                                  f"{rd.lane_width_m!r}, lanes_per_direction={rd.lanes!r}, "
                                  f"median_m={rd.median_m!r}; expected > 0, >= 1, >= 0")
        if not -40.0 <= self.skew_deg <= 40.0:
            raise ConfigError(f"SceneConfig.skew_deg {self.skew_deg!r}; expected -40..40 degrees")
        if self.missing_leg not in (None, "N", "E", "S", "W"):
            raise ConfigError(f"SceneConfig.missing_leg {self.missing_leg!r}; expected None or "
                              "one of 'N', 'E', 'S', 'W'")
        clear = max(self.clearance_m(leg) for leg in "EN")
        if not clear < self.crosswalk_m[0] < self.crosswalk_m[1] < self.stop_line_m:
            raise ConfigError(f"SceneConfig: need road half width {clear!r} < "
                              f"crosswalk {self.crosswalk_m!r} < stop_line_m "
                              f"{self.stop_line_m!r} (the crossing road's curb, measured along "
                              "each leg, must be clear of the crosswalks and stop lines)")

    @property
    def half_width_m(self) -> float:
        """Distance from the centre line to the curb (of the east-west road)."""
        if self.median_m == 0.0:
            return self.lane_width_m * self.lanes_per_direction
        return self.median_m / 2 + self.lane_width_m * self.lanes_per_direction

    @property
    def legs(self) -> tuple[str, ...]:
        """The legs that exist, in N, E, S, W order."""
        return tuple(leg for leg in "NESW" if leg != self.missing_leg)

    @property
    def is_standard_layout(self) -> bool:
        """True for the symmetric, perpendicular four-way of the paper's scenarios."""
        return (self.skew_deg == 0.0 and self.missing_leg is None
                and road_of(self, "N") == _replace_name(road_of(self, "E"), "north-south"))

    @property
    def box_half_m(self) -> float:
        """Half size of the square 'intersection box' (up to the stop lines)."""
        return self.stop_line_m

    def clearance_m(self, leg: str) -> float:
        """Distance along ``leg``'s road from the centre to the crossing road's curb."""
        own, other = road_of(self, leg), road_of(self, "N" if leg in "EW" else "E")
        s = np.radians(self.skew_deg)
        if s == 0.0:
            return other.half_width_m
        return float(other.half_width_m / np.cos(s) + own.half_width_m * abs(np.tan(s)))


@dataclass(frozen=True)
class Road:
    """One road of the site: ``lanes`` per direction of ``lane_width_m``, a painted median;
    ``axis_rad`` is the direction of its positive leg (E: 0, N: 90 deg + skew)."""

    name: str
    lanes: int
    lane_width_m: float
    median_m: float
    axis_rad: float

    @property
    def half_width_m(self) -> float:
        if self.median_m == 0.0:
            return self.lane_width_m * self.lanes
        return self.median_m / 2 + self.lane_width_m * self.lanes


def _replace_name(rd: Road, name: str) -> Road:
    return Road(name, rd.lanes, rd.lane_width_m, rd.median_m, np.pi / 2)


def road_of(cfg: SceneConfig, leg: str | None) -> Road:
    """The road that ``leg`` belongs to (None: the east-west road)."""
    if leg is None or leg in "EW":
        return Road("east-west", cfg.lanes_per_direction, cfg.lane_width_m, cfg.median_m, 0.0)
    return Road("north-south",
                cfg.lanes_per_direction if cfg.ns_lanes_per_direction is None
                else cfg.ns_lanes_per_direction,
                cfg.lane_width_m if cfg.ns_lane_width_m is None else cfg.ns_lane_width_m,
                cfg.median_m if cfg.ns_median_m is None else cfg.ns_median_m,
                np.pi / 2 + np.radians(cfg.skew_deg))


def road_frame(cfg: SceneConfig, leg: str, x: NDArray[np.floating], y: NDArray[np.floating]
               ) -> tuple[NDArray[np.floating], NDArray[np.floating]]:
    """(along, across) coordinates of F points in the frame of ``leg``'s road: east-west road
    (x, y); north-south road (y, x) when not skewed, else rotated by the skew."""
    if leg in "EW":
        return x, y
    s = np.radians(cfg.skew_deg)
    if s == 0.0:
        return y, x
    c, sn = np.float32(np.cos(s)), np.float32(np.sin(s))
    return -x * sn + y * c, x * c + y * sn


def from_road_frame(cfg: SceneConfig, leg: str, along: float, across: float
                    ) -> tuple[float, float]:
    """Inverse of :func:`road_frame` for one point."""
    if leg in "EW":
        return along, across
    s = np.radians(cfg.skew_deg)
    if s == 0.0:
        return across, along
    return (float(across * np.cos(s) - along * np.sin(s)),
            float(across * np.sin(s) + along * np.cos(s)))


def lane_offset_m(cfg: SceneConfig, lane: int, leg: str | None = None) -> float:
    """Distance of lane ``lane``'s centre line from the road centre line (to the right), on
    ``leg``'s road (None: the east-west road)."""
    rd = road_of(cfg, leg)
    if not 0 <= lane < rd.lanes:
        raise ConfigError(f"lane index {lane!r}; expected 0..{rd.lanes - 1} ({rd.name} road)")
    if rd.median_m == 0.0:
        return (lane + 0.5) * rd.lane_width_m
    return rd.median_m / 2 + (lane + 0.5) * rd.lane_width_m


def curb_distance_m(cfg: SceneConfig, x: NDArray[np.floating], y: NDArray[np.floating]) -> F32:
    """Signed distance (m) from the curb line: < 0 on the road, > 0 inside the four blocks.

    The corners are rounded with ``curb_radius_m`` fillets. Works on broadcastable arrays.
    """
    ns_along, ns_across = road_frame(cfg, "N", x, y)
    a = (np.abs(ns_across) - road_of(cfg, "N").half_width_m).astype(np.float32)
    b = (np.abs(y) - cfg.half_width_m).astype(np.float32)
    r = np.float32(cfg.curb_radius_m)
    a, b = np.broadcast_arrays(a, b)
    if cfg.missing_leg is not None:       # T-junction: the missing leg's half has no road
        far = np.float32(1e6)
        if cfg.missing_leg in "NS":
            gone = (ns_along > 0) if cfg.missing_leg == "N" else (ns_along < 0)
            a = np.where(np.broadcast_to(gone, a.shape), far, a)
        else:
            gone = (x > 0) if cfg.missing_leg == "E" else (x < 0)
            b = np.where(np.broadcast_to(gone, b.shape), far, b)
    corner = r - np.hypot(r - a, r - b)
    d = np.where((a >= r) & (b >= r), np.minimum(a, b),
                 np.where(a >= r, b, np.where(b >= r, a, corner)))
    return d.astype(np.float32)


# ---------------------------------------------------------------------- coverage helpers
def _band(d: F32, half_width: float, px: float) -> F32:
    """Box-filtered coverage of the band |d| <= half_width by pixels of size ``px``."""
    lo = np.maximum(d - px / 2, -half_width)
    hi = np.minimum(d + px / 2, half_width)
    return np.clip((hi - lo) / px, 0.0, 1.0).astype(np.float32)


def _step(d: F32, px: float) -> F32:
    """Coverage of the half-space d > 0."""
    return np.clip(0.5 + d / px, 0.0, 1.0).astype(np.float32)


def _periodic(d: F32, period: float, on: float, px: float) -> F32:
    """Coverage of dashes of length ``on`` every ``period`` starting at d = 0 (along d)."""
    ph = np.mod(d, period) - on / 2
    ph = np.where(ph > period / 2, ph - period, ph)
    return _band(ph.astype(np.float32), on / 2, px)


def _blend(img: F32, cov: F32, bgr: tuple[float, float, float] | F32) -> None:
    """img = img (1 - cov) + bgr cov, only inside the bounding window of cov > 0."""
    cov = np.broadcast_to(cov, img.shape[:2])
    rows = np.flatnonzero(cov.max(axis=1) > 0)
    cols = np.flatnonzero(cov.max(axis=0) > 0)
    if len(rows) == 0:
        return
    win = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    c = cov[win][..., None]
    sub = img[win]
    sub *= 1.0 - c
    sub += c * np.asarray(bgr, dtype=np.float32)


def _value_noise(rng: np.random.Generator, n: int, m_per_px: float, extent_m: float,
                 scale_m: float) -> F32 | None:
    """Smooth noise of feature size ``scale_m`` (None where it would be sub-pixel)."""
    cell_px = scale_m / m_per_px
    if cell_px < 1.5:
        return None
    k = int(np.ceil(extent_m / scale_m)) + 3
    low = rng.standard_normal((k, k)).astype(np.float32)
    big = cv2.resize(low, (int(round(k * cell_px)),) * 2, interpolation=cv2.INTER_CUBIC)
    o = int(cell_px)
    return np.ascontiguousarray(big[o:o + n, o:o + n])


# ---------------------------------------------------------------------------- markings
def _markings(cfg: SceneConfig, along: F32, across: F32, sgn: float, px: float,
              road: F32, rd: Road | None = None) -> tuple[F32, F32]:
    """(white, yellow) coverage of one road's markings; ``along``/``across`` its axes.

    ``sgn`` = +1 for the east-west road (traffic heading +along drives at across < 0),
    -1 for the north-south road; ``rd`` the road (None: the east-west road's fields).
    """
    rd = rd or road_of(cfg, "E")
    hw, sl = rd.half_width_m, cfg.stop_line_m
    med = rd.median_m / 2
    aa, ab = np.abs(along), np.abs(across)
    beyond = _step(aa - (sl + 0.5), px)
    yellow = _band(ab - (med + 0.18), 0.06, px) * beyond * _step(hw - ab, px)
    white = np.zeros_like(along)
    for k in range(1, rd.lanes):                        # dashed lane dividers
        dash = _periodic(aa - (sl + 1.5), 12.0, 3.0, px)
        white = np.maximum(white, _band(ab - (med + k * rd.lane_width_m), 0.06, px) * dash
                           * beyond)
    white = np.maximum(white, _band(ab - (hw - 0.3), 0.075, px) * beyond)   # edge lines
    side = sgn * across * np.sign(along)                # > 0: lanes heading towards the centre?
    stop = _band(aa - (sl + 0.25), 0.25, px) * _step(side - (med + 0.3), px) \
        * _step(hw - 0.25 - ab, px)
    white = np.maximum(white, stop)
    if cfg.crosswalks:
        c0, c1 = cfg.crosswalk_m
        bars = _periodic(across + hw - 0.15, 1.2, 0.6, px)
        cross = _band(aa - (c0 + c1) / 2, (c1 - c0) / 2, px) * bars * road
        white = np.maximum(white, cross)
    return white, yellow


def _wear(cfg: SceneConfig, along: F32, across: F32, px: float, leg: str = "E") -> F32:
    """Darkening (0..1) of wheel tracks and oil stains along the lane centres."""
    out = np.zeros_like(along)
    aa = np.abs(along)
    beyond = _step(aa - cfg.clearance_m(leg), px)
    for lane in range(road_of(cfg, leg).lanes):
        for s in (-1.0, 1.0):
            c = s * lane_offset_m(cfg, lane, leg)
            tracks = _band(np.abs(across - c) - 0.85, 0.3, max(px, 0.4)) * 0.05
            oil = _band(across - c, 0.45, max(px, 0.5)) * _band(aa - (cfg.stop_line_m + 4.0),
                                                                3.0, max(px, 1.0)) * 0.12
            out = np.maximum(out, (tracks + oil) * beyond)
    return out


def _patches(cfg: SceneConfig, img: F32, x: F32, y: F32, road: F32, px: float) -> None:
    """A few rectangular asphalt repairs (darker or lighter), fixed by the texture seed.

    ``x`` is the (1, n) row of column coordinates, ``y`` the (n, 1) column of row coordinates.
    """
    rng = np.random.default_rng([cfg.texture_seed, 11])
    xs, ys = x[0], y[:, 0]
    for _ in range(7):
        cx, cy = rng.uniform(-30, 30, 2)
        if rng.random() < 0.5:
            cy = rng.uniform(-cfg.half_width_m, cfg.half_width_m)
        else:
            cx = rng.uniform(-cfg.half_width_m, cfg.half_width_m)
        ang = rng.uniform(0, np.pi)
        hl, hw = rng.uniform(0.8, 3.0), rng.uniform(0.5, 1.8)
        shade = rng.choice([0.88, 0.93, 1.07])
        r = hl + hw + px
        cols = np.flatnonzero(np.abs(xs - cx) <= r)
        rows = np.flatnonzero(np.abs(ys - cy) <= r)
        if len(cols) == 0 or len(rows) == 0:
            continue
        win = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        dx, dy = x[:, win[1]] - cx, y[win[0], :] - cy
        ca, sa = np.cos(ang), np.sin(ang)
        cov = _band(dx * ca + dy * sa, hl, px) * _band(-dx * sa + dy * ca, hw, px) * road[win]
        sub = img[win]
        _blend(sub, cov, np.asarray(ASPHALT_BGR, np.float32) * np.float32(shade))


# ----------------------------------------------------------------------------- texture
@dataclass(frozen=True, eq=False)
class GroundTexture:
    """Top-view raster of the ground: ``image_bgr`` (n, n, 3) uint8 and its pixel <-> F map."""

    image_bgr: NDArray[np.uint8]
    top_view: TopViewTransform
    half_extent_m: float

    @property
    def m_per_px(self) -> float:
        return self.top_view.m_per_px


def _render(cfg: SceneConfig, m_per_px: float, half_extent_m: float) -> GroundTexture:
    n = int(round(2 * half_extent_m / m_per_px))
    u0 = (n - 1) / 2.0
    top = TopViewTransform(m_per_px, 0.0, (u0, u0))
    ax = ((np.arange(n, dtype=np.float32) - u0) * m_per_px).astype(np.float32)
    x, y = ax[None, :], -ax[:, None]
    px = float(m_per_px)
    rng = np.random.default_rng([cfg.texture_seed, int(round(m_per_px * 1e4))])
    d = curb_distance_m(cfg, x, y)
    img = np.empty((n, n, 3), np.float32)
    img[:] = GRASS_BGR
    shade = np.ones((n, n), np.float32)
    for scale, amp in ((8.0, 0.10), (1.5, 0.07), (0.3, 0.05)):
        nz = _value_noise(rng, n, px, 2 * half_extent_m, scale)
        if nz is not None:
            shade += amp * nz
    img *= shade[..., None]
    sw0 = cfg.curb_width_m + cfg.verge_m
    _blend(img, _step(d - sw0, px) * _step(sw0 + cfg.sidewalk_width_m - d, px),
           SIDEWALK_BGR)
    _blend(img, _step(d, px) * _step(cfg.curb_width_m - d, px), CURB_BGR)
    road = _step(-d, px)
    asphalt = np.empty_like(img)
    asphalt[:] = ASPHALT_BGR
    fine = np.ones((n, n), np.float32)
    for scale, amp in ((4.0, 0.05), (0.4, 0.04)):
        nz = _value_noise(rng, n, px, 2 * half_extent_m, scale)
        if nz is not None:
            fine += amp * nz
    fine += rng.standard_normal((n, n), dtype=np.float32) * np.float32(0.035 * min(1.0, 0.05 / px))
    asphalt *= fine[..., None]
    ns_along, ns_across = road_frame(cfg, "N", x, y)
    wear = np.maximum(_wear(cfg, x, y, px), _wear(cfg, ns_along, ns_across, px, "N"))
    asphalt *= (1.0 - wear)[..., None]
    img *= (1.0 - road)[..., None]
    img += road[..., None] * asphalt
    _patches(cfg, img, x, y, road, px)
    w1, y1 = _markings(cfg, x, y, 1.0, px, road)
    w2, y2 = _markings(cfg, ns_along, ns_across, -1.0, px, road, road_of(cfg, "N"))
    if cfg.missing_leg is not None:       # T-junction: no markings on the missing leg
        if cfg.missing_leg in "NS":
            keep = _step(-ns_along if cfg.missing_leg == "N" else ns_along, px)
            w2, y2 = w2 * keep, y2 * keep
        else:
            keep = _step(-x if cfg.missing_leg == "E" else x, px)
            w1, y1 = w1 * keep, y1 * keep
    _blend(img, np.maximum(y1, y2) * 0.95, YELLOW_BGR)
    _blend(img, np.maximum(w1, w2) * 0.95, WHITE_BGR)
    out = np.clip(img, 0, 255).astype(np.uint8)
    return GroundTexture(out, top, float(half_extent_m))


@functools.lru_cache(maxsize=8)
def ground_texture(cfg: SceneConfig, m_per_px: float, half_extent_m: float) -> GroundTexture:
    """The ground texture at ``m_per_px`` covering [-half_extent_m, half_extent_m]^2 (cached)."""
    if m_per_px <= 0 or half_extent_m <= 0 or half_extent_m / m_per_px > 8192:
        raise ConfigError(f"ground_texture: m_per_px={m_per_px!r}, half_extent_m="
                          f"{half_extent_m!r}; expected > 0 and at most 16384 px across")
    tex = _render(cfg, float(m_per_px), float(half_extent_m))
    tex.image_bgr.setflags(write=False)
    return tex


def control_point_candidates(cfg: SceneConfig) -> NDArray[np.float64]:
    """(N, 2) F points a surveyor would pick: stop-line ends, crosswalk and dash corners (of the
    legs that exist)."""
    sl = cfg.stop_line_m
    pts: list[tuple[float, float]] = []
    for leg in ("E", "N"):
        rd = road_of(cfg, leg)
        hw, med = rd.half_width_m, rd.median_m / 2
        local: list[tuple[float, float]] = []           # (along, across) on this road
        for sgn in (-1.0, 1.0):
            # stop lines: the outer end at the curb side and the end near the centre line
            for across in (med + 0.3, hw - 0.25):
                for edge in (sl, sl + 0.5):
                    a = sgn * edge
                    local.append((a, (1.0 if leg in "EW" else -1.0) * np.sign(a) * across))
            # crosswalk: outer corners of the first and the last bar
            if cfg.crosswalks:
                starts = -hw + 0.15 + 1.2 * np.arange(int(2 * hw / 1.2) + 1)
                last = float(starts[starts + 0.6 <= hw][-1]) + 0.6
                for c in cfg.crosswalk_m:
                    for b in (-hw + 0.15, last):
                        local.append((sgn * c, b))
            # first lane-divider dash ends
            for e in (sl + 1.5, sl + 4.5):
                for k in range(1, rd.lanes):
                    for lane_sgn in (-1.0, 1.0):
                        local.append((sgn * e, lane_sgn * (med + k * rd.lane_width_m)))
        pos, neg = ("E", "W") if leg == "E" else ("N", "S")
        for along, across in local:
            if cfg.missing_leg == (pos if along > 0 else neg):
                continue
            pts.append(from_road_frame(cfg, leg, along, across))
    return np.unique(np.round(np.array(pts, dtype=np.float64), 6), axis=0)
