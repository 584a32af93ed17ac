"""Detection CSV replay without torch, `bag_tool tracks`, RTS and fixed-lag smoothing."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from roadside_perception.cli.bag_tool import run
from roadside_perception.detection import (
    DETECTION_CSV_COLUMNS,
    Detection,
    read_detections_csv,
    write_detections_csv,
)
from roadside_perception.errors import ConfigError, TrackingError
from roadside_perception.tracking import Tracker, TrackerConfig
from roadside_perception.tracking.export import TRACK_COLUMNS, replay
from roadside_perception.tracking.scenarios import (
    Segment,
    noisy_detections,
    stamps_ns,
    trajectory,
)
from roadside_perception.tracking.smoothing import FixedLagSmoother, smooth_history

ROOT = Path(__file__).resolve().parents[1]


def _frames(seed: int = 0, miss_every: int = 7) -> tuple[list[tuple[int, list[Detection]]],
                                                         object]:
    st = stamps_ns(14.0)
    truth = trajectory([Segment(3.0), Segment(4.0, -2.5), Segment(3.0), Segment(4.0, 2.0)],
                       st, speed0_mps=10.0)
    dets = noisy_detections(truth, np.random.default_rng(seed), flip_prob=0.05)
    return [(int(s), [] if i % miss_every == 3 else [d])
            for i, (s, d) in enumerate(zip(st, dets, strict=True))], truth


def test_detection_csv_round_trip_keeps_empty_frames(tmp_path: Path) -> None:
    frames, _ = _frames()
    path = tmp_path / "dets.csv"
    write_detections_csv(path, frames)
    header = path.read_text().splitlines()[0]
    assert header == ",".join(DETECTION_CSV_COLUMNS)
    back = read_detections_csv(path)
    assert back == frames
    assert sum(1 for _, d in back if not d) == sum(1 for _, d in frames if not d) > 0


@pytest.mark.parametrize(("text", "match"), [
    ("stamp_ns,x_m,y_m\n1,2,3\n", r"missing column\(s\) \['width_m'"),
    (",".join(DETECTION_CSV_COLUMNS) + "\n1,2,3,1.8,4.5,0.0,abc\n",
     r"dets.csv:2: column 'score': expected a number, got 'abc'"),
    (",".join(DETECTION_CSV_COLUMNS) + "\n1.5,2,3,1.8,4.5,0.0,0.9\n",
     r"dets.csv:2: column 'stamp_ns': expected an integer"),
    (",".join(DETECTION_CSV_COLUMNS) + "\n1,2,3,1.8,4.5,0.0,1.5\n", r"score in \[0, 1\]"),
    (",".join(DETECTION_CSV_COLUMNS) + "\n1,nan,3,1.8,4.5,0.0,0.9\n", "finite number"),
])
def test_bad_detection_csv_names_file_line_and_column(tmp_path: Path, text: str,
                                                      match: str) -> None:
    path = tmp_path / "dets.csv"
    path.write_text(text)
    with pytest.raises(TrackingError, match=match):
        read_detections_csv(path)


def _speed_rmse(tracks: list, truth: object) -> float:
    speed = dict(zip(truth.stamp_ns.tolist(), truth.speed_mps, strict=True))  # type: ignore
    e = [t.speed_mps - speed[t.stamp_ns] for t in tracks if t.track_id == 1]
    return float(np.sqrt(np.mean(np.square(e))))


def test_replay_and_rts_smoothing_beats_live() -> None:
    frames, truth = _frames()
    live = replay(frames)
    smooth = replay(frames, smooth=True)
    assert {t.track_id for t in live} == {1} == {t.track_id for t in smooth}
    assert _speed_rmse(smooth, truth) < 0.6 * _speed_rmse(live, truth)
    # offline, the track starts at its first detection and ends at its last
    assert smooth[0].stamp_ns == frames[0][0] and live[0].stamp_ns > frames[0][0]
    standing = [t for t in smooth if 7.5 < (t.stamp_ns - frames[0][0]) * 1e-9 < 9.5]
    assert standing and all(t.speed_mps == 0.0 and not t.moving for t in standing)


def test_bag_tool_tracks_from_detection_csv(tmp_path: Path) -> None:
    frames, _ = _frames()
    dets = tmp_path / "dets.csv"
    write_detections_csv(dets, frames)
    assert run("tracks", bag=None, detections_csv=dets, out=tmp_path / "t.csv",
               smooth=True) == 0
    rows = list(csv.DictReader(open(tmp_path / "t.csv", newline="")))
    assert tuple(rows[0]) == TRACK_COLUMNS and len(rows) > 100
    assert {r["track_id"] for r in rows} == {"1"}
    assert [int(r["stamp_ns"]) for r in rows] == sorted(int(r["stamp_ns"]) for r in rows)
    assert {r["moving"] for r in rows} == {"0", "1"}
    # with the site calibration the track ends where it leaves the detector grid (x <= 40 m),
    # which is where the detector stops seeing it
    in_grid = tmp_path / "in_grid.csv"
    write_detections_csv(in_grid, [(s, [d for d in ds if d.x_m < 40.0]) for s, ds in frames])
    assert run("tracks", bag=None, detections_csv=in_grid, out=tmp_path / "c.csv",
               calibration=ROOT / "models" / "default.calibration.yaml") == 0
    xs = [float(r["x_m"]) for r in csv.DictReader(open(tmp_path / "c.csv", newline=""))]
    assert 35.0 < max(xs) < 41.0
    assert run("tracks", bag=None, detections_csv=dets, out=tmp_path / "per_vehicle") == 0
    assert [p.name for p in (tmp_path / "per_vehicle").iterdir()] == ["track_1.csv"]
    assert run("tracks", bag=None, detections_csv=None, out=tmp_path / "x.csv") == 1
    with pytest.raises(ConfigError):
        from roadside_perception.cli.bag_tool import run_tracks_cmd
        run_tracks_cmd(tmp_path / "x.csv")


def _median_truth_distance(tracks_csv: Path, truth_csv: Path) -> float:
    """Median distance of each track state to the nearest in-view truth vehicle of its frame."""
    truth: dict[str, list[tuple[float, float]]] = {}
    for r in csv.DictReader(open(truth_csv, newline="")):
        if r["in_fov"] == "1":
            truth.setdefault(r["stamp_ns"], []).append((float(r["x_m"]), float(r["y_m"])))
    d = [min(np.hypot(float(r["x_m"]) - x, float(r["y_m"]) - y) for x, y in truth[r["stamp_ns"]])
         for r in csv.DictReader(open(tracks_csv, newline=""))]
    assert len(d) > 20, tracks_csv
    return float(np.median(d))


def test_bag_tool_tracks_in_two_stage_mode(tmp_path: Path) -> None:
    """tracks --mode two_stage on the sample: the bundled COCO weights, the run's calibration;
    the ground method reaches the lifting (the bottom-centre is the near footprint edge, about
    half a vehicle length short of the centre: ~2 m, the ray correction ~0.5 m)."""
    sample = ROOT / "bags" / "sample"
    err = {}
    for method in ("ray_corrected", "bottom_center"):
        out = tmp_path / f"{method}.csv"
        assert run("tracks", bag=sample, out=out, mode="two_stage", ground_method=method,
                   max_frames=40) == 0
        err[method] = _median_truth_distance(out, sample / "truth.csv")
    assert err["ray_corrected"] < 1.0, err
    assert err["bottom_center"] > err["ray_corrected"] + 0.5, err


def test_fixed_lag_is_between_live_and_offline() -> None:
    frames, truth = _frames(seed=1, miss_every=1000)
    cfg = TrackerConfig()
    tracker = Tracker(cfg, record_history=True, history_s=8.0)
    lag = FixedLagSmoother(cfg, lag_s=0.5)
    lagged, live = [], []
    for s, d in frames:
        live += [t for t in tracker.update(s, d) if t.status.value != "tentative"]
        out = lag.push(s, tracker.history)
        if out is not None:
            assert out[0] <= s - 500_000_000
            lagged += out[1]
    recent = [t for ts in smooth_history(tracker.history, cfg).values() for t in ts]
    assert min(t.stamp_ns for t in recent) >= frames[-1][0] - 8_000_000_000  # history_s
    e_live, e_lag = _speed_rmse(live, truth), _speed_rmse(lagged, truth)
    assert e_lag < 0.8 * e_live
    with pytest.raises(ConfigError, match="smoothing_lag_s"):
        FixedLagSmoother(cfg, lag_s=0.0)
