"""A one-element mailbox: keep the newest item, count the ones it overwrote (no rclpy here).

The subscription callbacks ``put`` every incoming frame; the processing thread ``take``s. A frame
that is replaced before it was taken is *stale* and dropped: the processing never falls behind
by more than one frame and memory stays bounded, whatever the input rate.

Hand-off (``put(item, hand_off_s=...)``): when a taker is already waiting, the putter blocks
(releasing the GIL) until the item is taken, for at most ``hand_off_s``. The woken taker then
gets the interpreter at once instead of waiting for the putter's thread (rclpy's executor runs
Python after each callback, rebuilding its wait set) to block or be preempted; a busy taker is
never waited for.
"""

from __future__ import annotations

import threading
from typing import Generic, TypeVar

T = TypeVar("T")


class LatestSlot(Generic[T]):
    """Thread-safe newest-wins slot."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: T | None = None
        self._has_item = False
        self._closed = False
        self._waiting = 0  # takers blocked in take()
        self._taken = 0  # items taken so far

    def put(self, item: T, hand_off_s: float = 0.0) -> bool:
        """Store ``item``; True when an untaken older item was dropped. With ``hand_off_s`` > 0
        and a taker waiting, return once it has taken ``item`` (or after ``hand_off_s``)."""
        with self._cond:
            dropped = self._has_item
            self._item, self._has_item = item, True
            self._cond.notify_all()
            if hand_off_s > 0 and self._waiting and not self._closed:
                taken = self._taken
                self._cond.wait_for(lambda: self._taken != taken or self._closed, hand_off_s)
            return dropped

    def take(self, timeout_s: float | None = None) -> T | None:
        """The newest item (removing it), or None on timeout or after :meth:`close`."""
        with self._cond:
            self._waiting += 1
            try:
                if not self._cond.wait_for(lambda: self._has_item or self._closed, timeout_s):
                    return None
            finally:
                self._waiting -= 1
            if not self._has_item:
                return None
            item, self._item, self._has_item = self._item, None, False
            self._taken += 1
            self._cond.notify_all()  # a putter waiting for the hand-off
            return item

    def close(self) -> None:
        """Wake every waiter; later ``take`` calls return what is left, then None."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
