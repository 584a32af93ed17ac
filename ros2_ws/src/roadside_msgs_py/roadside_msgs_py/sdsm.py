"""SAE J3224 Sensor Data Sharing Message (SDSM) view of a :class:`VehicleStateArray`.

:func:`to_sdsm_dict` returns a JSON-ready dict shaped like the SDSM ASN.1 (field names as in the
ASN.1: ``msgCnt``, ``sourceID``, ``sDSMTimeStamp``, ``refPos``, ``objects[].detObjCommon``,
``objects[].detObjOptData.detVeh``). Enumerated values are written as their integer values (as
CARMA Streets' SDSM JSON does), OCTET STRINGs as hex text. It is *not* a UPER encoder. The field
names and units follow the public J3224 / J2735 ASN.1 (cross-checked against the open-source
CARMA Streets SDSM structures); J3224 itself is not freely published, so check against the
standard before certification.

Per-object mapping (our field -> SDSM ``DetectedObjectCommonData`` / ``DetectedVehicleData``):

===================  ==========================  ============================================
ours                 SDSM field                  conversion
===================  ==========================  ============================================
object_class         objType                     car/truck/bus/motorcycle 1 = vehicle,
                                                 bicycle/pedestrian 2 = vru, unknown 0
score [0, 1]         objTypeCfd (0..101)         round(100 * score), clipped to 0..100
track_id             objectID (0..65535)         track_id mod 65536
header.stamp_ns      measurementTime (ms)        (stamp_ns - SDSM time stamp) / 1e6, |.| <= 1500
(none)               timeConfidence              0 = unavailable
x_m, y_m             pos.offsetX/offsetY         East/North offset from refPos in 0.1 m units,
                                                 |.| <= 32767 (the refPos is F's origin: give
                                                 the calibration's geodetic origin, then refPos
                                                 + offsets is the lat_deg / lon_deg the
                                                 producer wrote, one tangent-plane conversion)
pos_std_m            posConfidence.pos           smallest class >= 2.4477 * pos_std_m (95 %
                                                 radius of an isotropic 2-D Gaussian); classes
                                                 1 = 500 m ... 15 = 1 cm; 0 if > 500 m
(ground plane)       posConfidence.elevation     0 = unavailable
speed_mps            speed (0.02 m/s units)      round(speed / 0.02), 8190 caps >= 163.8 m/s;
                                                 moving = false (stopped): speed 0
vel_std_mps          speedConfidence             smallest class >= 1.96 * vel_std_mps;
                                                 1 = 100 m/s ... 7 = 0.01 m/s; 0 if > 100 m/s
yaw_rad              heading (0.0125 deg)        heading_deg = (90 - deg(yaw_rad)) mod 360,
                                                 clockwise from North; units mod 28800
vel_std / speed      headingConf                 sigma_psi ~ vel_std_mps / speed_mps (velocity
                                                 direction), class >= 1.96 sigma_psi in degrees:
                                                 1 = 10 deg, 2 = 5, 3 = 1, 4 = 0.1, 5 = 0.05,
                                                 6 = 0.01, 7 = 0.0125; 0 below min speed
                                                 and for a stopped vehicle (moving = false)
width_m, length_m    detVeh.size.width/length    centimetres, clipped to 1023 / 4095
                                                 (vehicles only)
object_class         detVeh.vehicleClass         J2735 BasicVehicleClass, the "TypeUnknown"
                                                 value of each family: car 10 (passenger),
                                                 truck 25, motorcycle 40, bus 50 (transit)
score                detVeh.classConf (0..101)   round(100 * score), clipped to 0..100
object_class         detVRU.basicType            J2735 PersonalDeviceUserType: pedestrian 1
                                                 (aPEDESTRIAN), bicycle 2 (aPEDALCYCLIST)
object_class         detVRU.propulsion           pedestrian: {"human": 2} (HumanPropelledType
                                                 onFoot); left out for a cyclist (human or
                                                 motor is not observed)
(none)               detVRU.attachment, radius   left out (not observed)
===================  ==========================  ============================================

``unknown`` objects carry no ``detObjOptData`` (the CHOICE has no member for them). Every
integer is checked against its ASN.1 range (:data:`SDSM_RANGES`, :func:`validate_sdsm`) before
the dict is returned, so a value out of range raises :class:`MessageError` naming the field.

Message-level fields: ``msgCnt`` (0..127, caller's counter), ``sourceID`` (4 octets; default the
CRC-32 of ``site_id/sensor_id``), ``equipmentType`` 1 = rsu, ``sDSMTimeStamp`` (DDateTime, UTC,
``second`` in milliseconds of the minute), ``refPos`` (lat/long in 1e-7 degrees, optional
``elevation`` in 0.1 m), ``refPosXYConf`` (semiMajor/semiMinor/orientation unavailable: 255, 255,
65535). yaw_rate, vx/vy, age and status have no SDSM per-object field here.
"""

