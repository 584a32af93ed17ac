"""Issue 8 on a pole-mounted equidistant fisheye: the documented YAML calibrates on the first
try, and bad calibrations exit non-zero with a sentence that names the likely cause.

The site: 1280x960 equidistant fisheye, f = 340 px, principal point at the image centre,
dist [0, 0, 0, 0] (a real lens of this kind: the rim looks ~108 deg off-axis), on a 10 m pole at
the south-west corner looking at the intersection centre. 17 control points spread over the
intersection, given as WGS84 lat/lon (as from a map tool) with 0.1 m ground noise and 0.3 px
pixel noise, written in the README's YAML form and run through the ``calibrate`` CLI.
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
from roadside_perception.calibration import load_calibration
from roadside_perception.cli import calibrate as cli
from roadside_perception.cli import synth as synth_cli
from roadside_perception.synth.recorder import RunConfig, site_calibration

GEODETIC = (42.30, -83.70)
K = [[340.0, 0.0, 639.5], [0.0, 340.0, 479.5], [0.0, 0.0, 1.0]]
CAM = geo.CameraModel("fisheye", 1280, 960, K, [0.0, 0.0, 0.0, 0.0])
POLE = np.array([-16.0, -14.0, 10.0])
POSE = geo.CameraPose.from_look_at(POLE, [0.0, 0.0, 0.0])

YAML_TEMPLATE = """\
format: roadside-calibration
version: 1
site_id: pole-fisheye
camera:
  model: fisheye
  width: 1280
  height: 960
  K: [[340.0, 0.0, 639.5], [0.0, 340.0, 479.5], [0.0, 0.0, 1.0]]
  dist: [0, 0, 0, 0]
geodetic:
  lat0_deg: 42.30
  lon0_deg: -83.70
control_points:
{points}
grid: {{x_min_m: -32, x_max_m: 32, y_min_m: -32, y_max_m: 32}}
"""


def control_points(seed: int, n: int = 17) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pixels with 0.3 px noise, lat/lon of the ground with 0.1 m noise, true ground)."""
    rng = np.random.default_rng(seed)
    px, ll, true = [], [], []
    while len(px) < n:
        g = rng.uniform(-22.0, 22.0, 2)
        uv = CAM.project(POSE.world_to_cam(np.r_[g, 0.0][None]))[0]
        if np.all(np.isfinite(uv)) and 10 < uv[0] < 1269 and 10 < uv[1] < 949 \
                and np.hypot(*(g - POLE[:2])) > 6.0:
            px.append(uv + rng.normal(0.0, 0.3, 2))
            ll.append(geo.wgs84_from_enu(g + rng.normal(0.0, 0.1, 2), *GEODETIC)[0])
            true.append(g)
    return np.array(px), np.array(ll), np.array(true)


def write_site(tmp_path: Path, seed: int = 0, edit: Any = None, name: str = "site.yaml") -> Path:
    px, ll, _ = control_points(seed)
    text = YAML_TEMPLATE.format(points="\n".join(
        f"  - {{pixel: [{p[0]:.2f}, {p[1]:.2f}], latlon_deg: [{q[0]:.8f}, {q[1]:.8f}]}}"
        for p, q in zip(px, ll, strict=True)))
    if edit is not None:
        d = yaml.safe_load(text)
        edit(d)
        text = yaml.safe_dump(d, sort_keys=False)
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


