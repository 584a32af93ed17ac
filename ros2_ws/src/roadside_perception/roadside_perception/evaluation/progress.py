"""Progress of long offline jobs (count, rate, ETA) on a text stream, drawn by ``tqdm``.

Core code receives the stream explicitly (the CLIs pass ``sys.stderr``; tests pass None, which
disables it). tqdm refreshes the line at most every ``every_s`` seconds, in place on a terminal
and as one line per refresh on anything else (a log file), and writes the final state on
:meth:`Progress.done`; a line reads ``label: 120/600 frames ( 20.0 %), 31.4 frames/s, ETA 00:15``.
"""

from __future__ import annotations

from typing import TextIO

from tqdm import tqdm

__all__ = ["Progress"]

_KNOWN = "{desc}: {n_fmt}/{total_fmt}{unit} ({percentage:5.1f} %), {rate_fmt}, ETA {remaining}"
_UNKNOWN = "{desc}: {n_fmt}{unit}, {rate_fmt}"


class _Lines:
    """A non-terminal stream for tqdm: each in-place refresh (``\\r``) becomes its own line."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream

    def write(self, text: str) -> None:
        lines = [t.rstrip() for t in text.replace("\n", "\r").split("\r")]
        for t in filter(None, lines):
            self.stream.write(t + "\n")

    def flush(self) -> None:
        self.stream.flush()


class Progress:
    """``Progress(stream, total, label).update(n)``; ``total`` may be None (unknown)."""

    def __init__(self, stream: TextIO | None, total: int | None, label: str,
                 every_s: float = 2.0, unit: str = "frames") -> None:
        self._count = 0
        tty = stream is not None and getattr(stream, "isatty", lambda: False)()
        out = stream if tty or stream is None else _Lines(stream)
        self._bar = tqdm(total=total or None, desc=label, unit=f" {unit}", file=out,
                         disable=stream is None, mininterval=every_s, miniters=1,
                         bar_format=_KNOWN if total else _UNKNOWN, dynamic_ncols=False)

    @property
    def count(self) -> int:
        """Units done so far (also when the bar is disabled)."""
        return self._count

    def update(self, n: int = 1) -> None:
        self._count += n
        self._bar.update(n)

    def done(self) -> None:
        """Write the final line and release the stream."""
        self._bar.close()
