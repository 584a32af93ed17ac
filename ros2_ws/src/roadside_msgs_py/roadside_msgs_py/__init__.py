"""roadside_msgs_py: road-user state messages for V2I consumers (pure Python, stdlib only).

Road users: vehicles, pedestrians and cyclists (``VehicleState.object_class``).

- :mod:`.messages`: frozen, validated dataclasses :class:`Header`, :class:`VehicleState`,
  :class:`VehicleStateArray`, the :class:`TrackStatus` enum and :class:`MessageError` (a
  ``ValueError`` naming the field path). Units and frames: the ``messages`` module docstring.
- :mod:`.codec`: versioned, strict JSON (``to_json`` / ``from_json``) and the shipped JSON Schema
  (``load_schema()``, file ``vehicle_state_array.schema.json``).
- :mod:`.sdsm`: an SAE J3224 SDSM-shaped dict (``to_sdsm_dict``) and the confidence classes.

This package imports neither rclpy nor roadside_perception.
"""

from __future__ import annotations

from .codec import (
    SCHEMA_FILE,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    from_dict,
    from_json,
    load_schema,
    to_dict,
    to_json,
)
from .messages import (
    VEHICLE_CLASSES,
    VRU_CLASSES,
    Header,
    MessageError,
    ObjectClass,
    TrackStatus,
    VehicleState,
    VehicleStateArray,
    is_vehicle,
    is_vru,
)
from .sdsm import to_sdsm_dict

__all__ = [
    "Header",
    "MessageError",
    "ObjectClass",
    "TrackStatus",
    "VEHICLE_CLASSES",
    "VRU_CLASSES",
    "is_vehicle",
    "is_vru",
    "VehicleState",
    "VehicleStateArray",
    "SCHEMA_FILE",
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "from_dict",
    "from_json",
    "load_schema",
    "to_dict",
    "to_json",
    "to_sdsm_dict",
]
