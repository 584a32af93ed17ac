"""roadside_msgs_py dataclasses: validation, immutability, and the package's import hygiene."""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest
from roadside_msgs_py import Header, MessageError, TrackStatus, VehicleState, VehicleStateArray

PKG_DIR = Path(__file__).resolve().parents[1] / "roadside_msgs_py"


def state(**overrides: Any) -> VehicleState:
    values: dict[str, Any] = dict(
        track_id=7, x_m=1.5, y_m=-2.0, yaw_rad=0.3, width_m=1.8, length_m=4.5, speed_mps=5.0,
        vx_mps=4.8, vy_mps=1.4, yaw_rate_rps=0.0, score=0.9, pos_std_m=0.2, vel_std_mps=0.3,
        age=4, status=TrackStatus.CONFIRMED)
    values.update(overrides)
    return VehicleState(**values)


def test_valid_state_coerces_ints_to_float() -> None:
    v = state(x_m=3, width_m=2)
    assert isinstance(v.x_m, float) and v.x_m == 3.0
    assert isinstance(v.width_m, float)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("x_m", math.nan, "x_m: expected a finite number"),
        ("y_m", math.inf, "y_m: expected a finite number"),
        ("yaw_rad", 3.2, "yaw_rad: expected <= 3.14"),
        ("yaw_rad", -3.2, "yaw_rad: expected >= -3.14"),
        ("width_m", -0.1, "width_m: expected >= 0.0"),
        ("length_m", -1.0, "length_m: expected >= 0.0"),
        ("speed_mps", -0.5, "speed_mps: expected >= 0.0"),
        ("score", 1.5, "score: expected <= 1.0"),
        ("pos_std_m", -1e-3, "pos_std_m: expected >= 0.0"),
        ("vel_std_mps", "0.3", "vel_std_mps: expected a number"),
        ("vx_mps", True, "vx_mps: expected a number"),
        ("track_id", -1, "track_id: expected an integer >= 0"),
        ("track_id", 1.0, "track_id: expected an integer"),
        ("age", 0, "age: expected an integer >= 1"),
        ("status", "confirmed", "status: expected a TrackStatus"),
    ],
)
def test_state_validation_names_field(field: str, value: Any, match: str) -> None:
    with pytest.raises(MessageError, match=match) as info:
        state(**{field: value})
    assert info.value.path == field
    assert isinstance(info.value, ValueError)


def test_frozen() -> None:
    v = state()
    with pytest.raises(dataclasses.FrozenInstanceError):
        v.x_m = 2.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"stamp_ns": -1, "frame_id": "intersection"}, "stamp_ns: expected an integer >= 0"),
        ({"stamp_ns": 1.5, "frame_id": "intersection"}, "stamp_ns: expected an integer"),
        ({"stamp_ns": 1, "frame_id": ""}, "frame_id: expected a non-empty string"),
        ({"stamp_ns": 1, "frame_id": "\ud800"}, "frame_id: expected valid Unicode"),
    ],
)
def test_header_validation(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(MessageError, match=match):
        Header(**kwargs)


def test_array_list_becomes_tuple_and_ids_unique() -> None:
    a = VehicleStateArray(Header(5, "intersection"), "site", "cam0", [state(), state(track_id=8)])
    assert isinstance(a.vehicles, tuple) and len(a.vehicles) == 2
    with pytest.raises(MessageError, match=r"vehicles\[1\]\.track_id: duplicate track_id 7"):
        VehicleStateArray(Header(5, "intersection"), "site", "cam0", (state(), state()))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"header": (5, "f")}, "header: expected a Header"),
        ({"site_id": ""}, "site_id: expected a non-empty string"),
        ({"sensor_id": 3}, "sensor_id: expected a non-empty string"),
        ({"vehicles": (object(),)}, r"vehicles\[0\]: expected a VehicleState"),
        ({"vehicles": "abc"}, "vehicles: expected a tuple"),
    ],
)
def test_array_validation(kwargs: dict[str, Any], match: str) -> None:
    base: dict[str, Any] = dict(header=Header(5, "intersection"), site_id="s", sensor_id="c")
    base.update(kwargs)
    with pytest.raises(MessageError, match=match):
        VehicleStateArray(**base)


def test_status_values() -> None:
    assert [s.value for s in TrackStatus] == ["tentative", "confirmed", "coasting"]


def test_package_imports_stdlib_only() -> None:
    """roadside_msgs_py must not import rclpy, roadside_perception or third-party packages."""
    allowed = {"__future__", "dataclasses", "enum", "math", "json", "functools", "importlib",
               "typing", "zlib", "datetime"}
    found: set[str] = set()
    for path in PKG_DIR.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                found.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.split(".")[0])
    assert found, "no imports found: the walk is broken"
    assert found <= allowed, f"non-stdlib imports: {sorted(found - allowed)}"
