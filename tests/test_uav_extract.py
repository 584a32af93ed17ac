"""uav_extract: stabilisation to one reference, template-matched vehicles, the CSV make_dataset
reads; measured on synthetic shaky hover videos with exact truth (small frames, short clips)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from roadside_perception.errors import ConfigError, ImageError
from roadside_perception.geometry import angle_diff
from roadside_perception.ground_truth.extraction import (
    TRACK_COLUMNS,
    extract_uav_tracks,
    load_top_view,
    open_frames,
)
from roadside_perception.ground_truth.extraction.evaluate import (
    evaluate_extraction,
    stabilisation_error_px,
)
from roadside_perception.ground_truth.extraction.stabilise import Stabiliser
from roadside_perception.ground_truth.tracks import load_uav_tracks
from roadside_perception.synth.uav_video import HoverConfig, hover_homographies, render_uav_video

HC = HoverConfig(width=960, height=540, fps=15, duration_s=3.0, start_s=8.0, codec="jpg")


def _extract(video: Path, out: Path, **kw: object):
    return extract_uav_tracks(video / "frames", load_top_view(video / "top_view.yaml"), out,
                              fps=HC.fps, clean_plate=video / "clean_plate.png", **kw)


@pytest.fixture(scope="module")
def turns(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    """Scenario 2 (turns), 3 s: a van, an SUV turning left and a compact car."""
    d = tmp_path_factory.mktemp("uav_turns")
    render_uav_video(2, 1, 0, HC, d / "video")
    return d, _extract(d / "video", d / "ext")


@pytest.fixture(scope="module")
def standing(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    """Scenario 4, 3 s: a truck driving past a car that stands for the whole run."""
    d = tmp_path_factory.mktemp("uav_standing")
    render_uav_video(4, 1, 0, HC, d / "video")
    return d, _extract(d / "video", d / "ext")


def test_hover_motion_starts_nominal_and_moves(tmp_path: Path) -> None:
    Hs = hover_homographies(HoverConfig(duration_s=20.0, fps=60), seed=3)
    assert np.allclose(Hs[0], np.eye(3))
    centre = np.array([959.5, 539.5, 1.0])
    shift = np.array([(H @ centre)[:2] / (H @ centre)[2] - centre[:2] for H in Hs])
    assert 5.0 < np.abs(shift).max() < 200.0                 # drifts tens of pixels
    assert np.abs(np.diff(shift, axis=0)).max() < 5.0        # but smoothly, frame to frame
    assert not np.allclose(Hs[1:, 2, :2], 0.0)               # tilt (perspective) present


def test_view_centred_elsewhere_shows_the_vehicles_where_its_top_view_says(
        tmp_path: Path) -> None:
    """``centre_m`` puts another point of F at the image centre (a drone over the camera's
    field of view), ``m_per_px`` flies it higher: the top_view written maps the centre there
    at that scale, and the vehicles of frame 0 are drawn where it puts their truth poses."""
    from roadside_perception.cli.uav_extract import main
    out = tmp_path / "v"
    assert main(["synth", "--out", str(out), "--scenario", "2", "--run", "1", "--width", "240",
                 "--height", "160", "--fps", "5", "--duration-s", "0.4", "--start-s", "8",
                 "--codec", "jpg", "--centre-m", "6", "-4", "--m-per-px", "0.1"]) == 0
    top = load_top_view(out / "top_view.yaml")
    assert top.m_per_px == pytest.approx(0.1)
    assert np.allclose(top.to_ground(np.array([[119.5, 79.5]])), [[6.0, -4.0]])
    f0 = cv2.imread(str(out / "frames" / "000000.jpg")).astype(np.float64)
    plate = cv2.imread(str(out / "clean_plate.png")).astype(np.float64)
    changed = np.abs(f0 - plate).max(axis=2) > 40
    truth = [r.split(",") for r in (out / "truth.csv").read_text().splitlines()[1:]]
    seen = [r for r in truth if float(r[0]) == 0.0 and r[-1] == "1"]
    assert seen                                                      # some vehicle in view
    for r in seen:
        u, v = np.round(top.to_top(np.array([[float(r[2]), float(r[3])]]))[0]).astype(int)
        assert changed[v - 2:v + 3, u - 2:u + 3].mean() > 0.5, r      # drawn at its truth


def test_stabilisation_is_sub_pixel_against_the_truth(turns: tuple[Path, object]) -> None:
    d, res = turns
    resid = stabilisation_error_px(d / "video", d / "ext")
    assert res.n_flagged == 0
    assert np.sqrt(np.mean(resid ** 2)) < 0.3, resid
    assert res.residual_px_rms < 0.5           # the reported per-frame residual agrees


def test_vehicles_extracted_against_the_truth(turns: tuple[Path, object]) -> None:
    d, res = turns
    m = evaluate_extraction(d / "ext" / "uav_tracks.csv", d / "video" / "truth.csv")
    assert m["found_fraction"] >= 0.95, m
    assert m["id_switches"] == 0, m
    assert m["extra_detections"] <= 2, m
    assert m["centre_rms_m"] <= 0.15, m
    assert m["yaw_rms_deg"] <= 2.0, m
    assert m["size_max_abs_err_m"] <= 0.3, m
    assert res.unresolved_heading == []


def test_output_is_the_uav_track_csv_make_dataset_reads(turns: tuple[Path, object]) -> None:
    d, _ = turns
    path = d / "ext" / "uav_tracks.csv"
    assert path.read_text().splitlines()[0] == ",".join(TRACK_COLUMNS)
    tracks = load_uav_tracks(path)
    assert len(tracks.ids) >= 3
    for v in tracks.vehicles.values():
        assert np.all(np.diff(v.t_s) > 0)
        assert np.ptp(v.width_m) == 0.0 and np.ptp(v.length_m) == 0.0   # one robust size
    summary = json.loads((d / "ext" / "summary.json").read_text())
    assert summary["n_frames"] == HC.n_frames and summary["n_flagged"] == 0
    assert (d / "ext" / "qa.png").stat().st_size > 10_000


def test_standing_vehicle_found_with_clean_plate(standing: tuple[Path, object]) -> None:
    d, res = standing
    m = evaluate_extraction(d / "ext" / "uav_tracks.csv", d / "video" / "truth.csv")
    assert m["id_switches"] == 0 and m["extra_detections"] == 0, m
    assert set(m["sizes"]) >= {1, 5}, m                 # the truck and the standing car
    assert m["centre_rms_m"] <= 0.15, m
    assert m["size_max_abs_err_m"] <= 0.3, m
    # the standing car never moved and no traffic passed along its lane: its front/back
    # cannot be known and is reported, not guessed
    assert len(res.unresolved_heading) == 1
    m2 = evaluate_extraction(d / "ext" / "uav_tracks.csv", d / "video" / "truth.csv",
                             unresolved_ids=res.unresolved_heading)
    assert m2["yaw_rms_deg_resolved"] <= 2.0 < m2["yaw_rms_deg"], m2      # the truck's


def test_traffic_side_resolves_a_vehicle_that_never_moved(standing: tuple[Path, object],
                                                           tmp_path: Path) -> None:
    """Opt-in: right-hand traffic puts the intersection's centre on the driver's left, which
    gives the standing car (waiting at a stop line) its front; the truck keeps its motion's."""
    from roadside_perception.ground_truth.extraction import ExtractionConfig
    d, _ = standing
    out = tmp_path / "ext"
    out.mkdir()
    shutil.copy(d / "ext" / "stabilisation.csv", out / "stabilisation.csv")   # resumes
    res = _extract(d / "video", out, cfg=ExtractionConfig(traffic_side="right"), qa=False)
    assert res.unresolved_heading == [] and len(res.summary["heading_by_traffic_side"]) == 1
    m = evaluate_extraction(out / "uav_tracks.csv", d / "video" / "truth.csv")
    assert m["yaw_rms_deg"] <= 2.0 and m["id_switches"] == 0, m


