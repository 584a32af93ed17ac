"""Two-stage stage 2 (rp.ground_lift): box -> ground position, (a) bottom-centre vs (b) the
ray correction, yaw from the tracks, drops; and the oracle boxes (rp.ground_truth.boxes2d) on the
bundled sample's calibration, whose exact boxes separate geometry from detector error."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from roadside_perception.calibration import load_calibration
from roadside_perception.errors import ConfigError, GroundTruthError
from roadside_perception.ground_lift import Box2D, GroundLifter, half_depth_m
from roadside_perception.ground_truth.boxes2d import OracleBoxes, class_label, outline_boxes

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "bags" / "sample"


@pytest.fixture(scope="module")
def cal():  # the synthetic site: 8 m pole at the south-west corner
    return load_calibration(SAMPLE / "calibration.yaml")


@dataclass
class States:
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    width_m: np.ndarray
    length_m: np.ndarray

    def __len__(self) -> int:
        return len(self.x_m)


@dataclass(frozen=True)
class FakeTrack:
    track_id: int
    stamp_ns: int
    x_m: float
    y_m: float
    vx_mps: float
    vy_mps: float
    yaw_rad: float

    @property
    def speed_mps(self) -> float:
        return math.hypot(self.vx_mps, self.vy_mps)


def test_half_depth_is_the_support_function() -> None:
    w, ln = 1.8, 4.5
    assert half_depth_m(w, ln, 0.3, 0.3) == pytest.approx(ln / 2)        # seen end-on
    assert half_depth_m(w, ln, 0.3 + math.pi / 2, 0.3) == pytest.approx(w / 2)  # side-on
    assert half_depth_m(w, ln, 0.3 + math.pi, 0.3) == pytest.approx(ln / 2)  # π flip: same
    d = math.radians(30)
    assert half_depth_m(w, ln, d, 0.0) == pytest.approx(0.5 * (ln * math.cos(d) + w * math.sin(d)))
    assert half_depth_m(w, ln, math.nan, 0.0) == pytest.approx((ln + w) / math.pi)  # unknown yaw


def _scene(cal) -> tuple[States, list[Box2D]]:
    """Cars and a truck at several places and headings inside the camera's view."""
    xy = np.array([[0.0, 0.0], [8.0, 5.0], [-5.0, 12.0], [15.0, -3.0], [3.0, 20.0],
                   [20.0, 15.0]])
    yaw = np.array([0.0, math.pi / 2, 2.5, -0.8, math.pi, 0.4])
    wl = np.array([[1.8, 4.5], [1.8, 4.5], [2.5, 8.0], [1.8, 4.5], [1.8, 4.5], [2.5, 8.0]])
    st = States(xy[:, 0], xy[:, 1], yaw, wl[:, 0], wl[:, 1])
    heights = np.where(wl[:, 1] >= 7, 3.2, 1.5)
    boxes = outline_boxes(cal, st, heights)
    assert np.all(np.isfinite(boxes)), "scene vehicles must be inside the image"
    return st, [Box2D(*b, 0.9, class_label(ln)) for b, ln in zip(boxes, wl[:, 1], strict=True)]


def _moving_tracks(st: States, stamp_ns: int, speed: float = 5.0) -> list[FakeTrack]:
    """Tracks of the previous frame (0.1 s earlier) driving along each vehicle's yaw."""
    out = []
    for i in range(len(st)):
        vx, vy = speed * math.cos(st.yaw_rad[i]), speed * math.sin(st.yaw_rad[i])
        out.append(FakeTrack(i + 1, stamp_ns - 10**8, st.x_m[i] - 0.1 * vx,
                             st.y_m[i] - 0.1 * vy, vx, vy, st.yaw_rad[i]))
    return out


def test_ray_correction_beats_bottom_centre_on_exact_boxes(cal) -> None:
    st, boxes = _scene(cal)
    stamp = 10**9
    tracks = _moving_tracks(st, stamp)
    truth = np.column_stack([st.x_m, st.y_m])
    err = {}
    for method in ("bottom_center", "ray_corrected"):
        dets = GroundLifter(cal, method).lift(stamp, boxes, tracks)
        assert len(dets) == len(boxes)
        xy = np.array([[d.x_m, d.y_m] for d in dets])
        err[method] = np.linalg.norm(xy - truth, axis=1)
        # sizes from the class priors, yaw from the track motion
        assert [(d.width_m, d.length_m) for d in dets] == \
            [(1.8, 4.5) if b.label == "car" else (2.5, 8.0) for b in boxes]
        assert [d.object_class for d in dets] == [b.label for b in boxes]  # the box's class
        if method == "ray_corrected":  # (a)'s points are metres off the centred tracks
            yaw_err = [abs(math.remainder(d.yaw_rad - y, 2 * math.pi)) for d, y in
                       zip(dets, st.yaw_rad, strict=True)]
            assert max(yaw_err) < 1e-6
    # the bottom-centre is the near footprint edge: metres off; the correction removes most
    assert np.median(err["bottom_center"]) > 1.5
    assert np.median(err["ray_corrected"]) < 0.5
    assert np.all(err["ray_corrected"] < err["bottom_center"])


