"""UAV tracks CSV: parsing, unit conversion, and clear errors for bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from roadside_perception.errors import GroundTruthError
from roadside_perception.geometry import angle_diff
from roadside_perception.ground_truth.tracks import (
    ColumnMap,
    TrackFormat,
    load_uav_tracks,
    parse_column_map,
)
from test_ground_truth_fakes import TOP_VIEW

HEADER = "t_s,vehicle_id,x_m,y_m,yaw_rad,width_m,length_m"


def _csv(tmp_path: Path, *rows: str, header: str = HEADER) -> Path:
    p = tmp_path / "uav_tracks.csv"
    p.write_text("\n".join([header, *rows]) + "\n", encoding="utf-8")
    return p


def test_reads_interleaved_vehicles(tmp_path: Path) -> None:
    p = _csv(tmp_path, "0.0,1,1,2,0.1,1.8,4.5", "0.0,2,5,6,3.5,2.5,12", "0.1,1,1.5,2,0.1,1.8,4.5",
             "", "0.1,2,5,6.5,3.5,2.5,12")
    tr = load_uav_tracks(p)
    assert tr.ids == [1, 2]
    v2 = tr.vehicles[2]
    assert np.allclose(v2.t_s, [0.0, 0.1]) and np.allclose(v2.y_m, [6.0, 6.5])
    assert np.allclose(v2.yaw_rad, 3.5 - 2 * np.pi)  # wrapped to (-pi, pi]
    assert v2.height_m is None and list(v2.line) == [3, 6]
    assert tr.time_range_s() == (0.0, 0.1)


def test_column_map_units_and_string_ids(tmp_path: Path) -> None:
    p = _csv(tmp_path, "10,car_a,1,2,90,1.8,4.5,1.5", "11,car_a,1,3,90,1.8,4.5,1.5",
             "10,truck,0,0,-90,2.5,12,3.4", header="frame,track,X,Y,heading,W,L,H")
    cols = parse_column_map("t=frame,id=track,x=X,y=Y,yaw=heading,width=W,length=L,height=H")
    fmt = TrackFormat(columns=cols, time_unit="frame", fps=50.0, yaw_unit="deg")
    tr = load_uav_tracks(p, fmt)
    assert tr.ids == [1, 2]
    a = tr.vehicles[1]
    assert a.source_id == "car_a" and np.allclose(a.t_s, [0.2, 0.22])
    assert np.allclose(a.yaw_rad, np.pi / 2) and np.allclose(a.height_m, 1.5)
    assert tr.vehicles[2].source_id == "truck"


def test_top_view_pixels_convert_position_size_and_yaw(tmp_path: Path) -> None:
    # vehicle at pixel (1000, 500) heading "up" on screen (towards -v): ccw-on-screen yaw 90 deg
    p = _csv(tmp_path, "0,1,1000,500,90,36,90", "1,1,1000,480,90,36,90")
    tr = load_uav_tracks(p, TrackFormat(position_unit="top_px", yaw_unit="deg"),
                         top_view=TOP_VIEW).vehicles[1]
    xy = TOP_VIEW.to_ground(np.array([[1000.0, 500.0], [1000.0, 480.0]]))
    assert np.allclose(np.stack([tr.x_m, tr.y_m], 1), xy)
    motion = xy[1] - xy[0]  # the vehicle moved along its heading
    assert abs(angle_diff(tr.yaw_rad[0], np.arctan2(motion[1], motion[0]))) < 1e-9
    # screen-up is image-north; F north is rotated by rotation_rad: yaw = pi/2 + 0.3
    assert abs(angle_diff(tr.yaw_rad[0], np.pi / 2 + TOP_VIEW.rotation_rad)) < 1e-9
    assert np.allclose(tr.width_m, 36 * 0.05) and np.allclose(tr.length_m, 90 * 0.05)
    cw = load_uav_tracks(p, TrackFormat(position_unit="top_px", yaw_unit="deg",
                                        top_yaw_clockwise=True), top_view=TOP_VIEW).vehicles[1]
    assert abs(angle_diff(cw.yaw_rad[0], -np.pi / 2 + TOP_VIEW.rotation_rad)) < 1e-9


def test_vehicle_filter(tmp_path: Path) -> None:
    p = _csv(tmp_path, "0,1,1,2,0,1.8,4.5", "0,2,1,2,0,1.8,4.5")
    assert load_uav_tracks(p, vehicle_ids=[2]).ids == [2]
    with pytest.raises(GroundTruthError, match=r"vehicle id\(s\) \[7\] requested but not in"):
        load_uav_tracks(p, vehicle_ids=[2, 7])


@pytest.mark.parametrize(("rows", "match"), [
    (["0,1,1,2,0,1.8"], r"uav_tracks.csv:2: 6 fields, expected 7"),
    (["0,1,1,abc,0,1.8,4.5"], r":2: column 'y_m': 'abc' is not a number"),
    (["0,1,1,2,0,1.8,4.5", "0.1,1,nan,2,0,1.8,4.5"], r":3: column 'x_m': 'nan' is not finite"),
    (["0,1,1,2,0,1.8,4.5", "0.2,1,1,2,0,1.8,4.5", "0.1,1,1,2,0,1.8,4.5"],
     r":4: vehicle '1' time 0.1 goes back in time from line 3"),
    (["0,1,1,2,0,1.8,4.5", "0,2,1,2,0,1.8,4.5", "0,1,1,2,0,1.8,4.5"],
     r":4: vehicle '1' time 0.0 duplicates the time of line 2"),
    (["0,1,1,2,0,0,4.5"], r":2: width 0.0 <= 0"),
    ([], r"no data rows"),
])
def test_malformed_rows(tmp_path: Path, rows: list[str], match: str) -> None:
    with pytest.raises(GroundTruthError, match=match):
        load_uav_tracks(_csv(tmp_path, *rows))


def test_missing_columns_and_files(tmp_path: Path) -> None:
    p = _csv(tmp_path, "0,1,1,2,1.8,4.5", header="t_s,vehicle_id,x_m,y_m,width_m,length_m")
    with pytest.raises(GroundTruthError, match=r":1: missing column\(s\) \['yaw_rad'\]"):
        load_uav_tracks(p)
    with pytest.raises(GroundTruthError, match=r"missing column\(s\) \['H'\]"):
        load_uav_tracks(_csv(tmp_path, "0,1,1,2,0,1.8,4.5"),
                        TrackFormat(columns=parse_column_map("height=H")))
    with pytest.raises(GroundTruthError, match=r"cannot open UAV tracks file '.*nope.csv'"):
        load_uav_tracks(tmp_path / "nope.csv")
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(GroundTruthError, match=r"empty.csv: empty file"):
        load_uav_tracks(tmp_path / "empty.csv")
    with pytest.raises(GroundTruthError, match=r"need a calibration with a 'top_view'"):
        load_uav_tracks(p, TrackFormat(position_unit="top_px"))


@pytest.mark.parametrize(("text", "match"), [
    ("t", r"expected KEY=COLUMN"), ("speed=v", r"expected KEY=COLUMN"),
    ("x=a,x=b", r"key 'x' given twice"), ("x=", r"empty column name")])
def test_bad_column_map(text: str, match: str) -> None:
    with pytest.raises(GroundTruthError, match=match):
        parse_column_map(text)


def test_column_map_defaults_and_bad_format() -> None:
    assert parse_column_map("") == ColumnMap()
    assert parse_column_map("height=").height is None
    with pytest.raises(GroundTruthError, match=r"needs fps > 0"):
        TrackFormat(time_unit="frame")
    with pytest.raises(GroundTruthError, match=r"yaw_unit 'grad'"):
        TrackFormat(yaw_unit="grad")
