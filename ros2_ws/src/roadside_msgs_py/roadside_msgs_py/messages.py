"""Vehicle-state message types: frozen, validated dataclasses.

Conventions (the project's frame F, see docs/DESIGN.md):

- positions ``x_m``, ``y_m``: metres in the site frame (``header.frame_id``, normally
  ``intersection``): x East, y North, origin at the intersection centre, ground plane z = 0;
  the point is the centre of the vehicle's footprint.
- ``yaw_rad``: direction of the vehicle's *front* from +x (East), counter-clockwise, wrapped to
  (−π, π] (−π is accepted as the same heading).
- ``vx_mps``, ``vy_mps``: ground velocity in F; ``speed_mps`` its magnitude (≥ 0);
  ``yaw_rate_rps``: d(yaw)/dt, counter-clockwise positive.
- ``pos_std_m``: *isotropic-equivalent* 1-σ position uncertainty, ``sqrt(trace(P_xy) / 2)`` of the
  tracker's 2×2 position covariance (one number, so consumers need no matrix maths; the SDSM
  view turns it into a confidence class).
- ``vel_std_mps``: 1-σ uncertainty of ``speed_mps`` (the tracker propagates its velocity
  covariance through the Jacobian of |v|).
- ``age``: number of tracker frames since the track's birth, the birth frame counting as 1
  (frames, not seconds: the consumer has the stamps).
- ``score``: detection confidence in [0, 1] smoothed over the track's matched detections.
- ``status``: :class:`TrackStatus` — ``tentative`` (born, not yet confirmed), ``confirmed``
  (matched this frame, enough hits), ``coasting`` (confirmed earlier, not matched this frame: the
  state is a prediction).
- ``moving`` (optional, default ``True``; schema version 2): ``False`` while the tracker holds
  the vehicle *stopped* (a state with hysteresis, so a queue does not flicker): then
  ``speed_mps``, ``vx_mps``, ``vy_mps`` and ``yaw_rate_rps`` are exactly 0 and ``yaw_rad`` is
  the vehicle's standing orientation. A ``coasting`` status flags a state predicted without a
  detection this frame.
- ``lat_deg``, ``lon_deg`` (optional, both or neither; schema version 3): WGS84 degrees of
  (``x_m``, ``y_m``), present when the site calibration has a geodetic origin. The producer
  converts with ``rp.geometry.wgs84_from_enu`` (F is the local east-north tangent plane at that
  origin, heights 0), so they agree with the SDSM view's ``refPos`` + East/North offsets.
- ``object_class`` (optional, default ``car``; schema version 4): the road user's class,
  :class:`ObjectClass` — vehicles ``car``, ``truck``, ``bus``, ``motorcycle``; vulnerable road
  users (VRUs) ``bicycle``, ``pedestrian``; ``unknown``. A document of versions 1-3 carries
  only vehicles and reads as ``car`` (those producers did not tell car from truck). For a
  ``pedestrian`` ``yaw_rad`` is the walking direction (the last one while standing), not a
  footprint's axis, and ``width_m``/``length_m`` its nominal footprint.
  :func:`is_vehicle` / :func:`is_vru` split the classes.
- ``Header.stamp_ns``: integer nanoseconds (ROS time) at which every state in the array holds.

Every constructor validates its fields in ``__post_init__`` and raises :class:`MessageError`
(a ``ValueError``) whose ``path`` names the field, e.g. ``vehicles[2].yaw_rad``. Integers are
accepted for float fields and stored as ``float``; ``bool`` is never accepted as a number.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

__all__ = [
    "MessageError",
    "TrackStatus",
    "ObjectClass",
    "VEHICLE_CLASSES",
    "VRU_CLASSES",
    "is_vehicle",
    "is_vru",
    "Header",
    "VehicleState",
    "VehicleStateArray",
]


class MessageError(ValueError):
    """A message field (or its JSON encoding) is invalid; ``path`` names the field."""

    def __init__(self, path: str, problem: str) -> None:
        self.path = path
        self.problem = problem
        super().__init__(f"{path}: {problem}" if path else problem)

    def within(self, prefix: str) -> MessageError:
        """The same error with ``prefix`` prepended to its path (``vehicles[2]`` + ``yaw_rad``)."""
        if not self.path:
            path = prefix
        elif self.path.startswith("["):
            path = prefix + self.path
        else:
            path = f"{prefix}.{self.path}" if prefix else self.path
        return MessageError(path, self.problem)


class TrackStatus(enum.StrEnum):
    """Life-cycle state of a track (value = its JSON spelling)."""

    TENTATIVE = "tentative"
    CONFIRMED = "confirmed"
    COASTING = "coasting"


class ObjectClass(enum.StrEnum):
    """Class of a road user (value = its JSON spelling)."""

    CAR = "car"
    TRUCK = "truck"
    BUS = "bus"
    MOTORCYCLE = "motorcycle"
    BICYCLE = "bicycle"
    PEDESTRIAN = "pedestrian"
    UNKNOWN = "unknown"


#: motor vehicles (SDSM objType vehicle)
VEHICLE_CLASSES = frozenset({ObjectClass.CAR, ObjectClass.TRUCK, ObjectClass.BUS,
                             ObjectClass.MOTORCYCLE})
#: vulnerable road users (SDSM objType vru)
VRU_CLASSES = frozenset({ObjectClass.BICYCLE, ObjectClass.PEDESTRIAN})


def is_vehicle(object_class: str) -> bool:
    """True for a motor vehicle class (``car``, ``truck``, ``bus``, ``motorcycle``)."""
    return object_class in VEHICLE_CLASSES


def is_vru(object_class: str) -> bool:
    """True for a vulnerable road user class (``bicycle``, ``pedestrian``)."""
    return object_class in VRU_CLASSES


def _float_field(obj: object, name: str, *, minimum: float | None = None,
                 maximum: float | None = None) -> None:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MessageError(name, f"expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise MessageError(name, f"expected a finite number, got {value!r}")
    if minimum is not None and value < minimum:
        raise MessageError(name, f"expected >= {minimum!r}, got {value!r}")
    if maximum is not None and value > maximum:
        raise MessageError(name, f"expected <= {maximum!r}, got {value!r}")
    object.__setattr__(obj, name, value)


def _int_field(obj: object, name: str, *, minimum: int = 0) -> None:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, int):
        raise MessageError(name, f"expected an integer, got {value!r}")
    if value < minimum:
        raise MessageError(name, f"expected an integer >= {minimum}, got {value!r}")


def _str_field(obj: object, name: str) -> None:
    value = getattr(obj, name)
    if not isinstance(value, str) or not value:
        raise MessageError(name, f"expected a non-empty string, got {value!r}")
    try:
        value.encode("utf-8")
    except UnicodeEncodeError as err:
        raise MessageError(name, f"expected valid Unicode text, got {value!r}") from err


@dataclass(frozen=True)
class Header:
    """When (``stamp_ns``, integer ns) and in which frame (``frame_id``) the states hold."""

    stamp_ns: int
    frame_id: str

    def __post_init__(self) -> None:
        _int_field(self, "stamp_ns")
        _str_field(self, "frame_id")


@dataclass(frozen=True)
class VehicleState:
    """One tracked road user on the ground plane (conventions: module docstring).

    The name stays ``VehicleState`` for compatibility; ``object_class`` says what it is."""

    track_id: int
    x_m: float
    y_m: float
    yaw_rad: float
    width_m: float
    length_m: float
    speed_mps: float
    vx_mps: float
    vy_mps: float
    yaw_rate_rps: float
    score: float
    pos_std_m: float
    vel_std_mps: float
    age: int
    status: TrackStatus
    moving: bool = True
    lat_deg: float | None = None
    lon_deg: float | None = None
    object_class: ObjectClass = ObjectClass.CAR

    def __post_init__(self) -> None:
        _int_field(self, "track_id")
        if not isinstance(self.object_class, ObjectClass):
            if isinstance(self.object_class, str) and self.object_class in set(ObjectClass):
                object.__setattr__(self, "object_class", ObjectClass(self.object_class))
            else:
                allowed = [c.value for c in ObjectClass]
                raise MessageError("object_class", f"expected one of {allowed}, got "
                                                   f"{self.object_class!r}")
        if not isinstance(self.moving, bool):
            raise MessageError("moving", f"expected a bool, got {self.moving!r}")
        if (self.lat_deg is None) != (self.lon_deg is None):
            raise MessageError("lat_deg" if self.lat_deg is None else "lon_deg",
                               "give both lat_deg and lon_deg, or neither")
        if self.lat_deg is not None:
            _float_field(self, "lat_deg", minimum=-90.0, maximum=90.0)
            _float_field(self, "lon_deg", minimum=-180.0, maximum=180.0)
        for name in ("x_m", "y_m", "vx_mps", "vy_mps", "yaw_rate_rps"):
            _float_field(self, name)
        _float_field(self, "yaw_rad", minimum=-math.pi, maximum=math.pi)
        for name in ("width_m", "length_m", "speed_mps", "pos_std_m", "vel_std_mps"):
            _float_field(self, name, minimum=0.0)
        _float_field(self, "score", minimum=0.0, maximum=1.0)
        _int_field(self, "age", minimum=1)
        if not isinstance(self.status, TrackStatus):
            allowed = [s.value for s in TrackStatus]
            raise MessageError("status", f"expected a TrackStatus {allowed}, got {self.status!r}")


@dataclass(frozen=True)
class VehicleStateArray:
    """All vehicle states of one sensor at one instant; track ids are unique in ``vehicles``."""

    header: Header
    site_id: str
    sensor_id: str
    vehicles: tuple[VehicleState, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.header, Header):
            raise MessageError("header", f"expected a Header, got {self.header!r}")
        _str_field(self, "site_id")
        _str_field(self, "sensor_id")
        if isinstance(self.vehicles, list):
            object.__setattr__(self, "vehicles", tuple(self.vehicles))
        if not isinstance(self.vehicles, tuple):
            raise MessageError("vehicles", f"expected a tuple of VehicleState, got "
                                           f"{self.vehicles!r}")
        seen: dict[int, int] = {}
        for i, vehicle in enumerate(self.vehicles):
            if not isinstance(vehicle, VehicleState):
                raise MessageError(f"vehicles[{i}]", f"expected a VehicleState, got {vehicle!r}")
            if vehicle.track_id in seen:
                raise MessageError(f"vehicles[{i}].track_id",
                                   f"duplicate track_id {vehicle.track_id!r} (also at "
                                   f"vehicles[{seen[vehicle.track_id]}])")
            seen[vehicle.track_id] = i

    def to_json(self) -> str:
        """Compact versioned JSON (:func:`roadside_msgs_py.codec.to_json`)."""
        from .codec import to_json

        return to_json(self)

    @classmethod
    def from_json(cls, text: str | bytes) -> VehicleStateArray:
        """Strict parse (:func:`roadside_msgs_py.codec.from_json`); raises MessageError."""
        from .codec import from_json

        return from_json(text)
