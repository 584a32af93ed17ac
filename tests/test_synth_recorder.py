"""Synthetic run directories: layout, CSV columns, bag contents and stamps, clocks,
calibration, determinism, skip/force (tiny runs: 0.5-1 s at 160x120)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from roadside_perception.bag.reader import open_bag
from roadside_perception.calibration import load_calibration
from roadside_perception.cli.synth import build_parser, run
from roadside_perception.geometry import angle_diff
from roadside_perception.synth.recorder import (
    EPOCH_NS,
    FRAME_ID,
    IMAGE_TOPIC,
    INFO_TOPIC,
    TRUTH_COLUMNS,
    UAV_COLUMNS,
    RunConfig,
    run_complete,
)

TINY = dict(duration_s=1.0, width=160, height=120)


@pytest.fixture(scope="module")
def out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("synth")
    assert run(d, seed=5, scenarios=[4], runs=[2], **TINY) == 0  # type: ignore[arg-type]
    return d / "s4_r2"


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_layout_and_columns(out: Path) -> None:
    assert sorted(p.name for p in out.iterdir()) == ["bag", "calibration.yaml", "run.json",
                                                     "truth.csv", "uav_tracks.csv"]
    with (out / "truth.csv").open() as f:
        assert tuple(f.readline().strip().split(",")) == TRUTH_COLUMNS
    with (out / "uav_tracks.csv").open() as f:
        assert tuple(f.readline().strip().split(",")) == UAV_COLUMNS
    meta = json.loads((out / "run.json").read_text())
    for k in ("scenario", "run", "seed", "fps", "uav_t0_stamp_ns", "duration_s", "vehicles"):
        assert k in meta
    assert (meta["scenario"], meta["run"], meta["seed"], meta["fps"]) == (4, 2, 5, 10.0)
    assert [v["class"] for v in meta["vehicles"]] == ["truck", "van", "suv", "sedan", "compact"]


def test_bag_topics_counts_and_stamps(out: Path) -> None:
    truth = _rows(out / "truth.csv")
    frames = sorted({int(r["stamp_ns"]) for r in truth})
    assert len(frames) == 10 and len(truth) == 50
    bag = open_bag(out / "bag")
    topics = bag.topics()
    assert topics[IMAGE_TOPIC].msgtype == "sensor_msgs/msg/CompressedImage"
    assert topics[INFO_TOPIC].msgtype == "sensor_msgs/msg/CameraInfo"
    assert topics[IMAGE_TOPIC].count == topics[INFO_TOPIC].count == 10
    stamps = []
    for m in bag.messages([IMAGE_TOPIC]):
        h = m.msg.header
        assert h.frame_id == FRAME_ID and m.msg.format == "jpeg"
        assert h.stamp.sec * 10**9 + h.stamp.nanosec == m.stamp_ns
        img = cv2.imdecode(np.frombuffer(bytes(m.msg.data), np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (120, 160, 3)
        stamps.append(m.stamp_ns)
    assert stamps == frames and stamps[0] > EPOCH_NS
    assert np.allclose(np.diff(stamps), 1e8, atol=2e6)          # 10 fps with jitter
    info = next(iter(bag.messages([INFO_TOPIC]))).msg
    assert (info.width, info.height, info.distortion_model) == (160, 120, "plumb_bob")


def test_uav_clock_and_noise(out: Path) -> None:
    meta = json.loads((out / "run.json").read_text())
    uav = _rows(out / "uav_tracks.csv")
    t = np.array(sorted({float(r["t_s"]) for r in uav}))
    assert t[0] == 0.0 and np.allclose(np.diff(t), 1 / 60, atol=2e-6)
    assert meta["uav_t0_stamp_ns"] < meta["first_stamp_ns"]     # the UAV starts first
    truth = {(int(r["stamp_ns"]), int(r["vehicle_id"])): r for r in _rows(out / "truth.csv")}
    errs, yaw_errs = [], []
    for (stamp, vid), r in truth.items():
        t_uav = (stamp - meta["uav_t0_stamp_ns"]) * 1e-9
        near = [u for u in uav if int(u["vehicle_id"]) == vid
                and abs(float(u["t_s"]) - t_uav) < 0.5 / 60]
        if near and float(r["speed_mps"]) < 0.1:           # standing: time error irrelevant
            errs.append(np.hypot(float(near[0]["x_m"]) - float(r["x_m"]),
                                 float(near[0]["y_m"]) - float(r["y_m"])))
            yaw_errs.append(float(angle_diff(float(near[0]["yaw_rad"]), float(r["yaw_rad"]))))
    assert len(errs) >= 10
    assert 0.01 < np.sqrt(np.mean(np.square(errs))) < 0.15     # sigma 5 cm per axis
    assert np.degrees(np.abs(yaw_errs)).max() < 3.0


def test_truth_values(out: Path) -> None:
    truth = _rows(out / "truth.csv")
    vis = np.array([float(r["visible_fraction"]) for r in truth])
    inf = np.array([int(r["in_fov"]) for r in truth])
    assert set(np.unique(inf)) <= {0, 1} and np.all((vis >= 0) & (vis <= 1))
    standing = [r for r in truth if r["vehicle_id"] == "4"]        # scenario 4: stands all run
    assert all(r["in_fov"] == "1" and float(r["speed_mps"]) == 0.0 for r in standing)
    assert all(float(r["visible_fraction"]) > 0.3 for r in standing)


def test_calibration_file(out: Path) -> None:
    cal = load_calibration(out / "calibration.yaml")
    assert cal.pose is not None and cal.top_view is not None
    assert 8 <= len(cal.control_points) <= 12
    assert all(p.given_as == "top_view_px" for p in cal.control_points)
    assert cal.fit is not None and cal.fit.rms_px < 1.0
    truth = [r for r in _rows(out / "truth.csv") if r["in_fov"] == "1"]
    xy = np.array([[float(r["x_m"]), float(r["y_m"])] for r in truth])
    uv = cal.ground_to_pixel(xy)
    inside = (uv[:, 0] > -2) & (uv[:, 0] < 161) & (uv[:, 1] > -2) & (uv[:, 1] < 121)
    assert inside.all()


def test_same_seed_is_byte_identical_and_skip(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                              ) -> None:
    kw = dict(seed=1, scenarios=[1], runs=[1], duration_s=0.5, width=160, height=120)
    assert run(tmp_path / "a", **kw) == 0  # type: ignore[arg-type]
    assert run(tmp_path / "b", **kw) == 0  # type: ignore[arg-type]
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*")
                   if p.is_file())
    assert len(files) >= 6
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    before = (tmp_path / "a" / "s1_r1" / "truth.csv").stat().st_mtime_ns
    capsys.readouterr()
    assert run(tmp_path / "a", **kw) == 0  # type: ignore[arg-type]
    assert "complete, skipped" in capsys.readouterr().err
    assert (tmp_path / "a" / "s1_r1" / "truth.csv").stat().st_mtime_ns == before
    assert run(tmp_path / "a", force=True, **kw) == 0  # type: ignore[arg-type]
    assert (tmp_path / "a" / "s1_r1" / "truth.csv").stat().st_mtime_ns != before
    # a different setting is not "complete"
    cfg = RunConfig(1, 1, seed=1, duration_s=0.5, fps=5.0)
    assert not run_complete(tmp_path / "a" / "s1_r1", cfg)
    assert run(tmp_path / "c", seed=2, scenarios=[1], runs=[1], duration_s=0.5, width=160,
               height=120) == 0
    assert (tmp_path / "c" / "s1_r1" / "truth.csv").read_bytes() != \
        (tmp_path / "a" / "s1_r1" / "truth.csv").read_bytes()


def test_cli_errors_and_parser(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(tmp_path, scenarios=[1], runs=[0], duration_s=0.5) == 1
    assert "run=0" in capsys.readouterr().err
    assert run(run_dir=tmp_path / "x", scenarios=[1, 2], runs=[1], duration_s=0.5) == 1
    assert "exactly one run" in capsys.readouterr().err
    assert run(tmp_path, scenarios=[1], runs=[1], duration_s=0.5, camera_height_m=2.0) == 1
    assert "height 2.0 m" in capsys.readouterr().err
    args = build_parser().parse_args(["--run-dir", "d", "--scenarios", "1", "--runs", "5",
                                      "--duration-s", "6", "--fisheye", "--topview"])
    assert args.run_dir == Path("d") and args.fisheye and args.topview and args.runs == [5]
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--out", "a", "--run-dir", "b"])


def test_run_dir_topview_fisheye(tmp_path: Path) -> None:
    d = tmp_path / "sample"
    assert run(run_dir=d, scenarios=[2], runs=[1], duration_s=0.3, width=160, height=120,
               fisheye=True, topview=True, distractors=True) == 0
    assert (d / "run.json").is_file() and len(list((d / "topview").glob("*.jpg"))) == 3
    tv = cv2.imread(str(d / "topview" / "000000.jpg"))
    assert tv.shape == (1600, 1600, 3)
    info = next(iter(open_bag(d / "bag").messages([INFO_TOPIC]))).msg
    assert info.distortion_model == "equidistant" and len(info.d) == 4


def test_start_offset_truth_and_uav_agree(tmp_path: Path) -> None:
    from roadside_perception.synth.scenarios import build_scenario

    d = tmp_path / "s1_r5"
    assert run(run_dir=d, seed=0, scenarios=[1], runs=[5], start_s=5.0, duration_s=0.5,
               width=160, height=120) == 0
    meta = json.loads((d / "run.json").read_text())
    truth = _rows(d / "truth.csv")
    sim = build_scenario(1, 5, 0, 5.5)
    for tr in sim.trajectories:
        st = tr.states([5.0])                   # frame 0 is at scenario time start_s exactly
        r = next(r for r in truth if r["frame"] == "0" and int(r["vehicle_id"]) ==
                 tr.plan.vehicle_id)
        assert float(r["x_m"]) == pytest.approx(st.x_m[0], abs=1e-3)
        assert float(r["y_m"]) == pytest.approx(st.y_m[0], abs=1e-3)
    uav = _rows(d / "uav_tracks.csv")
    checked = 0
    for r in truth:
        t_uav = (int(r["stamp_ns"]) - meta["uav_t0_stamp_ns"]) * 1e-9
        near = [u for u in uav if u["vehicle_id"] == r["vehicle_id"]
                and abs(float(u["t_s"]) - t_uav) <= 0.5 / 60 + 1e-6]
        if near:
            checked += 1
            assert np.hypot(float(near[0]["x_m"]) - float(r["x_m"]),
                            float(near[0]["y_m"]) - float(r["y_m"])) < 0.4
    assert checked >= 10
