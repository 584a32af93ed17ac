"""rp.calibration and the calibrate CLI: validation errors, fitting accuracy, round trips.

The synthetic site: 640x480 camera on an 8 m pole at the south-west corner of the intersection,
looking north-east, pitched down 25 deg; pinhole (f = 600 px, OpenCV distortion) and fisheye
(f = 420 px, cv2.fisheye). 12 control points at ~10/20/30/40 m, three across the image at each
range, pixels = true projection + 0.3 px Gaussian noise.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from roadside_perception import geometry as geo
from roadside_perception.calibration import (
    Calibration,
    load_calibration,
    parse,
    save_calibration,
)
from roadside_perception.cli import calibrate as cli
from roadside_perception.errors import CalibrationError

CAMERAS = {
    "pinhole": geo.CameraModel("pinhole", 640, 480,
                               [[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]],
                               [-0.12, 0.03, 0.0005, -0.0003, 0.0]),
    "fisheye": geo.CameraModel("fisheye", 640, 480,
                               [[420.0, 0, 319.5], [0, 420.0, 239.5], [0, 0, 1]],
                               [0.04, -0.01, 0.003, -0.0008]),
}
AZ0 = np.radians(45.0)
GEODETIC = (42.30, -83.70)


def pole_pose() -> geo.CameraPose:
    c = np.array([-14.0, -14.0, 8.0])
    p = np.radians(25.0)
    d = np.array([np.cos(p) * np.cos(AZ0), np.cos(p) * np.sin(AZ0), -np.sin(p)])
    return geo.CameraPose.from_look_at(c, c + d)


POSE = pole_pose()


def true_px(cam: geo.CameraModel, xy: np.ndarray) -> np.ndarray:
    return cam.project(POSE.world_to_cam(np.c_[xy, np.zeros(len(xy))]))


def in_image(cam: geo.CameraModel, uv: np.ndarray, margin: float = 10.0) -> np.ndarray:
    return (np.all(np.isfinite(uv), axis=1) & (uv[:, 0] > margin)
            & (uv[:, 0] < cam.width - 1 - margin) & (uv[:, 1] > margin)
            & (uv[:, 1] < cam.height - 1 - margin))


def arc(cam: geo.CameraModel, r_m: float, n: int = 81, margin: float = 10.0) -> np.ndarray:
    """Ground points at range r_m from the pole that the camera sees."""
    a = AZ0 + np.linspace(-1.5, 1.5, n)
    xy = POSE.ground_point_m + r_m * np.c_[np.cos(a), np.sin(a)]
    return xy[in_image(cam, true_px(cam, xy), margin)]


def control_ground(cam: geo.CameraModel, rng: np.random.Generator) -> np.ndarray:
    out = []
    for r0 in (10.0, 20.0, 30.0, 40.0):
        vis = arc(cam, r0, 301, 15.0) - POSE.ground_point_m
        az = np.arctan2(vis[:, 1], vis[:, 0])
        lo, hi = az.min(), az.max()
        for j in range(3):
            r, a = r0 * rng.uniform(0.93, 1.07), lo + (hi - lo) * (j + rng.uniform(0.25, 0.75)) / 3
            out.append(POSE.ground_point_m + r * np.array([np.cos(a), np.sin(a)]))
    return np.array(out)


def site_dict(kind: str = "pinhole", seed: int = 0, noise_px: float = 0.3) -> dict[str, Any]:
    cam = CAMERAS[kind]
    rng = np.random.default_rng(seed)
    gnd = control_ground(cam, rng)
    px = true_px(cam, gnd) + rng.normal(0.0, noise_px, gnd.shape)
    return {"format": "roadside-calibration", "version": 1, "site_id": "synthetic-4way",
            "frame_id": "intersection", "camera": cam.to_dict(),
            "control_points": [{"pixel": p.tolist(), "ground_m": g.tolist()}
                               for p, g in zip(px, gnd, strict=True)],
            "fit": {"ransac_reproj_threshold_px": 3.0}, "fov": {"max_range_m": 80.0},
            "grid": {"x_min_m": -32.0, "x_max_m": 32.0, "y_min_m": -32.0, "y_max_m": 32.0}}


def write(tmp_path: Path, d: Any, name: str = "site.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(d, sort_keys=False), encoding="utf-8")
    return p


def accuracy(cal: Calibration, kind: str, rng: np.random.Generator) -> tuple[float, float]:
    """(held-out RMS px over 6-45 m, RMS metres of true pixels at 30 m pulled back to F)."""
    cam = CAMERAS[kind]
    r = rng.uniform(6.0, 45.0, 2000)
    a = AZ0 + rng.uniform(-1.5, 1.5, 2000)
    xy = POSE.ground_point_m + r[:, None] * np.c_[np.cos(a), np.sin(a)]
    uv = true_px(cam, xy)
    ok = in_image(cam, uv, 5.0)
    e_px = np.linalg.norm(cal.ground_to_pixel(xy[ok]) - uv[ok], axis=1)
    g30 = arc(cam, 30.0)
    e_m = np.linalg.norm(cal.pixel_to_ground(true_px(cam, g30)) - g30, axis=1)
    assert ok.sum() > 300 and len(g30) > 20
    return float(np.sqrt(np.mean(e_px ** 2))), float(np.sqrt(np.mean(e_m ** 2)))


# ------------------------------------------------------------------------ done-when numbers
@pytest.mark.parametrize("kind", ["pinhole", "fisheye"])
def test_fit_accuracy_done_when(kind: str) -> None:
    """Held-out ground points within 1 px RMS; 30 m roadside pixels back to F within 5 cm RMS.

    30 independent noise draws, not one lucky seed: 0.3 px of noise is 7-9 cm along the range
    at 30 m (0.23 m/px pinhole, 0.3 m/px fisheye there), so single draws scatter around 5 cm.
    """
    rng = np.random.default_rng(0)
    px_rms, m30 = [], []
    for seed in range(30):
        cal = Calibration.from_dict(site_dict(kind, seed))
        assert cal.fit is not None and cal.fit.inliers.all()
        a, b = accuracy(cal, kind, rng)
        px_rms.append(a)
        m30.append(b)
    print(f"{kind}: held-out RMS px max {max(px_rms):.3f} median {np.median(px_rms):.3f}; "
          f"30 m: RMS {np.sqrt(np.mean(np.square(m30))) * 100:.2f} cm, median "
          f"{np.median(m30) * 100:.2f} cm, max {max(m30) * 100:.2f} cm")
    assert max(px_rms) < 1.0                          # every noise draw
    assert np.sqrt(np.mean(np.square(m30))) < 0.05    # RMS over the 30 noise draws
    assert np.median(m30) < 0.05 and max(m30) < 0.12


@pytest.mark.parametrize("kind", ["pinhole", "fisheye"])
def test_noise_free_fit_is_exact(kind: str) -> None:
    cal = Calibration.from_dict(site_dict(kind, 3, noise_px=0.0))
    assert cal.fit is not None
    # cv2.findHomography works in float32: ~1e-5 px is its floor
    assert cal.fit.rms_px < 1e-4 and cal.fit.rms_m < 1e-4
    assert cal.fit.loo_err_px is not None and np.nanmax(cal.fit.loo_err_px) < 1e-3
    H_true = POSE.H_ground_to_cam(CAMERAS[kind].K)
    H = cal.H_ground_to_cam
    np.testing.assert_allclose(H / H[2, 2], H_true / H_true[2, 2], rtol=1e-5, atol=1e-7)
    assert np.all(geo.homography_w(H, cal.fit.ground_m) > 0)
    pose = cal.camera_pose  # recovered from H and K
    np.testing.assert_allclose(pose.position_m, POSE.position_m, atol=1e-3)
    np.testing.assert_allclose(pose.R_world_cam, POSE.R_world_cam, atol=1e-5)


def test_mis_clicked_point_is_named_not_dropped() -> None:
    """Least squares (the default for 12 points) keeps every point and refuses the fit,
    naming the point; a robust fit on request drops it and reports it as an outlier."""
    d = site_dict("pinhole", 1)
    d["control_points"][4]["pixel"][0] += 25.0  # a mis-clicked point
    with pytest.raises(CalibrationError, match=r"control points \[4\] disagree with the other "
                                               r"11 .*25 px.*pairing"):
        Calibration.from_dict(copy.deepcopy(d))
    d["fit"]["method"] = "ransac"
    cal = Calibration.from_dict(d)
    f = cal.fit
    assert f is not None and f.fitted and f.method == "ransac"
    assert f.inliers.tolist() == [i != 4 for i in range(12)] and f.suspects == (4,)
    assert f.err_px[4] > 20.0 and f.err_m[4] > 0.5
    assert f.rms_px < 1.0 and np.max(f.err_px[f.inliers]) < 1.5
    assert f.loo_err_px is not None and f.loo_err_m is not None
    assert f.loo_err_px.shape == (12,) and np.all(np.isfinite(f.loo_err_px))
    assert np.all(f.loo_err_px[f.inliers] >= f.err_px[f.inliers] - 0.3)  # held out: larger
    assert f.loo_err_px[4] > 20.0 and f.worst(1) == [4]
    np.testing.assert_allclose(f.reproj_px, cal.ground_to_pixel(f.ground_m))
    rep = f.to_dict()
    assert rep["n_inliers"] == 11 and rep["inliers"][4] is False and rep["suspects"] == [4]
    assert rep["rms_px"] == pytest.approx(np.sqrt(np.mean(f.err_px[f.inliers] ** 2)))
    s = rep["summary"]["loo_err_px"]   # over ALL points: the outlier is the max
    assert s["max"] == pytest.approx(f.loo_err_px[4]) and s["median"] < 2.0
    json.dumps(rep)
    assert Calibration.from_dict(cal.to_dict()).fit_options.method == "ransac"   # round trip


def test_fisheye_declared_pinhole_is_refused_though_the_fit_looks_usable() -> None:
    """The 640x480 fisheye points fitted as a zero-distortion pinhole reach a leave-one-out
    median under the 1 m gate, but their pixel residuals are far above the noise: the other
    lens kind halves the error, so the calibration is refused, naming it."""
    d = site_dict("fisheye", 1)
    d["camera"]["model"], d["camera"]["dist"] = "pinhole", []
    cal = parse(copy.deepcopy(d), check=False)
    assert cal.fit is not None and cal.fit.loo_err_m is not None
    assert np.median(cal.fit.loo_err_m) < 1.0 and not cal.fit.suspects
    with pytest.raises(CalibrationError, match=r"the lens model does not fit .* with camera\."
                                               r"model: fisheye with dist \[0\.0, 0\.0, 0\.0, "
                                               r"0\.0\]( and f ~ \d+ px instead of 420 px)? it "
                                               r"would be 0\.[01]"):
        Calibration.from_dict(d)
    d["fit"]["ground_sigma_m"] = 0.05          # the weighted fit round-trips its option
    d["camera"] = CAMERAS["fisheye"].to_dict()
    good = Calibration.from_dict(d)
    assert good.fit_options.ground_sigma_m == 0.05
    assert Calibration.from_dict(good.to_dict()).fit_options == good.fit_options


# ------------------------------------------------------------------- ground-side forms
def test_top_view_and_latlon_points_match_metres() -> None:
    d = site_dict("pinhole", 2)
    base = Calibration.from_dict(copy.deepcopy(d))
    tv = geo.TopViewTransform(0.05, 0.3, (812.0, 640.0))
    d_tv = copy.deepcopy(d)
    d_tv["top_view"] = tv.to_dict()
    d_ll = copy.deepcopy(d)
    d_ll["geodetic"] = {"lat0_deg": GEODETIC[0], "lon0_deg": GEODETIC[1]}
    for i, cp in enumerate(d["control_points"]):
        g = np.array(cp["ground_m"])
        del d_tv["control_points"][i]["ground_m"], d_ll["control_points"][i]["ground_m"]
        d_tv["control_points"][i]["top_view_px"] = tv.to_top(g)[0].tolist()
        d_ll["control_points"][i]["latlon_deg"] = latlon_of(g)
    for other in (Calibration.from_dict(d_tv), Calibration.from_dict(d_ll)):
        assert other.fit is not None and base.fit is not None
        np.testing.assert_allclose(other.fit.ground_m, base.fit.ground_m, atol=1e-6)
        np.testing.assert_allclose(other.H_ground_to_cam, base.H_ground_to_cam, rtol=1e-6,
                                   atol=1e-9)
    cal_tv = Calibration.from_dict(d_tv)
    uv_top = tv.to_top([[3.0, -4.0]])
    np.testing.assert_allclose(geo.apply_homography(cal_tv.H_top_to_cam, uv_top),
                               geo.apply_homography(cal_tv.H_ground_to_cam, [[3.0, -4.0]]))


def latlon_of(xy: np.ndarray) -> list[float]:
    """Inverse of enu_from_wgs84 by fixed-point iteration (test helper)."""
    lat, lon = GEODETIC
    for _ in range(5):
        en = geo.enu_from_wgs84(lat, lon, *GEODETIC)[0]
        lat += (xy[1] - en[1]) / 111_000.0
        lon += (xy[0] - en[0]) / (111_000.0 * np.cos(np.radians(GEODETIC[0])))
    assert np.allclose(geo.enu_from_wgs84(lat, lon, *GEODETIC)[0], xy, atol=1e-7)
    return [float(lat), float(lon)]


# ------------------------------------------------------------------- round trip, pose, FoV
@pytest.mark.parametrize("kind", ["pinhole", "fisheye"])
def test_yaml_round_trip(tmp_path: Path, kind: str) -> None:
    d = site_dict(kind, 4)
    d["pose"] = {"position_m": POSE.position_m.tolist(),
                 "R_world_cam": POSE.R_world_cam.tolist()}
    d["top_view"] = {"m_per_px": 0.05, "rotation_rad": 0.1, "origin_px": [500.0, 400.0]}
    cal = load_calibration(write(tmp_path, d))
    out = tmp_path / "saved.yaml"
    save_calibration(cal, out)
    again = load_calibration(out)
    assert again.to_dict() == cal.to_dict()
    np.testing.assert_allclose(again.H_ground_to_cam, cal.H_ground_to_cam, rtol=1e-12)
    assert again.camera == cal.camera and again.pose == cal.pose
    assert again.top_view == cal.top_view and again.grid == cal.grid
    # a given homography round-trips as given
    d2 = copy.deepcopy(d)
    d2["homography"] = {"H_ground_to_cam": cal.H_ground_to_cam.tolist()}
    given = Calibration.from_dict(d2)
    assert given.homography_given and given.fit is not None and given.fit.loo_err_px is None
    again2 = Calibration.from_dict(given.to_dict())
    np.testing.assert_array_equal(again2.H_ground_to_cam, given.H_ground_to_cam)


def test_project_points_pose_and_fov() -> None:
    d = site_dict("pinhole", 5)
    fitted = Calibration.from_dict(copy.deepcopy(d))
    d["pose"] = {"position_m": POSE.position_m.tolist(),
                 "R_world_cam": POSE.R_world_cam.tolist()}
    posed = Calibration.from_dict(d)
    assert posed.camera_pose is posed.pose
    assert np.linalg.norm(fitted.camera_pose.position_m - POSE.position_m) < 0.2
    box = geo.box_corners_3d(2.0, 3.0, 0.4, 1.8, 4.5, 1.5)
    uv_true = CAMERAS["pinhole"].project(POSE.world_to_cam(box))
    np.testing.assert_allclose(posed.project_points(box), uv_true, atol=1e-9)
    assert np.abs(fitted.project_points(box) - uv_true).max() < 3.0
    np.testing.assert_allclose(fitted.project_points(box[:4]), fitted.ground_to_pixel(box[:4, :2]),
                               atol=1.5)  # recovered pose agrees with H on the ground
    poly = fitted.fov_polygon_m()
    assert geo.polygon_is_simple(poly) and geo.polygon_area(poly) > 1000
    ins = fitted.in_fov([[0.0, 0.0], [10.0, 10.0], [-30.0, -30.0], [60.0, 60.0], [40.0, -40.0]])
    assert ins.tolist() == [True, True, False, False, False]
    with pytest.raises(CalibrationError, match="top_view"):
        _ = fitted.H_top_to_cam


# ------------------------------------------------------------------------- validation
def _set(path: str, value: Any) -> Any:
    def mutate(d: dict[str, Any]) -> None:
        keys = path.split(".")
        node = d
        for k in keys[:-1]:
            node = node[int(k)] if isinstance(node, list) else node[k]
        last = keys[-1]
        if value is _DEL:
            del node[last]
        else:
            node[last] = value
    return mutate


_DEL = object()
BEHIND = {"pixel": [320.0, 400.0], "ground_m": [-30.0, -30.0]}
UP_H = geo.CameraPose.from_look_at([0, 0, 8], [10, 0, 20]).H_ground_to_cam(
    CAMERAS["pinhole"].K).tolist()


def _points(d: dict[str, Any], pts: list[Any]) -> None:
    d["control_points"] = pts


BAD_CASES = [
    (_set("camera.K", _DEL), r"site\.yaml: key 'camera\.K': missing"),
    (_set("camera.width", "640x"), r"site\.yaml: key 'camera\.width': expected a positive "
                                   r"integer, got '640x'"),
    (_set("camera.K", [[1.0, 0.0], [0.0, 1.0]]), r"key 'camera\.K': expected .*shape \(3, 3\)"),
    (_set("camera.model", "kannala"), r"key 'camera\.model': unknown camera model 'kannala'"),
    (_set("camera.dist", [0.1, 0.2, 0.3]), r"key 'camera\.dist': pinhole needs"),
    (_set("fov.max_rang_m", 80.0), r"key 'fov\.max_rang_m': unknown key"),
    (_set("grid", _DEL), r"key 'grid': missing"),
    (_set("grid.x_max_m", -40.0), r"key 'grid': .*x_min < x_max"),
    (_set("format", "other"), r"key 'format': expected 'roadside-calibration'"),
    (_set("version", 2), r"key 'version': expected 1, got 2"),
    (_set("fit.ransac_reproj_threshold_px", "three"), r"key 'fit\.ransac_reproj_threshold_px'"),
    (_set("pose", {"position_m": [0, 0, 8], "R_world_cam": np.eye(3).tolist()[:2]}),
     r"key 'pose\.R_world_cam': expected .*shape \(3, 3\)"),
    (_set("pose", {"position_m": [0, 0, 8], "R_world_cam": (2 * np.eye(3)).tolist()}),
     r"key 'pose\.R_world_cam': .*rotation"),
    (lambda d: _points(d, d["control_points"][:3]), r"key 'control_points': 3 control points; "
                                                    r"need >= 4"),
    (lambda d: _points(d, [{"pixel": [100.0 + 10 * i, 300.0], "ground_m": [i, 2.0 * i + 1]}
                           for i in range(6)]), r"key 'control_points': .*collinear"),
    (lambda d: _points(d, d["control_points"] + [BEHIND]),
     r"key 'control_points': control points \[12\] disagree with the other 12 \(off by "
     r"[0-9.]+ m, behind the camera"),
    (_set("control_points.0.latlon_deg", [42.3, -83.7]), r"control_points\[0\]': give the "
                                                         r"ground side in exactly one"),
    (lambda d: d["control_points"][0].update(ground_m=None, latlon_deg=[42.3, -83.7])
     or d["control_points"][0].pop("ground_m"),
     r"key 'control_points\[0\]\.latlon_deg': needs the 'geodetic' section"),
    (lambda d: d["control_points"][1].update(top_view_px=[1.0, 2.0])
     or d["control_points"][1].pop("ground_m"),
     r"key 'control_points\[1\]\.top_view_px': needs the 'top_view' section"),
    (_set("control_points.2.pixel", [1.0, "a"]), r"key 'control_points\[2\]\.pixel'"),
    (_set("homography", {"H_ground_to_cam": [[1, 2, 3], [2, 4, 6], [0, 0, 1]]}),
     r"key 'homography\.H_ground_to_cam'.*not invertible"),
    (lambda d: d.update(homography={"H_ground_to_cam": POSE.H_ground_to_cam(
        CAMERAS["pinhole"].K).tolist()}, control_points=d["control_points"] + [BEHIND]),
     r"key 'homography\.H_ground_to_cam': control points \[12\] are behind the camera / above "
     r"the horizon under the given homography with the lens model pinhole \(OpenCV\) 640x480, "
     r"f=\(600\.0, 600\.0\) px, .*dist=\[-0\.12, 0\.03"),
    (lambda d: d.update(homography={"H_ground_to_cam": UP_H}, control_points=[]),
     r"site\.yaml: empty field of view: .*above the horizon"),
    (_set("fov.max_range_m", 1.0), r"site\.yaml: degenerate field of view"),
    (_set("fit.ground_sigma_m", -0.1), r"key 'fit\.ground_sigma_m': expected a number of "
                                       r"metres >= 0, got -0\.1"),
    (_set("fit.method", "magic"), r"key 'fit\.method': expected one of 'auto', 'lsq'"),
    (_set("camera.dist", [0.1, float("nan"), 0.0, 0.0, 0.0]),
     r"key 'camera\.dist\[1\]': expected a finite number"),
]


@pytest.mark.parametrize(("mutate", "match"), BAD_CASES)
def test_invalid_calibration(tmp_path: Path, mutate: Any, match: str) -> None:
    d = site_dict("pinhole", 0)
    mutate(d)
    with pytest.raises(CalibrationError, match=match):
        load_calibration(write(tmp_path, d))


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match=r"nope\.yaml: cannot read"):
        load_calibration(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("camera: [unclosed\n", encoding="utf-8")
    with pytest.raises(CalibrationError, match=r"bad\.yaml: not valid YAML"):
        load_calibration(bad)
    with pytest.raises(CalibrationError, match="top level"):
        load_calibration(write(tmp_path, [1, 2, 3], "list.yaml"))


# -------------------------------------------------------------------------------- CLI
def test_cli_report_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, site_dict("fisheye", 0))
    out, fig = tmp_path / "report.json", tmp_path / "fig.png"
    assert cli.run(path, out, fig) == 0
    text = capsys.readouterr().out
    assert "fit: lsq on 12 of 12 points" in text and "calibration usable" in text
    assert "leave-one-out over all 12 points [m]: median" in text and "worst points: #" in text
    assert len([ln for ln in text.splitlines() if ln.strip().startswith(("0 ", "11 "))]) == 2
    rep = json.loads(out.read_text())
    assert rep["fit"]["n_points"] == 12 and rep["fit"]["rms_px"] < 1.0
    assert len(rep["fit"]["loo_err_px"]) == 12 and len(rep["fov_polygon_m"]) > 10
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    d = site_dict("pinhole", 0)
    del d["camera"]["K"]
    assert cli.run(write(tmp_path, d, "broken.yaml")) == 1
    assert "broken.yaml: key 'camera.K'" in capsys.readouterr().err
