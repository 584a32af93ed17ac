"""Debug overlay through a real calibration: drawn where the footprint projects, input intact."""

from __future__ import annotations

import numpy as np
import yaml
from roadside_perception.calibration import load_calibration
from roadside_perception.ros.annotate import annotate
from ros_helpers import FakePerception, bgr_frame, calibration_doc


def test_overlay_drawn_at_projected_footprint(tmp_path) -> None:
    path = tmp_path / "cal.yaml"
    path.write_text(yaml.safe_dump(calibration_doc()))
    cal = load_calibration(path)
    states = FakePerception().process(1, bgr_frame(0, 1, 5))     # one vehicle at (1, 5)
    image = np.zeros((480, 640, 3), np.uint8)
    image.setflags(write=False)                                  # views from the node are RO
    out = annotate(image, states, cal)
    assert out.shape == image.shape and not image.any()
    u, v = np.round(cal.ground_to_pixel(np.array([[1.0, 5.0]]))[0]).astype(int)
    window = out[max(v - 40, 0):v + 40, max(u - 60, 0):u + 60]
    assert window.any(), "nothing drawn around the vehicle's projection"
    assert not out[400:, :100].any()                             # far away: untouched


def test_overlay_without_calibration_or_with_unprojectable_vehicle(tmp_path) -> None:
    path = tmp_path / "cal.yaml"
    path.write_text(yaml.safe_dump(calibration_doc()))
    cal = load_calibration(path)
    behind = FakePerception().process(1, bgr_frame(0, 1, 0))
    behind = behind.__class__(behind.header, behind.site_id, behind.sensor_id, tuple(
        v.__class__(**{**v.__dict__, "y_m": -60.0}) for v in behind.vehicles))  # behind camera
    image = np.zeros((480, 640, 3), np.uint8)
    for calibration in (None, cal):
        out = annotate(image, behind, calibration)
        assert out[8:24, 8:200].any()                            # the summary text
