"""Spatial (FoV) and occlusion filters."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from roadside_perception.errors import CalibrationError, ConfigError, GroundTruthError
from roadside_perception.geometry import GridBounds, polygon_area
from roadside_perception.ground_truth.align import FrameStates
from roadside_perception.ground_truth.labels import encode_labels, in_grid
from roadside_perception.ground_truth.visibility import (
    VisibilityConfig,
    box_outlines_px,
    check_fov,
    classify_frame,
    default_height_m,
    occluded_fractions,
)
from test_ground_truth_fakes import calibration


def _states(rows: list[tuple[float, float, float, float, float]],
            heights: list[float] | None = None) -> FrameStates:
    """rows: (x, y, yaw, width, length)."""
    a = np.array(rows, dtype=np.float64).reshape(-1, 5)
    n = len(a)
    z = np.zeros(n)
    return FrameStates(stamp_ns=0, t_uav_s=0.0, vehicle_id=np.arange(1, n + 1), x_m=a[:, 0],
                       y_m=a[:, 1], yaw_rad=a[:, 2], width_m=a[:, 3], length_m=a[:, 4],
                       height_m=np.array(heights if heights else [np.nan] * n), vx_mps=z,
                       vy_mps=z, speed_mps=z, yaw_rate_rps=z)


def _classify(cal, st: FrameStates, **kw):
    lab = encode_labels(st.x_m, st.y_m, st.width_m, st.length_m, st.yaw_rad, cal.grid)
    return classify_frame(cal, st, in_grid(lab), VisibilityConfig(**kw))


def test_default_heights() -> None:
    assert list(default_height_m(np.array([4.5, 6.99, 7.0, 12.0]))) == [1.6, 1.6, 3.2, 3.2]
    with pytest.raises(ConfigError, match="occlusion_threshold 1.5"):
        VisibilityConfig(occlusion_threshold=1.5)


def test_fov_and_grid_reasons() -> None:
    cal = calibration(grid=GridBounds(-20.0, 20.0, -20.0, 20.0))
    st = _states([(0, 0, 0, 1.8, 4.5), (-45, -45, 0, 1.8, 4.5), (25, 25, 0, 1.8, 4.5)])
    res = _classify(cal, st)
    assert list(res.reason) == ["", "outside_fov", "outside_grid"]
    assert list(res.keep) == [True, False, False] and list(res.in_fov) == [True, False, True]


def test_truck_hides_car_behind_it() -> None:
    cal = calibration()
    d = np.array([1.0, 1.0]) / np.sqrt(2)  # camera (-30, -30) -> origin direction
    truck = (*(-5 * d), np.pi / 4 + np.pi / 2, 2.5, 12.0)  # broadside across the line of sight
    car = (0.0, 0.0, np.pi / 4, 1.8, 4.5)
    side = (0.0, 12.0, 0.0, 1.8, 4.5)
    res = _classify(cal, _states([car, truck, side]))
    assert list(res.reason) == ["occluded", "", ""]
    assert res.occluded_fraction[0] > 0.95 and res.occluded_fraction[1] == 0.0
    # the nearer vehicle is never occluded by the farther one, whatever the order
    res = _classify(cal, _states([truck, car]))
    assert list(res.reason) == ["", "occluded"]
    assert _classify(cal, _states([car, truck]), occlusion_threshold=1.0).keep.all()
    # a low car in front of a truck hides only part of it
    res = _classify(cal, _states([(0, 0, np.pi / 2, 2.5, 12.0), (*(-8 * d), 0.0, 1.8, 4.5)]))
    assert res.keep.all() and 0.0 < res.occluded_fraction[0] < 0.5


def test_raster_fraction_matches_exact_polygon_overlap() -> None:
    cal = calibration()
    st = _states([(0.0, 0.0, 0.3, 1.8, 4.5), (-6.0, -5.0, 1.2, 1.8, 4.5)])
    h = default_height_m(st.length_m)
    far, near = box_outlines_px(cal, st, h)
    assert far is not None and near is not None
    inter, _ = cv2.intersectConvexConvex(far.astype(np.float32), near.astype(np.float32))
    exact = inter / polygon_area(far)
    assert 0.1 < exact < 0.9  # a real partial overlap
    frac, has = occluded_fractions([far, near], np.array([2.0, 1.0]), (640, 480))
    assert has.all() and frac[1] == 0.0
    assert abs(frac[0] - exact) < 0.02, (frac[0], exact)


def test_outline_outside_image_is_no_outline() -> None:
    far_left = np.array([[-500.0, 100.0], [-400.0, 100.0], [-400.0, 200.0]])
    frac, has = occluded_fractions([far_left, None], np.array([1.0, 2.0]), (640, 480))
    assert list(has) == [False, False] and list(frac) == [1.0, 1.0]


def test_empty_field_of_view() -> None:
    sky = calibration(target=(0.0, 0.0, 80.0))  # camera looking up: no ground in the image
    with pytest.raises(CalibrationError, match="field of view"):
        check_fov(sky, "sky.yaml")

    class Tiny:
        def fov_polygon_m(self) -> np.ndarray:
            return np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]])

    with pytest.raises(GroundTruthError, match=r"tiny.yaml: the camera's field of view "
                                               r"polygon has area 0.005"):
        check_fov(Tiny(), "tiny.yaml")
    assert len(check_fov(calibration())) >= 3