from __future__ import annotations

import math
import zlib
from datetime import UTC, datetime
from typing import Any

from .messages import MessageError, ObjectClass, VehicleState, VehicleStateArray, is_vru

__all__ = [
    "OBJ_TYPE_UNKNOWN",
    "OBJ_TYPE_VEHICLE",
    "OBJ_TYPE_VRU",
    "BASIC_VEHICLE_CLASS",
    "PERSONAL_DEVICE_USER_TYPE",
    "SDSM_RANGES",
    "validate_sdsm",
    "EQUIPMENT_TYPE_RSU",
    "yaw_to_heading_deg",
    "heading_deg_to_yaw",
    "position_confidence",
    "speed_confidence",
    "heading_confidence",
    "to_sdsm_dict",
]

OBJ_TYPE_UNKNOWN = 0  # J3224 ObjectType: unknown (0), vehicle (1), vru (2), animal (3)
OBJ_TYPE_VEHICLE = 1
OBJ_TYPE_VRU = 2
#: J2735 BasicVehicleClass: the default ("TypeUnknown") member of each family
BASIC_VEHICLE_CLASS = {ObjectClass.CAR: 10, ObjectClass.TRUCK: 25,
                       ObjectClass.MOTORCYCLE: 40, ObjectClass.BUS: 50}
#: J2735 PersonalDeviceUserType: unavailable (0), aPEDESTRIAN (1), aPEDALCYCLIST (2), ...
PERSONAL_DEVICE_USER_TYPE = {ObjectClass.PEDESTRIAN: 1, ObjectClass.BICYCLE: 2}
_HUMAN_PROPELLED_ON_FOOT = 2  # J2735 HumanPropelledType: unavailable 0, otherTypes 1, onFoot 2

#: (dotted path with [] for list items, minimum, maximum) of every integer the view writes,
#: from the public J3224 / J2735 ASN.1
SDSM_RANGES: tuple[tuple[str, int, int], ...] = (
    ("msgCnt", 0, 127),
    ("equipmentType", 0, 3),
    ("sDSMTimeStamp.year", 0, 4095),
    ("sDSMTimeStamp.month", 0, 12),
    ("sDSMTimeStamp.day", 0, 31),
    ("sDSMTimeStamp.hour", 0, 31),
    ("sDSMTimeStamp.minute", 0, 60),
    ("sDSMTimeStamp.second", 0, 65535),
    ("sDSMTimeStamp.offset", -840, 840),
    ("refPos.lat", -900000000, 900000001),
    ("refPos.long", -1799999999, 1800000001),
    ("refPos.elevation", -4096, 61439),
    ("refPosXYConf.semiMajor", 0, 255),
    ("refPosXYConf.semiMinor", 0, 255),
    ("refPosXYConf.orientation", 0, 65535),
    ("objects[].detObjCommon.objType", 0, 3),
    ("objects[].detObjCommon.objTypeCfd", 0, 101),
    ("objects[].detObjCommon.objectID", 0, 65535),
    ("objects[].detObjCommon.measurementTime", -1500, 1500),
    ("objects[].detObjCommon.timeConfidence", 0, 39),
    ("objects[].detObjCommon.pos.offsetX", -32767, 32767),
    ("objects[].detObjCommon.pos.offsetY", -32767, 32767),
    ("objects[].detObjCommon.posConfidence.pos", 0, 15),
    ("objects[].detObjCommon.posConfidence.elevation", 0, 15),
    ("objects[].detObjCommon.speed", 0, 8191),
    ("objects[].detObjCommon.speedConfidence", 0, 7),
    ("objects[].detObjCommon.heading", 0, 28800),
    ("objects[].detObjCommon.headingConf", 0, 7),
    ("objects[].detObjOptData.detVeh.size.width", 0, 1023),
    ("objects[].detObjOptData.detVeh.size.length", 0, 4095),
    ("objects[].detObjOptData.detVeh.vehicleClass", 0, 255),
    ("objects[].detObjOptData.detVeh.classConf", 0, 101),
    ("objects[].detObjOptData.detVRU.basicType", 0, 4),
    ("objects[].detObjOptData.detVRU.propulsion.human", 0, 5),
    ("objects[].detObjOptData.detVRU.attachment", 0, 6),
    ("objects[].detObjOptData.detVRU.radius", 0, 200),
)
EQUIPMENT_TYPE_RSU = 1
K95_1D = 1.96  # 95 % two-sided bound of a 1-D Gaussian, in sigmas
K95_2D = math.sqrt(-2.0 * math.log(0.05))  # 2.4477: 95 % radius of an isotropic 2-D Gaussian

