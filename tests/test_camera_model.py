"""rp.geometry.CameraModel: one lens model right for pinhole (0/4/5/8 coefficients) and the
equidistant fisheye (cv2.fisheye, zero coefficients included), up to the edge of the lens's
field of view, and NaN (never a folded value) beyond it.

Property tests draw random intrinsics, coefficients (each one zero with a fair chance) and rays
or pixels; the pinned case is the real 1280x960 equidistant fisheye of issue 8 (f = 340 px,
dist [0, 0, 0, 0]) that used to be treated as a pinhole.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from roadside_perception import geometry as geo


def coef(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.one_of(st.just(0.0), st.floats(lo, hi, allow_nan=False))


@st.composite
def cameras(draw: st.DrawFn, kind: str) -> geo.CameraModel:
    w = draw(st.integers(320, 2048))
    h = draw(st.integers(240, 1536))
    fx = draw(st.floats(150.0, 2000.0))
    fy = fx * draw(st.floats(0.95, 1.05))
    cx = (w - 1) / 2 + draw(st.floats(-20.0, 20.0))
    cy = (h - 1) / 2 + draw(st.floats(-20.0, 20.0))
    K = [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]
    if kind == "fisheye":
        dist = [draw(coef(-0.1, 0.1)), draw(coef(-0.05, 0.05)), draw(coef(-0.02, 0.02)),
                draw(coef(-0.005, 0.005))]
    else:
        n = draw(st.sampled_from([0, 4, 5, 8]))
        full = [draw(coef(-0.4, 0.4)), draw(coef(-0.2, 0.2)), draw(coef(-0.003, 0.003)),
                draw(coef(-0.003, 0.003)), draw(coef(-0.05, 0.05)), draw(coef(-0.2, 0.2)),
                draw(coef(-0.1, 0.1)), draw(coef(-0.02, 0.02))]
        dist = full[:n]
    return geo.CameraModel(kind, w, h, K, dist)


def ray(theta: float, phi: float) -> np.ndarray:
    return np.array([[np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)]])


def px_tol(cam: geo.CameraModel) -> float:
    return 1e-6 * float(cam.K[0, 0])


# ------------------------------------------------------------------------ properties
@pytest.mark.parametrize("kind", ["pinhole", "fisheye"])
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_ray_pixel_ray_round_trip_within_the_lens_fov(kind: str, data: st.DataObject) -> None:
    """Any ray inside the lens's field of view (fisheye: also behind the image plane) projects
    to a finite pixel whose ray is that ray, and whose undistorted pixel maps back."""
    cam = data.draw(cameras(kind))
    t_max = cam.max_theta_rad
    assert 0 < t_max <= np.pi
    frac = data.draw(st.floats(0.0, 0.97))
    cap = t_max if kind == "fisheye" else min(t_max, np.radians(80.0))
    th, phi = frac * cap, data.draw(st.floats(-np.pi, np.pi))
    d = ray(th, phi)
    uv = cam.project(d)
    assert np.all(np.isfinite(uv)), (cam.describe(), np.degrees(th))
    back = cam.rays(uv)
    assert np.all(np.isfinite(back))
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(cam.project(back), uv, atol=px_tol(cam))
    np.testing.assert_allclose(back, d, atol=1e-6)
    und = cam.undistort_px(uv)
    if th < np.radians(89.0):
        assert np.all(np.isfinite(und))
        np.testing.assert_allclose(cam.distort_px(und), uv, atol=px_tol(cam))
    else:
        assert kind == "fisheye"


@pytest.mark.parametrize("kind", ["pinhole", "fisheye"])
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_every_image_pixel_round_trips_or_is_nan(kind: str, data: st.DataObject) -> None:
    """Over the whole image: distort(undistort(p)) == p and project(rays(p)) == p wherever the
    result is finite; NaN exactly where the pixel lies beyond the lens's field of view."""
    cam = data.draw(cameras(kind))
    u = data.draw(st.lists(st.floats(-0.5, cam.width - 0.5), min_size=8, max_size=8))
    v = data.draw(st.lists(st.floats(-0.5, cam.height - 0.5), min_size=8, max_size=8))
    p = np.c_[u, v]
    r = cam.rays(p)
    fin = np.all(np.isfinite(r), axis=1)
    np.testing.assert_allclose(cam.project(r[fin]), p[fin], atol=px_tol(cam))
    und = cam.undistort_px(p)
    ok = np.all(np.isfinite(und), axis=1)
    assert np.all(fin[ok])  # an undistorted pixel implies a ray
    np.testing.assert_allclose(cam.distort_px(und[ok]), p[ok], atol=px_tol(cam))
    if kind == "fisheye":  # NaN rays exactly beyond the model's image radius
        xd = np.linalg.solve(cam.K, np.c_[p, np.ones(len(p))].T).T[:, :2]
        thd_max = geo._fisheye_thd(np.array([cam.max_theta_rad]), cam.dist)[0]
        np.testing.assert_array_equal(fin, np.hypot(*xd.T) <= thd_max * (1 + 1e-12))
        np.testing.assert_array_equal(ok, fin & (np.arccos(np.clip(r[:, 2], -1, 1)) < np.pi / 2))


