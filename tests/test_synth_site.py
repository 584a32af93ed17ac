"""Sites as data: the site file format (validation with clear errors), today's scene as the
first site file (byte-identical), a T-junction and a skewed four-way with other lane counts
and cameras, and the twin of a calibrated camera (``synth --site FILE --calibration CAL``)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from roadside_perception.calibration import load_calibration
from roadside_perception.cli.synth import build_parser, main
from roadside_perception.cli.synth import run as synth
from roadside_perception.errors import ConfigError
from roadside_perception.geometry import angle_diff
from roadside_perception.ground_truth.dataset import DatasetConfig, SplitProtocol, build_dataset
from roadside_perception.synth.camera import CameraConfig
from roadside_perception.synth.paths import Movement, build_path, heading_in, turn_kind
from roadside_perception.synth.scene import (
    SceneConfig,
    control_point_candidates,
    curb_distance_m,
    ground_texture,
    lane_offset_m,
)
from roadside_perception.synth.site import (
    bundled_sites,
    load_site,
    site_from_dict,
    with_calibration,
)
from roadside_perception.synth.traffic import legal_movements
from test_synth_twin import GOLDEN

REPO = Path(__file__).resolve().parents[1]


def _cli(argv: str) -> dict[str, object]:
    kw = vars(build_parser().parse_args(argv.split()))
    kw.pop("verbose")
    kw.pop("print_site")
    return kw


def _doc(**over: object) -> dict[str, object]:
    d: dict[str, object] = {"format": "roadside-site", "version": 1, "site_id": "x"}
    d.update(over)
    return d


def test_shipped_sites_and_the_standard_one_is_the_default() -> None:
    assert {"synthetic-4way", "t-junction", "skewed-4way"} <= set(bundled_sites())
    st = load_site("synthetic-4way")
    assert st.scene == SceneConfig() and st.camera == CameraConfig()
    assert st.scene.is_standard_layout and st.fps == 10.0 and st.props
    t, k = load_site("t-junction"), load_site("skewed-4way")
    assert t.scene.legs == ("E", "S", "W") and not t.scene.is_standard_layout
    assert k.scene.skew_deg == 20.0 and k.scene.legs == ("N", "E", "S", "W")
    cams = {tuple(s.camera.position_m) for s in (st, t, k)}
    assert len(cams) == 3 and len({c[2] for c in cams}) == 3      # other corners, heights
    lanes = {(s.scene.lanes_per_direction, s.scene.ns_lanes_per_direction) for s in (t, k)}
    assert lanes == {(2, 1), (1, 2)}


def test_site_file_reproduces_the_standard_run_byte_for_byte(tmp_path: Path) -> None:
    key = next(k for k in GOLDEN if k[1] == "s1_r1")
    argv = key[0].replace(" --width 160 --height 120", "")
    small = yaml.safe_load((REPO / "ros2_ws/src/roadside_perception/roadside_perception/synth/"
                            "sites/synthetic-4way.yaml").read_text())
    small["camera"].update(width=160, height=120)
    site = tmp_path / "site.yaml"
    site.write_text(yaml.safe_dump(small))
    assert synth(**_cli(f"--out {tmp_path / 'o'} --site {site} {argv}")) == 0  # type: ignore
    d = tmp_path / "o" / "s1_r1"
    got = {p.relative_to(d).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
           for p in sorted(d.rglob("*")) if p.is_file()}
    assert got == GOLDEN[key]


@pytest.mark.parametrize(("doc", "match"), [
    (_doc(layout={"kind": "4way", "lanes": 2}), r"'layout\.lanes': unknown key"),
    (_doc(layout={"kind": "T"}), r"'layout\.missing_leg': a T layout needs"),
    (_doc(layout={"kind": "ring"}), r"'layout\.kind': expected one of"),
    (_doc(layout={"east_west": {"lanes_per_direction": 0}}),
     r"'layout\.east_west\.lanes_per_direction': expected an integer 1\.\.4"),
    (_doc(layout={"east_west": {"lanes_per_direction": 3}}),
     r"'layout'.*crosswalk .* stop_line_m"),
    (_doc(layout={"skew_deg": 60}), r"'layout\.skew_deg': expected -40\.\.40"),
    (_doc(camera={"lens": "tilt-shift"}), r"'camera\.lens'"),
    (_doc(camera={"position_m": [0, 0]}), r"'camera\.position_m': expected a list of 3"),
    (_doc(camera={"position_m": [0, 0, 2.0]}), r"'camera'.*height 2\.0 m"),
    (_doc(grid_m=[10, 0, 0, 10]), r"'grid_m': expected x_min < x_max"),
    (_doc(site_id=""), r"'site_id'"),
    ({"format": "roadside-calibration", "version": 1}, r"'format'"),
    (_doc(extra=1), r"'extra': unknown key"),
    ([1, 2], "top level"),
])
def test_bad_site_files_name_the_file_and_key(doc: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match) as exc:
        site_from_dict(doc, "my_site.yaml")
    assert str(exc.value).startswith("my_site.yaml")


def test_print_site_starts_a_users_file(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--print-site", "t-junction"])
    assert exc.value.code == 0
    printed = site_from_dict(yaml.safe_load(capsys.readouterr().out))
    assert printed == dataclasses.replace(load_site("t-junction"), source="<dict>")
    with pytest.raises(SystemExit) as exc:
        main(["--print-site", "atlantis"])
    assert exc.value.code == 1 and "not a shipped site" in capsys.readouterr().err


def test_site_file_errors_on_disk(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("layout: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_site(bad)
    with pytest.raises(ConfigError, match="no such file and not a shipped site"):
        load_site("atlantis")
    assert synth(**_cli(f"--out {tmp_path} --site t-junction --width 320")) == 1  # type: ignore
    assert synth(**_cli(f"--out {tmp_path} --calibration {bad}")) == 1  # type: ignore


def _sites() -> list[SceneConfig]:
    return [load_site(n).scene for n in ("synthetic-4way", "t-junction", "skewed-4way")]


@pytest.mark.parametrize("scene", _sites(), ids=["4way", "T", "skewed"])
def test_every_legal_movement_drives_on_the_road(scene: SceneConfig) -> None:
    moves = legal_movements(scene)
    assert {m.frm for m in moves} == set(scene.legs) == {m.to for m in moves}
    for m in moves:
        p = build_path(scene, m)
        near = np.hypot(p.xy_m[:, 0], p.xy_m[:, 1]) < 40.0
        d = curb_distance_m(scene, p.xy_m[near, 0], p.xy_m[near, 1])
        assert d.max() < -0.3, (m, float(d.max()))                  # centre well on the road
        x, y, psi, _ = p.at(np.array([30.0]))
        assert float(angle_diff(psi[0], heading_in(scene, m.frm))) == pytest.approx(0, abs=1e-6)
        # starts in its lane: distance to the right of the road centre line
        h = heading_in(scene, m.frm)
        right = x[0] * np.sin(h) - y[0] * np.cos(h)
        assert right == pytest.approx(lane_offset_m(scene, m.lane_in, m.frm), abs=0.02)


def test_t_junction_has_no_north_leg() -> None:
    t = load_site("t-junction").scene
    hw = t.half_width_m
    assert curb_distance_m(SceneConfig(), 0.0, 20.0) < 0             # standard: north leg
    assert curb_distance_m(t, 0.0, hw + 3.0) > 0                     # T: grass/sidewalk
    assert curb_distance_m(t, 0.0, -20.0) < 0                        # the south leg exists
    assert not any(m.frm == "N" or m.to == "N" for m in legal_movements(t))
    with pytest.raises(ConfigError, match="leg 'N' does not exist"):
        build_path(t, Movement("S", "N"))
    pts = control_point_candidates(t)
    assert len(pts) >= 4 and not np.any(pts[:, 1] > hw + 1.0)         # none on a missing leg
    tex = ground_texture(t, 0.4, 32.0)
    v, u = tex.top_view.to_top(np.array([[1.6, 20.0], [1.6, -20.0]])).round().astype(int).T[::-1]
    north, south = tex.image_bgr[v, u].astype(float)
    assert north[1] > north[0] + 15 and abs(south[1] - south[0]) < 15   # grass vs asphalt


def test_skewed_site_turns_by_the_skewed_angles() -> None:
    k = load_site("skewed-4way").scene
    assert np.degrees(heading_in(k, "S")) == pytest.approx(110.0)
    for m, deg in ((Movement("E", "N", 0, 0), -70.0), (Movement("W", "N", 0, 1), 110.0),
                   (Movement("S", "N", 1, 1), 0.0)):
        p = build_path(k, m)
        turn = np.degrees(p.psi_rad[-1] - p.psi_rad[0])
        assert turn == pytest.approx(deg, abs=1.0)
    assert turn_kind(Movement("E", "N"), k) == "right" and turn_kind(Movement("E", "N")) == \
        "right"
    assert turn_kind(Movement("S", "N"), k) == "straight"


def test_twin_of_a_calibrated_camera(tmp_path: Path) -> None:
    cal_path = REPO / "bags" / "sample" / "calibration.yaml"
    cal = load_calibration(cal_path)
    st = with_calibration(load_site("synthetic-4way"), cal)
    assert np.allclose(st.camera.model().K, cal.camera.K)
    assert np.allclose(st.camera.pose().R_world_cam, cal.camera_pose.R_world_cam)
    g = cal.grid
    assert st.grid_m == (g.x_min_m, g.x_max_m, g.y_min_m, g.y_max_m)
    argv = (f"--out {tmp_path / 'twin'} --site synthetic-4way --calibration {cal_path} "
            "--traffic random --look random --runs 1 --duration-s 1 --fps 2")
    assert synth(**_cli(argv)) == 0  # type: ignore[arg-type]
    out = load_calibration(tmp_path / "twin" / "s10_r1" / "calibration.yaml")
    pts = np.array([[0.0, 0.0], [10.0, 5.0], [-5.0, 12.0]])
    assert np.allclose(out.ground_to_pixel(pts), cal.ground_to_pixel(pts), atol=1.0)
    meta = json.loads((tmp_path / "twin" / "s10_r1" / "run.json").read_text())
    assert meta["generator"]["camera"]["K"] is not None


def test_new_site_workflow_without_code(tmp_path: Path) -> None:
    """The README's 'your own intersection' steps: write a site file, render twin runs,
    build a dataset (what a user does at a site this code has never seen)."""
    site = tmp_path / "corner.yaml"
    site.write_text(yaml.safe_dump(_doc(
        site_id="corner-of-5th", layout={"kind": "T", "missing_leg": "E", "skew_deg": -12.0,
                                         "east_west": {"lanes_per_direction": 1},
                                         "north_south": {"lanes_per_direction": 2,
                                                         "median_m": 1.5},
                                         "crosswalk_m": [10.0, 12.5], "stop_line_m": 13.5},
        camera={"width": 160, "height": 120, "position_m": [-14.0, 12.0, 9.0],
                "look_at_m": [2.0, -3.0, 0.0], "hfov_deg": 80.0},
        grid_m=[-30.0, 34.0, -38.0, 26.0])))
    argv = (f"--out {tmp_path / 'runs'} --site {site} --traffic random --look random "
            "--distractors --runs 1-2 --duration-s 4 --fps 2")
    assert synth(**_cli(argv)) == 0  # type: ignore[arg-type]
    meta = json.loads((tmp_path / "runs" / "s10_r1" / "run.json").read_text())
    assert meta["generator"]["scene"]["missing_leg"] == "E"
    assert all(not v["movement"].startswith("E") and not v["movement"].endswith("E")
               for v in meta["vehicles"])
    cal = load_calibration(tmp_path / "runs" / "s10_r1" / "calibration.yaml")
    assert cal.site_id == "corner-of-5th" and cal.grid.x_min_m == -30.0
    ds = build_dataset(sorted((tmp_path / "runs").glob("s10_r*")), tmp_path / "ds",
                       DatasetConfig(split=SplitProtocol(trainval_all_scenarios=(10,))))
    assert ds.n_images == 16 and ds.n_labels > 0
