"""Versioned JSON of :class:`VehicleStateArray`; schema file ``vehicle_state_array.schema.json``.

Document shape (compact: no spaces, fields in this order, floats as Python's shortest repr, so
``from_json(to_json(a)) == a`` exactly)::

    {"schema":"roadside_msgs_py/VehicleStateArray","version":4,
     "header":{"stamp_ns":1700000000000000000,"frame_id":"intersection"},
     "site_id":"synthetic-4way","sensor_id":"cam0",
     "vehicles":[{"track_id":3,"x_m":1.5,...,"age":12,"status":"confirmed","moving":true,
                  "lat_deg":42.3000135,"lon_deg":-83.6999818,"object_class":"car"}]}

Versions: 2 added the optional ``moving`` (bool, default true) to each vehicle; 3 the optional
``lat_deg`` / ``lon_deg`` (WGS84, both or neither, written only when the producer knows the
site's geodetic origin); 4 the optional ``object_class`` (``car``, ``truck``, ``bus``,
``motorcycle``, ``bicycle``, ``pedestrian``, ``unknown``; absent: ``car``, as every state of a
version 1-3 document is a vehicle). The writer emits
:data:`SCHEMA_VERSION`; the reader accepts every version in :data:`READABLE_VERSIONS` and fills a
field that a document's version does not have (or that is optional and absent) with its
default.

Parsing is strict: the ``schema`` string and ``version`` must be known, every required field
must be present (fields with a dataclass default are optional), no unknown field is allowed,
JSON integers are required for integer fields (``1.0`` is refused),
floats may be written as integers, ``NaN``/``Infinity`` and duplicate keys are refused. Any
failure raises :class:`MessageError` (a ``ValueError``) whose ``path`` names the field, e.g.
``vehicles[2].yaw_rad``. ``stamp_ns`` exceeds 2**53: JavaScript consumers must parse it as a
big integer.
"""

from __future__ import annotations

import json
from dataclasses import MISSING, fields
from functools import lru_cache
from importlib import resources
from typing import Any

from .messages import (
    Header,
    MessageError,
    ObjectClass,
    TrackStatus,
    VehicleState,
    VehicleStateArray,
)

__all__ = [
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "READABLE_VERSIONS",
    "SCHEMA_FILE",
    "to_dict",
    "from_dict",
    "to_json",
    "from_json",
    "load_schema",
]

SCHEMA_NAME = "roadside_msgs_py/VehicleStateArray"
SCHEMA_VERSION = 4
READABLE_VERSIONS = (1, 2, 3, 4)
SCHEMA_FILE = "vehicle_state_array.schema.json"

_TOP_KEYS = ("schema", "version", "header", "site_id", "sensor_id", "vehicles")


# once, not per vehicle per frame: ``dataclasses.fields`` builds a new tuple on every call
_STATE_FIELDS = tuple(f.name for f in fields(VehicleState))


def _state_dict(v: VehicleState) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in _STATE_FIELDS:
        value = getattr(v, name)
        if value is None:  # an optional field without a value is left out
            continue
        out[name] = value.value if isinstance(value, (TrackStatus, ObjectClass)) else value
    return out


def to_dict(array: VehicleStateArray) -> dict[str, Any]:
    """The JSON-ready dict of ``array`` (plain str/int/float/list/dict values)."""
    return {
        "schema": SCHEMA_NAME,
        "version": SCHEMA_VERSION,
        "header": {"stamp_ns": array.header.stamp_ns, "frame_id": array.header.frame_id},
        "site_id": array.site_id,
        "sensor_id": array.sensor_id,
        "vehicles": [_state_dict(v) for v in array.vehicles],
    }


def to_json(array: VehicleStateArray) -> str:
    """Compact JSON text of ``array`` (see the module docstring for the shape)."""
    return json.dumps(to_dict(array), separators=(",", ":"), allow_nan=False,
                      ensure_ascii=False)


def _check_keys(obj: Any, expected: tuple[str, ...], path: str,
                optional: tuple[str, ...] = ()) -> dict[str, Any]:
    if not isinstance(obj, dict):
        raise MessageError(path, f"expected a JSON object, got {obj!r}")
    unknown = [k for k in obj if k not in expected]
    if unknown:
        where = f"{path}.{unknown[0]}" if path else unknown[0]
        raise MessageError(where, f"unknown field (expected only {list(expected)})")
    for key in expected:
        if key not in obj and key not in optional:
            raise MessageError(f"{path}.{key}" if path else key, "missing field")
    return obj


