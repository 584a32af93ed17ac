"""The synthetic top view (rp.synth.topview) is a measuring instrument for uav_extract: a
vehicle must cover exactly the ground area of its truth box, without a rim."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from roadside_perception.synth.camera import Lighting
from roadside_perception.synth.renderer import SceneObject
from roadside_perception.synth.scene import SceneConfig
from roadside_perception.synth.topview import SUPERSAMPLE, TopViewRenderer, coverage
from roadside_perception.synth.vehicles import Appearance, vehicle_class

APP = Appearance({"body": (110.0, 60.0, 25.0), "cargo": (228.0, 230.0, 232.0)})


@pytest.fixture(scope="module")
def top() -> TopViewRenderer:
    return TopViewRenderer(SceneConfig(), Lighting.sample(np.random.default_rng(1)), 0,
                           half_extent_m=8.0)


def _drawn_coverage(top: TopViewRenderer, obj: SceneObject) -> np.ndarray:
    """Per-pixel coverage of the drawn object, whatever its colours: drawn over black and
    over white, out = bg (1 - a) + premultiplied colour."""
    shape = top.background.shape
    black, white = np.zeros(shape, np.uint8), np.full(shape, 255, np.uint8)
    top.draw(black, [obj])
    top.draw(white, [obj])
    return 1.0 - (white.astype(np.float64) - black).mean(axis=2) / 255.0


def _box_moments(top: TopViewRenderer, a: np.ndarray, x: float, y: float, yaw: float
                 ) -> tuple[float, float, float, float, float]:
    """(area m^2, length m, width m, centre offset along, across m) of coverage ``a``, the
    extents from the second moments along the box's axes (L = sqrt(12 var) for a box)."""
    vv, uu = np.nonzero(a > 1e-6)
    w = a[vv, uu]
    d = top.tex.top_view.to_ground(np.c_[uu, vv].astype(np.float64)) - (x, y)
    along = d @ np.array([np.cos(yaw), np.sin(yaw)])
    across = d @ np.array([-np.sin(yaw), np.cos(yaw)])
    m = top.tex.m_per_px
    ca, cc = np.average(along, weights=w), np.average(across, weights=w)
    return (float(w.sum() * m * m), float(np.sqrt(12 * np.average((along - ca) ** 2,
                                                                  weights=w))),
            float(np.sqrt(12 * np.average((across - cc) ** 2, weights=w))), float(ca),
            float(cc))


@pytest.mark.parametrize("name", ["van", "suv", "sedan", "compact"])
def test_a_vehicle_covers_exactly_its_truth_box(top: TopViewRenderer, name: str) -> None:
    """The old renderer (inclusive polygon fill plus an anti-aliased rim) drew every vehicle
    1-1.5 px (0.05-0.08 m) too long and too wide: area +3-5 %."""
    vc = vehicle_class(name)
    rng = np.random.default_rng(7)
    for yaw in (0.0, 0.37, 1.05, 2.6):
        x, y = rng.uniform(-0.5, 0.5, 2)
        area, ln, wd, ca, cc = _box_moments(top, _drawn_coverage(
            top, SceneObject(1, vc.mesh, APP, float(x), float(y), yaw)), float(x), float(y),
            yaw)
        assert area == pytest.approx(vc.width_m * vc.length_m, rel=0.01), (name, yaw)
        assert abs(ln - vc.length_m) < 0.02 and abs(wd - vc.width_m) < 0.02, (name, yaw, ln,
                                                                              wd)
        assert abs(ca) < 0.02 and abs(cc) < 0.02, (name, yaw, ca, cc)


def test_the_truck_never_covers_more_than_its_box(top: TopViewRenderer) -> None:
    """The truck's cab is narrower than its cargo box (by design), so its footprint is less
    than the box; but it reaches the box's ends and sides."""
    vc = vehicle_class("truck")
    a = _drawn_coverage(top, SceneObject(1, vc.mesh, APP, 0.2, -0.1, 0.3))
    area, ln, wd, _, _ = _box_moments(top, a, 0.2, -0.1, 0.3)
    assert 0.97 * vc.width_m * vc.length_m < area <= 1.002 * vc.width_m * vc.length_m
    assert wd < vc.width_m + 0.01 and ln < vc.length_m + 0.01


def test_coverage_of_a_polygon_is_its_area() -> None:
    rng = np.random.default_rng(3)
    per_edge = []
    for _ in range(150):
        w, ln, th = rng.uniform(8, 50), rng.uniform(20, 100), rng.uniform(0, np.pi)
        c = rng.uniform(120, 121, 2)
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        box = np.array([[-ln, -w], [ln, -w], [ln, w], [-ln, w]]) / 2 @ R.T + c
        a, _ = coverage(box if rng.random() < 0.5 else box[::-1].copy(), (300, 300))
        assert a is not None and a.min() >= 0.0 and a.max() <= 1.0
        per_edge.append((a.sum() - w * ln) / (2 * (w + ln)))   # px of area per px of outline
    assert abs(np.mean(per_edge)) < 0.01                        # no rim, no shrink
    assert np.max(np.abs(per_edge)) < 0.5 / SUPERSAMPLE
    for x0 in np.linspace(40.0, 41.0, 7):                       # one row across an edge pair
        a, (u0, v0) = coverage(np.array([[x0, 10.0], [x0 + 23.3, 10.0], [x0 + 23.3, 50.0],
                                         [x0, 50.0]]), (100, 100))
        assert a is not None and abs(a[30 - v0].sum() - 23.3) <= 1.0 / SUPERSAMPLE
    assert coverage(np.array([[-50.0, -50.0], [-40, -50], [-40, -40]]), (100, 100))[0] is None


def test_cast_shadow_darkens_exactly_its_area(top: TopViewRenderer) -> None:
    vc = vehicle_class("sedan")
    obj = SceneObject(1, vc.mesh, APP, 0.0, 0.0, 0.4)
    grey = np.full(top.background.shape, 200, np.uint8)
    top.draw_shadows(grey, [obj])
    g = grey.astype(np.float64).mean(axis=2)
    dark = (200.0 - g) / (200.0 - g.min())          # 1 where fully in shadow (uint8 rounded)
    # the shadow polygon: the box swept along the sun to its top, as draw_shadows builds it
    q = vc.mesh.face_quads.reshape(-1, 3)
    lo, hi = q.min(0), q.max(0)
    sun = top.light.sun_dir
    shift = -np.asarray(sun[:2]) / sun[2] * hi[2]
    fp = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    c, s = np.cos(0.4), np.sin(0.4)
    fp = fp @ np.array([[c, -s], [s, c]]).T
    hull = cv2.convexHull(np.vstack([fp, fp + shift]).astype(np.float32))
    area_m2 = cv2.contourArea(hull)
    assert dark.sum() * top.tex.m_per_px ** 2 == pytest.approx(area_m2, rel=0.01)
