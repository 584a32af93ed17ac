"""roadside_msgs_py JSON: round trips (incl. hypothesis), strict parsing, the shipped schema."""

from __future__ import annotations

import copy
import json
import math
from dataclasses import MISSING, fields, replace
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jsonschema import Draft202012Validator
from roadside_msgs_py import (
    SCHEMA_NAME,
    Header,
    MessageError,
    ObjectClass,
    TrackStatus,
    VehicleState,
    VehicleStateArray,
    from_dict,
    from_json,
    is_vehicle,
    is_vru,
    load_schema,
    to_dict,
    to_json,
)

# ---- the shipped schema, checked by jsonschema (Draft 2020-12, as the schema declares) ------

def validate(inst: Any, schema: dict[str, Any]) -> list[str]:
    """``"<json path>: <failed keyword>"`` for every error of ``inst`` against ``schema``."""
    validator = Draft202012Validator(schema)
    return sorted(f"{e.json_path}: {e.validator}" for e in validator.iter_errors(inst))


def test_shipped_schema_is_a_valid_draft_2020_12_schema() -> None:
    schema = load_schema()
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    Draft202012Validator.check_schema(schema)


# ---- strategies ---------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
nonneg = st.floats(min_value=0.0, max_value=1e6, allow_nan=False)
ids = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), min_size=1, max_size=12)

states = st.builds(
    VehicleState,
    track_id=st.integers(0, 2**63), x_m=finite, y_m=finite,
    yaw_rad=st.floats(-math.pi, math.pi), width_m=nonneg, length_m=nonneg, speed_mps=nonneg,
    vx_mps=finite, vy_mps=finite, yaw_rate_rps=finite, score=st.floats(0.0, 1.0),
    pos_std_m=nonneg, vel_std_mps=nonneg, age=st.integers(1, 10**9),
    status=st.sampled_from(TrackStatus), moving=st.booleans(),
    object_class=st.sampled_from(ObjectClass),
).flatmap(lambda v: st.one_of(
    st.just(v),
    st.builds(lambda lat, lon: replace(v, lat_deg=lat, lon_deg=lon),
              st.floats(-90.0, 90.0), st.floats(-180.0, 180.0))))
arrays = st.builds(
    VehicleStateArray,
    header=st.builds(Header, stamp_ns=st.integers(0, 2**63), frame_id=ids),
    site_id=ids, sensor_id=ids,
    vehicles=st.lists(states, max_size=5, unique_by=lambda v: v.track_id).map(tuple),
)


def sample_array() -> VehicleStateArray:
    v = [VehicleState(i, 1.0 * i, -2.5, 0.1 * i, 1.8, 4.4, 3.0, 3.0, 0.0, 0.01, 0.8, 0.25, 0.2,
                      3 + i, TrackStatus.CONFIRMED) for i in range(3)]
    return VehicleStateArray(Header(1_700_000_000_123_456_789, "intersection"), "site-a", "cam0",
                             tuple(v))


# ---- round trips ----------------------------------------------------------------------------

@settings(max_examples=150, deadline=None)
@given(arrays)
def test_round_trip_property(array: VehicleStateArray) -> None:
    text = to_json(array)
    assert from_json(text) == array
    assert from_json(text.encode("utf-8")) == array
    assert VehicleStateArray.from_json(array.to_json()) == array


@settings(max_examples=100, deadline=None)
@given(arrays)
def test_output_validates_against_shipped_schema(array: VehicleStateArray) -> None:
    schema = load_schema()
    assert validate(json.loads(to_json(array)), schema) == []


def test_output_is_compact_and_versioned() -> None:
    text = to_json(sample_array())
    assert " " not in text and "\n" not in text
    doc = json.loads(text)
    assert doc["schema"] == SCHEMA_NAME and doc["version"] == 4
    assert "lat_deg" not in doc["vehicles"][0]   # optional fields without a value: left out
    assert list(doc) == ["schema", "version", "header", "site_id", "sensor_id", "vehicles"]
    assert doc["header"]["stamp_ns"] == 1_700_000_000_123_456_789


def test_schema_matches_dataclasses() -> None:
    """The shipped schema names exactly the dataclass fields (catches drift either way)."""
    schema = load_schema()
    veh = schema["$defs"]["VehicleState"]
    names = [f.name for f in fields(VehicleState)]
    required = [f.name for f in fields(VehicleState) if f.default is MISSING]
    assert list(veh["properties"]) == names and veh["required"] == required
    assert required != names  # optional fields (moving) exist and are not required
    assert veh["properties"]["status"]["enum"] == [s.value for s in TrackStatus]
    hdr = schema["$defs"]["Header"]
    assert hdr["required"] == [f.name for f in fields(Header)]