# ------------------------------------------------------------------------ done-when numbers
@pytest.mark.parametrize("seed", range(4))
def test_documented_yaml_calibrates_first_try(tmp_path: Path, seed: int,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """Leave-one-out ground error over ALL 17 points: median <= 0.3 m (every noise draw)."""
    out = tmp_path / "report.json"
    assert cli.run(write_site(tmp_path, seed), out) == 0, capsys.readouterr().err
    rep = json.loads(out.read_text())["fit"]
    assert rep["n_points"] == 17 and rep["n_inliers"] == 17 and rep["method"] == "lsq"
    loo = np.array(rep["loo_err_m"], dtype=float)
    assert len(loo) == 17 and np.all(np.isfinite(loo))
    print(f"seed {seed}: LOO median {np.median(loo):.3f} m, max {loo.max():.3f} m; "
          f"px median {np.median(rep['loo_err_px']):.2f}")
    assert rep["summary"]["loo_err_m"]["median"] == pytest.approx(np.median(loo))
    assert np.median(loo) <= 0.3 and loo.max() <= 1.0
    text = capsys.readouterr().out
    assert "leave-one-out over all 17 points [m]: median" in text and "calibration usable" in text


def test_fitted_lens_maps_the_whole_site() -> None:
    """Held-out ground points across the image, incl. the rim ~100 deg off-axis: within 1 px."""
    cal = load_calibration_dict(0)
    rng = np.random.default_rng(5)
    xy = rng.uniform(-40.0, 40.0, (4000, 2))
    uv = CAM.project(POSE.world_to_cam(np.c_[xy, np.zeros(len(xy))]))
    ok = np.all(np.isfinite(uv), axis=1) & (uv[:, 0] > 0) & (uv[:, 0] < 1279) & (uv[:, 1] > 0) \
        & (uv[:, 1] < 959) & (np.hypot(*(xy - POLE[:2]).T) > 5.0)
    theta = np.degrees(np.arccos(CAM.rays(uv[ok])[:, 2]))
    assert ok.sum() > 1000 and theta.max() > 95.0       # rays behind the image plane too
    e_px = np.linalg.norm(cal.ground_to_pixel(xy[ok]) - uv[ok], axis=1)
    back = cal.pixel_to_ground(uv[ok], strict=False)
    e_m = np.linalg.norm(back - xy[ok], axis=1)
    near = np.hypot(*(xy[ok] - POLE[:2]).T) < 35.0
    assert np.median(e_px) < 1.0 and np.percentile(e_px, 95) < 3.0
    assert np.median(e_m[near]) < 0.2
    # the FoV polygon (image border pulled back through the rays) holds what the image sees,
    # behind the image plane included
    r = np.hypot(*(xy[ok] - POLE[:2]).T)
    inner = ok.copy()
    inner[ok] = (uv[ok, 0] > 15) & (uv[ok, 0] < 1264) & (uv[ok, 1] > 15) & (uv[ok, 1] < 944) \
        & (r < cal.fov_max_range_m - 2)
    assert cal.in_fov(xy[inner]).mean() > 0.99
    behind = inner.copy()
    behind[inner] = np.degrees(np.arccos(CAM.rays(uv[inner])[:, 2])) > 90.0
    assert behind.sum() > 20 and cal.in_fov(xy[behind]).all()


def load_calibration_dict(seed: int) -> Any:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        return load_calibration(write_site(Path(d), seed))


def test_synthetic_fisheye_site_round_trips_through_calibrate(tmp_path: Path) -> None:
    """synth --fisheye: a zero-coefficient equidistant lens; its calibration.yaml (17 WGS84
    points) calibrates, saves and calibrates again to the same H."""
    args = synth_cli.build_parser().parse_args(
        ["--run-dir", "x", "--fisheye", "--width", "1280", "--height", "960",
         "--camera-height-m", "10"])
    cam = synth_cli.camera_config(args.width, args.height, args.fisheye, args.camera_height_m,
                                  args.fisheye_dist)
    assert cam.model().kind == "fisheye" and not np.any(cam.model().dist)
    assert cam.position_m[2] == 10.0 and (cam.width, cam.height) == (1280, 960)
    cal = site_calibration(RunConfig(1, 1, camera=cam), cam.model(), cam.pose())
    assert len(cal.control_points) == 17 and cal.geodetic_deg is not None
    assert {p.given_as for p in cal.control_points} == {"latlon_deg"}
    from roadside_perception.calibration import save_calibration

    path = tmp_path / "calibration.yaml"
    save_calibration(cal, path)
    out = tmp_path / "r.json"
    assert cli.run(path, out) == 0
    rep = json.loads(out.read_text())
    assert rep["fit"]["summary"]["loo_err_m"]["median"] <= 0.3
    np.testing.assert_allclose(np.array(rep["H_ground_to_cam"]), cal.H_ground_to_cam,
                               rtol=1e-9, atol=1e-12)
    again = load_calibration(path)
    assert again.to_dict() == cal.to_dict()
    # WGS84 both ways: the control points' lat/lon come back from their F positions
    ll = np.array([p.given_value for p in cal.control_points])
    np.testing.assert_allclose(cal.ground_to_wgs84([p.ground_m for p in cal.control_points]),
                               ll, atol=1e-11)


# -------------------------------------------------------------- bad calibrations, named
def _swap(d: dict[str, Any]) -> None:
    cp = d["control_points"]
    cp[3]["latlon_deg"], cp[11]["latlon_deg"] = cp[11]["latlon_deg"], cp[3]["latlon_deg"]


def _pinhole(d: dict[str, Any]) -> None:
    d["camera"]["model"], d["camera"]["dist"] = "pinhole", [0.0, 0.0, 0.0, 0.0, 0.0]


def _focal(d: dict[str, Any]) -> None:
    d["camera"]["K"][0][0] = d["camera"]["K"][1][1] = 500.0


def _latlon_order(d: dict[str, Any]) -> None:
    d["control_points"][5]["latlon_deg"] = d["control_points"][5]["latlon_deg"][::-1]


@pytest.mark.parametrize(("edit", "match"), [
    (_swap, r"control points \[3, 11\] disagree with the other 15 .*check their pixel/ground "
            r"pairing \(swapped or mis-clicked points\)"),
    (_pinhole, r"the lens model does not fit the control points: leave-one-out ground error "
               r"median [0-9.]+ m .* with pinhole \(OpenCV\) 1280x960.*dist=\[0\.0, 0\.0, 0\.0, "
               r"0\.0, 0\.0\]; with camera\.model: fisheye with dist \[0\.0, 0\.0, 0\.0, 0\.0\] "
               r"it would be 0\.[0-2][0-9] m"),
    (_focal, r"the lens model does not fit .* f=\(500\.0, 500\.0\) px.*; with f ~ 3[3-5][0-9] px "
             r"instead of 500 px it would be 0\.[0-2][0-9] m"),
    (_latlon_order, r"control_points\[5\]\.latlon_deg': .* km from the geodetic origin .*"
                    r"\(latitude and longitude swapped\?\)"),
], ids=["swapped-points", "wrong-lens-kind", "wrong-focal-length", "lat-lon-order"])
def test_bad_calibration_exits_non_zero_naming_the_cause(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: Any, match: str) -> None:
    path = write_site(tmp_path, 0, edit)
    fig = tmp_path / "fig.png"
    assert cli.run(path, plot=fig) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"calibrate: error: {path}: key 'control_points")
    assert len(err.splitlines()) == 1
    import re

    assert re.search(match, err), err
    if edit is not _latlon_order:   # the report and the figure still show what is wrong
        assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_loo_gate_refuses_a_fit_that_is_merely_poor(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """Ground noise of 1.5 m on every point (no lens fix helps): refused by the LOO gate."""
    def noisy(d: dict[str, Any]) -> None:
        rng = np.random.default_rng(3)
        for cp in d["control_points"]:
            g = geo.enu_from_wgs84(*cp["latlon_deg"], *GEODETIC)[0] + rng.normal(0, 1.5, 2)
            cp["latlon_deg"] = geo.wgs84_from_enu(g, *GEODETIC)[0].tolist()
    assert cli.run(write_site(tmp_path, 1, noisy)) == 1
    err = capsys.readouterr().err
    assert "the fit is not usable: leave-one-out ground error median" in err
    assert "exceeds 1 m" in err

    def relaxed(d: dict[str, Any]) -> None:
        noisy(d)
        d["fit"] = {"max_loo_median_m": 5.0}
    assert cli.run(write_site(tmp_path, 1, relaxed, "relaxed.yaml")) == 0


def test_frame_picture(tmp_path: Path) -> None:
    """--image draws on the camera frame; a frame of the wrong size is refused by name."""
    import cv2

    frame = tmp_path / "frame.png"
    cv2.imwrite(str(frame), np.full((960, 1280, 3), 90, np.uint8))
    path = write_site(tmp_path, 2)
    assert cli.run(path, image=frame) == 0
    assert (tmp_path / "frame_calibration.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((480, 640, 3), np.uint8))
    assert cli.run(path, image=small) == 1
    d = copy.deepcopy(yaml.safe_load(path.read_text()))
    assert d["camera"]["model"] == "fisheye"
