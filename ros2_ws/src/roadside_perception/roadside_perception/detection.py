"""The detector's output value, kept free of torch so trackers, evaluation and tests can use it."""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["Detection"]


class Detection(NamedTuple):
    """One vehicle footprint in frame F (x East, y North; yaw CCW from +x, in (−π, π])."""

    x_m: float
    y_m: float
    width_m: float
    length_m: float
    yaw_rad: float
    score: float
