"""A one-element mailbox: keep the newest item, count the ones it overwrote (no rclpy here).

The subscription callbacks ``put`` every incoming frame; the processing thread ``take``s. A frame
that is replaced before it was taken is *stale* and dropped: the processing never falls behind
by more than one frame and memory stays bounded, whatever the input rate.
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

    def put(self, item: T) -> bool:
        """Store ``item``; True when an untaken older item was dropped."""
        with self._cond:
            dropped = self._has_item
            self._item, self._has_item = item, True
            self._cond.notify()
            return dropped

    def take(self, timeout_s: float | None = None) -> T | None:
        """The newest item (removing it), or None on timeout or after :meth:`close`."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._has_item or self._closed, timeout_s):
                return None
            if not self._has_item:
                return None
            item, self._item, self._has_item = self._item, None, False
            return item

    def close(self) -> None:
        """Wake every waiter; later ``take`` calls return what is left, then None."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
