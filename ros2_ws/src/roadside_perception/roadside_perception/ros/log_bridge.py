"""Route the package's Python ``logging`` records to a node's rclpy logger (one line per event).

The ROS-free core logs with ``logging.getLogger(__name__)`` (e.g. the tracker's "time went
backwards"). Inside a node those records would otherwise print a second time, unformatted,
through Python's last-resort handler. :class:`LogBridge` attaches one handler to the
``roadside_perception`` logger that forwards each record that passes the logger's effective
level (WARNING unless configured) to the node's logger at the matching severity and stops
propagation while attached; ``close()`` restores the logger. With several
nodes in one process the first bridge stays in charge until it is closed (no duplicates).
"""

from __future__ import annotations

import logging
import threading
from typing import Any

PACKAGE_LOGGER = "roadside_perception"

_lock = threading.Lock()
_active: LogBridge | None = None


class _Forward(logging.Handler):
    def __init__(self, ros_logger: Any) -> None:
        super().__init__()
        self._ros = ros_logger

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = f"[{record.name}] {record.getMessage()}"
            if record.levelno >= logging.ERROR:
                self._ros.error(text)
            elif record.levelno >= logging.WARNING:
                self._ros.warning(text)
            else:
                self._ros.info(text)
        except Exception:  # noqa: BLE001 - logging must never raise into the caller
            self.handleError(record)


class LogBridge:
    """Forward ``roadside_perception.*`` records to ``ros_logger`` until ``close()``."""

    def __init__(self, ros_logger: Any) -> None:
        global _active
        self._logger = logging.getLogger(PACKAGE_LOGGER)
        self._handler: _Forward | None = None
        with _lock:
            if _active is not None:
                return
            _active = self
            self._handler = _Forward(ros_logger)
            self._saved_propagate = self._logger.propagate
            self._logger.addHandler(self._handler)
            self._logger.propagate = False

    @property
    def active(self) -> bool:
        return self._handler is not None

    def close(self) -> None:
        global _active
        with _lock:
            if self._handler is None:
                return
            self._logger.removeHandler(self._handler)
            self._logger.propagate = self._saved_propagate
            self._handler = None
            _active = None