def test_traffic_side_rule_left_right_and_too_close_to_call() -> None:
    from roadside_perception.geometry import TopViewTransform
    from roadside_perception.ground_truth.extraction import (
        ExtractionConfig,
        _resolve_by_traffic_side,
    )
    from roadside_perception.ground_truth.extraction.vehicles import TrackPose, VehicleTrackPx
    top = TopViewTransform(0.05, 0.0, (500.0, 500.0))      # F origin at px (500, 500)

    def track(x: float, y: float, yaw: float) -> VehicleTrackPx:
        u, v = top.to_top(np.array([[x, y]]))[0]
        return VehicleTrackPx(1, [TrackPose(i, 0.1 * i, float(u), float(v), -yaw, 1.0, True)
                                  for i in range(5)], 90.0, 36.0, False)

    # west of the centre, south of the middle line: right-hand traffic drives east (yaw 0)
    for side, want in (("right", 0.0), ("left", np.pi)):
        for start in (0.0, np.pi):
            t = track(-12.0, -1.8, start)
            assert _resolve_by_traffic_side([t], top, side) == [1] and t.heading_resolved
            assert abs(np.angle(np.exp(1j * (-t.poses[0].phi - want)))) < 1e-9, (side, start)
    t = track(-12.0, -0.3, np.pi)                          # on the axis through the centre
    assert _resolve_by_traffic_side([t], top, "right") == [] and not t.heading_resolved
    with pytest.raises(ConfigError, match="traffic_side"):
        ExtractionConfig(traffic_side="up")


