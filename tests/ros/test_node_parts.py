"""ROS-free parts of the node: newest-wins slot, stats/diagnostics, default model paths."""

from __future__ import annotations

import threading

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from roadside_perception.errors import ConfigError
from roadside_perception.model_paths import resolve_calibration_path, resolve_model_path
from roadside_perception.ros.diagnostics import NodeStats, diagnostic_status, values_of
from roadside_perception.ros.latest import LatestSlot
from roadside_perception.ros.params import DetectorConfig, describe


def test_latest_slot_keeps_newest_and_reports_drops() -> None:
    slot: LatestSlot[int] = LatestSlot()
    assert slot.put(1) is False
    assert slot.put(2) is True              # 1 was never taken: stale
    assert slot.take(0.0) == 2
    assert slot.take(0.01) is None
    got: list[int | None] = []
    t = threading.Thread(target=lambda: got.append(slot.take(5.0)))
    t.start()
    slot.put(3)
    t.join(2.0)
    assert got == [3]
    slot.close()
    assert slot.take(5.0) is None           # closed: returns at once


def test_latest_slot_hands_off_to_a_waiting_taker_only() -> None:
    """put(hand_off_s): returns once a waiting taker has the item (it never returns first);
    with nobody waiting, or a taker that never comes back, it does not block past hand_off_s."""
    import time

    slot: LatestSlot[int] = LatestSlot()
    t0 = time.monotonic()
    assert slot.put(1, hand_off_s=5.0) is False   # nobody waiting: at once
    assert time.monotonic() - t0 < 1.0 and slot.take(0.0) == 1
    events: list[str] = []

    def taker() -> None:
        item = slot.take(5.0)
        time.sleep(0.05)  # the putter must already be unblocked by the take itself
        events.append(f"took {item}")

    for k in range(20):
        th = threading.Thread(target=taker)
        th.start()
        while not slot._waiting:  # the taker is blocked in take()
            time.sleep(0.001)
        assert slot.put(10 + k, hand_off_s=5.0) is False
        assert not slot._has_item  # already taken when put returned
        events.append("put returned")
        th.join(2.0)
        assert events[-2:] == ["put returned", f"took {10 + k}"]
    # a taker that has timed out is not waited for
    assert slot.take(0.01) is None
    t0 = time.monotonic()
    slot.put(99, hand_off_s=5.0)
    assert time.monotonic() - t0 < 1.0 and slot.take(0.0) == 99


class FakeClock:
    def __init__(self) -> None:
        self.ns = 0

    def __call__(self) -> int:
        return self.ns


def test_stats_rates_percentiles_and_levels() -> None:
    clock = FakeClock()
    stats = NodeStats(window=100, rate_window_s=2.0, clock_ns=clock)
    for i in range(21):                      # 10 Hz for 2 s
        clock.ns = i * 100_000_000
        stats.on_received()
        stats.on_processed(processing_ns=(i + 1) * 1_000_000, stamp_age_ns=5_000_000)
    stats.on_dropped_stale(2)
    stats.on_bad("bad_step")
    s = stats.snapshot()
    assert s.input_rate_hz == pytest.approx(10.0)
    assert s.processing_ms_median == pytest.approx(11.0)
    assert s.processing_ms_p95 == pytest.approx(20.0)
    assert (s.frames_received, s.frames_processed, s.frames_dropped_stale) == (21, 21, 2)
    status = diagnostic_status(s, "n", "cam", None, {"model_loaded": "true"})
    assert status.level == DiagnosticStatus.WARN and "1 bad frame" in status.message
    values = values_of(status)
    assert values["bad_frames.bad_step"] == "1" and values["frames_dropped_stale"] == "2"
    assert diagnostic_status(stats.snapshot(), "n", "c", None, {}).level == DiagnosticStatus.OK
    clock.ns += 6_000_000_000                 # no input for 6 s
    assert "no input" in diagnostic_status(stats.snapshot(), "n", "c", None, {}).message
    dead = diagnostic_status(stats.snapshot(), "n", "c", "thread died", {})
    assert dead.level == DiagnosticStatus.ERROR


def test_internal_errors_turn_error_until_reported() -> None:
    clock = FakeClock()
    stats = NodeStats(clock_ns=clock)
    stats.on_received()
    stats.on_bad("internal_error", error=True)
    assert stats.snapshot(report=False).errors_since_last_snapshot == 1      # a peek keeps it
    status = diagnostic_status(stats.snapshot(), "n", "c", None, {})
    assert status.level == DiagnosticStatus.ERROR and "1 internal error" in status.message
    assert values_of(status)["bad_frames.internal_error"] == "1"
    assert diagnostic_status(stats.snapshot(), "n", "c", None, {}).level == DiagnosticStatus.OK


def test_default_model_search(tmp_path) -> None:
    empty, models = tmp_path / "a", tmp_path / "models"
    empty.mkdir()
    models.mkdir()
    with pytest.raises(ConfigError, match=r"no default model was found \(looked in .*a"):
        resolve_model_path("", [empty, models])
    (models / "b.pt").write_bytes(b"")
    assert resolve_model_path("", [empty, models]) == models / "b.pt"
    (models / "c.pt").write_bytes(b"")
    with pytest.raises(ConfigError, match=r"several models \['b.pt', 'c.pt'\]"):
        resolve_model_path("", [models])
    (models / "default.pt").write_bytes(b"")
    assert resolve_model_path("", [models]) == models / "default.pt"
    with pytest.raises(ConfigError, match=r"'model_path' = '/no/such.pt': no such file"):
        resolve_model_path("/no/such.pt")


def test_default_calibration_beside_model(tmp_path) -> None:
    model = tmp_path / "default.pt"
    with pytest.raises(ConfigError, match=r"default.calibration.yaml"):
        resolve_calibration_path("", model)
    (tmp_path / "calibration.yaml").write_text("x")
    assert resolve_calibration_path("", model) == tmp_path / "calibration.yaml"
    (tmp_path / "default.calibration.yaml").write_text("x")
    assert resolve_calibration_path("", model) == tmp_path / "default.calibration.yaml"
    with pytest.raises(ConfigError, match=r"'calibration' = 'nope.yaml': no such file"):
        resolve_calibration_path("nope.yaml", model)


def test_every_parameter_has_a_description() -> None:
    rows = describe(DetectorConfig)
    assert {r[0] for r in rows} >= {"model_path", "calibration", "frame_id", "qos_reliability",
                                    "qos_depth", "publish_debug_image"}
    assert all(r[3] for r in rows), [r[0] for r in rows if not r[3]]
    assert DetectorConfig().input_qos().depth == 1
