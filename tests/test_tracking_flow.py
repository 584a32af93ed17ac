"""Issue 15: the site flow prior (rp.tracking.flow) — a new track's velocity from the site."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from roadside_msgs_py import TrackStatus
from roadside_perception.detection import Detection
from roadside_perception.errors import ConfigError
from roadside_perception.tracking import Tracker, TrackerConfig
from roadside_perception.tracking.flow import (
    FlowPrior,
    least_squares_velocity,
    load_flow,
    save_flow,
)
from roadside_perception.tracking.scenarios import Segment, noisy_detections, stamps_ns, trajectory


def _prior(**kw: float) -> FlowPrior:
    args = {"cell_m": 3.0, "min_samples": 3, "memory": 50, "std_floor_mps": 1.0,
            "yaw_tol_rad": 0.5} | kw
    return FlowPrior(**args)  # type: ignore[arg-type]


def test_least_squares_velocity_is_the_line_slope() -> None:
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, 1, 9))
    xy = np.c_[3.0 + 8.0 * t, -1.0 - 2.0 * t] + rng.normal(0, 0.2, (9, 2))
    v = least_squares_velocity(t, xy)
    np.testing.assert_allclose(v, [np.polyfit(t, xy[:, 0], 1)[0], np.polyfit(t, xy[:, 1], 1)[0]])
    assert least_squares_velocity(t[:2], xy[:2]) is None
    assert least_squares_velocity(np.zeros(4), xy[:4]) is None


def test_prior_is_the_cells_moments_plus_the_floor() -> None:
    flow = _prior()
    rng = np.random.default_rng(1)
    vs = np.c_[rng.normal(-7.0, 1.5, 20), rng.normal(0.0, 0.3, 20)]
    for v in vs:
        flow.add(np.array([31.0, 1.2]), v)
    flow.add(np.array([31.0, 4.5]), np.array([7.0, 0.0]))  # the next cell north: not pooled
    mean, cov = flow.prior(np.array([30.1, 0.1]), math.pi)  # same 3 m cell, yaw pointing West
    np.testing.assert_allclose(mean, vs.mean(axis=0))
    np.testing.assert_allclose(cov, np.cov(vs.T) + np.eye(2))
    assert flow.prior(np.array([30.1, 0.1]), 0.0) is not None  # the yaw axis is π-ambiguous
    assert flow.prior(np.array([30.1, 0.1]), 0.5 * math.pi) is None  # crosses the lane
    assert flow.prior(np.array([31.0, 4.5]), 0.0) is None  # 1 sample < min_samples
    assert flow.prior(np.array([-30.0, 0.0]), 0.0) is None  # never seen
    assert len(flow) == 21


def test_prior_memory_follows_a_change_of_the_traffic() -> None:
    flow = _prior(memory=10)
    xy = np.array([0.5, 0.5])
    for _ in range(200):
        flow.add(xy, np.array([10.0, 0.0]))
    for _ in range(30):  # the signal now holds this lane: vehicles arrive at 3 m/s
        flow.add(xy, np.array([3.0, 0.0]))
    mean, _ = flow.prior(xy, 0.0)
    assert mean[0] == pytest.approx(3.0, abs=0.3)  # running mean over all 230 would be 9.1


def test_flow_config_is_validated() -> None:
    with pytest.raises(ConfigError, match="flow_cell_m"):
        TrackerConfig(flow_cell_m=0.0)
    with pytest.raises(ConfigError, match="flow_min_samples"):
        TrackerConfig(flow_min_samples=0)
    with pytest.raises(ConfigError, match="flow_prior"):
        TrackerConfig(flow_prior=1)  # type: ignore[arg-type]


def _lane(n_vehicles: int, seed: int, speed_mps: float = 9.0, headway_s: float = 4.0,
          stand: bool = False) -> tuple[np.ndarray, list[list[Detection]], list]:
    """Vehicles entering one after another along y = -1.75 m eastbound from x = -40 m (the
    last one standing at the entry if ``stand``), 10 Hz, σ 0.3 m."""
    rng = np.random.default_rng(seed)
    dur = headway_s * n_vehicles + 4.0
    st = stamps_ns(dur, 10.0)
    dets: list[list[Detection]] = [[] for _ in st]
    truths = []
    for i in range(n_vehicles):
        start = int(st[0] + i * headway_s * 1e9)
        sub = st[(st >= start) & (st < start + 4.0e9)]
        v0 = 0.0 if stand and i == n_vehicles - 1 else speed_mps + rng.normal(0, 0.5)
        tr = trajectory([Segment(4.0)], sub, x0_m=-40.0, y0_m=-1.75, speed0_mps=v0,
                        t_start_ns=int(sub[0]))
        truths.append(tr)
        for k, d in zip(np.searchsorted(st, sub), noisy_detections(tr, rng), strict=True):
            dets[k].append(d)
    return st, dets, truths


def _first_second_errors(cfg: TrackerConfig, seed: int) -> tuple[list[float], Tracker]:
    st, dets, truths = _lane(12, seed)
    tracker = Tracker(cfg)
    errs: list[list[float]] = []
    for s, d in zip(st, dets, strict=True):
        for tr in tracker.update(int(s), d):
            if tr.status == TrackStatus.CONFIRMED and tr.age <= 10:
                i = tr.track_id - 1
                k = int(np.searchsorted(truths[i].stamp_ns, s))
                errs.append([i, abs(tr.speed_mps - truths[i].speed_mps[k])])
    later = [e for i, e in errs if i >= 4]  # vehicles 5..12: the cell has samples
    return later, tracker


def test_flow_prior_lowers_the_first_second_speed_error() -> None:
    off, on = [], []
    for seed in range(2):
        off += _first_second_errors(TrackerConfig(flow_prior=False), seed)[0]
        errs, tracker = _first_second_errors(TrackerConfig(flow_prior=True), seed)
        on += errs
        assert tracker.flow is not None and len(tracker.flow) == 12  # one sample per vehicle
    rms_off, rms_on = np.sqrt(np.mean(np.square(off))), np.sqrt(np.mean(np.square(on)))
    assert rms_on < 0.7 * rms_off, (rms_on, rms_off)


def test_a_standing_newborn_where_the_site_prior_says_9_mps_stops_without_id_switch() -> None:
    st, dets, _ = _lane(6, seed=4, stand=True)
    tracker = Tracker(TrackerConfig(flow_prior=True))
    last: list = []
    ids = set()
    for s, d in zip(st, dets, strict=True):
        out = tracker.update(int(s), d)
        if st[0] + 5 * 4.0e9 <= int(s) < st[0] + 6 * 4.0e9 - 1e8:  # the standing vehicle
            last = [t for t in out if t.x_m < -38.0 and t.status != TrackStatus.TENTATIVE]
            assert len(last) <= 1
            ids |= {t.track_id for t in last}
    assert len(ids) == 1  # one track: neither lost nor born twice
    assert tracker.flow is not None and tracker.flow.prior(np.array([-40.0, -1.75]), 0.0) \
        is not None  # the prior was there when the standing vehicle was born
    assert len(last) == 1 and not last[0].moving and last[0].speed_mps == 0.0


def test_the_flow_prior_survives_a_reset_and_vrus_do_not_use_it() -> None:
    st, dets, _ = _lane(5, seed=5)
    tracker = Tracker(TrackerConfig(flow_prior=True))
    for s, d in zip(st, dets, strict=True):
        tracker.update(int(s), d)
    n = len(tracker.flow)  # type: ignore[arg-type]
    assert n == 5
    tracker.reset()
    assert len(tracker.flow) == n  # type: ignore[arg-type]
    # a pedestrian walking the same cell neither adds a sample nor starts at 9 m/s
    walk = trajectory([Segment(3.0)], stamps_ns(3.0, 10.0, int(st[-1]) + 10**9), x0_m=-40.0,
                      y0_m=-1.75, speed0_mps=1.2)
    peds = noisy_detections(walk, np.random.default_rng(6))
    for s, d in zip(walk.stamp_ns, peds, strict=True):
        d = Detection(d.x_m, d.y_m, 0.5, 0.5, d.yaw_rad, d.score, object_class="pedestrian")
        out = tracker.update(int(s), [d])
    assert len(tracker.flow) == n  # type: ignore[arg-type]
    assert out and abs(out[0].speed_mps - 1.2) < 0.8


def _learned() -> FlowPrior:
    flow = _prior()
    rng = np.random.default_rng(4)
    for x, y, v in ((31.0, 1.2, (-7.0, 0.0)), (-20.5, -1.5, (9.0, 0.4)), (2.0, 25.0, (0, -6))):
        for _ in range(5):
            flow.add(np.array([x, y]), np.asarray(v, dtype=float) + rng.normal(0, 0.5, 2))
    return flow


def test_saved_flow_loads_back_to_the_same_priors(tmp_path: Path) -> None:
    flow = _learned()
    path = tmp_path / "site.flow.json"
    save_flow(flow, path)
    doc = json.loads(path.read_text())
    assert doc["format"] == "roadside_perception/flow_prior" and len(doc["cells"]) == 3
    again = _prior()
    load_flow(again, path)
    assert len(again) == len(flow) == 15
    for xy, yaw in (((31.0, 1.2), math.pi), ((-20.5, -1.5), 0.0), ((2.0, 25.0), -math.pi / 2)):
        a, b = flow.prior(np.array(xy), yaw), again.prior(np.array(xy), yaw)
        assert a is not None and b is not None
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
    # saving again replaces the file atomically: no temporary file is left beside it
    save_flow(again, path)
    assert [p.name for p in tmp_path.iterdir()] == ["site.flow.json"]


def test_a_tracker_with_a_loaded_flow_starts_new_tracks_warm(tmp_path: Path) -> None:
    """A restarted tracker that loads the flow saved by the one before it gives a newborn the
    site's velocity at once (its first prediction moves with the lane), a fresh one does not."""
    cfg = TrackerConfig()
    before = Tracker(cfg)
    assert before.flow is not None
    for _ in range(5):
        before.flow.add(np.array([31.0, 1.2]), np.array([-8.0, 0.0]))
    save_flow(before.flow, tmp_path / "flow.json")
    warm, cold = Tracker(cfg), Tracker(cfg)
    assert warm.flow is not None
    load_flow(warm.flow, tmp_path / "flow.json")
    det = Detection(x_m=31.0, y_m=1.2, width_m=1.8, length_m=4.5, yaw_rad=math.pi, score=0.9)
    vx = {}
    for name, trk in (("warm", warm), ("cold", cold)):
        (track,) = trk.update(1_000_000_000, [det])  # the tentative newborn
        vx[name] = track.vx_mps
    assert vx["warm"] == pytest.approx(-8.0, abs=1e-9) and vx["cold"] == 0.0


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d.update(format="other"), "format: expected"),
        (lambda d: d.update(version=2), "version: expected 1"),
        (lambda d: d.update(cell_m=2.0), "cell_m: expected 3.0"),
        (lambda d: d["cells"][1].update(n=0), r"cells\[1\]\.n: expected an integer >= 1"),
        (lambda d: d["cells"][0].update(mean=[1.0]), r"cells\[0\]\.mean: expected"),
        (lambda d: d["cells"][0].update(second_moment=[[1, 2], [3, 4]]),
         r"cells\[0\]\.second_moment: expected a symmetric"),
        (lambda d: d["cells"].append(dict(d["cells"][0])), r"cells\[3\]\.cell: expected each"),
    ],
)
def test_a_bad_flow_file_is_refused_naming_the_file_and_field(
        edit: Any, match: str, tmp_path: Path) -> None:
    path = tmp_path / "flow.json"
    doc = _learned().to_json_dict()
    edit(doc)
    path.write_text(json.dumps(doc))
    flow = _prior()
    with pytest.raises(ConfigError, match=match) as info:
        load_flow(flow, path)
    assert str(path) in str(info.value)
    assert len(flow) == 0  # nothing half-loaded


def test_an_unreadable_flow_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read the flow prior"):
        load_flow(_prior(), tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ConfigError, match="not JSON"):
        load_flow(_prior(), tmp_path / "bad.json")