def test_unknown_yaw_uses_the_mean_depth_and_a_placeholder_yaw(cal) -> None:
    st, boxes = _scene(cal)
    lifter = GroundLifter(cal, "ray_corrected")
    dets = lifter.lift(10**9, boxes, [])          # no tracks: yaw unknown
    cam = lifter.camera_ground_m
    truth = np.column_stack([st.x_m, st.y_m])
    xy = np.array([[d.x_m, d.y_m] for d in dets])
    a = GroundLifter(cal, "bottom_center").lift(10**9, boxes, [])
    xa = np.array([[d.x_m, d.y_m] for d in a])
    # moved along the ray by (l + w) / π, yaw = the viewing direction
    for d, p, b in zip(dets, xa, boxes, strict=True):
        w, ln = (1.8, 4.5) if b.label == "car" else (2.5, 8.0)
        assert math.hypot(d.x_m - p[0], d.y_m - p[1]) == pytest.approx((ln + w) / math.pi)
        assert d.yaw_rad == pytest.approx(math.atan2(p[1] - cam[1], p[0] - cam[0]))
    assert np.median(np.linalg.norm(xy - truth, axis=1)) < \
        np.median(np.linalg.norm(xa - truth, axis=1))


def test_yaw_hint_needs_a_matching_moving_track(cal) -> None:
    st, boxes = _scene(cal)
    stamp = 10**9
    lifter = GroundLifter(cal, "ray_corrected")
    moving = _moving_tracks(st, stamp)
    far = [FakeTrack(t.track_id, t.stamp_ns, t.x_m + 10, t.y_m, t.vx_mps, t.vy_mps, t.yaw_rad)
           for t in moving]
    unmatched = lifter.lift(stamp, boxes, far)            # outside the match gate
    placeholder = lifter.lift(stamp, boxes, [])
    assert [d.yaw_rad for d in unmatched] == [d.yaw_rad for d in placeholder]
    # a track standing still that has never moved gives no yaw; once seen moving, its yaw stays
    still = [FakeTrack(t.track_id, t.stamp_ns, *st_xy, 0.0, 0.0, 1.0) for t, st_xy in
             zip(moving, zip(st.x_m, st.y_m, strict=True), strict=True)]
    fresh = GroundLifter(cal, "ray_corrected")
    assert [d.yaw_rad for d in fresh.lift(stamp, boxes, still)] == \
        [d.yaw_rad for d in placeholder]
    fresh.lift(stamp, boxes, moving)                     # seen moving once
    kept = fresh.lift(stamp + 10**8, boxes, still)
    assert [d.yaw_rad for d in kept] == pytest.approx([1.0] * len(boxes))
    # tracks at or after the frame's stamp (a restart) are ignored
    assert [d.yaw_rad for d in lifter.lift(stamp, boxes, [FakeTrack(
        t.track_id, stamp, t.x_m, t.y_m, t.vx_mps, t.vy_mps, t.yaw_rad) for t in moving])] == \
        [d.yaw_rad for d in placeholder]


def test_drops_are_counted(cal) -> None:
    _, boxes = _scene(cal)
    lifter = GroundLifter(cal)
    sky = Box2D(10.0, 0.0, 60.0, 0.0, 0.9, "car")
    if np.all(np.isfinite(cal.pixel_to_ground([[35.0, 0.0]], strict=False))):
        pytest.fail("test assumes the top image row of the sample camera is above the horizon")
    out = lifter.lift(1, [*boxes, sky, boxes[0]._replace(label="person")])
    assert len(out) == len(boxes)
    assert lifter.dropped == {"above_horizon": 1, "unknown_label": 1}


def test_bad_configuration(cal) -> None:
    with pytest.raises(ConfigError, match="ground method"):
        GroundLifter(cal, "centre")
    with pytest.raises(ConfigError, match="size prior"):
        GroundLifter(cal, sizes_m={"car": (1.8, 0.0)})


def test_oracle_boxes_of_the_sample(cal, tmp_path: Path) -> None:
    oracle = OracleBoxes(SAMPLE / "truth.csv", cal)
    stamps = sorted(oracle._rows)
    n = sum(len(oracle.boxes_at(s)) for s in stamps)
    assert n > 0
    assert oracle.boxes_at(12345) == []
    for b in oracle.boxes_at(stamps[len(stamps) // 2]):
        assert 0 <= b.u_min_px < b.u_max_px <= cal.camera.width - 1
        assert 0 <= b.v_min_px < b.v_max_px <= cal.camera.height - 1
        assert b.label in ("car", "truck") and b.score == 1.0
    bad = tmp_path / "truth.csv"
    bad.write_text("frame,stamp_ns,x_m\n0,1,2\n")
    with pytest.raises(GroundTruthError, match="lacks columns"):
        OracleBoxes(bad, cal)


def test_oracle_through_bag_tool_eval_correction_wins(tmp_path: Path) -> None:
    """The oracle (exact boxes, no detector) scored by the same evaluation as every method:
    the ray correction must beat the bottom-centre clearly (else the correction is wrong)."""
    from roadside_perception.cli.bag_tool import build_parser, run
    from roadside_perception.errors import EvaluationError
    from roadside_perception.evaluation.offline import EvalConfig, run_eval

    res = {}
    for method in ("bottom_center", "ray_corrected"):
        args = vars(build_parser().parse_args([
            "eval", str(SAMPLE), "--out", str(tmp_path / method), "--mode", "two_stage",
            "--oracle-boxes", "--ground-method", method, "--no-figures"]))
        assert run(**args) == 0
        res[method] = json.loads((tmp_path / method / "metrics.json").read_text())
        assert res[method]["inputs"]["perception"] == {
            "mode": "two_stage", "ground_method": method, "boxes": "oracle"}
    a, b = res["bottom_center"]["exact_truth"], res["ray_corrected"]["exact_truth"]
    assert b["recall"] >= 0.9 and b["position_error_m"]["median"] <= 0.5
    assert a["recall"] < 0.5 * b["recall"]   # the near edge is > 2 m (the gate) from the centre
    with pytest.raises(EvaluationError, match="oracle boxes need mode two_stage"):
        run_eval(SAMPLE, tmp_path / "x", cfg=EvalConfig(oracle_boxes=True, figures=False))