def test_interrupted_stabilisation_resumes_to_the_same_result(turns: tuple[Path, object],
                                                              tmp_path: Path) -> None:
    d, _ = turns
    full = (d / "ext" / "stabilisation.csv").read_text().splitlines()
    out = tmp_path / "ext"
    out.mkdir()
    half = full[: len(full) // 2]
    (out / "stabilisation.csv").write_text("\n".join(half) + "\n" + full[len(full) // 2][:17])
    _extract(d / "video", out, qa=False)
    assert (out / "stabilisation.csv").read_text().splitlines() == full
    assert (out / "uav_tracks.csv").read_text() == (d / "ext" / "uav_tracks.csv").read_text()


def test_a_frame_that_cannot_be_registered_is_flagged_not_guessed(turns: tuple[Path, object]
                                                                  ) -> None:
    d, _ = turns
    frames = sorted((d / "video" / "frames").iterdir())
    stab = Stabiliser(cv2.imread(str(frames[0])))
    good = stab.register(cv2.imread(str(frames[3])))
    assert good.ok and good.residual_px < 0.5
    noise = np.random.default_rng(0).integers(0, 255, (HC.height, HC.width, 3), np.uint8)
    bad = stab.register(noise)
    assert not bad.ok and bad.reason


def test_sources_and_errors(turns: tuple[Path, object], tmp_path: Path) -> None:
    d, _ = turns
    seq = open_frames(str(d / "video" / "frames" / "*.jpg"), fps=15)
    assert seq.kind == "images" and seq.n_frames == HC.n_frames
    idx = [i for i, _, _ in seq.frames(start=42)]
    assert idx == [42, 43, 44]
    with pytest.raises(ImageError, match="does not exist"):
        open_frames(tmp_path / "nope.mp4")
    (tmp_path / "cal.yaml").write_text("camera: {}\n")
    with pytest.raises(ConfigError, match="top_view"):
        load_top_view(tmp_path / "cal.yaml")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ImageError, match="no image"):
        open_frames(empty)


def test_video_file_input_and_cli(turns: tuple[Path, object], tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    from roadside_perception.cli.uav_extract import main
    d, _ = turns
    frames = sorted((d / "video" / "frames").iterdir())[:12]
    vid = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (HC.width, HC.height))
    for f in frames:
        w.write(cv2.imread(str(f)))
    w.release()
    src = open_frames(vid)
    assert src.kind == "video" and src.fps == pytest.approx(15.0)
    out = tmp_path / "ext"
    rc = main(["extract", str(vid), "--top-view", str(d / "video" / "top_view.yaml"),
               "--out", str(out), "--clean-plate", str(d / "video" / "clean_plate.png"),
               "--no-qa"])
    assert rc == 0
    assert "12 frames (0 flagged" in capsys.readouterr().out
    rows = load_uav_tracks(out / "uav_tracks.csv")
    assert rows.ids
    shutil.rmtree(out)
    rc = main(["extract", str(tmp_path / "missing.avi"), "--top-view",
               str(d / "video" / "top_view.yaml"), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and err.count("\n") == 1 and "missing.avi" in err


def _dark_car_frames(n: int = 40
                     ) -> tuple[np.ndarray, list[np.ndarray], list[tuple[float, float]]]:
    """Textured ground; a near-black 4.5 x 1.8 m car driving +u at 6 px/frame with its cast
    shadow (the ground darkened by 0.55, about as dark as the car) along one side and behind."""
    rng = np.random.default_rng(5)
    g = cv2.GaussianBlur(rng.normal(0.0, 40.0, (220, 520)), (0, 0), 1.5)
    bg = np.clip(95.0 + g, 0, 255)[..., None] * np.array([1.0, 1.02, 0.98])
    frames, centres = [], []
    for i in range(n):
        img = bg.copy()
        cu, cv_ = 120.0 + 6.0 * i, 100.0
        img[int(cv_) - 18 + 10:int(cv_) + 18 + 12, int(cu) - 45 - 14:int(cu) + 45] *= 0.55
        img[int(cv_) - 18:int(cv_) + 18, int(cu) - 45:int(cu) + 45] = (38.0, 40.0, 42.0)
        img += rng.normal(0.0, 2.0, img.shape)
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
        centres.append((cu - 0.5, cv_ - 0.5))       # pixel centres of the 90 x 36 px body
    return np.clip(bg, 0, 255).astype(np.uint8), frames, centres


def test_attached_shadow_of_a_dark_car_does_not_bias_its_size_or_centre() -> None:
    """The shadow darkens the ground by about as much as the car is dark (one blob per frame):
    the final fit, from how each pixel of the car's frame follows the ground beneath it over
    the track, must keep the car and drop the shadow."""
    from roadside_perception.ground_truth.extraction.vehicles import (
        ExtractConfig,
        TemplateTracker,
        blobs,
        segment,
    )
    bg, frames, centres = _dark_car_frames()
    cfg = ExtractConfig()
    tr = TemplateTracker(cfg, bg)
    valid = np.full(bg.shape[:2], 255, np.uint8)
    for i, img in enumerate(frames):
        fg, k = segment(img, bg, valid, cfg, tr.shadow_k)
        if k is not None:
            tr.shadow_k = k if tr.shadow_k is None else 0.9 * tr.shadow_k + 0.1 * k
        tr.step(i, i / 10.0, img, valid, blobs(fg, cfg), fg)
    tracks = [t for t in tr.close() if len(t.poses) >= 10]
    assert len(tracks) == 1, [(t.track_id, len(t.poses)) for t in tracks]
    t = tracks[0]
    assert abs(t.length_px * cfg.m_per_px - 4.5) <= 0.1, t.length_px
    assert abs(t.width_px * cfg.m_per_px - 1.8) <= 0.1, t.width_px
    err = [np.hypot(p.u - centres[p.frame][0], p.v - centres[p.frame][1]) for p in t.poses]
    assert np.mean(err) * cfg.m_per_px <= 0.05, err
    assert len(t.poses) >= len(frames) - 2              # found from (nearly) the first frame


def _flat_dark_car_by_dashes(speed_px: float, turn_dps: float, n: int = 40,
                             fps: float = 10.0) -> tuple[np.ndarray, list, list, list]:
    """Textured asphalt with a dashed white lane line; a flat near-black 4.5 x 1.8 m car
    driving +u beside it (the line within its template's pad), turning at ``turn_dps`` from
    its first frame. Also the car's exact mask per frame."""
    rng = np.random.default_rng(7)
    g = cv2.GaussianBlur(rng.normal(0.0, 25.0, (260, 640)), (0, 0), 1.5)
    bg = np.clip(100.0 + g, 0, 255)[..., None] * np.array([1.0, 1.02, 0.98])
    for u0 in range(0, 640, 50):
        bg[119:123, u0:u0 + 25] = 225.0
    bg = np.clip(bg, 0, 255)
    frames, truth, masks = [], [], []
    for i in range(n):
        img = bg.copy()
        cu, cv_, phi = 110.0 + speed_px * i, 100.0, np.radians(turn_dps * i / fps)
        box = np.round(cv2.boxPoints(((cu, cv_), (90.0, 36.0), float(np.degrees(phi)))) * 16)
        cv2.fillConvexPoly(img, box.astype(np.int32), (36.0, 38.0, 40.0), cv2.LINE_AA, 4)
        m = np.zeros(bg.shape[:2], np.uint8)
        cv2.fillConvexPoly(m, box.astype(np.int32), 255, cv2.LINE_8, 4)
        frames.append(np.clip(img + rng.normal(0.0, 2.0, img.shape), 0, 255).astype(np.uint8))
        truth.append((cu, cv_, phi))
        masks.append(m)
    return bg.astype(np.uint8), frames, truth, masks


@pytest.mark.parametrize("speed_px,turn_dps", [(7.0, 0.0), (11.0, 0.0), (6.0, -35.0)])
def test_flat_dark_car_beside_lane_markings_is_tracked_not_pinned_to_them(
        speed_px: float, turn_dps: float) -> None:
    """A flat dark body has less texture than a white dash beside it: matching on the raw
    image, its template locked onto the static dashes and the track broke into pieces
    (tens of px off). The background's fine structure is taken out of what the templates
    see, and the yaw fan reaches as far as a car can turn in a frame: one track, every
    frame, within a pixel and a degree."""
    from roadside_perception.ground_truth.extraction.vehicles import (
        ExtractConfig,
        TemplateTracker,
        blobs,
    )
    bg, frames, truth, masks = _flat_dark_car_by_dashes(speed_px, turn_dps)
    cfg = ExtractConfig()
    tr = TemplateTracker(cfg, bg)
    valid = np.full(bg.shape[:2], 255, np.uint8)
    for i, (img, m) in enumerate(zip(frames, masks, strict=True)):
        tr.step(i, i / 10.0, img, valid, blobs(m, cfg), m)
    tracks = tr.close()
    assert len(tracks) == 1, [(t.track_id, len(t.poses)) for t in tracks]
    t = tracks[0]
    assert len(t.poses) == len(frames)
    e = _pose_errors(t, truth)
    err, dyaw = e["centre"], e["yaw_deg"]
    assert max(err) <= 1.5, err
    assert max(dyaw) <= 1.5, dyaw


def _cover(poly: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Exact area coverage of a polygon per pixel (h x w x 1)."""
    from roadside_perception.synth.topview import coverage
    a = np.zeros(shape[:2])
    cov, (x0, y0) = coverage(poly, shape)
    a[y0:y0 + cov.shape[0], x0:x0 + cov.shape[1]] = cov
    return a[..., None]


def _rect(cu: float, cv_: float, a0: float, a1: float, b0: float, b1: float) -> np.ndarray:
    return np.array([[cu + a0, cv_ + b0], [cu + a1, cv_ + b0], [cu + a1, cv_ + b1],
                     [cu + a0, cv_ + b1]])


def _crossing(rng: np.random.Generator, h: int, w: int, u0: int, u1: int) -> np.ndarray:
    """Textured asphalt with a zebra crossing (white stripes 0.5 m wide across the lane)."""
    g = cv2.GaussianBlur(rng.normal(0.0, 30.0, (h, w)), (0, 0), 1.5)
    bg = np.clip(105.0 + g, 0, 255)[..., None] * np.array([1.0, 1.02, 0.98])
    for u in range(u0, u1, 20):
        bg[30:h - 30, u:u + 10] = (222.0, 225.0, 228.0)
    return cv2.GaussianBlur(bg, (0, 0), 0.6)


def _dark_car_over_crossing(n: int = 34) -> tuple[np.ndarray, list[np.ndarray], list]:
    """A near-black 4.5 x 1.8 m car driving +u over a crossing at 8.7 px per frame, its cast
    shadow (the ground darkened by 0.6: stripes stay visible in it) along one side and behind."""
    rng = np.random.default_rng(11)
    bg = _crossing(rng, 240, 680, 250, 470)
    frames, truth = [], []
    for i in range(n):
        cu, cv_ = 110.0 + 8.7 * i, 120.0
        sh = _cover(_rect(cu, cv_, -59, 45, -8, 30), bg.shape)
        car = _cover(_rect(cu, cv_, -45, 45, -18, 18), bg.shape)
        img = bg * (1.0 - 0.4 * sh) * (1.0 - car) + car * np.array([36.0, 38.0, 40.0])
        frames.append(np.clip(img + rng.normal(0.0, 2.0, img.shape), 0, 255).astype(np.uint8))
        truth.append((cu, cv_))
    return np.clip(bg, 0, 255).astype(np.uint8), frames, truth


def _white_truck_over_crossing(n: int = 46) -> tuple[np.ndarray, list[np.ndarray], list]:
    """An 8 x 2.5 m truck (160 x 50 px: a white cargo box a little darker than the crossing's
    stripes, a red cab ahead of it, 3 px of ground between) driving +u over a crossing at
    8 px per frame, its shadow along one side."""
    rng = np.random.default_rng(13)
    bg = _crossing(rng, 260, 820, 300, 560)
    frames, truth = [], []
    for i in range(n):
        cu, cv_ = 120.0 + 8.0 * i, 130.0
        sh = _cover(_rect(cu, cv_, -80, 80, -25, 40), bg.shape)
        box = _cover(_rect(cu, cv_, -80, 45, -25, 25), bg.shape)
        cab = _cover(_rect(cu, cv_, 48, 80, -24, 24), bg.shape)
        img = bg * (1.0 - 0.4 * sh) * (1.0 - box - cab) \
            + box * np.array([204.0, 207.0, 211.0]) + cab * np.array([40.0, 45.0, 175.0])
        frames.append(np.clip(img + rng.normal(0.0, 2.0, img.shape), 0, 255).astype(np.uint8))
        truth.append((cu, cv_))
    return np.clip(bg, 0, 255).astype(np.uint8), frames, truth


def _run_tracker(bg: np.ndarray, frames: list[np.ndarray], outline: np.ndarray | None = None):
    from roadside_perception.ground_truth.extraction.vehicles import (
        ExtractConfig,
        TemplateTracker,
        blobs,
        segment,
    )
    cfg = ExtractConfig()
    tr = TemplateTracker(cfg, bg)
    valid = np.full(bg.shape[:2], 255, np.uint8)
    if outline is not None:
        valid[:] = 0
        cv2.fillConvexPoly(valid, np.round(outline).astype(np.int32), 255)
    for i, img in enumerate(frames):
        fg, k = segment(img, bg, valid, cfg, tr.shadow_k)
        if k is not None:
            tr.shadow_k = k if tr.shadow_k is None else 0.9 * tr.shadow_k + 0.1 * k
        tr.step(i, i / 10.0, img, valid, blobs(fg, cfg), fg, outline)
    return cfg, tr.close()


def _the_track(tracks: list) -> Any:
    """The one track of at least 10 poses (asserted: the scene has one vehicle)."""
    long = [t for t in tracks if len(t.poses) >= 10]
    assert len(long) == 1, [(t.track_id, len(t.poses)) for t in long]
    return long[0]


def _pose_errors(t: Any, truth: list) -> dict[str, list[float]]:
    """Per pose of track ``t`` against ``truth[frame]`` = (u, v[, phi]) in px / rad: the
    signed along (u) and across (v) errors, the centre distance and, with a truth yaw, the
    absolute yaw error in degrees."""
    out: dict[str, list[float]] = {"along": [], "across": [], "centre": [], "yaw_deg": []}
    for p in t.poses:
        tu = truth[p.frame]
        du, dv = p.u - tu[0], p.v - tu[1]
        out["along"].append(du)
        out["across"].append(dv)
        out["centre"].append(float(np.hypot(du, dv)))
        if len(tu) > 2:
            out["yaw_deg"].append(float(np.degrees(abs(angle_diff(p.phi, tu[2])))))
    return out


def test_dark_car_over_a_crossing_keeps_its_pose_and_length() -> None:
    """The crossing's stripes beside and under the shadow of a near-black car: with the
    ground's texture left in what templates see (a raw ring around the mask, the shadowed
    stripes), the match slid along the stripes by px and the final length came out long
    (+0.12 m on the standard runs' sedans). The ground is divided out (flat grey) and the
    mask's edge unmixed: every frame within 0.5 px, the length within 0.05 m (old: 92 px
    for 90, frames up to 1.6 px off along), the width within a pixel."""
    bg, frames, truth = _dark_car_over_crossing()
    cfg, tracks = _run_tracker(bg, frames)
    t = _the_track(tracks)
    assert len(t.poses) >= len(frames) - 2
    e = _pose_errors(t, truth)
    along, across = e["along"], e["across"]
    assert max(np.abs(along)) <= 0.5 and max(np.abs(across)) <= 0.5, (along, across)
    assert abs(t.length_px * cfg.m_per_px - 4.5) <= 0.05, t.length_px
    assert abs(t.width_px - 36.0) <= 1.0, t.width_px


def test_white_truck_over_a_crossing_is_not_pinned_to_its_stripes() -> None:
    """Where a white cargo box covers a white stripe the vehicle mask has a notch (no
    difference to the background): taking such pixels for ground put the static stripes
    into the truck's template and its match stuck to them (the standard runs' trucks in
    their turns slid 0.7 m back over a crossing, their length came out 0.5 m short). A
    vehicle is convex from above, so its mask's convex hull is the vehicle, and a pixel
    outside it is ground only where its colour ratios to the background say so: every frame
    within 0.8 px (old: 1.6-2 px, jumping with the stripes), the length within 0.1 m."""
    bg, frames, truth = _white_truck_over_crossing()
    cfg, tracks = _run_tracker(bg, frames)
    t = _the_track(tracks)
    assert len(t.poses) >= len(frames) - 2
    e = _pose_errors(t, truth)
    along, across = e["along"], e["across"]
    assert max(np.abs(along)) <= 0.8 and max(np.abs(across)) <= 0.8, (along, across)
    assert abs(t.length_px * cfg.m_per_px - 8.0) <= 0.1, t.length_px


def test_a_vehicle_leaving_the_view_ends_its_track_where_it_leaves() -> None:
    """A car driving out of the view: once its footprint crosses the view's edge the
    template no longer fits and its match slid back into the view, so the track lingered
    there (until ``max_misses``, free to take the next vehicle that came by). A pose partly
    out of view follows the track's motion instead: the track ends within a frame of its
    centre leaving, every pose it kept on the car."""
    bg, frames, truth = _dark_car_over_crossing(n=60)
    h, w = bg.shape[:2]
    edge = 420.0                                  # the view ends here (a drifted frame)
    outline = np.array([[0.0, 0.0], [edge, 0.0], [edge, h - 1.0], [0.0, h - 1.0]])
    frames = [f.copy() for f in frames]
    for f in frames:
        f[:, int(edge) + 1:] = 0                  # what the stabilised frame shows there
    cfg, tracks = _run_tracker(bg, frames, outline)
    t = _the_track(tracks)
    gone = next(i for i, (u, _) in enumerate(truth) if u > edge - cfg.border_margin_px)
    assert t.poses[-1].frame <= gone, (t.poses[-1].frame, gone)
    err = _pose_errors(t, truth)["centre"]
    assert max(err) <= 2.0, err


def _dark_car_turning_with_its_shadow(n: int = 36) -> tuple[np.ndarray, list, list]:
    """A near-black 4.5 x 1.8 m car turning at -45 deg/s from its first frame (born mid-turn)
    on textured ground, its cast shadow (ground darkened by 0.6) the car's outline moved
    by a fixed offset: the sun does not turn with the car."""
    rng = np.random.default_rng(17)
    g = cv2.GaussianBlur(rng.normal(0.0, 30.0, (300, 640)), (0, 0), 1.5)
    bg = np.clip(105.0 + g, 0, 255)[..., None] * np.array([1.0, 1.02, 0.98])
    frames, truth = [], []
    for i in range(n):
        phi = np.radians(-45.0 * i / 10.0)
        cu, cv_ = 120.0 + 7.0 * i, 200.0 - 0.12 * i * i
        c, s = np.cos(phi), np.sin(phi)
        box = np.array([[cu + a * c - b * s, cv_ + a * s + b * c]
                        for a, b in ((-45, -18), (45, -18), (45, 18), (-45, 18))])
        sh = _cover(box + [12.0, 14.0], bg.shape)
        car = _cover(box, bg.shape)
        img = bg * (1.0 - 0.4 * sh) * (1.0 - car) + car * np.array([36.0, 38.0, 40.0])
        frames.append(np.clip(img + rng.normal(0.0, 2.0, img.shape), 0, 255).astype(np.uint8))
        truth.append((cu, cv_, phi))
    return np.clip(bg, 0, 255).astype(np.uint8), frames, truth


def test_dark_car_turning_is_not_held_back_by_its_shadow() -> None:
    """A dark car's cast shadow is about as dark as the car and fixed to the sun: as the car
    turns, the shadow turns against it, and a template that carried the shadow (as a dark
    copy of the ground) settled between the two (the standard runs' sedan born mid-turn lagged
    up to 14 deg and 0.45 m; here 4 px and 6 deg). The shadow is flat ground in what
    templates see: every frame within a pixel and a degree."""
    bg, frames, truth = _dark_car_turning_with_its_shadow()
    cfg, tracks = _run_tracker(bg, frames)
    t = _the_track(tracks)
    assert len(t.poses) >= len(frames) - 2
    e = _pose_errors(t, truth)
    err, dyaw = e["centre"], e["yaw_deg"]
    assert max(err) <= 1.0, err
    assert max(dyaw) <= 1.0, dyaw


def test_a_vehicle_entering_the_view_is_followed_back_only_while_wholly_in_it() -> None:
    """A car driving into the view: its track starts once its blob is whole and is followed
    back through the frames before. Followed back from its first pose (no velocity yet), the
    template matched where the car was still entering slid back inside the view and stuck
    (the standard runs' tracks started with poses up to 1.6 m behind the vehicle, a speed
    2.5 m/s off). Followed back once it has a velocity, and only while the car moved back by
    it is wholly in view: from the first frame the car is wholly in view, every pose on it."""
    bg, frames, truth = _dark_car_over_crossing()
    h, w = bg.shape[:2]
    edge = 100.0                                  # the view begins here (a drifted frame)
    outline = np.array([[edge, 0.0], [w - 1.0, 0.0], [w - 1.0, h - 1.0], [edge, h - 1.0]])
    frames = [f.copy() for f in frames]
    for f in frames:
        f[:, :int(edge)] = 0
    cfg, tracks = _run_tracker(bg, frames, outline)
    t = _the_track(tracks)
    whole = next(i for i, (u, _) in enumerate(truth) if u - 45.0 >= edge)
    assert t.poses[0].frame in (whole, whole + 1), (t.poses[0].frame, whole)
    err = _pose_errors(t, truth)["centre"]
    assert max(err) <= 1.0, err


def test_a_vehicle_standing_at_the_drifting_view_edge_keeps_one_track() -> None:
    """A car standing where the drone's drift moves the view's edge across its front (the
    60 s 1080p60 clip's parked car, cut by up to 20 px for seconds at a time): scored on its
    whole template, half black outside the view, the track was lost after ``max_misses``, and a
    new one could start only once the car was again 10 px clear of the edge (an id switch and
    358 missed frames). At the edge the track keeps its pose as it moved while wholly in view
    and is judged by the part of it in view: one track, on the car in every frame it is wholly
    in view."""
    rng = np.random.default_rng(19)
    bg = _crossing(rng, 240, 520, 200, 330)
    car_u, car_v, half = 300.0, 120.0, 45.0
    edges = np.r_[np.full(8, 380.0), np.linspace(380.0, 318.0, 16), np.full(30, 318.0),
                  np.linspace(318.0, 380.0, 16), np.full(10, 380.0)]
    car = _cover(_rect(car_u, car_v, -half, half, -18, 18), bg.shape)
    still = bg * (1.0 - car) + car * np.array([150.0, 62.0, 40.0])     # a blue car
    bg8 = np.clip(bg, 0, 255).astype(np.uint8)
    from roadside_perception.ground_truth.extraction.vehicles import (
        ExtractConfig,
        TemplateTracker,
        blobs,
        segment,
    )
    cfg = ExtractConfig()
    tk = TemplateTracker(cfg, bg8)
    h, w = bg.shape[:2]
    for i, e in enumerate(edges):
        img = np.clip(still + rng.normal(0.0, 2.0, still.shape), 0, 255).astype(np.uint8)
        img[:, int(e) + 1:] = 0                   # what the stabilised frame shows there
        outline = np.array([[0.0, 0.0], [e, 0.0], [e, h - 1.0], [0.0, h - 1.0]])
        valid = np.zeros((h, w), np.uint8)        # what Stabiliser.coverage gives
        valid[:, :int(e) - cfg.border_margin_px + 1] = 255
        fg, k = segment(img, bg8, valid, cfg, tk.shadow_k)
        if k is not None:
            tk.shadow_k = k if tk.shadow_k is None else 0.9 * tk.shadow_k + 0.1 * k
        tk.step(i, i / 10.0, img, valid, blobs(fg, cfg), fg, outline)
    tracks = [t for t in tk.close() if len(t.poses) >= 3]
    assert len(tracks) == 1, [(t.track_id, t.poses[0].frame, t.poses[-1].frame) for t in tracks]
    t = tracks[0]
    whole = {i for i, e in enumerate(edges) if e >= car_u + half + 1.0}
    seen = {p.frame for p in t.poses if p.inside}
    assert whole - seen == set(), sorted(whole - seen)
    err = [np.hypot(p.u - car_u, p.v - car_v) for p in t.poses]
    assert max(err) <= 1.0, err


def test_a_car_that_rolled_up_a_metre_and_stood_gets_its_heading_from_that() -> None:
    """A car that drove 1 m (20 px) and then stood for the rest of the footage (the 60 s
    clip's car rolling up to a queue): 1 m is some 20 times the extracted centres' error, so it
    is motion and gives the front (2 m were needed: the car stayed unresolved)."""
    rng = np.random.default_rng(23)
    bg = _crossing(rng, 240, 520, 200, 330)
    frames, truth = [], []
    for i in range(40):
        cu = 280.0 + min(2.0 * i, 20.0)            # 2 px per frame for 10 frames, then stands
        car = _cover(_rect(cu, 120.0, -45, 45, -18, 18), bg.shape)
        img = bg * (1.0 - car) + car * np.array([150.0, 62.0, 40.0])
        frames.append(np.clip(img + rng.normal(0.0, 2.0, img.shape), 0, 255).astype(np.uint8))
        truth.append(cu)
    cfg, tracks = _run_tracker(np.clip(bg, 0, 255).astype(np.uint8), frames)
    t = _the_track(tracks)
    assert t.heading_resolved
    assert all(np.cos(p.phi) > 0.99 for p in t.poses), [p.phi for p in t.poses]   # +u
    assert max(abs(p.u - truth[p.frame]) for p in t.poses) <= 1.0


def test_a_standing_vehicle_takes_the_heading_of_its_lane_not_the_next_one() -> None:
    """Front/back of a vehicle that never moved, from the traffic that moved along its lane: the
    car queued 7 m behind it counts, the next lane's (2.75 m across, the other way) does not. A
    disc of 3 m around it took the next lane's traffic and turned the car round."""
    from roadside_perception.ground_truth.extraction import _resolve_by_flow
    from roadside_perception.ground_truth.extraction.vehicles import TrackPose, VehicleTrackPx

    def track(tid: int, uv: list[tuple[float, float]], phi: float, resolved: bool
              ) -> VehicleTrackPx:
        return VehicleTrackPx(tid, [TrackPose(i, 0.1 * i, u, v, phi, 1.0, True)
                                    for i, (u, v) in enumerate(uv)], 90.0, 36.0, resolved)
    up, down = -np.pi / 2, np.pi / 2                  # image angles: -v and +v
    stand = track(1, [(500.0, 300.0)] * 30, down, False)   # blob orientation: either way
    queue = track(2, [(505.0, 460.0 - min(i, 20)) for i in range(40)], up, True)
    other = track(3, [(555.0, 100.0 + 10.0 * i) for i in range(40)], down, True)
    _resolve_by_flow([stand, queue, other], 0.05)
    assert stand.heading_resolved
    assert all(abs(np.angle(np.exp(1j * (p.phi - up)))) < 1e-9 for p in stand.poses)
    alone = track(4, [(500.0, 300.0)] * 30, down, False)   # only the next lane's traffic
    _resolve_by_flow([alone, other], 0.05)
    assert not alone.heading_resolved and alone.poses[0].phi == down


def test_a_track_is_not_regrown_into_its_shadow() -> None:
    """Where the ground under a cast shadow has no texture to confirm it, the vehicle mask
    keeps the shadow, and a car's blob grows by it (0.9 m trailing behind, 0.3 m along its
    side: 108 x 42 px for a 90 x 36 px car). Such a blob, 20 % longer than the track, regrew
    its template into car and shadow (the standard runs' SUV: 131 x 45 px for 94 x 38; its
    footprint, too long, then counted as out of view near the edge while the car was wholly
    in it). A regrow takes the blob less its pixels of the shadows' colour ratio: this track
    keeps its car's size; a blob of a larger body still regrows it."""
    from roadside_perception.ground_truth.extraction.vehicles import (
        ExtractConfig,
        TemplateTracker,
        TrackPose,
        _Frame,
        _Track,
        blobs,
    )
    rng = np.random.default_rng(29)
    h, w = 200, 600
    bg = np.full((h, w, 3), 105.0) * np.array([1.0, 1.02, 0.98])       # plain asphalt
    bg8 = np.clip(bg, 0, 255).astype(np.uint8)
    cfg = ExtractConfig()
    valid = np.full((h, w), 255, np.uint8)

    def regrown(body: tuple[float, float, float, float]) -> tuple[float, float]:
        tk = TemplateTracker(cfg, bg8)
        tk.shadow_k = 0.6
        sh = _cover(_rect(300.0, 100.0, -63, 45, -18, 24), bg.shape)
        car = _cover(_rect(300.0, 100.0, *body), bg.shape)
        img = bg * (1.0 - 0.4 * sh) * (1.0 - car) + car * np.array([150.0, 62.0, 40.0])
        img = np.clip(img + rng.normal(0.0, 1.0, img.shape), 0, 255).astype(np.uint8)
        mask = (np.abs(img.astype(float) - bg8).max(axis=2) > cfg.diff_threshold)
        mask = mask.astype(np.uint8) * 255                # the car and its untextured shadow
        fr = _Frame(0, 0.0, img, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), valid, mask, None,
                    tk.match_image(img, mask))
        tr = _Track(1, np.zeros((44, 98, 3), np.uint8), 90.0, 36.0,
                    [TrackPose(0, 0.0, 300.0, 100.0, 0.0, 1.0, True)])
        tk.active.append(tr)
        (b,) = blobs(mask, cfg)
        assert b.size[0] >= 106.0, b                      # the blob has taken the shadow in
        tk._maybe_regrow(tr, b, fr)
        return tr.length_px, tr.width_px

    L, W = regrown((-45, 45, -18, 18))
    assert (L, W) == (90.0, 36.0), (L, W)
    L, W = regrown((-62, 45, -18, 18))                     # a longer body than tracked
    assert L >= 105.0, (L, W)


def _chroma_420(img: np.ndarray) -> np.ndarray:
    """The image as a 4:2:0 video codec keeps it: full-resolution luma, chroma at half
    resolution in both axes (averaged, then upsampled bilinearly), as in MJPG / H.264."""
    ycc = cv2.cvtColor(np.clip(img, 0, 255).astype(np.uint8), cv2.COLOR_BGR2YCrCb)
    h, w = ycc.shape[:2]
    for c in (1, 2):
        small = cv2.resize(ycc[..., c], (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        ycc[..., c] = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    return cv2.cvtColor(ycc, cv2.COLOR_YCrCb2BGR)


def _coloured_car_with_shadow(speed_px: float, n: int = 24, u0: float = 150.3
                              ) -> tuple[np.ndarray, list[np.ndarray]]:
    """A strongly coloured (orange) 4.5 x 1.8 m car (90 x 36 px) at a sub-pixel position on
    textured asphalt, its cast shadow (ground x 0.5) along one side and behind, moving +u at
    ``speed_px`` per frame (0: standing for the whole footage); each frame blurred a little
    (sigma 0.5 px: the lens and the warps to the reference) and stored with 4:2:0 chroma."""
    rng = np.random.default_rng(29)
    g = cv2.GaussianBlur(rng.normal(0.0, 30.0, (240, 620)), (0, 0), 1.5)
    bg = np.clip(100.0 + g, 0, 255)[..., None] * np.array([0.98, 1.0, 1.02])
    frames = []
    for i in range(n):
        cu, cv_ = u0 + speed_px * i, 120.6
        sh = _cover(_rect(cu, cv_, -57, 45, -8, 28), bg.shape)
        car = _cover(_rect(cu, cv_, -45, 45, -18, 18), bg.shape)
        img = bg * (1.0 - 0.5 * sh) * (1.0 - car) + car * np.array([25.0, 120.0, 225.0])
        img = cv2.GaussianBlur(img, (0, 0), 0.5) + rng.normal(0.0, 2.0, img.shape)
        frames.append(_chroma_420(img))
    return _chroma_420(bg), frames


@pytest.mark.parametrize("speed_px", [0.0, 5.0], ids=["standing", "moving"])
def test_a_coloured_cars_size_does_not_count_its_mixed_edge_pixels_whole(speed_px: float
                                                                       ) -> None:
    """The rectangle's sides lie where each pixel's unmixed body fraction crosses one half.
    The body map counts a pixel body once its colour differs from the ground's by a few per
    cent, which a pixel a tenth covered by a strongly coloured car does (and 4:2:0 chroma
    spreads a colour edge by a pixel): the standing car came out 2-3 px (0.10-0.15 m) too
    long and wide (the 60 s clip's standing cars: +0.13 / +0.16 m); the moving car, whose
    pixels are judged by how they follow the ground, must come out right with the same rule."""
    bg, frames = _coloured_car_with_shadow(speed_px)
    cfg, tracks = _run_tracker(bg, frames)
    t = _the_track(tracks)
    assert abs(t.length_px - 90.0) <= 1.0, (t.length_px, t.width_px)
    assert abs(t.width_px - 36.0) <= 1.0, (t.length_px, t.width_px)


def test_a_pose_is_in_view_when_the_fitted_rectangle_is_not_the_tracking_box() -> None:
    """A coloured car driving out of the view over plain asphalt, its cast shadow 12 px
    ahead of it and 4 px beside it: with no ground texture to confirm the shadow, the vehicle
    mask keeps it, and the tracking box (the first blob's) is 12 px longer than the car, so
    the track's last 4 frames wholly in view were reported as partly out (the 60 s clip's
    parked car: 7-8 frames missed at each edge crossing). A pose is in view when the fitted
    rectangle lies within the frame: every frame the car is wholly in view by more than the
    fit's error (0.75 px) counts, none it has left by as much."""
    rng = np.random.default_rng(31)
    h, w = 240, 520
    bg = np.full((h, w, 3), 100.0) * np.array([0.98, 1.0, 1.02])
    u0, speed, edge = 250.3, 3.0, 380.0
    frames = []
    for i in range(40):
        cu, cv_ = u0 + speed * i, 120.6
        sh = _cover(_rect(cu, cv_, -45, 57, -14, 22), bg.shape)
        car = _cover(_rect(cu, cv_, -45, 45, -18, 18), bg.shape)
        img = bg * (1.0 - 0.5 * sh) * (1.0 - car) + car * np.array([25.0, 120.0, 225.0])
        img = _chroma_420(cv2.GaussianBlur(img, (0, 0), 0.5) + rng.normal(0.0, 2.0, img.shape))
        img[:, int(edge) + 1:] = 0                # what the stabilised frame shows there
        frames.append(img)
    outline = np.array([[0.0, 0.0], [edge, 0.0], [edge, h - 1.0], [0.0, h - 1.0]])
    cfg, tracks = _run_tracker(_chroma_420(bg), frames, outline)
    t = _the_track(tracks)
    front = {i: u0 + speed * i + 45.0 for i in range(len(frames))}
    seen = {p.frame for p in t.poses if p.inside}
    wholly = {i for i, x in front.items() if x <= edge - 0.75}
    out = {i for i, x in front.items() if x >= edge + 0.75}
    assert wholly <= seen and not (seen & out), (sorted(wholly - seen), sorted(seen & out),
                                                 t.length_px)
