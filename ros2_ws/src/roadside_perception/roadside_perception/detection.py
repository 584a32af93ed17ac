"""The detector's output value, kept free of torch so trackers, evaluation and tests can use it."""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["Detection"]


class Detection(NamedTuple):
    """One road-user footprint in frame F (x East, y North; yaw CCW from +x, in (−π, π]).

    ``object_class``: an :class:`roadside_msgs_py.ObjectClass` value (``rp.road_users``); the
    vehicle-only head names its detections ``car`` / ``truck`` by footprint length.
    ``class_score``: the class head's probability of that class (1.0 without a class head).
    """

    x_m: float
    y_m: float
    width_m: float
    length_m: float
    yaw_rad: float
    score: float
    object_class: str = "car"
    class_score: float = 1.0
