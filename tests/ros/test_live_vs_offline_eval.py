"""Live run == offline run: ``play`` -> detector node -> ``record`` -> ``eval --detections`` gives
the metrics of offline ``eval`` (model run on the bag) on the same sample bag (real rclpy).

Everything runs in this process on the fixture's Context: the detector node (namespace
``/camera``, reliable input) is spun by the harness executor in the test thread, while
:func:`run_record` (``/camera/vehicle_states`` + ``/camera/vehicles``) and :func:`run_play`
(``bags/sample/bag`` at ``RATE``) run in threads with their own executors, exactly the code the
``bag_tool`` CLI runs. The play rate leaves the node ~5x the time it needs per frame, and the test
asserts that every played frame was processed (none dropped as stale, none bad): with all frames
processed both runs feed the same images, in the same order, to the same Perception + Tracker,
so the metrics must agree: exactly against offline ``eval`` with ``batch_size=1`` (the node
infers one image at a time; torch runs 1 thread, deterministic), and within ``ABS_TOL`` (float32
noise of batched convolutions) against the default batch of 8. Stamps of every recorded output
must be the image stamps of the bag.

Model: ``$RP_TEST_MODEL`` if set (any checkpoint, e.g. a copy of a training run's ``last.pt``),
else the default model (``models/default.pt``; its absence is a failure: it is committed). The
node gets the sample's calibration explicitly (the model's site is the sample's site).
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from rclpy.parameter import Parameter
from roadside_msgs_py import VehicleStateArray
from roadside_perception.bag.reader import open_bag
from roadside_perception.errors import ConfigError
from roadside_perception.evaluation.offline import EvalConfig, run_eval
from roadside_perception.ros.bag_play import run_play
from roadside_perception.ros.bag_record import run_record
from roadside_perception.ros.diagnostics import StatsSnapshot
from ros_helpers import RosHarness

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "bags" / "sample"
IMAGE_TOPIC = "/camera/image_raw/compressed"
STATES_TOPIC = "/camera/vehicle_states"
POSES_TOPIC = "/camera/vehicles"
RATE = 0.5              # 60 frames at 10 Hz -> 12 s; the node needs ~40 ms of the 200 ms
CFG = EvalConfig(figures=False)
RESULT_KEYS = ("frames", "counts", "precision", "recall", "coverage_per_vehicle",
               "position_error_m", "size_error_m", "yaw_error_deg", "speed_error_mps",
               "id_switches", "per_vehicle", "near_fov_edge", "inside")
# live vs offline with batch 1: equal, bit for bit. Live vs offline batched (8, the CLI default):
# max |live - offline| over every number under the key (n, mean, median, p95, max, ...);
# measured <= 1.1e-6 m, 8.5e-6 m/s, 1.6e-5 deg, 6.2e-5 in per_vehicle; counts identical.
ABS_TOL = {"frames": 0, "counts": 0, "precision": 0.0, "recall": 0.0, "id_switches": 0,
           "coverage_per_vehicle": 0.0, "position_error_m": 1e-3, "size_error_m": 1e-3,
           "speed_error_mps": 1e-3, "yaw_error_deg": 1e-2, "per_vehicle": 1e-2,
           "near_fov_edge": 1e-2, "inside": 1e-2}


def _max_abs_diff(a: Any, b: Any, where: str) -> float:
    """Largest |a - b| over the numbers of two metrics trees, which must have the same shape."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), f"{where}: keys differ"
        return max((_max_abs_diff(a[k], b[k], f"{where}.{k}") for k in a), default=0.0)
    if isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), f"{where}: lengths differ"
        return max((_max_abs_diff(x, y, f"{where}[{i}]") for i, (x, y) in
                    enumerate(zip(a, b, strict=True))), default=0.0)
    if isinstance(a, (int, float)) and not isinstance(a, bool):
        assert isinstance(b, (int, float)), f"{where}: {a!r} vs {b!r}"
        if math.isnan(a) or math.isnan(b):
            assert math.isnan(a) and math.isnan(b), f"{where}: {a!r} vs {b!r}"
            return 0.0
        return abs(a - b)
    assert a == b, f"{where}: {a!r} vs {b!r}"
    return 0.0


def _model() -> Path:
    override = os.environ.get("RP_TEST_MODEL")
    if override:
        if not Path(override).is_file():
            pytest.fail(f"RP_TEST_MODEL={override!r} is not a file; expected a checkpoint")
        return Path(override)
    from roadside_perception.model_paths import resolve_model_path

    try:
        return resolve_model_path("")
    except ConfigError as err:  # the bundled model is part of the repository
        pytest.fail(f"no default model (set RP_TEST_MODEL=PATH to test another): {err}")


def _in_thread(fn: Callable[..., int], *args: Any, **kwargs: Any,
               ) -> tuple[threading.Thread, list[int]]:
    result: list[int] = []
    t = threading.Thread(target=lambda: result.append(fn(*args, **kwargs)), daemon=True)
    t.start()
    return t, result