def _typed(value: Any, kind: str, path: str) -> Any:
    """``value`` checked against the JSON type for annotation ``kind``."""
    if kind.endswith(" | None"):
        return None if value is None else _typed(value, kind[:-len(" | None")], path)
    if kind == "int":
        ok = isinstance(value, int) and not isinstance(value, bool)
        expected = "a JSON integer"
    elif kind == "float":
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        expected = "a JSON number"
    elif kind == "bool":
        ok = isinstance(value, bool)
        expected = "a JSON boolean"
    elif kind == "str":
        ok = isinstance(value, str)
        expected = "a JSON string"
    elif kind == "TrackStatus":
        allowed = [s.value for s in TrackStatus]
        if value not in allowed or not isinstance(value, str):
            raise MessageError(path, f"expected one of {allowed}, got {value!r}")
        return TrackStatus(value)
    elif kind == "ObjectClass":
        allowed = [c.value for c in ObjectClass]
        if not isinstance(value, str) or value not in allowed:
            raise MessageError(path, f"expected one of {allowed}, got {value!r}")
        return ObjectClass(value)
    else:  # pragma: no cover - a field type this codec does not know
        raise MessageError(path, f"unsupported field type {kind!r}")
    if not ok:
        raise MessageError(path, f"expected {expected}, got {value!r}")
    return float(value) if kind == "float" else value


# VehicleState field -> first version with it
_ADDED_IN: dict[str, int] = {"moving": 2, "lat_deg": 3, "lon_deg": 3, "object_class": 4}


def _build(cls: Any, obj: Any, path: str, version: int = SCHEMA_VERSION) -> Any:
    known = [f for f in fields(cls) if _ADDED_IN.get(f.name, 1) <= version]
    optional = tuple(f.name for f in known if f.default is not MISSING)
    data = _check_keys(obj, tuple(f.name for f in known), path, optional)
    kwargs = {f.name: _typed(data[f.name], str(f.type), f"{path}.{f.name}") for f in known
              if f.name in data}
    try:
        return cls(**kwargs)
    except MessageError as err:
        raise err.within(path) from err


def from_dict(doc: Any) -> VehicleStateArray:
    """Strictly parse a decoded JSON document (see module docstring) into a message."""
    if not isinstance(doc, dict):
        raise MessageError("", f"expected a JSON object at top level, got {doc!r}")
    if doc.get("schema") != SCHEMA_NAME:
        raise MessageError("schema", f"expected {SCHEMA_NAME!r}, got {doc.get('schema')!r}")
    version = doc.get("version")
    if isinstance(version, bool) or version not in READABLE_VERSIONS:
        raise MessageError("version", f"expected one of {list(READABLE_VERSIONS)} (the "
                                      f"versions this reader knows), got {version!r}")
    _check_keys(doc, _TOP_KEYS, "")
    header = _build(Header, doc["header"], "header")
    vehicles_doc = doc["vehicles"]
    if not isinstance(vehicles_doc, list):
        raise MessageError("vehicles", f"expected a JSON array, got {vehicles_doc!r}")
    vehicles = tuple(_build(VehicleState, v, f"vehicles[{i}]", version)
                     for i, v in enumerate(vehicles_doc))
    return VehicleStateArray(
        header=header,
        site_id=_typed(doc["site_id"], "str", "site_id"),
        sensor_id=_typed(doc["sensor_id"], "str", "sensor_id"),
        vehicles=vehicles,
    )


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise MessageError(key, "duplicate key in JSON object")
        out[key] = value
    return out


def _no_constants(name: str) -> Any:
    raise MessageError("", f"non-finite JSON constant {name!r} is not allowed")


def from_json(text: str | bytes) -> VehicleStateArray:
    """Strictly parse JSON text made by :func:`to_json` (or any conforming producer)."""
    try:
        doc = json.loads(text, object_pairs_hook=_no_duplicates, parse_constant=_no_constants)
    except MessageError:
        raise
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise MessageError("", f"invalid JSON: {err}") from err
    return from_dict(doc)


@lru_cache(maxsize=1)
def _schema_text() -> str:
    return resources.files(__package__).joinpath(SCHEMA_FILE).read_text(encoding="utf-8")


def load_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) shipped in this package, as a fresh dict."""
    schema: dict[str, Any] = json.loads(_schema_text())
    return schema
