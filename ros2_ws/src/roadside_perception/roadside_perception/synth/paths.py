"""Lane-following paths through the intersection (geometry only, no timing).

Conventions
- Legs ``"N"``, ``"E"``, ``"S"``, ``"W"``: a :class:`Movement` ``(frm, to)`` enters from leg
  ``frm`` and leaves by leg ``to`` (``("S", "E")``: a northbound vehicle turning right).
  Right-hand traffic; lanes are indexed from the centre line (0 = inner), see ``scene``.
- A :class:`Path` is sampled every ``DS_M`` metres of arc length ``s_m`` (s = 0 at the start,
  ``ENTRY_M`` before the centre), with the heading ``psi_rad`` unwrapped (continuous) and the
  signed curvature ``kappa_per_m`` (> 0 turning left). Yaw for the outside world is
  ``rp.geometry.wrap_angle(psi)``.
- Turns are tangent circular fillets between the entry and exit lane centre lines, then the
  whole polyline is Gaussian-smoothed (sigma ``SMOOTH_M``), which makes the curvature
  continuous (clothoid-like transitions) and cuts the corner by a few centimetres.
- A lateral offset (metres to the left of the lane centre, constant plus a slow sway) is
  applied after smoothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter1d

from ..errors import ConfigError
from ..geometry import wrap_angle
from .scene import SceneConfig, lane_offset_m

__all__ = ["Movement", "Path", "build_path", "HEADING_IN", "turn_kind", "turn_angle",
           "heading_in", "heading_out", "DS_M", "ENTRY_M",
           "EXIT_M"]

Array = NDArray[np.float64]
DS_M = 0.1
ENTRY_M = 260.0
EXIT_M = 300.0
SMOOTH_M = 2.0
LEFT_RADIUS_M = 11.0
RIGHT_RADIUS_M = 7.5
U_APEX_M = 3.0            # a U-turn's half circle reaches this far past the centre
U_MIN_RADIUS_M = 2.5
#: heading of a vehicle that enters from a leg (coming from W means driving east)
HEADING_IN = {"W": 0.0, "S": np.pi / 2, "E": np.pi, "N": -np.pi / 2}
#: heading of a vehicle that leaves by a leg
HEADING_OUT = {"E": 0.0, "N": np.pi / 2, "W": np.pi, "S": -np.pi / 2}


@dataclass(frozen=True)
class Movement:
    """Enter from leg ``frm`` in lane ``lane_in``, leave by leg ``to`` in lane ``lane_out``."""

    frm: str
    to: str
    lane_in: int = 0
    lane_out: int = 0

    def __post_init__(self) -> None:
        if self.frm not in HEADING_IN or self.to not in HEADING_OUT:
            raise ConfigError(f"Movement {self.frm!r}->{self.to!r}: legs must be of "
                              f"{sorted(HEADING_IN)!r} (the same leg twice: a U-turn)")

    @property
    def name(self) -> str:
        return f"{self.frm}->{self.to}"


def heading_in(cfg: SceneConfig | None, leg: str) -> float:
    """Heading of a vehicle entering from ``leg`` (the north-south legs turn with the skew)."""
    if cfg is None or cfg.skew_deg == 0.0 or leg in "EW":
        return HEADING_IN[leg]
    return HEADING_IN[leg] + float(np.radians(cfg.skew_deg))


def heading_out(cfg: SceneConfig | None, leg: str) -> float:
    """Heading of a vehicle leaving by ``leg``."""
    if cfg is None or cfg.skew_deg == 0.0 or leg in "EW":
        return HEADING_OUT[leg]
    return HEADING_OUT[leg] + float(np.radians(cfg.skew_deg))


def turn_angle(m: Movement, cfg: SceneConfig | None = None) -> float:
    """Signed heading change of ``m`` in (-pi, pi] (> 0: left); pi for a U-turn."""
    if m.frm == m.to:
        return float(np.pi)
    return float(wrap_angle(heading_out(cfg, m.to) - heading_in(cfg, m.frm)))


def turn_kind(m: Movement, cfg: SceneConfig | None = None) -> str:
    """'straight', 'left', 'right' or 'u' (``frm == to``: a U-turn, leaving by the leg it
    entered from); ``cfg`` gives the site's leg directions (None: the perpendicular four-way)."""
    if m.frm == m.to:
        return "u"
    d = turn_angle(m, cfg)
    return "straight" if abs(d) < 1e-6 else ("left" if d > 0 else "right")