@pytest.mark.parametrize("kind", ["pinhole", "fisheye"])
@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_beyond_the_lens_fov_is_nan(kind: str, data: st.DataObject) -> None:
    cam = data.draw(cameras(kind))
    if cam.max_theta_rad >= np.pi - 1e-9 or (kind == "pinhole" and cam.max_theta_rad >=
                                             np.radians(89.5) - 1e-9):
        beyond = [[0.0, 0.0, -1.0]] if kind == "pinhole" else [[0.0, 0.0, 0.0]]
    else:
        beyond = ray(min(cam.max_theta_rad * 1.02 + 1e-3, np.pi - 1e-6),
                     data.draw(st.floats(-np.pi, np.pi)))
    assert np.all(np.isnan(cam.project(beyond)))
    assert np.all(np.isnan(cam.project([[0.0, 0.0, 0.0]])))


@pytest.mark.parametrize("kind", ["pinhole", "fisheye"])
def test_project_matches_opencv_in_front(kind: str) -> None:
    rng = np.random.default_rng(1)
    K = np.array([[420.0, 0.0, 330.0], [0.0, 410.0, 236.0], [0.0, 0.0, 1.0]])
    for dist in ([0.0, 0.0, 0.0, 0.0], [0.05, -0.02, 0.004, -0.001]) if kind == "fisheye" else \
            ([], [-0.2, 0.05, 0.001, -0.002, 0.0], [-0.2, 0.05, 0.001, -0.002, 0.01, 0.02, 0.0,
                                                    0.001]):
        cam = geo.CameraModel(kind, 640, 480, K, dist)
        xyz = np.c_[rng.uniform(-1.2, 1.2, (300, 2)), np.ones(300)] * rng.uniform(1, 30, (300, 1))
        z = np.zeros(3)
        pts = xyz.reshape(-1, 1, 3)
        if kind == "fisheye":
            ref, _ = cv2.fisheye.projectPoints(pts, z, z, K, np.array(dist))
        else:
            ref, _ = cv2.projectPoints(pts, z, z, K, np.array(dist))
        np.testing.assert_allclose(cam.project(xyz), ref.reshape(-1, 2), atol=1e-7)


# ------------------------------------------------------------------ the pinned real lens
FE0 = geo.CameraModel("fisheye", 1280, 960, [[340.0, 0.0, 639.5], [0.0, 340.0, 479.5],
                                             [0.0, 0.0, 1.0]], [0.0, 0.0, 0.0, 0.0])