# (class value, bound) from coarse to fine; a value is the finest class whose bound >= ours.
_POS_CLASSES_M = ((1, 500.0), (2, 200.0), (3, 100.0), (4, 50.0), (5, 20.0), (6, 10.0),
                  (7, 5.0), (8, 2.0), (9, 1.0), (10, 0.5), (11, 0.2), (12, 0.1), (13, 0.05),
                  (14, 0.02), (15, 0.01))
_SPEED_CLASSES_MPS = ((1, 100.0), (2, 10.0), (3, 5.0), (4, 1.0), (5, 0.1), (6, 0.05), (7, 0.01))
# J2735 HeadingConfidence: 7 (0.0125 deg) is coarser than 6 (0.01 deg); sorted by bound here.
_HEADING_CLASSES_DEG = ((1, 10.0), (2, 5.0), (3, 1.0), (4, 0.1), (5, 0.05), (7, 0.0125),
                        (6, 0.01))

_OFFSET_MAX = 32767  # ObjectDistance, 0.1 m
_SPEED_CAP = 8190  # Speed: 8190 means >= 163.8 m/s, 8191 unavailable
_HEADING_UNITS = 28800  # Heading: 0..28799 in 0.0125 deg, 28800 unavailable
_MEAS_TIME_MAX_MS = 1500


def yaw_to_heading_deg(yaw_rad: float) -> float:
    """Our yaw (CCW from East, rad) -> SDSM heading (clockwise from North, deg, [0, 360))."""
    return (90.0 - math.degrees(yaw_rad)) % 360.0


def heading_deg_to_yaw(heading_deg: float) -> float:
    """Inverse of :func:`yaw_to_heading_deg`, yaw in (−π, π].

    (This package is stdlib-only, so it cannot use ``rp.geometry.wrap_angle``.)
    """
    yaw = math.radians(90.0 - heading_deg)
    return yaw - 2.0 * math.pi * math.ceil((yaw - math.pi) / (2.0 * math.pi))


def _classify(bound: float, classes: tuple[tuple[int, float], ...]) -> int:
    best = 0  # unavailable: coarser than the coarsest class
    for value, limit in classes:
        if bound <= limit:
            best = value
        else:
            break
    return best


def position_confidence(pos_std_m: float) -> int:
    """J2735 PositionConfidence class (0..15) for an isotropic 1-σ position error."""
    return _classify(K95_2D * pos_std_m, _POS_CLASSES_M)


def speed_confidence(speed_std_mps: float) -> int:
    """J2735 SpeedConfidence class (0..7) for a 1-σ speed error."""
    return _classify(K95_1D * speed_std_mps, _SPEED_CLASSES_MPS)


