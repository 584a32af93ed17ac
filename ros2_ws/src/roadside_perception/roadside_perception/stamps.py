"""Time stamps: integer nanoseconds (``stamp_ns``) in the core, ``(sec, nanosec)`` at the edges.

The one home of the conversion, for rclpy's ``builtin_interfaces/msg/Time`` (the node) and the
rosbags typestore's (bag reading and writing) alike: ``sec = stamp_ns // 10**9``, ``nanosec =
stamp_ns % 10**9`` (nanosec in [0, 10**9), so a negative stamp has a negative ``sec``).
"""

from __future__ import annotations

from typing import Any

__all__ = ["NS_PER_S", "stamp_to_ns", "split_stamp_ns"]

NS_PER_S = 1_000_000_000


def stamp_to_ns(stamp: Any) -> int:
    """Integer nanoseconds of any ``Time``-like object (``sec``, ``nanosec``)."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def split_stamp_ns(stamp_ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of integer nanoseconds, nanosec in [0, 10**9)."""
    return divmod(int(stamp_ns), NS_PER_S)