def test_zero_coefficient_fisheye_is_equidistant_not_pinhole() -> None:
    """dist [0, 0, 0, 0] is r = f theta: the issue-8 lens, once treated as the identity."""
    p = np.array([[989.0, 614.0]])
    und = FE0.undistort_px(p)
    x = (p[0] - [639.5, 479.5]) / 340.0
    theta = np.hypot(*x)                         # equidistant: r / f is the angle itself
    expect = [639.5, 479.5] + 340.0 * np.tan(theta) * x / theta
    np.testing.assert_allclose(und[0], expect, rtol=1e-12)
    assert np.linalg.norm(und - p) > 100.0       # far from the identity
    cv = cv2.fisheye.undistortPoints(p.reshape(-1, 1, 2), FE0.K, FE0.dist, R=np.eye(3), P=FE0.K)
    np.testing.assert_allclose(und, cv.reshape(-1, 2), atol=1e-3)
    np.testing.assert_allclose(FE0.distort_px(und), p, atol=1e-9)
    np.testing.assert_allclose(FE0.project(FE0.rays(p)), p, atol=1e-9)
    np.testing.assert_allclose(np.arccos(FE0.rays(p)[0, 2]), theta, rtol=1e-12)
    assert FE0.max_theta_rad == pytest.approx(np.pi)


@example(u=0.0, v=0.0)   # the corner: 800 px from the centre, 135 deg off-axis
@example(u=639.5, v=0.0)
@given(u=st.floats(-0.5, 1279.5), v=st.floats(-0.5, 959.5))
@settings(deadline=None)
def test_zero_coefficient_fisheye_whole_image(u: float, v: float) -> None:
    """Every pixel of the 1280x960 lens has a ray (the corners look 135 deg off-axis, behind
    the image plane); undistorted pixels exist exactly for rays < 90 deg off-axis."""
    p = np.array([[u, v]])
    r = FE0.rays(p)
    assert np.all(np.isfinite(r))
    np.testing.assert_allclose(FE0.project(r), p, atol=1e-8)
    theta = np.hypot(u - 639.5, v - 479.5) / 340.0
    np.testing.assert_allclose(np.arccos(np.clip(r[0, 2], -1, 1)), theta, atol=1e-9)
    und = FE0.undistort_px(p)
    assert np.all(np.isfinite(und)) == (theta < np.pi / 2)


def test_strong_fisheye_folds_back_and_says_so() -> None:
    """A lens whose polynomial turns over (d theta_d / d theta = 0 at ~117 deg): nothing beyond."""
    cam = geo.CameraModel("fisheye", 640, 480, [[200.0, 0, 319.5], [0, 200.0, 239.5], [0, 0, 1]],
                          [0.04, -0.01, 0.003, -0.0008])
    t_max = cam.max_theta_rad
    assert np.radians(110) < t_max < np.radians(125)
    assert np.all(np.isfinite(cam.project(ray(t_max * 0.999, 0.3))))
    assert np.all(np.isnan(cam.project(ray(t_max * 1.01, 0.3))))
    far = cam.K[0, 2] + 200.0 * geo._fisheye_thd(np.array([t_max]), cam.dist)[0] * 1.01
    assert np.all(np.isnan(cam.rays([[far, 239.5]])))
    assert np.all(np.isnan(cam.undistort_px([[far, 239.5]])))


def test_strong_pinhole_barrel_folds_back_and_says_so() -> None:
    """k1 = -0.4: the distorted radius peaks at r = 1 / sqrt(3 * 0.4); beyond it NaN."""
    cam = geo.CameraModel("pinhole", 640, 480, [[300.0, 0, 319.5], [0, 300.0, 239.5], [0, 0, 1]],
                          [-0.4, 0.0, 0.0, 0.0])
    r_max = 1 / np.sqrt(1.2)
    assert np.tan(cam.max_theta_rad) == pytest.approx(r_max, rel=1e-3)
    inside, outside = np.array([[0.98 * r_max, 0, 1]]), np.array([[1.05 * r_max, 0, 1]])
    assert np.all(np.isfinite(cam.project(inside))) and np.all(np.isnan(cam.project(outside)))
    rho_max = r_max * (1 - 0.4 * r_max ** 2)
    beyond_px = [[319.5 + 300.0 * rho_max * 1.01, 239.5]]   # no ray maps there
    assert np.all(np.isnan(cam.undistort_px(beyond_px))) and np.all(np.isnan(cam.rays(beyond_px)))
    with pytest.raises(geo.GeometryError, match="beyond the field of view of the lens"):
        geo.pixel_to_ground(cam, np.eye(3), beyond_px)
