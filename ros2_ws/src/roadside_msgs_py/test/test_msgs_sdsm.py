"""SDSM view: units, heading convention (CW from North vs our CCW from East), confidences."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from roadside_msgs_py import (
    Header,
    MessageError,
    ObjectClass,
    TrackStatus,
    VehicleState,
    VehicleStateArray,
)
from roadside_msgs_py.sdsm import (
    SDSM_RANGES,
    heading_confidence,
    heading_deg_to_yaw,
    position_confidence,
    speed_confidence,
    to_sdsm_dict,
    validate_sdsm,
    yaw_to_heading_deg,
)

STAMP_NS = 1_700_000_000_123_000_000  # 2023-11-14T22:13:20.123Z


def vehicle(**overrides: Any) -> VehicleState:
    values: dict[str, Any] = dict(
        track_id=70000, x_m=12.34, y_m=-5.0, yaw_rad=math.pi / 2, width_m=1.83, length_m=4.51,
        speed_mps=10.0, vx_mps=0.0, vy_mps=10.0, yaw_rate_rps=0.0, score=0.876, pos_std_m=0.3,
        vel_std_mps=0.2, age=9, status=TrackStatus.CONFIRMED)
    values.update(overrides)
    return VehicleState(**values)


def array(*vehicles: VehicleState) -> VehicleStateArray:
    return VehicleStateArray(Header(STAMP_NS, "intersection"), "site-a", "cam0", vehicles)


@pytest.mark.parametrize(
    ("yaw_rad", "heading_deg"),
    [(0.0, 90.0), (math.pi / 2, 0.0), (math.pi, 270.0), (-math.pi / 2, 180.0),
     (math.pi / 4, 45.0), (-3 * math.pi / 4, 225.0)],
)
def test_heading_is_clockwise_from_north(yaw_rad: float, heading_deg: float) -> None:
    assert yaw_to_heading_deg(yaw_rad) == pytest.approx(heading_deg, abs=1e-9)


@given(st.floats(-math.pi, math.pi))
def test_heading_inverse(yaw_rad: float) -> None:
    back = heading_deg_to_yaw(yaw_to_heading_deg(yaw_rad))
    assert -math.pi < back <= math.pi
    assert math.cos(back - yaw_rad) == pytest.approx(1.0, abs=1e-12)


def test_common_data_units() -> None:
    sdsm = to_sdsm_dict(array(vehicle()), 42.3, -83.7, ref_elevation_m=250.25, msg_count=5)
    json.dumps(sdsm)  # JSON-ready
    obj = sdsm["objects"][0]
    common = obj["detObjCommon"]
    assert common["objType"] == 1
    assert common["objTypeCfd"] == 88
    assert common["objectID"] == 70000 % 65536
    assert common["measurementTime"] == 0
    assert common["pos"] == {"offsetX": 123, "offsetY": -50}
    assert common["speed"] == 500
    assert common["heading"] == 0  # due North
    assert obj["detObjOptData"]["detVeh"] == {"size": {"width": 183, "length": 451},
                                              "vehicleClass": 10, "classConf": 88}
    assert sdsm["refPos"] == {"lat": 423000000, "long": -837000000, "elevation": 2502}
    assert sdsm["msgCnt"] == 5 and sdsm["equipmentType"] == 1 and len(sdsm["sourceID"]) == 8
    assert sdsm["sDSMTimeStamp"] == {"year": 2023, "month": 11, "day": 14, "hour": 22,
                                     "minute": 13, "second": 20123, "offset": 0}


def test_heading_units_east_and_west() -> None:
    sdsm = to_sdsm_dict(array(vehicle(track_id=1, yaw_rad=0.0), vehicle(track_id=2,
                                                                          yaw_rad=math.pi)), 0, 0)
    assert [o["detObjCommon"]["heading"] for o in sdsm["objects"]] == [7200, 21600]


def test_speed_caps_and_measurement_offset() -> None:
    sdsm = to_sdsm_dict(array(vehicle(speed_mps=200.0)), 0, 0,
                        sdsm_stamp_ns=STAMP_NS + 100_000_000)
    common = sdsm["objects"][0]["detObjCommon"]
    assert common["speed"] == 8190
    assert common["measurementTime"] == -100
    with pytest.raises(MessageError, match="sdsm_stamp_ns: .*expected <= 1500"):
        to_sdsm_dict(array(vehicle()), 0, 0, sdsm_stamp_ns=STAMP_NS + 2_000_000_000)


@pytest.mark.parametrize(
    ("std", "fn", "expected"),
    [
        (0.3, position_confidence, 9),     # 0.73 m (95 %) -> 1 m class
        (0.1, position_confidence, 10),    # 0.24 m -> 50 cm
        (0.003, position_confidence, 15),  # 7 mm -> 1 cm
        (300.0, position_confidence, 0),   # beyond 500 m -> unavailable
        (0.2, speed_confidence, 4),        # 0.39 m/s -> 1 m/s
        (0.04, speed_confidence, 5),       # 0.078 m/s -> 0.1 m/s
        (60.0, speed_confidence, 0),
        (1.0, heading_confidence, 2),      # 1.96 deg -> 5 deg
        (0.006, heading_confidence, 7),    # 0.0118 deg -> 0.0125 deg
        (0.004, heading_confidence, 6),    # 0.0078 deg -> 0.01 deg
    ],
)
def test_confidence_classes(std: float, fn: Any, expected: int) -> None:
    assert fn(std) == expected


def test_object_confidences_from_std() -> None:
    sdsm = to_sdsm_dict(array(vehicle(track_id=1), vehicle(track_id=2, speed_mps=0.3)), 0, 0)
    fast, slow = (o["detObjCommon"] for o in sdsm["objects"])
    assert fast["posConfidence"] == {"pos": 9, "elevation": 0}
    assert fast["speedConfidence"] == 4
    assert fast["headingConf"] == 2  # 0.2 / 10 rad = 1.15 deg -> 2.25 deg (95 %) -> 5 deg
    assert slow["headingConf"] == 0  # too slow for a velocity-derived heading
    fixed = to_sdsm_dict(array(vehicle(speed_mps=0.3)), 0, 0, heading_std_deg=0.4)
    assert fixed["objects"][0]["detObjCommon"]["headingConf"] == 3


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"ref_lat_deg": 91.0}, "ref_lat_deg: expected a latitude"),
        ({"ref_lon_deg": -181.0}, "ref_lon_deg: expected a longitude"),
        ({"msg_count": 128}, "msg_count: expected 0..127"),
        ({"source_id": b"abc"}, "source_id: expected 4 octets"),
    ],
)
def test_bad_arguments(kwargs: dict[str, Any], match: str) -> None:
    args: dict[str, Any] = {"ref_lat_deg": 42.0, "ref_lon_deg": -83.0}
    args.update(kwargs)
    with pytest.raises(MessageError, match=match):
        to_sdsm_dict(array(vehicle()), **args)


def test_offset_out_of_range_names_vehicle() -> None:
    far = array(vehicle(track_id=1), vehicle(track_id=2, x_m=4000.0))
    with pytest.raises(MessageError, match=r"vehicles\[1\]\.x_m: 4000.0 m is beyond"):
        to_sdsm_dict(far, 0, 0)


@pytest.mark.parametrize(
    ("object_class", "obj_type", "opt"),
    [
        ("car", 1, {"detVeh": {"size": {"width": 183, "length": 451}, "vehicleClass": 10,
                               "classConf": 88}}),
        ("truck", 1, {"detVeh": {"size": {"width": 183, "length": 451}, "vehicleClass": 25,
                                 "classConf": 88}}),
        ("motorcycle", 1, {"detVeh": {"size": {"width": 183, "length": 451},
                                      "vehicleClass": 40, "classConf": 88}}),
        ("bus", 1, {"detVeh": {"size": {"width": 183, "length": 451}, "vehicleClass": 50,
                               "classConf": 88}}),
        ("pedestrian", 2, {"detVRU": {"basicType": 1, "propulsion": {"human": 2}}}),
        ("bicycle", 2, {"detVRU": {"basicType": 2}}),
        ("unknown", 0, None),
    ],
)
def test_object_class_fills_obj_type_and_optional_data(object_class: str, obj_type: int,
                                                        opt: dict[str, Any] | None) -> None:
    obj = to_sdsm_dict(array(vehicle(object_class=object_class)), 42.3, -83.7)["objects"][0]
    assert obj["detObjCommon"]["objType"] == obj_type
    assert obj.get("detObjOptData") == opt


def test_every_class_validates_against_the_asn1_ranges() -> None:
    states = [vehicle(track_id=i, object_class=c, x_m=-3276.0 + i, speed_mps=170.0,
                      width_m=20.0, length_m=50.0, score=1.0)
              for i, c in enumerate(ObjectClass)]
    sdsm = to_sdsm_dict(array(*states), -89.9, 179.9, ref_elevation_m=-409.0, msg_count=127)
    validate_sdsm(sdsm)  # the extremes the mapping can write are in range
    covered = {path.split(".")[-1] for path, _, _ in SDSM_RANGES}
    assert {"basicType", "vehicleClass", "classConf", "objType", "offsetX"} <= covered


@pytest.mark.parametrize(
    ("mutate", "path"),
    [
        (lambda d: d["objects"][1]["detObjOptData"]["detVRU"].update(basicType=5),
         "objects[1].detObjOptData.detVRU.basicType"),
        (lambda d: d["objects"][0]["detObjOptData"]["detVeh"].update(vehicleClass=256),
         "objects[0].detObjOptData.detVeh.vehicleClass"),
        (lambda d: d["objects"][0]["detObjCommon"].update(objType=4),
         "objects[0].detObjCommon.objType"),
        (lambda d: d["objects"][1]["detObjCommon"].update(heading=28801),
         "objects[1].detObjCommon.heading"),
        (lambda d: d["objects"][1]["detObjOptData"]["detVRU"].update(radius=201),
         "objects[1].detObjOptData.detVRU.radius"),
        (lambda d: d["objects"][0]["detObjCommon"]["pos"].update(offsetY=1.5),
         "objects[0].detObjCommon.pos.offsetY"),
        (lambda d: d.update(msgCnt=128), "msgCnt"),
        (lambda d: d["refPos"].update(lat=900000002), "refPos.lat"),
    ],
)
def test_validate_sdsm_names_an_out_of_range_field(mutate: Any, path: str) -> None:
    sdsm = to_sdsm_dict(array(vehicle(track_id=1), vehicle(track_id=2, object_class="pedestrian")),
                        42.3, -83.7)
    mutate(sdsm)
    with pytest.raises(MessageError, match="ASN.1 range") as info:
        validate_sdsm(sdsm)
    assert info.value.path == path