def _image_stamps(bag: Path) -> list[int]:
    return [m.msg.header.stamp.sec * 10**9 + m.msg.header.stamp.nanosec
            for m in open_bag(bag).messages([IMAGE_TOPIC])]


def _live_run(ros: RosHarness, model: Path, out: Path, n_frames: int) -> StatsSnapshot:
    """Play the sample bag through the node while recording its outputs into ``out``."""
    from roadside_perception.ros.detector_node import DetectorNode

    node = ros.add_node(DetectorNode(context=ros.ctx, namespace="camera", parameter_overrides=[
        Parameter("model_path", value=str(model)),
        Parameter("calibration", value=str(SAMPLE / "calibration.yaml")),
        Parameter("num_threads", value=1), Parameter("qos_reliability", value="reliable"),
        Parameter("qos_depth", value=1)]))
    rec, rec_rc = _in_thread(run_record, [f"{STATES_TOPIC}:std_msgs/msg/String",
                                          f"{POSES_TOPIC}:geometry_msgs/msg/PoseArray"],
                             out, duration_s=60.0, max_messages=2 * n_frames, context=ros.ctx)
    assert ros.spin_until(lambda: all(ros.probe.count_subscribers(t) >= 1
                                      for t in (STATES_TOPIC, POSES_TOPIC)), timeout_s=10), (
        "the recorder's subscriptions did not appear")
    play, play_rc = _in_thread(run_play, SAMPLE / "bag", rate=RATE, topics=[IMAGE_TOPIC],
                               wait_for_subscribers_s=5.0, context=ros.ctx)
    budget_s = n_frames / 10.0 / RATE + 20.0
    done = ros.spin_until(lambda: not play.is_alive() and not rec.is_alive(), budget_s)
    stats = node.stats.snapshot()
    assert done, f"play/record still running after {budget_s} s; node stats {stats}"
    assert (play_rc, rec_rc) == ([0], [0])
    assert (stats.frames_received, stats.frames_processed) == (n_frames, n_frames), stats
    assert stats.frames_dropped_stale == 0 and stats.bad_frames == {}, stats
    return stats


@pytest.mark.slow  # ~15 s: 60 frames live at half rate
def test_live_run_metrics_equal_offline_eval(ros: RosHarness, tmp_path: Path) -> None:
    assert (SAMPLE / "bag").is_dir() and (SAMPLE / "run.json").is_file(), (
        f"the committed sample run is missing under {SAMPLE}")
    model = _model()
    stamps = _image_stamps(SAMPLE / "bag")
    t0 = time.monotonic()
    stats = _live_run(ros, model, tmp_path / "live", len(stamps))
    t_live = time.monotonic() - t0

    recorded = open_bag(tmp_path / "live")
    states = [VehicleStateArray.from_json(m.msg.data)
              for m in recorded.messages([STATES_TOPIC])]
    poses = [m.msg.header.stamp.sec * 10**9 + m.msg.header.stamp.nanosec
             for m in recorded.messages([POSES_TOPIC])]
    assert [s.header.stamp_ns for s in states] == stamps       # image stamps, every frame
    assert poses == stamps

    offset_ns = int(json.loads((SAMPLE / "run.json").read_text())["uav_t0_stamp_ns"])
    live = run_eval(tmp_path / "live", tmp_path / "eval_live", gt=SAMPLE / "uav_tracks.csv",
                    calibration=SAMPLE / "calibration.yaml", offset_ns=offset_ns,
                    detections=True, cfg=CFG)
    on_disk = json.loads((tmp_path / "eval_live" / "metrics.json").read_text())
    assert on_disk["inputs"]["mode"] == "detections" and on_disk["frames"] == len(stamps)
    assert live["counts"]["tp"] > 0, "no true positive: the comparison would be vacuous"

    # the node infers one image at a time: offline with batch 1 must agree to the last bit
    single = run_eval(SAMPLE, tmp_path / "eval_single", model=model,
                      cfg=replace(CFG, batch_size=1))
    assert single["time_offset"]["uav_t0_stamp_ns"] == offset_ns
    exact = {k: _max_abs_diff(live[k], single[k], k) for k in RESULT_KEYS}   # NaN == NaN here
    assert all(d == 0 for d in exact.values()), f"live vs offline batch 1: {exact}"

    # offline as `bag_tool eval` runs it (batches of 8): float32 noise only
    batched = run_eval(SAMPLE, tmp_path / "eval_batched", model=model, cfg=CFG)
    for key in ("frames", "counts", "id_switches", "recall", "precision"):
        assert live[key] == batched[key], (key, live[key], batched[key])
    diffs = {k: _max_abs_diff(live[k], batched[k], k) for k in RESULT_KEYS}
    for key, tol in ABS_TOL.items():
        assert diffs[key] <= tol, f"{key}: max |live - offline| {diffs[key]!r} > {tol}"
    print(f"live run {t_live:.1f} s, node processing median {stats.processing_ms_median:.0f} ms;"
          f" max |live - offline batched| per key {diffs}")