def test_schema_rejects_bad_documents() -> None:
    """The schema check can fail (so the schema test means something)."""
    schema = load_schema()
    doc = to_dict(sample_array())
    bad = copy.deepcopy(doc)
    bad["vehicles"][1]["width_m"] = -1.0
    bad["vehicles"][0]["extra"] = 1
    bad["vehicles"][2]["moving"] = 1
    bad["header"]["stamp_ns"] = 1.5
    del bad["site_id"]
    assert validate(bad, schema) == sorted([
        "$.vehicles[1].width_m: minimum", "$.vehicles[0]: additionalProperties",
        "$.header.stamp_ns: type", "$: required", "$.vehicles[2].moving: type"])
    one = copy.deepcopy(doc)
    one["vehicles"][0]["lat_deg"] = 42.3
    assert validate(one, schema) == ["$.vehicles[0]: dependentRequired"]


# ---- strict parsing --------------------------------------------------------------------------

def _mutated(mutate: Any) -> str:
    doc = to_dict(sample_array())
    mutate(doc)
    return json.dumps(doc)


@pytest.mark.parametrize(
    ("mutate", "path", "match"),
    [
        (lambda d: d["vehicles"][2].update(yaw_rad="north"), "vehicles[2].yaw_rad",
         "expected a JSON number"),
        (lambda d: d["vehicles"][2].update(yaw_rad=4.0), "vehicles[2].yaw_rad", "expected <="),
        (lambda d: d["vehicles"][1].update(colour="red"), "vehicles[1].colour", "unknown field"),
        (lambda d: d["vehicles"][0].pop("score"), "vehicles[0].score", "missing field"),
        (lambda d: d["vehicles"][0].update(age=3.0), "vehicles[0].age", "expected a JSON integer"),
        (lambda d: d["vehicles"][0].update(track_id=True), "vehicles[0].track_id",
         "expected a JSON integer"),
        (lambda d: d["vehicles"][1].update(status="lost"), "vehicles[1].status",
         "expected one of"),
        (lambda d: d["vehicles"][1].update(track_id=0), "vehicles[1].track_id", "duplicate"),
        (lambda d: d.update(version=5), "version", r"expected one of \[1, 2, 3, 4\]"),
        (lambda d: d["vehicles"][0].update(object_class="dog"), "vehicles[0].object_class",
         "expected one of"),
        (lambda d: d["vehicles"][0].update(object_class=1), "vehicles[0].object_class",
         "expected one of"),
        (lambda d: d.update(version=3), "vehicles[0].object_class", "unknown field"),
        (lambda d: d["vehicles"][0].update(lat_deg=42.3), "vehicles[0].lon_deg",
         "give both lat_deg and lon_deg"),
        (lambda d: d["vehicles"][0].update(lat_deg=91.0, lon_deg=0.0), "vehicles[0].lat_deg",
         "expected <= 90.0"),
        (lambda d: d["vehicles"][0].update(lat_deg="N", lon_deg=0.0), "vehicles[0].lat_deg",
         "expected a JSON number"),
        (lambda d: d.update(version=2) or d["vehicles"][0].pop("object_class") and
         d["vehicles"][0].update(lat_deg=1.0, lon_deg=2.0),
         "vehicles[0].lat_deg", "unknown field"),
        (lambda d: d.update(version=True), "version", "expected one of"),
        (lambda d: d.pop("version"), "version", "expected one of"),
        (lambda d: d["vehicles"][0].update(moving=0), "vehicles[0].moving",
         "expected a JSON boolean"),
        (lambda d: d.update(version=1), "vehicles[0].moving", "unknown field"),
        (lambda d: d.update(schema="other/Thing"), "schema", "expected 'roadside_msgs_py"),
        (lambda d: d.update(extra=1), "extra", "unknown field"),
        (lambda d: d.pop("sensor_id"), "sensor_id", "missing field"),
        (lambda d: d.update(vehicles={}), "vehicles", "expected a JSON array"),
        (lambda d: d.update(vehicles=[1]), "vehicles[0]", "expected a JSON object"),
        (lambda d: d["header"].update(stamp_ns="12"), "header.stamp_ns",
         "expected a JSON integer"),
        (lambda d: d["header"].pop("frame_id"), "header.frame_id", "missing field"),
        (lambda d: d.update(site_id=5), "site_id", "expected a JSON string"),
    ],
)
def test_strict_parse_names_field(mutate: Any, path: str, match: str) -> None:
    with pytest.raises(MessageError, match=match) as info:
        from_json(_mutated(mutate))
    assert info.value.path == path
    assert str(info.value).startswith(path)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("{not json", "invalid JSON"),
        ("[]", "expected a JSON object at top level"),
        (b"\xff\xfe", "invalid JSON"),
    ],
)
def test_parse_rejects_non_documents(text: str | bytes, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        from_json(text)


def test_parse_rejects_nan_and_duplicate_keys() -> None:
    text = to_json(sample_array())
    with pytest.raises(MessageError, match="non-finite JSON constant 'NaN'"):
        from_json(text.replace('"x_m":0.0', '"x_m":NaN'))
    with pytest.raises(MessageError, match="duplicate key"):
        from_json(text.replace('"site_id":"site-a"', '"site_id":"site-a","site_id":"b"'))
    with pytest.raises(MessageError, match=r"vehicles\[0\]\.x_m: expected a finite number"):
        from_json(text.replace('"x_m":0.0', '"x_m":1e400'))


def test_parse_accepts_integer_literals_for_floats() -> None:
    text = to_json(sample_array()).replace('"y_m":-2.5', '"y_m":-2')
    parsed = from_json(text)
    assert parsed.vehicles[0].y_m == -2.0 and isinstance(parsed.vehicles[0].y_m, float)


def test_from_dict_equals_from_json() -> None:
    a = sample_array()
    assert from_dict(json.loads(to_json(a))) == from_json(to_json(a)) == a


def test_version_1_payloads_stay_readable() -> None:
    """A version-1 producer (no ``moving``) parses; the field takes its default (moving)."""
    doc = to_dict(sample_array())
    doc["version"] = 1
    for v in doc["vehicles"]:
        del v["moving"], v["object_class"]
    back = from_json(json.dumps(doc))
    assert all(v.moving for v in back.vehicles)
    assert back == sample_array()


def test_moving_false_round_trips() -> None:
    arr = sample_array()
    stopped = replace(arr.vehicles[0], speed_mps=0.0, vx_mps=0.0, vy_mps=0.0, moving=False)
    arr = replace(arr, vehicles=(stopped, *arr.vehicles[1:]))
    doc = json.loads(to_json(arr))
    assert doc["vehicles"][0]["moving"] is False
    assert from_json(to_json(arr)) == arr
    doc2 = to_dict(sample_array())
    del doc2["vehicles"][0]["moving"]  # optional in version 2 as well
    assert from_json(json.dumps(doc2)).vehicles[0].moving is True


def test_wgs84_fields_round_trip_and_version_2_stays_readable() -> None:
    """Version 3: optional lat/lon written only when known; a version-2 document (no lat/lon)
    parses to None."""
    a = sample_array()
    geo_a = replace(a, vehicles=tuple(replace(v, lat_deg=42.3 + 1e-5 * i, lon_deg=-83.7)
                                      for i, v in enumerate(a.vehicles)))
    doc = json.loads(to_json(geo_a))
    assert doc["vehicles"][1]["lat_deg"] == 42.30001 and doc["vehicles"][1]["lon_deg"] == -83.7
    assert list(doc["vehicles"][0])[-3:] == ["lat_deg", "lon_deg", "object_class"]
    assert from_json(to_json(geo_a)) == geo_a
    old = to_dict(a)
    old["version"] = 2
    for v in old["vehicles"]:
        del v["object_class"]
    back = from_json(json.dumps(old))
    assert back == a and all(v.lat_deg is None and v.lon_deg is None for v in back.vehicles)


def test_object_class_round_trips_and_version_3_reads_as_car() -> None:
    """Version 4: ``object_class`` always written; a version-3 document (vehicles only, no
    class) parses with every state a ``car``."""
    a = sample_array()
    kinds = (ObjectClass.PEDESTRIAN, ObjectClass.BICYCLE, ObjectClass.TRUCK)
    mixed = replace(a, vehicles=tuple(replace(v, object_class=k)
                                      for v, k in zip(a.vehicles, kinds, strict=True)))
    doc = json.loads(to_json(mixed))
    assert [v["object_class"] for v in doc["vehicles"]] == ["pedestrian", "bicycle", "truck"]
    assert from_json(to_json(mixed)) == mixed
    old = to_dict(a)
    old["version"] = 3
    for v in old["vehicles"]:
        del v["object_class"]
    back = from_json(json.dumps(old))
    assert back == a and all(v.object_class is ObjectClass.CAR for v in back.vehicles)
    schema = load_schema()
    assert validate(old, schema) == []
    bad = json.loads(to_json(mixed))
    bad["vehicles"][0]["object_class"] = "horse"
    assert validate(bad, schema) != []


def test_object_class_accepts_its_spelling_and_refuses_others() -> None:
    v = replace(sample_array().vehicles[0], object_class="pedestrian")
    assert v.object_class is ObjectClass.PEDESTRIAN
    with pytest.raises(MessageError, match="object_class: expected one of") as info:
        replace(v, object_class="vehicle")
    assert info.value.path == "object_class"
    assert is_vru(ObjectClass.BICYCLE) and is_vru("pedestrian") and not is_vru("car")
    assert is_vehicle("bus") and is_vehicle(ObjectClass.MOTORCYCLE)
    assert not is_vehicle("unknown") and not is_vru("unknown")