def _unit(a: float) -> Array:
    return np.array([np.cos(a), np.sin(a)])


def _right(a: float) -> Array:
    return np.array([np.sin(a), -np.cos(a)])


def _line(p0: Array, p1: Array) -> Array:
    n = max(2, int(np.ceil(np.linalg.norm(p1 - p0) / DS_M)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return p0 * (1 - t) + p1 * t


def _raw_polyline(cfg: SceneConfig, m: Movement, exit_m: float) -> Array:
    for leg in (m.frm, m.to):
        if leg not in cfg.legs:
            raise ConfigError(f"Movement {m.name}: leg {leg!r} does not exist at this site "
                              f"(legs {list(cfg.legs)!r})")
    h_in, h_out = heading_in(cfg, m.frm), heading_out(cfg, m.to)
    e_in = _right(h_in) * lane_offset_m(cfg, m.lane_in, m.frm)
    e_out = _right(h_out) * lane_offset_m(cfg, m.lane_out, m.to)
    kind = turn_kind(m, cfg)
    if kind == "straight":
        return _line(e_in - ENTRY_M * _unit(h_in), e_in + exit_m * _unit(h_in))
    if kind == "u":
        return _u_turn(e_in, e_out, h_in, exit_m)
    # corner point: intersection of the entry and exit lane lines
    A = np.column_stack([_unit(h_in), -_unit(h_out)])
    a, _ = np.linalg.solve(A, e_out - e_in)
    corner = e_in + a * _unit(h_in)
    r = LEFT_RADIUS_M if kind == "left" else RIGHT_RADIUS_M
    turn = turn_angle(m, cfg)
    if abs(abs(turn) - np.pi / 2) < 1e-9:          # perpendicular legs (the paper's site)
        t, sweep = r, (np.pi / 2 if kind == "left" else -np.pi / 2)
        n_arc = max(8, int(np.ceil(r * np.pi / 2 / DS_M)))
    else:                                          # skewed legs: shorter tangents, tighter arc
        tan_half = float(np.tan(abs(turn) / 2))
        # sharper than 90 degrees (an acute corner): a tighter arc keeps clear of the curb
        r = max(3.0, min(r, (a + cfg.stop_line_m + 1.0) / tan_half,
                         r * (np.pi / 2 / abs(turn)) ** 2))
        t, sweep = r * tan_half, turn
        n_arc = max(8, int(np.ceil(r * abs(turn) / DS_M)))
    p_in, p_out = corner - t * _unit(h_in), corner + t * _unit(h_out)
    normal = _unit(h_in + (np.pi / 2 if kind == "left" else -np.pi / 2))
    centre = p_in + r * normal
    a0 = np.arctan2(*(p_in - centre)[::-1])
    a1 = a0 + sweep
    ang = np.linspace(a0, a1, n_arc)
    arc = centre + r * np.column_stack([np.cos(ang), np.sin(ang)])
    start = e_in - ENTRY_M * _unit(h_in)
    end = e_out + exit_m * _unit(h_out)
    return np.concatenate([_line(start, p_in)[:-1], arc, _line(p_out, end)[1:]])


def _u_turn(e_in: Array, e_out: Array, h_in: float, exit_m: float) -> Array:
    """Entry lane line, a half circle to the left whose apex is ``U_APEX_M`` past the centre,
    exit lane line back out along the same leg."""
    fwd = _unit(h_in)
    left = -_right(h_in)
    r = float(np.dot(e_out - e_in, left)) / 2.0
    if r < U_MIN_RADIUS_M:
        raise ConfigError(f"U-turn radius {r:.2f} m (half the distance between the entry and "
                          f"exit lane centres); expected >= {U_MIN_RADIUS_M} m")
    p_in = e_in + (U_APEX_M - r) * fwd
    centre = p_in + r * left
    a0 = np.arctan2(*(p_in - centre)[::-1])
    ang = np.linspace(a0, a0 + np.pi, max(8, int(np.ceil(r * np.pi / DS_M))))
    arc = centre + r * np.column_stack([np.cos(ang), np.sin(ang)])
    p_out = arc[-1]
    return np.concatenate([_line(e_in - ENTRY_M * fwd, p_in)[:-1], arc,
                           _line(p_out, p_out - (exit_m + U_APEX_M) * fwd)[1:]])


def _resample(xy: Array) -> tuple[Array, Array]:
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    s_new = np.arange(0.0, s[-1], DS_M)
    return s_new, np.column_stack([np.interp(s_new, s, xy[:, 0]), np.interp(s_new, s, xy[:, 1])])


@dataclass(frozen=True, eq=False)
class Path:
    """A sampled path: ``s_m`` (N,), ``xy_m`` (N, 2), ``psi_rad`` (N,) unwrapped heading,
    ``kappa_per_m`` (N,) signed curvature; ``movement`` it realises."""

    movement: Movement
    s_m: Array
    xy_m: Array
    psi_rad: Array
    kappa_per_m: Array
    stop_s_m: float = field(default=float("nan"))   # arc length of the stop line crossing

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    def at(self, s: Array | float) -> tuple[Array, Array, Array, Array]:
        """(x, y, psi, kappa) at arc length(s) ``s`` (clamped to the path)."""
        s = np.asarray(s, dtype=np.float64)
        f = np.clip(s / DS_M, 0, len(self.s_m) - 1.000001)
        i = f.astype(np.int64)
        w = f - i
        return tuple(a[i] * (1 - w) + a[i + 1] * w for a in  # type: ignore[return-value]
                     (self.xy_m[:, 0], self.xy_m[:, 1], self.psi_rad, self.kappa_per_m))

    def project(self, xy: Array) -> tuple[int, float]:
        """(sample index, distance) of the path sample nearest to point ``xy`` (2,)."""
        d = np.hypot(self.xy_m[:, 0] - xy[0], self.xy_m[:, 1] - xy[1])
        i = int(np.argmin(d))
        return i, float(d[i])


def build_path(cfg: SceneConfig, m: Movement, offset_m: float = 0.0, sway_m: float = 0.0,
               sway_phase_rad: float = 0.0, exit_m: float = EXIT_M,
               lane_change: tuple[float, float, float] | None = None) -> Path:
    """The lane-following path of ``m`` with a lateral offset (to the left, metres), running
    ``ENTRY_M`` before the centre and ``exit_m`` after it.

    ``lane_change = (shift_m, end_s_m, length_m)``: the vehicle starts ``shift_m`` to the left
    of ``m.lane_in`` (one lane width: coming from the neighbouring lane) and moves over into it
    along a smooth S-curve that ends at arc length ``end_s_m`` (before the stop line)."""
    _, xy = _resample(_raw_polyline(cfg, m, exit_m))
    n_sig = SMOOTH_M / DS_M
    xy = np.column_stack([gaussian_filter1d(xy[:, k], n_sig, mode="nearest") for k in (0, 1)])
    s, xy = _resample(xy)
    t = np.gradient(xy, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    left = np.column_stack([-t[:, 1], t[:, 0]])
    off = offset_m + sway_m * np.sin(2 * np.pi * s / 70.0 + sway_phase_rad)
    if lane_change is not None:
        shift, end_s, length = lane_change
        if not 0.0 < length < end_s:
            raise ConfigError(f"lane_change {lane_change!r}: expected 0 < length_m < end_s_m")
        u = np.clip((s - (end_s - length)) / length, 0.0, 1.0)
        off = off + shift * (1.0 - u * u * (3.0 - 2.0 * u))
    s, xy = _resample(xy + left * off[:, None])
    d = np.gradient(xy, DS_M, axis=0)
    psi = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    kappa = gaussian_filter1d(np.gradient(psi, DS_M), 3.0, mode="nearest")
    h_in = heading_in(cfg, m.frm)
    stop_pt = (_right(h_in) * lane_offset_m(cfg, m.lane_in, m.frm)
               - (cfg.stop_line_m + 0.5) * _unit(h_in))
    i = int(np.argmin(np.hypot(xy[:, 0] - stop_pt[0], xy[:, 1] - stop_pt[1])))
    return Path(m, s, xy, psi, kappa, float(s[i]))
