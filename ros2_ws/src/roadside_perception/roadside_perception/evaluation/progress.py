"""A periodic progress line (count, rate, ETA) for long offline jobs, written to a text stream.

Core code receives the stream explicitly (the CLI passes ``sys.stderr``; tests pass None, which
disables it). One line at most every ``every_s`` seconds, plus a final one from :meth:`done`.
"""

from __future__ import annotations

import time
from typing import TextIO


class Progress:
    """``Progress(stream, total, label).update(n)``; ``total`` may be None (unknown)."""

    def __init__(self, stream: TextIO | None, total: int | None, label: str,
                 every_s: float = 2.0, unit: str = "frames") -> None:
        self.stream = stream
        self.total = total
        self.label = label
        self.every_s = every_s
        self.unit = unit
        self.count = 0
        self._t0 = time.monotonic()
        self._last = self._t0

    @property
    def rate(self) -> float:
        dt = time.monotonic() - self._t0
        return self.count / dt if dt > 0 else 0.0

    def line(self) -> str:
        rate = self.rate
        if self.total:
            left = max(self.total - self.count, 0)
            eta = f", ETA {left / rate:5.0f} s" if rate > 0 else ""
            pct = 100.0 * self.count / self.total
            return (f"{self.label}: {self.count}/{self.total} {self.unit} ({pct:5.1f} %), "
                    f"{rate:.1f} {self.unit}/s{eta}")
        return f"{self.label}: {self.count} {self.unit}, {rate:.1f} {self.unit}/s"

    def update(self, n: int = 1) -> None:
        self.count += n
        now = time.monotonic()
        if self.stream is not None and now - self._last >= self.every_s:
            self._last = now
            self._write(self.line())

    def done(self) -> None:
        if self.stream is not None:
            self._write(self.line() + " - done")

    def _write(self, text: str) -> None:
        assert self.stream is not None
        self.stream.write(text + "\n")
        self.stream.flush()
