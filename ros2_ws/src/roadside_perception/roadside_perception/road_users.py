"""Road-user classes: one home for the class names, their order in the model's class head, the
vehicle / VRU split the tracker and the evaluation use, and the footprint rule that names a
vehicle-only detection.

The names are :class:`roadside_msgs_py.ObjectClass` (the message enum). Categories:

- ``vehicle``: ``car``, ``truck``, ``bus``, ``motorcycle`` (SDSM objType vehicle);
- ``vru``: ``bicycle``, ``pedestrian`` (vulnerable road users, SDSM objType vru);
- ``unknown``.

Tracks never associate across categories (a pedestrian is never the continuation of a car).

:data:`HEAD_CLASSES` is the order of the class logits of the ground-plane head's road-user
output (``HeadConfig.num_classes`` = its length; ``unknown`` is not a training class). The
paper's vehicle-only head has no class output; its detections are named by
:func:`vehicle_class_from_length` (``truck`` from 7 m on, else ``car``: the same rule as the
2-D oracle's :func:`rp.ground_truth.boxes2d.class_label`).
"""

from __future__ import annotations

from roadside_msgs_py import VEHICLE_CLASSES, VRU_CLASSES, ObjectClass

__all__ = ["CATEGORIES", "HEAD_CLASSES", "ObjectClass", "TRUCK_MIN_LENGTH_M", "category",
           "class_index", "parse_class", "vehicle_class_from_length"]

#: order of the class logits of the road-user head (index = label class id)
HEAD_CLASSES: tuple[ObjectClass, ...] = (ObjectClass.CAR, ObjectClass.TRUCK, ObjectClass.BUS,
                                         ObjectClass.MOTORCYCLE, ObjectClass.BICYCLE,
                                         ObjectClass.PEDESTRIAN)
CATEGORIES = ("vehicle", "vru", "unknown")
TRUCK_MIN_LENGTH_M = 7.0


def parse_class(name: object, where: str = "object_class") -> ObjectClass:
    """``name`` as an :class:`ObjectClass`; ValueError naming ``where`` and the choices."""
    if isinstance(name, ObjectClass):
        return name
    if isinstance(name, str) and name in {c.value for c in ObjectClass}:
        return ObjectClass(name)
    raise ValueError(f"{where}: expected one of {[c.value for c in ObjectClass]}, got {name!r}")


def category(object_class: str) -> str:
    """``vehicle``, ``vru`` or ``unknown`` (see the module docstring)."""
    if object_class in VEHICLE_CLASSES:
        return "vehicle"
    if object_class in VRU_CLASSES:
        return "vru"
    return "unknown"


def class_index(object_class: str) -> int:
    """Index of ``object_class`` in :data:`HEAD_CLASSES` (ValueError for ``unknown``)."""
    cls = parse_class(object_class)
    if cls not in HEAD_CLASSES:
        raise ValueError(f"object_class {cls.value!r} is not a class of the road-user head "
                         f"{[c.value for c in HEAD_CLASSES]}")
    return HEAD_CLASSES.index(cls)


def vehicle_class_from_length(length_m: float,
                              truck_min_length_m: float = TRUCK_MIN_LENGTH_M) -> ObjectClass:
    """A vehicle-only detection's class: ``truck`` from ``truck_min_length_m`` on, else ``car``."""
    return ObjectClass.TRUCK if float(length_m) >= truck_min_length_m else ObjectClass.CAR