def heading_confidence(heading_std_deg: float) -> int:
    """J2735 HeadingConfidence class (0..7) for a 1-σ heading error in degrees."""
    return _classify(K95_1D * heading_std_deg, _HEADING_CLASSES_DEG)


def _ddatetime(stamp_ns: int) -> dict[str, int]:
    seconds, rest_ns = divmod(stamp_ns, 1_000_000_000)
    t = datetime.fromtimestamp(seconds, tz=UTC)
    return {"year": t.year, "month": t.month, "day": t.day, "hour": t.hour, "minute": t.minute,
            "second": t.second * 1000 + rest_ns // 1_000_000, "offset": 0}


def _offset(value_m: float, path: str) -> int:
    units = round(value_m * 10.0)
    if abs(units) > _OFFSET_MAX:
        raise MessageError(path, f"{value_m!r} m is beyond the SDSM offset range "
                                 f"(|offset| <= {_OFFSET_MAX / 10} m from refPos)")
    return units


def _heading_conf(v: VehicleState, heading_std_deg: float | None, min_speed_mps: float) -> int:
    if heading_std_deg is not None:
        return heading_confidence(heading_std_deg)
    if not v.moving or v.speed_mps < min_speed_mps:
        return 0
    return heading_confidence(math.degrees(v.vel_std_mps / v.speed_mps))


def _obj_type(v: VehicleState) -> int:
    if v.object_class == ObjectClass.UNKNOWN:
        return OBJ_TYPE_UNKNOWN
    return OBJ_TYPE_VRU if is_vru(v.object_class) else OBJ_TYPE_VEHICLE


def _optional_data(v: VehicleState, confidence: int) -> dict[str, Any] | None:
    if v.object_class in BASIC_VEHICLE_CLASS:
        size = {"width": min(1023, round(v.width_m * 100.0)),
                "length": min(4095, round(v.length_m * 100.0))}
        return {"detVeh": {"size": size, "vehicleClass": BASIC_VEHICLE_CLASS[v.object_class],
                           "classConf": confidence}}
    if v.object_class in PERSONAL_DEVICE_USER_TYPE:
        vru: dict[str, Any] = {"basicType": PERSONAL_DEVICE_USER_TYPE[v.object_class]}
        if v.object_class == ObjectClass.PEDESTRIAN:
            vru["propulsion"] = {"human": _HUMAN_PROPELLED_ON_FOOT}
        return {"detVRU": vru}
    return None


def _object(v: VehicleState, i: int, meas_ms: int, heading_std_deg: float | None,
            min_speed_mps: float) -> dict[str, Any]:
    heading = round(yaw_to_heading_deg(v.yaw_rad) / 0.0125) % _HEADING_UNITS
    confidence = min(100, max(0, round(100.0 * v.score)))
    common = {
        "objType": _obj_type(v),
        "objTypeCfd": confidence,
        "objectID": v.track_id % 65536,
        "measurementTime": meas_ms,
        "timeConfidence": 0,
        "pos": {"offsetX": _offset(v.x_m, f"vehicles[{i}].x_m"),
                "offsetY": _offset(v.y_m, f"vehicles[{i}].y_m")},
        "posConfidence": {"pos": position_confidence(v.pos_std_m), "elevation": 0},
        "speed": min(_SPEED_CAP, round(v.speed_mps / 0.02)),
        "speedConfidence": speed_confidence(v.vel_std_mps),
        "heading": heading,
        "headingConf": _heading_conf(v, heading_std_deg, min_speed_mps),
    }
    out: dict[str, Any] = {"detObjCommon": common}
    optional = _optional_data(v, confidence)
    if optional is not None:
        out["detObjOptData"] = optional
    return out


def _values_at(doc: Any, parts: list[str], path: str) -> list[tuple[str, Any]]:
    """Every (concrete path, value) that the dotted ``parts`` (``[]``: each item) reach."""
    if not parts:
        return [(path, doc)]
    head, rest = parts[0], parts[1:]
    list_item = head.endswith("[]")
    key = head[:-2] if list_item else head
    if not isinstance(doc, dict) or key not in doc:
        return []
    where = f"{path}.{key}" if path else key
    if not list_item:
        return _values_at(doc[key], rest, where)
    out: list[tuple[str, Any]] = []
    for k, item in enumerate(doc[key]):
        out += _values_at(item, rest, f"{where}[{k}]")
    return out


def validate_sdsm(sdsm: dict[str, Any]) -> None:
    """Check every integer of an SDSM-shaped dict against :data:`SDSM_RANGES` (ASN.1 ranges).

    Raises :class:`MessageError` naming the first field that is not an integer in its range
    (e.g. ``objects[3].detObjOptData.detVRU.basicType``)."""
    for dotted, lo, hi in SDSM_RANGES:
        for where, value in _values_at(sdsm, dotted.split("."), ""):
            if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                raise MessageError(where, f"expected an integer in {lo}..{hi} (ASN.1 range), "
                                          f"got {value!r}")


def _check_ref(ref_lat_deg: float, ref_lon_deg: float) -> None:
    if not (isinstance(ref_lat_deg, (int, float)) and -90.0 <= ref_lat_deg <= 90.0):
        raise MessageError("ref_lat_deg", f"expected a latitude in [-90, 90], got "
                                          f"{ref_lat_deg!r}")
    if not (isinstance(ref_lon_deg, (int, float)) and -180.0 <= ref_lon_deg <= 180.0):
        raise MessageError("ref_lon_deg", f"expected a longitude in [-180, 180], got "
                                          f"{ref_lon_deg!r}")


def to_sdsm_dict(array: VehicleStateArray, ref_lat_deg: float, ref_lon_deg: float, *,
                 ref_elevation_m: float | None = None, sdsm_stamp_ns: int | None = None,
                 msg_count: int = 0, source_id: bytes | None = None,
                 heading_std_deg: float | None = None,
                 min_speed_for_heading_mps: float = 1.0) -> dict[str, Any]:
    """SDSM-shaped dict of ``array`` with refPos = the WGS84 position of F's origin.

    ``sdsm_stamp_ns`` (default: ``array.header.stamp_ns``) is the message time; each object's
    ``measurementTime`` is the state stamp relative to it (at most ±1.5 s). ``heading_std_deg``
    overrides the velocity-derived heading uncertainty for every vehicle; without it vehicles
    slower than ``min_speed_for_heading_mps`` get headingConf 0 (unavailable).
    """
    _check_ref(ref_lat_deg, ref_lon_deg)
    if not 0 <= msg_count <= 127:
        raise MessageError("msg_count", f"expected 0..127, got {msg_count!r}")
    if source_id is None:
        crc = zlib.crc32(f"{array.site_id}/{array.sensor_id}".encode())
        source_id = crc.to_bytes(4, "big")
    if len(source_id) != 4:
        raise MessageError("source_id", f"expected 4 octets (TemporaryID), got {source_id!r}")
    stamp_ns = array.header.stamp_ns if sdsm_stamp_ns is None else sdsm_stamp_ns
    meas_ms = round((array.header.stamp_ns - stamp_ns) / 1e6)
    if abs(meas_ms) > _MEAS_TIME_MAX_MS:
        raise MessageError("sdsm_stamp_ns", f"state stamp {array.header.stamp_ns!r} is "
                                            f"{meas_ms} ms from {stamp_ns!r}; expected <= 1500")
    ref_pos: dict[str, int] = {"lat": round(ref_lat_deg * 1e7), "long": round(ref_lon_deg * 1e7)}
    if ref_elevation_m is not None:
        ref_pos["elevation"] = round(ref_elevation_m * 10.0)
    objects = [_object(v, i, meas_ms, heading_std_deg, min_speed_for_heading_mps)
               for i, v in enumerate(array.vehicles)]
    sdsm = {
        "msgCnt": msg_count,
        "sourceID": source_id.hex(),
        "equipmentType": EQUIPMENT_TYPE_RSU,
        "sDSMTimeStamp": _ddatetime(stamp_ns),
        "refPos": ref_pos,
        "refPosXYConf": {"semiMajor": 255, "semiMinor": 255, "orientation": 65535},
        "objects": objects,
    }
    validate_sdsm(sdsm)
    return sdsm
