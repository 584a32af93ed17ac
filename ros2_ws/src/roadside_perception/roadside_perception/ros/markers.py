"""``VehicleStateArray`` -> ``visualization_msgs/MarkerArray`` for RViz.

Per road user (marker ``id`` = ``track_id`` in every namespace), coloured by its
``object_class`` (:data:`CLASS_COLORS`: vehicles in blues/purples, a cyclist orange, a
pedestrian red-orange, unknown grey; pedestrians' footprints are drawn at least 0.6 m):
- ns ``footprint``: closed LINE_STRIP of the footprint on z = 0.05 m (style ``line_strip``), or
  ns ``box``: a CUBE of length x width x ``height_m`` (style ``cube``);
- ns ``id``: TEXT_VIEW_FACING "<track_id> <class> <speed> m/s" above it;
- ns ``velocity``: ARROW from the centre along (vx, vy) * 1 s (omitted below 0.05 m/s).

Vanished tracks: when a track id published last time is missing now, the array starts with one
DELETEALL marker (ns "") and then re-adds every current vehicle, so nothing stale stays on screen
while unchanged frames need no delete. ``lifetime_s`` > 0 makes RViz expire markers of a node
that stopped publishing. Footprint corners come from ``rp.geometry.footprint_corners``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from ..errors import ConfigError
from ..geometry import footprint_corners
from .conversions import make_header, yaw_to_quaternion

MARKER_STYLES = ("line_strip", "cube")
_MIN_ARROW_SPEED_MPS = 0.05
_FOOTPRINT_Z_M = 0.05
_TEXT_HEIGHT_M = 1.2
# one colour per class (Okabe-Ito palette, colour-blind safe); VRUs in the warm colours
CLASS_COLORS: dict[str, tuple[float, float, float]] = {
    "car": (0.34, 0.71, 0.91), "truck": (0.0, 0.45, 0.70), "bus": (0.0, 0.62, 0.45),
    "motorcycle": (0.80, 0.47, 0.65), "bicycle": (0.90, 0.62, 0.0),
    "pedestrian": (0.84, 0.37, 0.0), "unknown": (0.6, 0.6, 0.6)}
_MIN_VRU_DRAW_M = 0.6


@dataclass(frozen=True)
class MarkerStyle:
    """How vehicles are drawn; ``style`` in :data:`MARKER_STYLES`."""

    style: str = "line_strip"
    height_m: float = 1.5
    lifetime_s: float = 1.0

    def __post_init__(self) -> None:
        if self.style not in MARKER_STYLES:
            raise ConfigError(f"marker_style {self.style!r} is not one of {list(MARKER_STYLES)}")
        if not self.height_m > 0:
            raise ConfigError(f"vehicle_height_m {self.height_m!r} must be > 0")
        if not self.lifetime_s >= 0:
            raise ConfigError(f"marker_lifetime_s {self.lifetime_s!r} must be >= 0 (0: forever)")


class MarkerBuilder:
    """Stateful: remembers the ids it drew last so vanished tracks trigger a DELETEALL."""

    def __init__(self, style: MarkerStyle) -> None:
        self._style = style
        self._last_ids: frozenset[int] = frozenset()

    def build(self, states: object, frame_id: str, stamp_ns: int) -> MarkerArray:
        vehicles = list(getattr(states, "vehicles", ()))
        ids = frozenset(int(v.track_id) for v in vehicles)
        header = make_header(stamp_ns, frame_id)
        markers: list[Marker] = []
        if self._last_ids - ids:
            markers.append(Marker(header=header, ns="", id=0, action=Marker.DELETEALL))
        for vehicle in vehicles:
            markers.extend(self._vehicle_markers(vehicle, header))
        self._last_ids = ids
        return MarkerArray(markers=markers)

    def _vehicle_markers(self, v: object, header: Header) -> Iterable[Marker]:
        color = class_color(str(getattr(v, "object_class", "car")))
        if self._style.style == "cube":
            yield self._cube(v, header, color)
        else:
            yield self._footprint(v, header, color)
        yield self._text(v, header)
        if math.hypot(v.vx_mps, v.vy_mps) >= _MIN_ARROW_SPEED_MPS:
            yield self._arrow(v, header, color)

    def _base(self, ns: str, v: object, header: Header, kind: int) -> Marker:
        lifetime = Duration(sec=int(self._style.lifetime_s),
                            nanosec=int(round((self._style.lifetime_s % 1.0) * 1e9)))
        m = Marker(header=header, ns=ns, id=int(v.track_id), type=kind, action=Marker.ADD,
                   lifetime=lifetime, frame_locked=False)
        m.pose.orientation.w = 1.0
        return m

    def _footprint(self, v: object, header: Header, color: ColorRGBA) -> Marker:
        m = self._base("footprint", v, header, Marker.LINE_STRIP)
        w, ln = float(v.width_m), float(v.length_m)
        if getattr(v, "object_class", "car") == "pedestrian":
            w, ln = max(w, _MIN_VRU_DRAW_M), max(ln, _MIN_VRU_DRAW_M)
        corners = np.asarray(footprint_corners(v.x_m, v.y_m, v.yaw_rad, w, ln))
        closed = np.vstack([corners, corners[:1]])
        m.points = [Point(x=float(x), y=float(y), z=_FOOTPRINT_Z_M) for x, y in closed]
        m.scale.x = 0.15                                   # line width
        m.color = color
        return m

    def _cube(self, v: object, header: Header, color: ColorRGBA) -> Marker:
        m = self._base("box", v, header, Marker.CUBE)
        m.pose.position.x, m.pose.position.y = float(v.x_m), float(v.y_m)
        m.pose.position.z = 0.5 * self._style.height_m
        m.pose.orientation = yaw_to_quaternion(v.yaw_rad)
        m.scale.x, m.scale.y = float(v.length_m), float(v.width_m)   # x = vehicle front axis
        m.scale.z = self._style.height_m
        m.color = ColorRGBA(r=color.r, g=color.g, b=color.b, a=0.6)
        return m

    def _text(self, v: object, header: Header) -> Marker:
        m = self._base("id", v, header, Marker.TEXT_VIEW_FACING)
        m.pose.position.x, m.pose.position.y = float(v.x_m), float(v.y_m)
        m.pose.position.z = self._style.height_m + 1.0
        m.scale.z = _TEXT_HEIGHT_M
        m.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
        m.text = (f"{int(v.track_id)} {getattr(v, 'object_class', 'car')} "
                  f"{float(v.speed_mps):.1f} m/s")
        return m

    def _arrow(self, v: object, header: Header, color: ColorRGBA) -> Marker:
        m = self._base("velocity", v, header, Marker.ARROW)
        z = 0.5 * self._style.height_m
        m.points = [Point(x=float(v.x_m), y=float(v.y_m), z=z),
                    Point(x=float(v.x_m + v.vx_mps), y=float(v.y_m + v.vy_mps), z=z)]
        m.scale.x, m.scale.y, m.scale.z = 0.2, 0.4, 0.4   # shaft, head diameter, head length
        m.color = color
        return m


def class_color(object_class: str) -> ColorRGBA:
    """The marker colour of a class (:data:`CLASS_COLORS`; unknown names: grey)."""
    r, g, b = CLASS_COLORS.get(object_class, CLASS_COLORS["unknown"])
    return ColorRGBA(r=r, g=g, b=b, a=1.0)
