"""Detector node health: thread-safe counters and the ``diagnostic_msgs/DiagnosticArray``.

:class:`NodeStats` is written by the subscription callbacks (``on_received``,
``on_dropped_stale``) and by the processing thread (``on_bad``, ``on_processed``) and read by the
1 Hz diagnostics timer via :meth:`NodeStats.snapshot`. Times are monotonic nanoseconds from the
injected ``clock_ns`` (default ``time.monotonic_ns``), so tests can drive it.

Published key/value pairs (one ``DiagnosticStatus`` per node) — see :func:`diagnostic_status`:
``input_rate_hz``, ``processing_latency_ms_median``/``_p95`` (conversion + model + tracking +
publishing), ``stamp_age_ms_median``/``_p95`` (publish time − image stamp, node clock),
``stamp_clock_mismatch_frames`` (frames whose stamp age was beyond the node's
``clock_mismatch_s``: stamps and node clock disagree, so their age is left out of the figures),
``frames_received``, ``frames_processed``, ``frames_dropped_stale``, ``bad_frames`` (total) and
``bad_frames.<reason>`` (``internal_error``: an unexpected exception while processing a frame;
the level is ERROR while such errors happen), ``seconds_since_last_input`` and the static items
the node adds (``model_loaded``, ``calibration_loaded``, paths).
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from .conversions import make_header

#: no input for longer than this -> WARN
STALE_INPUT_S = 5.0


@dataclass(frozen=True)
class StatsSnapshot:
    """Counters since start plus windowed rates/latencies (NaN when the window is empty)."""

    frames_received: int
    frames_processed: int
    frames_dropped_stale: int
    bad_frames: Mapping[str, int] = field(default_factory=dict)
    input_rate_hz: float = float("nan")
    processing_ms_median: float = float("nan")
    processing_ms_p95: float = float("nan")
    stamp_age_ms_median: float = float("nan")
    stamp_age_ms_p95: float = float("nan")
    seconds_since_last_input: float = float("nan")
    bad_since_last_snapshot: int = 0
    errors_since_last_snapshot: int = 0
    stamp_clock_mismatch: int = 0
    mismatch_since_last_snapshot: int = 0

    @property
    def bad_frames_total(self) -> int:
        return sum(self.bad_frames.values())


class NodeStats:
    """Counters and sliding windows; every method is thread-safe."""

    def __init__(self, window: int = 300, rate_window_s: float = 2.0,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self._lock = threading.Lock()
        self._clock_ns = clock_ns
        self._rate_window_ns = int(rate_window_s * 1e9)
        self._arrivals: deque[int] = deque()
        self._processing_ns: deque[int] = deque(maxlen=window)
        self._age_ns: deque[int] = deque(maxlen=window)
        self._bad: Counter[str] = Counter()
        self._received = self._processed = self._dropped = 0
        self._bad_reported = 0
        self._errors = self._errors_reported = 0
        self._mismatch = self._mismatch_reported = 0
        self._last_input_ns: int | None = None

    def on_received(self) -> None:
        now = self._clock_ns()
        with self._lock:
            self._received += 1
            self._last_input_ns = now
            self._arrivals.append(now)
            self._trim(now)

    def on_dropped_stale(self, n: int = 1) -> None:
        with self._lock:
            self._dropped += n

    def on_bad(self, reason: str, error: bool = False) -> None:
        """One dropped frame; ``error``: an internal error (diagnostics turn ERROR)."""
        with self._lock:
            self._bad[reason] += 1
            self._errors += int(error)

    def on_processed(self, processing_ns: int, stamp_age_ns: int | None) -> None:
        """``stamp_age_ns`` None: the age is not meaningful (stamps and clock disagree)."""
        with self._lock:
            self._processed += 1
            self._processing_ns.append(processing_ns)
            if stamp_age_ns is None:
                self._mismatch += 1
            else:
                self._age_ns.append(stamp_age_ns)

    def snapshot(self, report: bool = True) -> StatsSnapshot:
        """Counters now; ``report=False`` (a peek) leaves the "since last report" marks alone."""
        now = self._clock_ns()
        with self._lock:
            self._trim(now)
            bad_total = sum(self._bad.values())
            new_bad = bad_total - self._bad_reported
            new_errors = self._errors - self._errors_reported
            new_mismatch = self._mismatch - self._mismatch_reported
            if report:
                self._bad_reported, self._errors_reported = bad_total, self._errors
                self._mismatch_reported = self._mismatch
            proc_med, proc_p95 = _percentiles_ms(self._processing_ns)
            age_med, age_p95 = _percentiles_ms(self._age_ns)
            since = (now - self._last_input_ns) * 1e-9 if self._last_input_ns else float("nan")
            return StatsSnapshot(
                frames_received=self._received, frames_processed=self._processed,
                frames_dropped_stale=self._dropped, bad_frames=dict(self._bad),
                input_rate_hz=self._rate(), processing_ms_median=proc_med,
                processing_ms_p95=proc_p95, stamp_age_ms_median=age_med, stamp_age_ms_p95=age_p95,
                seconds_since_last_input=since, bad_since_last_snapshot=new_bad,
                errors_since_last_snapshot=new_errors, stamp_clock_mismatch=self._mismatch,
                mismatch_since_last_snapshot=new_mismatch)

    def _trim(self, now: int) -> None:
        while self._arrivals and now - self._arrivals[0] > self._rate_window_ns:
            self._arrivals.popleft()

    def _rate(self) -> float:
        if len(self._arrivals) < 2:
            return 0.0 if self._received else float("nan")
        span_ns = self._arrivals[-1] - self._arrivals[0]
        return (len(self._arrivals) - 1) / (span_ns * 1e-9) if span_ns > 0 else float("nan")


def _percentiles_ms(values_ns: deque[int]) -> tuple[float, float]:
    if not values_ns:
        return float("nan"), float("nan")
    arr = np.asarray(values_ns, dtype=np.float64) * 1e-6
    return float(np.median(arr)), float(np.percentile(arr, 95))


def level_and_message(s: StatsSnapshot, problem: str | None) -> tuple[bytes, str]:
    """(level (1-byte ``bytes``, as in the message), summary); ``problem`` forces ERROR."""
    if problem:
        return DiagnosticStatus.ERROR, problem
    if s.errors_since_last_snapshot:
        return DiagnosticStatus.ERROR, (f"{s.errors_since_last_snapshot} internal error(s) since"
                                        " last report (traceback in the log)")
    if s.frames_received == 0:
        return DiagnosticStatus.WARN, "no input yet"
    if s.seconds_since_last_input > STALE_INPUT_S:
        return DiagnosticStatus.WARN, f"no input for {s.seconds_since_last_input:.1f} s"
    if s.bad_since_last_snapshot:
        return DiagnosticStatus.WARN, f"{s.bad_since_last_snapshot} bad frame(s) since last report"
    if s.mismatch_since_last_snapshot:
        return DiagnosticStatus.WARN, ("image stamps disagree with the node clock (replayed bag: "
                                       "play --clock with use_sim_time, or --restamp)")
    return DiagnosticStatus.OK, f"{s.input_rate_hz:.1f} Hz in, {s.frames_processed} processed"


def diagnostic_status(s: StatsSnapshot, name: str, hardware_id: str, problem: str | None,
                      static: Mapping[str, str]) -> DiagnosticStatus:
    level, message = level_and_message(s, problem)
    items: dict[str, str] = {
        "input_rate_hz": f"{s.input_rate_hz:.2f}",
        "processing_latency_ms_median": f"{s.processing_ms_median:.2f}",
        "processing_latency_ms_p95": f"{s.processing_ms_p95:.2f}",
        "stamp_age_ms_median": f"{s.stamp_age_ms_median:.2f}",
        "stamp_age_ms_p95": f"{s.stamp_age_ms_p95:.2f}",
        "stamp_clock_mismatch_frames": str(s.stamp_clock_mismatch),
        "frames_received": str(s.frames_received),
        "frames_processed": str(s.frames_processed),
        "frames_dropped_stale": str(s.frames_dropped_stale),
        "bad_frames": str(s.bad_frames_total),
        **{f"bad_frames.{k}": str(v) for k, v in sorted(s.bad_frames.items())},
        "seconds_since_last_input": f"{s.seconds_since_last_input:.2f}",
        **static,
    }
    return DiagnosticStatus(level=level, name=name, message=message,
                            hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=v) for k, v in items.items()])


def diagnostic_array(statuses: list[DiagnosticStatus], stamp_ns: int) -> DiagnosticArray:
    return DiagnosticArray(header=make_header(stamp_ns, ""), status=statuses)


def values_of(status: DiagnosticStatus) -> dict[str, str]:
    """The key/value pairs of a status as a dict (for tests and the consumer)."""
    return {kv.key: kv.value for kv in status.values}
