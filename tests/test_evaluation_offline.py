"""End-to-end offline evaluation with a fake perception (no model): pinned metrics."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml
from roadside_msgs_py import Header, TrackStatus, VehicleState, VehicleStateArray
from roadside_perception.bag.writer import BagWriter, compressed_image, image, string
from roadside_perception.cli.bag_tool import run
from roadside_perception.detection import Detection
from roadside_perception.errors import ConfigError, EvaluationError
from roadside_perception.evaluation.offline import EvalConfig, detect_plan, run_eval
from roadside_perception.evaluation.truth import load_truth
from roadside_perception.geometry import CameraPose, wrap_angle
from roadside_perception.ground_truth.align import GroundTruthInterpolator

T0 = 1_700_000_000_000_000_000  # first roadside frame
UAV_T0 = T0 - 1_300_000_000  # roadside stamp at UAV time zero (UAV starts 1.3 s earlier)
FPS = 10
N_FRAMES = 60
K = [[400.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]]


def _calibration(path: Path) -> None:
    pose = CameraPose.from_look_at([0.0, -30.0, 12.0], [0.0, 5.0, 0.0])
    H = pose.H_ground_to_cam(np.array(K))
    doc = {"format": "roadside-calibration", "version": 1, "site_id": "test-site",
           "camera": {"model": "pinhole", "width": 640, "height": 480, "K": K, "dist": []},
           "pose": {"position_m": pose.position_m.tolist(),
                    "R_world_cam": pose.R_world_cam.tolist()},
           "homography": {"H_ground_to_cam": H.tolist()}, "fov": {"max_range_m": 80.0},
           "grid": {"x_min_m": -32, "x_max_m": 32, "y_min_m": -32, "y_max_m": 32}}
    path.write_text(yaml.safe_dump(doc))


def _uav_csv(path: Path) -> None:
    """Two noise-free straight-line vehicles at 60 Hz over 10 s of UAV time.

    Vehicle 1 drives East along y = 2 and enters the FoV (left border near x = -28.6) about
    1.5 s after the first frame; vehicle 2 drives South along x = 3, inside the FoV throughout.
    """
    lines = ["t_s,vehicle_id,x_m,y_m,yaw_rad,width_m,length_m"]
    for i in range(600):
        t = i / 60
        lines.append(f"{t:.6f},1,{-40 + 4 * t:.6f},2.0,0.0,1.8,4.5")
        lines.append(f"{t:.6f},2,3.0,{25 - 3 * t:.6f},{-math.pi / 2:.6f},2.0,5.0")
    path.write_text("\n".join(lines) + "\n")


def _stamps() -> list[int]:
    return [T0 + i * 1_000_000_000 // FPS for i in range(N_FRAMES)]


def _write_bag(path: Path, storage: str = "mcap") -> None:
    ok, jpg = cv2.imencode(".jpg", np.zeros((480, 640, 3), np.uint8))
    with BagWriter(path, storage=storage) as bag:
        for s in _stamps():
            bag.write("/camera/image_raw/compressed", s,
                      compressed_image(s, "roadside_camera", jpg.tobytes()))


@pytest.fixture()
def run_dir(tmp_path: Path) -> Path:
    d = tmp_path / "s1_r5"
    d.mkdir()
    _calibration(d / "calibration.yaml")
    _uav_csv(d / "uav_tracks.csv")
    _write_bag(d / "bag")
    (d / "run.json").write_text(json.dumps({"uav_t0_stamp_ns": UAV_T0, "fps": FPS}))
    return d


class FakePerception:
    """Predictions = the smoothed ground truth, optionally shifted in x and yaw."""

    def __init__(self, run_dir: Path, dx_m: float = 0.0, dyaw_rad: float = 0.0,
                 dv_mps: float = 0.0) -> None:
        self.interp = GroundTruthInterpolator(load_truth(run_dir / "uav_tracks.csv"), UAV_T0)
        self.dx, self.dyaw, self.dv = dx_m, dyaw_rad, dv_mps

    def state(self, stamp_ns: int) -> VehicleStateArray:
        st = self.interp.states_at(stamp_ns)
        vs = [VehicleState(track_id=int(v) + 100, x_m=float(st.x_m[k]) + self.dx,
                           y_m=float(st.y_m[k]), yaw_rad=float(wrap_angle(st.yaw_rad[k] +
                                                                          self.dyaw)),
                           width_m=float(st.width_m[k]), length_m=float(st.length_m[k]),
                           speed_mps=float(st.speed_mps[k]) + self.dv, vx_mps=0.0, vy_mps=0.0,
                           yaw_rate_rps=0.0, score=0.9, pos_std_m=0.1, vel_std_mps=0.1, age=5,
                           status=TrackStatus.CONFIRMED)
              for k, v in enumerate(st.vehicle_id)]
        return VehicleStateArray(Header(stamp_ns, "intersection"), "test-site", "cam", tuple(vs))

    def process_batch(self, stamps: list[int], images: list[np.ndarray]) -> list[Any]:
        assert all(im.shape == (480, 640, 3) for im in images)
        return [self.state(s) for s in stamps]


class SplitPerception(FakePerception):
    """Exposes the detector / tracker split of :class:`rp.pipeline.Perception`: the detector
    output has the yaw off by ``det_dyaw_rad``, the tracked states are exact (as a tracker that
    takes its yaw from the direction of motion would give)."""

    def __init__(self, run_dir: Path, det_dyaw_rad: float) -> None:
        super().__init__(run_dir)
        self.det_dyaw = det_dyaw_rad
        self.pending: list[int] = []
        self.last_detections: list[Detection] = []

    def detect(self, images: list[np.ndarray]) -> list[list[Detection]]:
        stamps, self.pending = self.pending[:len(images)], self.pending[len(images):]
        return [[Detection(v.x_m, v.y_m, v.width_m, v.length_m,
                           float(wrap_angle(v.yaw_rad + self.det_dyaw)), 0.9)
                 for v in self.state(s).vehicles] for s in stamps]

    def process_detections(self, stamp_ns: int, detections: list[Detection]) -> Any:
        self.last_detections = list(detections)
        return self.state(stamp_ns)


def _eval(run_dir: Path, out: Path, perception: Any, **kw: Any) -> dict[str, Any]:
    cfg = EvalConfig(figures=kw.pop("figures", False), **kw.pop("cfg", {}))
    return run_eval(run_dir, out, perception=perception, cfg=cfg, **kw)


def test_perfect_predictions_zero_error(run_dir: Path, tmp_path: Path) -> None:
    m = _eval(run_dir, tmp_path / "out", FakePerception(run_dir), figures=True)
    assert m["frames"] == N_FRAMES
    assert m["recall"] == 1.0 and m["precision"] == 1.0
    assert m["counts"]["tp"] > N_FRAMES  # both vehicles visible most of the time
    for key in ("position_error_m", "yaw_error_deg", "speed_error_mps", "size_error_m"):
        assert m[key]["max"] == pytest.approx(0.0, abs=1e-9), key
    assert m["id_switches"] == 0
    assert set(m["coverage_per_vehicle"]) == {"1", "2"}
    assert all(c == 1.0 for c in m["coverage_per_vehicle"].values())
    assert m["time_offset"] == {"uav_t0_stamp_ns": UAV_T0, "source": "run.json"}
    edge, inside = m["near_fov_edge"]["counts"], m["inside"]["counts"]
    assert 10 <= edge["tp"] <= 17  # vehicle 1: 1 s after its entry (+ 2 m from the border)
    assert edge["tp"] + inside["tp"] == m["counts"]["tp"]
    assert m["counts"]["ignored"] >= 10  # vehicle 1 before its entry: don't care, not an FP
    assert m["per_vehicle"]["1"]["frames"] < N_FRAMES == m["per_vehicle"]["2"]["frames"]
    out = tmp_path / "out"
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["recall"] == 1.0 and saved["stopped_at"] is None
    rows = (out / "matches.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,frame,stamp_ns,kind,vehicle_id,track_id")
    assert len(rows) == 1 + m["counts"]["tp"] + m["counts"]["ignored"]
    per_frame = (out / "frames.csv").read_text().splitlines()
    assert per_frame[0].startswith("frame,stamp_ns,t_s,n_pred,n_gt,tp,fp,fn,ignored")
    assert len(per_frame) == 1 + N_FRAMES
    assert per_frame[-1].split(",")[3:9] == ["2", "2", "2", "0", "0", "0"]
    for name in ("a_topview", "b_roadside", "c_yaw", "d_speed", "e_yaw_error", "f_speed_error"):
        assert (out / f"fig_{name}.png").stat().st_size > 1000
    report = (out / "report.md").read_text()
    assert "![c_yaw](fig_c_yaw.png)" in report and "| all | 1.000 | 1.000 |" in report


@pytest.mark.parametrize(("dx", "dyaw_deg", "dv"), [(0.5, 0.0, 0.0), (0.0, 7.0, 0.0),
                                                    (1.2, -3.0, 0.4)])
def test_known_shift_gives_that_error(run_dir: Path, tmp_path: Path, dx: float,
                                      dyaw_deg: float, dv: float) -> None:
    m = _eval(run_dir, tmp_path / "o", FakePerception(run_dir, dx, math.radians(dyaw_deg), dv))
    assert m["recall"] == 1.0
    assert m["position_error_m"]["mean"] == pytest.approx(dx, abs=1e-9)
    assert m["position_error_m"]["p95"] == pytest.approx(dx, abs=1e-9)
    assert m["yaw_error_deg"]["mean"] == pytest.approx(abs(dyaw_deg), abs=1e-9)
    assert m["yaw_error_deg"]["bias_deg"] == pytest.approx(dyaw_deg, abs=1e-9)
    assert m["speed_error_mps"]["median"] == pytest.approx(dv, abs=1e-9)


def test_beyond_gate_is_a_miss_and_a_false_positive(run_dir: Path, tmp_path: Path) -> None:
    m = _eval(run_dir, tmp_path / "o", FakePerception(run_dir, dx_m=2.5))
    assert m["counts"]["tp"] == 0 and m["recall"] == 0.0 and m["precision"] == 0.0


def test_time_offset_is_recovered(run_dir: Path, tmp_path: Path) -> None:
    (run_dir / "run.json").unlink()
    m = _eval(run_dir, tmp_path / "o", FakePerception(run_dir))
    assert m["time_offset"]["source"] == "estimate"
    assert abs(m["time_offset"]["uav_t0_stamp_ns"] - UAV_T0) <= 2_000_000
    assert m["position_error_m"]["max"] < 0.01


def test_no_time_overlap_names_both_ranges(run_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(EvaluationError, match=r"does not overlap the bag .* ground truth covers "
                       r"stamps \[\d+, \d+\] ns .* bag frames \[\d+, \d+\] ns"):
        _eval(run_dir, tmp_path / "o", FakePerception(run_dir), offset_ns=UAV_T0 + 10**12)


def test_detections_mode_equals_model_mode(run_dir: Path, tmp_path: Path) -> None:
    fake = FakePerception(run_dir, dx_m=0.3)
    with BagWriter(tmp_path / "live") as bag:
        for s in _stamps():
            bag.write("/vehicle_states", s + 5_000_000, string(fake.state(s).to_json()))
    a = _eval(run_dir, tmp_path / "a", fake)
    b = run_eval(tmp_path / "live", tmp_path / "b", gt=run_dir / "uav_tracks.csv",
                 calibration=run_dir / "calibration.yaml", offset_ns=UAV_T0, detections=True,
                 cfg=EvalConfig(figures=False))
    assert b["inputs"]["topic"] == "/vehicle_states"
    for key in ("counts", "position_error_m", "yaw_error_deg", "id_switches"):
        assert a[key] == b[key], key


def test_truncated_bag_reports_where_it_stopped(run_dir: Path, tmp_path: Path) -> None:
    data = (run_dir / "bag" / "bag.mcap").read_bytes()
    shutil.rmtree(run_dir / "bag")
    (run_dir / "bag").mkdir()
    (run_dir / "bag" / "bag.mcap").write_bytes(data[: len(data) * 2 // 3])  # no metadata.yaml
    m = _eval(run_dir, tmp_path / "o", FakePerception(run_dir))
    assert 0 < m["frames"] < N_FRAMES
    assert m["stopped_at"]["messages_read"] == m["frames"]
    assert "stopped at byte" in m["stopped_at"]["description"]
    assert "reading stopped early" in (tmp_path / "o" / "report.md").read_text()


def test_cli_missing_topic_lists_present(run_dir: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    rc = run("eval", bag=run_dir, out=tmp_path / "o", topic="/image_raw", model=Path("x.pt"))
    assert rc == 1
    err = capsys.readouterr().err
    assert "no topic '/image_raw'; present: /camera/image_raw/compressed" in err


def test_cli_info(run_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run("info", bag=run_dir / "bag", json=True) == 0
    doc = json.loads(capsys.readouterr().out)
    t = doc["topics"]["/camera/image_raw/compressed"]
    assert t["count"] == N_FRAMES and t["rate_hz"] == pytest.approx(FPS)
    assert doc["duration_s"] == pytest.approx((N_FRAMES - 1) / FPS)
    assert run("info", bag=run_dir / "bag") == 0
    assert "sensor_msgs/msg/CompressedImage" in capsys.readouterr().out


def test_sqlite3_bag_with_raw_images_and_rerun_overwrites(run_dir: Path, tmp_path: Path) -> None:
    shutil.rmtree(run_dir / "bag")
    with BagWriter(run_dir / "bag", storage="sqlite3") as bag:
        for s in _stamps():
            bag.write("/cam/image_raw", s, image(s, "roadside_camera",
                                                 np.zeros((480, 640, 3), np.uint8)))
        bag.write("/cam/note", _stamps()[0], string("not an image"))
    out = tmp_path / "o"
    first = _eval(run_dir, out, FakePerception(run_dir), figures=True)
    assert first["inputs"]["topic"] == "/cam/image_raw" and first["recall"] == 1.0
    _eval(run_dir, out, FakePerception(run_dir, dx_m=0.25))
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["position_error_m"]["mean"] == pytest.approx(0.25)
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temp files left


def test_exact_truth_csv_is_used_when_present(run_dir: Path, tmp_path: Path) -> None:
    fake = FakePerception(run_dir)
    lines = ["frame,stamp_ns,vehicle_id,class,x_m,y_m,yaw_rad,width_m,length_m,height_m,"
             "speed_mps,vx_mps,vy_mps,yaw_rate_rps,in_fov,visible_fraction"]
    for i, s in enumerate(_stamps()):
        for v in fake.state(s).vehicles:
            lines.append(f"{i},{s},{v.track_id - 100},car,{v.x_m + 0.1},{v.y_m},{v.yaw_rad},"
                         f"{v.width_m},{v.length_m},1.5,{v.speed_mps},0,0,0,1,1.0")
    (run_dir / "truth.csv").write_text("\n".join(lines) + "\n")
    m = _eval(run_dir, tmp_path / "o", fake)
    assert m["position_error_m"]["mean"] == pytest.approx(0.0, abs=1e-9)
    assert m["exact_truth"]["recall"] == 1.0
    assert m["exact_truth"]["position_error_m"]["mean"] == pytest.approx(0.1, abs=1e-6)


def test_cli_info_damaged_and_play_record_dispatch(run_dir: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str],
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    data = (run_dir / "bag" / "bag.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    proc = subprocess.run([sys.executable, "-m", "roadside_perception.cli.bag_tool", "info",
                           str(tmp_path / "cut.mcap")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    warned = [ln for ln in proc.stderr.splitlines() if ln.startswith("WARNING:")]
    assert len(warned) == 1 and "damaged bag" in warned[0] and "stopped at byte" in warned[0]
    assert "Traceback" not in proc.stderr and "1 warning(s)" in proc.stdout
    assert run("info", bag=tmp_path / "none.mcap") == 1
    assert "does not exist" in capsys.readouterr().err

    import types

    calls: list[tuple[str, Any, dict[str, Any]]] = []
    play = types.ModuleType("roadside_perception.ros.bag_play")
    play.run_play = lambda bag, **kw: calls.append(("play", bag, kw)) or 0  # type: ignore
    rec = types.ModuleType("roadside_perception.ros.bag_record")
    rec.run_record = lambda topics, out, **kw: calls.append(("record", topics, kw)) or 0  # type: ignore
    monkeypatch.setitem(sys.modules, "roadside_perception.ros.bag_play", play)
    monkeypatch.setitem(sys.modules, "roadside_perception.ros.bag_record", rec)
    from roadside_perception.cli.bag_tool import build_parser

    args = vars(build_parser().parse_args(["play", "b", "--rate", "2", "--loop"]))
    assert run(**args) == 0
    args = vars(build_parser().parse_args(["record", "/a", "/b:std_msgs/msg/String", "--out",
                                           "o", "--duration-s", "3"]))
    assert run(**args) == 0
    assert calls[0][:2] == ("play", Path("b"))
    assert calls[0][2] | {"rate": 2.0, "loop": True, "topics": None, "start_paused": False,
                          "clock_hz": None, "restamp": False} == calls[0][2]
    assert calls[1][0:2] == ("record", ["/a", "/b:std_msgs/msg/String"])
    assert calls[1][2]["duration_s"] == 3.0


def test_info_and_eval_do_not_load_rclpy(run_dir: Path, tmp_path: Path) -> None:
    code = ("import sys\n"
            "from pathlib import Path\n"
            "from roadside_perception.cli.bag_tool import run\n"
            f"assert run('info', bag=Path({str(run_dir / 'bag')!r})) == 0\n"
            f"run('eval', bag=Path({str(run_dir)!r}), out=Path({str(tmp_path / 'o')!r}),"
            f" model=Path({str(tmp_path / 'missing.pt')!r}))\n"
            "assert 'rclpy' not in sys.modules, 'rclpy was imported'\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert "missing.pt" in res.stderr  # eval reached the model step without rclpy


def test_cli_eval_backend_and_threads_reach_the_perception(
        run_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from roadside_perception import pipeline
    from roadside_perception.cli.bag_tool import build_parser

    seen: list[dict[str, Any]] = []

    def fake_build(model: Path, **kw: Any) -> Any:
        seen.append(kw)
        raise ConfigError("stop here")  # the arguments are what this test is about

    monkeypatch.setattr(pipeline, "build_perception", fake_build)
    argv = ["eval", str(run_dir), "--model", str(tmp_path / "m.pt"), "--out", str(tmp_path / "o")]
    assert run(**vars(build_parser().parse_args(argv))) == 1
    # default: the detection plan's threads per session (1 where it detects in several threads)
    assert seen[-1]["backend"] == "auto"
    assert seen[-1]["num_threads"] == detect_plan(EvalConfig())[1]
    assert run(**vars(build_parser().parse_args(argv + ["--backend", "torch",
                                                        "--threads", "1"]))) == 1
    assert seen[-1]["backend"] == "torch" and seen[-1]["num_threads"] == 1


def test_detector_output_is_scored_beside_the_tracked_states(run_dir: Path,
                                                             tmp_path: Path) -> None:
    fake = SplitPerception(run_dir, det_dyaw_rad=math.radians(30.0))
    fake.pending = _stamps()  # the fake detector's frames, in bag order
    # the fake's detect() relies on being called batch after batch in bag order (a real one is
    # a function of the images): one detection thread
    m = _eval(run_dir, tmp_path / "o", fake, cfg={"detect_workers": 1})
    assert m["yaw_error_deg"]["max"] == pytest.approx(0.0, abs=1e-9)
    det = m["detector"]
    assert det["counts"] == m["counts"] and det["recall"] == 1.0
    assert det["yaw_error_deg"]["median"] == pytest.approx(30.0, abs=1e-6)
    assert det["position_error_m"]["max"] == pytest.approx(0.0, abs=1e-9)
    assert det["speed_error_mps"]["n"] == 0  # detections carry no speed
    assert "id_switches" not in det and "per_vehicle" not in det
    assert m["position_error_m_ungated"]["n"] == m["counts"]["tp"] + m["counts"]["fn"]
    report = (tmp_path / "o" / "report.md").read_text()
    assert "| detector, before tracking | 1.000 | 1.000 |" in report
    assert "30.00" in report.split("| detector, before tracking |")[1].splitlines()[0]
    plain = _eval(run_dir, tmp_path / "p", FakePerception(run_dir))  # no detect(): no section
    assert "detector" not in plain


class StagedPerception(FakePerception):
    """The real Perception's split: ``detect`` (any thread) + ``process_detections`` (in
    order); records which thread detected and in which order frames were tracked."""

    def __init__(self, run_dir: Path, fail_at_batch: int | None = None) -> None:
        super().__init__(run_dir)
        self.fail_at_batch = fail_at_batch
        self.detect_threads: set[str] = set()
        self.tracked: list[int] = []
        self.track_threads: set[str] = set()
        self.switch_intervals: set[float] = set()
        self.batches = 0
        self.last_detections: list[Any] = []  # no ground detections: an empty detector section

    def detect(self, images: list[np.ndarray]) -> list[list[Any]]:
        import threading

        self.detect_threads.add(threading.current_thread().name)
        self.batches += 1
        if self.batches == self.fail_at_batch:
            raise EvaluationError("detector broke on this batch")
        return [[im.shape] for im in images]

    def process_detections(self, stamp_ns: int, dets: list[Any]) -> VehicleStateArray:
        import sys
        import threading

        assert dets == [(480, 640, 3)]
        self.tracked.append(stamp_ns)
        self.track_threads.add(threading.current_thread().name)
        self.switch_intervals.add(sys.getswitchinterval())
        return self.state(stamp_ns)


def test_short_switch_interval_overlapping_passes_restore_the_interval() -> None:
    """Two evaluations' passes in one process that overlap (A starts, B starts, A ends, B
    ends): short until the last ends, then the interval from before the first."""
    from roadside_perception.evaluation.offline import SWITCH_INTERVAL_S, short_switch_interval

    own = sys.getswitchinterval()
    try:
        sys.setswitchinterval(0.004)
        a, b = short_switch_interval(), short_switch_interval()
        a.__enter__()
        assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL_S)
        b.__enter__()
        a.__exit__(None, None, None)
        assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL_S)  # B still runs
        b.__exit__(None, None, None)
        assert sys.getswitchinterval() == pytest.approx(0.004)
        with pytest.raises(RuntimeError), short_switch_interval():  # restored on an error too
            raise RuntimeError("pass failed")
        assert sys.getswitchinterval() == pytest.approx(0.004)
        sys.setswitchinterval(0.0005)  # already shorter: kept
        with short_switch_interval():
            assert sys.getswitchinterval() == pytest.approx(0.0005)
        assert sys.getswitchinterval() == pytest.approx(0.0005)
    finally:
        sys.setswitchinterval(own)


@pytest.mark.parametrize("workers", [1, 2])
def test_model_pass_is_a_pipeline_equal_to_the_serial_one(run_dir: Path, tmp_path: Path,
                                                          workers: int) -> None:
    import threading

    staged = StagedPerception(run_dir)
    cfg = {"batch_size": 3, "detect_workers": workers}
    a = _eval(run_dir, tmp_path / "a", staged, cfg=cfg)
    b = _eval(run_dir, tmp_path / "b", FakePerception(run_dir), cfg={"batch_size": 3})
    import sys

    from roadside_perception.evaluation.offline import SWITCH_INTERVAL_S

    switch = sys.getswitchinterval()
    if workers == 1:
        assert staged.detect_threads == {"detect-prefetch"}  # detection ran beside tracking
        assert staged.track_threads == {threading.main_thread().name}
    else:  # decoded, detected and tracked in the pool's threads (not the caller's)
        assert staged.detect_threads and all(n.startswith("decode-detect_")
                                             for n in staged.detect_threads | staged.track_threads)
    assert staged.tracked == sorted(staged.tracked) and len(staged.tracked) == a["frames"]
    # a shorter thread switch interval while the pass runs, the process's own afterwards
    assert staged.switch_intervals == {min(switch, SWITCH_INTERVAL_S)}
    assert sys.getswitchinterval() == switch
    for key in ("frames", "counts", "position_error_m", "yaw_error_deg", "id_switches"):
        assert a[key] == b[key], key
    assert a["timing"]["model_pass_frames_per_s"] > 0
    # an error in the detect stage reaches the caller and no stage thread is left running
    with pytest.raises(EvaluationError, match="detector broke"):
        _eval(run_dir, tmp_path / "c", StagedPerception(run_dir, fail_at_batch=2), cfg=cfg)
    names = {t.name for t in threading.enumerate()}
    assert not names & {"detect-prefetch", "frame-prefetch"}, names
    assert not [n for n in names if n.startswith(("detect_", "decode-detect_"))], names


def test_the_perception_is_warmed_up_before_the_model_pass(run_dir: Path,
                                                            tmp_path: Path) -> None:
    """A perception with ``warm_up`` (rp.pipeline.Perception) runs it once, at the calibrated
    image size, the eval's batch size and as many calls at once as the pass has detection
    threads, before the first frame is detected; its time is reported apart from the model
    pass (``timing.warm_up_s``)."""
    calls: list[Any] = []

    class Warmed(StagedPerception):
        def warm_up(self, image_shape: tuple[int, int], *, batch: int,
                    concurrent: int) -> None:
            calls.append((tuple(image_shape), batch, concurrent, self.batches))

    m = _eval(run_dir, tmp_path / "a", Warmed(run_dir), cfg={"batch_size": 3})
    workers = detect_plan(EvalConfig(batch_size=3))[0]  # one per CPU on onnxruntime
    assert calls == [((480, 640), 3, workers, 0)]  # once, before any batch was detected
    calls.clear()
    _eval(run_dir, tmp_path / "c", Warmed(run_dir), cfg={"batch_size": 3, "detect_workers": 3})
    assert calls == [((480, 640), 3, 3, 0)]
    assert m["timing"]["warm_up_s"] >= 0 and m["timing"]["model_pass_frames_per_s"] > 0
    assert 0 < m["timing"]["model_pass_cpu_s"] < 10 * m["timing"]["model_pass_s"] + 1
    assert "warm_up_s" not in _eval(run_dir, tmp_path / "b", StagedPerception(run_dir),
                                    cfg={"batch_size": 3})["timing"]


def test_ordered_map_keeps_order_bounds_work_and_stops() -> None:
    """Results in input order although later calls finish first; at most workers + 1 calls in
    flight; an exception comes out at its place; closing early cancels what has not started."""
    import threading
    import time

    from roadside_perception.evaluation.frames import ordered_map

    lock = threading.Lock()
    running, peak, started = [0], [0], []

    def slow(i: int) -> int:
        with lock:
            running[0] += 1
            peak[0] = max(peak[0], running[0])
            started.append(i)
        time.sleep(0.02 if i % 2 == 0 else 0.001)  # odd items finish before even ones
        with lock:
            running[0] -= 1
        if i == 7:
            raise ValueError("item 7")
        return i * 10

    out = []
    with pytest.raises(ValueError, match="item 7"):
        for v in ordered_map(slow, range(20), workers=2):
            out.append(v)
    assert out == [i * 10 for i in range(7)] and peak[0] <= 2
    started.clear()
    gen = ordered_map(slow, range(100), workers=2)
    assert [next(gen), next(gen)] == [0, 10]
    gen.close()
    assert len(started) <= 2 + 3  # the two taken plus at most workers + 1 submitted
    assert list(ordered_map(lambda i: i + 1, range(5), workers=1)) == [1, 2, 3, 4, 5]


def test_detect_plan_one_single_threaded_session_per_cpu_on_onnxruntime() -> None:
    from roadside_perception.model.export import default_threads

    n = default_threads()
    assert detect_plan(EvalConfig()) == ((n, 1) if n > 1 else (1, None))
    assert detect_plan(EvalConfig(num_threads=2)) == (1, 2)          # the user's threads
    assert detect_plan(EvalConfig(detect_workers=3)) == (3, None)
    assert detect_plan(EvalConfig(backend="torch")) == (1, None)
    with pytest.raises(ConfigError, match="detect_workers"):
        EvalConfig(detect_workers=0)


class NoisyTrackedPerception:
    """The real tracker fed with noisy detections of the ground truth (σ 0.3 m)."""

    def __init__(self, run_dir: Path, seed: int = 0) -> None:
        from roadside_perception.detection import Detection
        from roadside_perception.pipeline import Perception
        from roadside_perception.tracking import Tracker, TrackerConfig

        self.interp = GroundTruthInterpolator(load_truth(run_dir / "uav_tracks.csv"), UAV_T0)
        self.rng = np.random.default_rng(seed)
        self.Detection = Detection
        self.perception = Perception(detector=None, tracker=Tracker(TrackerConfig()),  # type: ignore[arg-type]
                                     site_id="test-site", sensor_id="cam")
        self.tracker = self.perception.tracker

    def process_batch(self, stamps: list[int], images: list[np.ndarray]) -> list[Any]:
        out = []
        for s in stamps:
            st = self.interp.states_at(s)
            dets = [self.Detection(float(st.x_m[k] + self.rng.normal(0, 0.3)),
                                   float(st.y_m[k] + self.rng.normal(0, 0.3)),
                                   float(st.width_m[k]), float(st.length_m[k]),
                                   float(st.yaw_rad[k]), 0.9) for k in range(len(st))]
            out.append(self.perception.process_detections(s, dets))
        return out


def test_eval_smooth_uses_rts_smoothed_tracks(run_dir: Path, tmp_path: Path) -> None:
    live = _eval(run_dir, tmp_path / "live", NoisyTrackedPerception(run_dir))
    smooth = _eval(run_dir, tmp_path / "smooth", NoisyTrackedPerception(run_dir),
                   cfg={"smooth": True})
    assert smooth["config"]["smooth"] is True and live["config"]["smooth"] is False
    assert smooth["speed_error_mps"]["mean"] < 0.8 * live["speed_error_mps"]["mean"]
    assert smooth["position_error_m"]["mean"] < live["position_error_m"]["mean"]
    assert live["truth_smoothing"]["segments"] == 2  # the smoother's report is in metrics.json
    assert live["truth_smoothing"]["windows"] == [41]
    with pytest.raises(EvaluationError, match="--smooth needs the detections"):
        run_eval(run_dir, tmp_path / "x", detections=True, cfg=EvalConfig(smooth=True))
