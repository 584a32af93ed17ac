"""rp.geometry: angles, homographies, footprints, polygons, ENU, grid, top view, cameras, FoV."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from roadside_perception import geometry as geo
from roadside_perception.errors import GeometryError

finite = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False)
PI = np.pi

K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])
PINHOLE = geo.CameraModel("pinhole", 640, 480, K, [-0.12, 0.03, 0.0005, -0.0003, 0.0])
K_FE = np.array([[420.0, 0.0, 319.5], [0.0, 420.0, 239.5], [0.0, 0.0, 1.0]])
FISHEYE = geo.CameraModel("fisheye", 640, 480, K_FE, [0.04, -0.01, 0.003, -0.0008])
CAMERAS = {"pinhole": PINHOLE, "fisheye": FISHEYE}


def pole_pose(pitch_deg: float = 25.0) -> geo.CameraPose:
    """8 m pole at the south-west corner, looking north-east, pitched down."""
    c = np.array([-14.0, -14.0, 8.0])
    p, az = np.radians(pitch_deg), np.radians(45.0)
    d = np.array([np.cos(p) * np.cos(az), np.cos(p) * np.sin(az), -np.sin(p)])
    return geo.CameraPose.from_look_at(c, c + d)


# ------------------------------------------------------------------------------- angles
@given(finite)
def test_wrap_angle_range_and_idempotent(a: float) -> None:
    w = geo.wrap_angle(a)
    assert -PI < w <= PI
    assert geo.wrap_angle(w) == w
    assert np.isclose(np.cos(w), np.cos(a), atol=1e-9) and np.isclose(np.sin(w), np.sin(a),
                                                                       atol=1e-9)


def test_wrap_angle_values_and_arrays() -> None:
    assert geo.wrap_angle(PI) == PI
    assert geo.wrap_angle(-PI) == PI
    assert geo.wrap_angle(3 * PI) == pytest.approx(PI)
    assert geo.wrap_angle(0.25) == 0.25
    out = geo.wrap_angle(np.array([-PI, 2 * PI + 0.5, -0.5]))
    assert isinstance(out, np.ndarray)
    np.testing.assert_allclose(out, [PI, 0.5, -0.5])
    assert geo.angle_diff(PI - 0.1, -PI + 0.1) == pytest.approx(-0.2)
    assert geo.angle_diff(0.1, -0.1) == pytest.approx(0.2)


@given(finite)
def test_yaw_unit_round_trip(yaw: float) -> None:
    u = geo.yaw_to_unit(yaw)
    assert 0.0 <= u <= 1.0
    assert abs(geo.angle_diff(geo.unit_to_yaw(u), yaw)) < 1e-9


def test_yaw_unit_endpoints() -> None:
    assert geo.yaw_to_unit(PI) == 1.0 and geo.yaw_to_unit(-PI) == 1.0
    assert geo.yaw_to_unit(0.0) == 0.5
    assert geo.unit_to_yaw(0.25) == pytest.approx(-PI / 2)


# -------------------------------------------------------------------------- homography
def test_apply_homography_strict_and_nan() -> None:
    H = np.array([[2.0, 0, 1], [0, 2, 0], [0, 0, 1]])
    np.testing.assert_allclose(geo.apply_homography(H, [1.0, 2.0]), [[3.0, 4.0]])
    H_flip = np.array([[1.0, 0, 0], [0, 1, 0], [1, 0, 0]])  # w = x
    pts = np.array([[1.0, 1.0], [-1.0, 1.0]])
    with pytest.raises(GeometryError, match=r"w=-1.0 .* point 1"):
        geo.apply_homography(H_flip, pts)
    out = geo.apply_homography(H_flip, pts, strict=False)
    assert np.all(np.isfinite(out[0])) and np.all(np.isnan(out[1]))
    with pytest.raises(GeometryError, match=r"shape \(N, 2\)"):
        geo.apply_homography(H, np.zeros((3, 3)))


# ------------------------------------------------------------------------ footprints
@given(finite, finite, finite, st.floats(0.1, 30.0), st.floats(0.1, 30.0))
def test_footprint_area_and_orientation(x: float, y: float, yaw: float, w: float,
                                        ln: float) -> None:
    c = geo.footprint_corners(x, y, yaw, w, ln)
    assert c.shape == (4, 2)
    assert geo.polygon_area(c, signed=True) == pytest.approx(w * ln, rel=1e-6)
    fwd, left = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
    rel = c[0] - [x, y]  # front-left
    assert rel @ fwd == pytest.approx(ln / 2, rel=1e-6, abs=1e-6)
    assert rel @ left == pytest.approx(w / 2, rel=1e-6, abs=1e-6)


def test_footprint_batch_and_box3d() -> None:
    c = geo.footprint_corners([0.0, 10.0], [0.0, 5.0], [0.0, PI / 2], 2.0, 4.0)
    assert c.shape == (2, 4, 2)
    np.testing.assert_allclose(c[0], [[2, 1], [-2, 1], [-2, -1], [2, -1]])
    np.testing.assert_allclose(c[1], [[9, 7], [9, 3], [11, 3], [11, 7]], atol=1e-12)
    b = geo.box_corners_3d(1.0, 2.0, 0.3, 2.0, 4.0, 1.5)
    assert b.shape == (8, 3)
    np.testing.assert_allclose(b[:4, 2], 0.0)
    np.testing.assert_allclose(b[4:, 2], 1.5)
    np.testing.assert_allclose(b[:4, :2], b[4:, :2])
    assert geo.box_corners_3d([0, 1], [0, 1], [0, 0], 2, 4, [1, 2]).shape == (2, 8, 3)


# -------------------------------------------------------------------------- polygons
def test_point_in_polygon_concave_and_degenerate() -> None:
    rng = np.random.default_rng(0)
    poly = np.array([[0, 0], [10, 0], [10, 10], [5, 4], [0, 10]], dtype=float)  # concave
    pts = rng.uniform(0, 10, (20000, 2))
    inside = geo.point_in_polygon(pts, poly)
    assert inside.mean() == pytest.approx(geo.polygon_area(poly) / 100.0, abs=0.01)
    assert geo.point_in_polygon([[5.0, 2.0], [1.0, 8.0], [9.0, 8.0]], poly).all()
    assert not geo.point_in_polygon([5.0, 6.0], poly)[0]  # in the notch
    assert not geo.point_in_polygon([[np.nan, 1.0], [11.0, 5.0]], poly).any()
    assert geo.point_in_polygon(np.zeros((0, 2)), poly).shape == (0,)
    assert not geo.point_in_polygon([[0.5, 0.5]], poly[:2]).any()  # fewer than 3 vertices


def test_polygon_area_and_simplicity() -> None:
    sq = np.array([[0, 0], [2, 0], [2, 3], [0, 3]], dtype=float)
    assert geo.polygon_area(sq) == 6.0
    assert geo.polygon_area(sq[::-1], signed=True) == -6.0
    assert geo.polygon_is_simple(sq)
    bowtie = np.array([[0, 0], [2, 2], [2, 0], [0, 2]], dtype=float)
    assert not geo.polygon_is_simple(bowtie)


# ---------------------------------------------------------------------------- geodesy
def test_enu_from_wgs84_against_radii_of_curvature() -> None:
    lat0, lon0 = 42.30, -83.70
    assert np.allclose(geo.enu_from_wgs84(lat0, lon0, lat0, lon0), 0.0)
    phi = np.radians(lat0)
    s2 = np.sin(phi) ** 2
    m = geo.WGS84_A_M * (1 - geo.WGS84_E2) / (1 - geo.WGS84_E2 * s2) ** 1.5
    n = geo.WGS84_A_M / np.sqrt(1 - geo.WGS84_E2 * s2)
    dlat, dlon = np.array([5e-4, -3e-4, 2e-4]), np.array([-4e-4, 6e-4, 1e-4])
    en = geo.enu_from_wgs84(lat0 + dlat, lon0 + dlon, lat0, lon0)
    approx = np.c_[n * np.cos(phi) * np.radians(dlon), m * np.radians(dlat)]
    assert np.abs(en).max() > 40.0
    np.testing.assert_allclose(en, approx, atol=0.01)  # within 1 cm at ~50 m


# ------------------------------------------------------------------------- grid, top
def test_grid_bounds_conventions() -> None:
    g = geo.GridBounds(-32.0, 32.0, -20.0, 40.0)
    hat = g.normalize([[-32.0, 40.0], [32.0, -20.0], [0.0, 10.0]])
    np.testing.assert_allclose(hat, [[0, 0], [1, 1], [0.5, 0.5]])
    np.testing.assert_allclose(g.denormalize(hat), [[-32, 40], [32, -20], [0, 10]])
    assert g.contains([[0.0, 0.0], [40.0, 0.0]]).tolist() == [True, False]
    with pytest.raises(GeometryError, match="x_min < x_max"):
        geo.GridBounds(1.0, 0.0, 0.0, 1.0)


@given(st.floats(0.005, 1.0), st.floats(-7.0, 7.0), finite, finite,
       st.lists(st.tuples(finite, finite), min_size=1, max_size=5))
def test_top_view_round_trip(m: float, rot: float, u0: float, v0: float,
                             pts: list[tuple[float, float]]) -> None:
    tv = geo.TopViewTransform(m, rot, (u0, v0))
    uv = np.array(pts)
    xy = tv.to_ground(uv)
    np.testing.assert_allclose(tv.to_top(xy), uv, atol=1e-6 * (1 + np.abs(uv).max()))
    S = tv.S_top_to_ground
    np.testing.assert_allclose(geo.apply_homography(S, uv), xy, atol=1e-9 * (1 + np.abs(xy).max()))


def test_top_view_axes() -> None:
    tv = geo.TopViewTransform(0.1, 0.0, (100.0, 200.0))
    # 10 px up (v smaller) is 1 m north; 10 px right is 1 m east
    np.testing.assert_allclose(tv.to_ground([[100, 190], [110, 200]]), [[0, 1], [1, 0]])
    tv90 = geo.TopViewTransform(0.1, PI / 2, (0.0, 0.0))
    np.testing.assert_allclose(tv90.to_ground([[10.0, 0.0]]), [[0.0, 1.0]], atol=1e-12)


# ------------------------------------------------------------------------- cameras
def _pinhole_reference(xyz: np.ndarray, K: np.ndarray, d: np.ndarray) -> np.ndarray:
    """OpenCV radial-tangential model written out (independent of cv2)."""
    k1, k2, p1, p2, k3 = d
    x, y = xyz[:, 0] / xyz[:, 2], xyz[:, 1] / xyz[:, 2]
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.c_[K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]]


def _fisheye_reference(xyz: np.ndarray, K: np.ndarray, d: np.ndarray) -> np.ndarray:
    """cv2.fisheye equidistant model written out."""
    a, b = xyz[:, 0] / xyz[:, 2], xyz[:, 1] / xyz[:, 2]
    r = np.hypot(a, b)
    th = np.arctan(r)
    thd = th * (1 + d[0] * th ** 2 + d[1] * th ** 4 + d[2] * th ** 6 + d[3] * th ** 8)
    s = np.where(r > 0, thd / np.where(r > 0, r, 1), 1.0)
    return np.c_[K[0, 0] * a * s + K[0, 2], K[1, 1] * b * s + K[1, 2]]


@pytest.mark.parametrize("kind", ["pinhole", "fisheye"])
def test_camera_project_matches_reference_and_round_trips(kind: str) -> None:
    cam = CAMERAS[kind]
    rng = np.random.default_rng(0)
    xyz = np.c_[rng.uniform(-0.8, 0.8, (200, 2)), np.ones(200)] * rng.uniform(2, 50, (200, 1))
    ref = (_pinhole_reference if kind == "pinhole" else _fisheye_reference)(xyz, cam.K, cam.dist)
    uv = cam.project(xyz)
    np.testing.assert_allclose(uv, ref, atol=1e-6)
    # undistort / distort are inverse, across (and a bit beyond) the image
    raw = np.c_[rng.uniform(-5, 645, 300), rng.uniform(-5, 485, 300)]
    np.testing.assert_allclose(cam.distort_px(cam.undistort_px(raw)), raw, atol=1e-6)
    rays = cam.rays(uv)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0)
    np.testing.assert_allclose(rays, xyz / np.linalg.norm(xyz, axis=1, keepdims=True), atol=1e-8)
    behind = cam.project([[0.1, 0.1, -1.0], [0.0, 0.0, 0.0]])
    assert np.all(np.isnan(behind))


@pytest.mark.parametrize(("kind", "dist", "match"), [
    ("kannala", [], "pinhole' or 'fisheye"),
    ("pinhole", [0.1, 0.2, 0.3], "needs"),
    ("fisheye", [0.1, 0.2, 0.3, 0.4, 0.5], "needs"),
])
def test_camera_model_validation(kind: str, dist: list[float], match: str) -> None:
    with pytest.raises(GeometryError, match=match):
        geo.CameraModel(kind, 640, 480, K, dist)


def test_camera_pose_conventions_and_homography() -> None:
    pose = pole_pose()
    R = pose.R_world_cam
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert R[2, 0] == pytest.approx(0.0, abs=1e-12)   # zero roll: image x is horizontal
    assert R[2, 1] < 0 and R[2, 2] < 0                # y down, looking down
    np.testing.assert_allclose(np.degrees(np.arcsin(-R[2, 2])), 25.0)
    xy = np.array([[0.0, 0.0], [10.0, -5.0], [-5.0, 12.0]])
    xyz_cam = pose.world_to_cam(np.c_[xy, np.zeros(3)])
    H = pose.H_ground_to_cam(K)
    via_h = geo.apply_homography(H, xy)
    np.testing.assert_allclose(via_h, (xyz_cam[:, :2] / xyz_cam[:, 2:]) * 600 + [319.5, 239.5])
    np.testing.assert_allclose(geo.homography_w(H, xy), xyz_cam[:, 2])
    np.testing.assert_allclose(pose.cam_to_world(xyz_cam)[:, :2], xy, atol=1e-12)
    back = geo.CameraPose.from_homography(3.7 * H, K)
    np.testing.assert_allclose(back.position_m, pose.position_m, atol=1e-9)
    np.testing.assert_allclose(back.R_world_cam, R, atol=1e-9)
    with pytest.raises(GeometryError, match="not above the ground"):
        geo.CameraPose.from_homography(-H, K)
    with pytest.raises(GeometryError, match="rotation"):
        geo.CameraPose(2 * np.eye(3), [0, 0, 1])


@pytest.mark.parametrize("kind", ["pinhole", "fisheye"])
@settings(max_examples=60, deadline=None)
@given(u=st.floats(0.0, 639.0), v=st.floats(150.0, 479.0))
def test_pixel_ground_pixel_round_trip(kind: str, u: float, v: float) -> None:
    cam, pose = CAMERAS[kind], pole_pose()
    H = pose.H_ground_to_cam(cam.K)
    xy = geo.pixel_to_ground(cam, H, [u, v])
    np.testing.assert_allclose(geo.ground_to_pixel(cam, H, xy), [[u, v]], atol=1e-6)
    # and the ground point projects to the same pixel through the pose (3-D path)
    np.testing.assert_allclose(cam.project(pose.world_to_cam(np.c_[xy, [0.0]])), [[u, v]],
                               atol=1e-6)


@pytest.mark.parametrize("kind", ["pinhole", "fisheye"])
def test_fov_polygon(kind: str) -> None:
    cam, pose = CAMERAS[kind], pole_pose()
    H = pose.H_ground_to_cam(cam.K)
    c, r_max = pose.ground_point_m, 60.0
    poly = geo.fov_polygon_m(cam, H, c, r_max)
    assert geo.polygon_is_simple(poly)
    assert geo.polygon_area(poly, signed=True) > 500.0
    assert np.linalg.norm(poly - c, axis=1).max() <= r_max + 1e-6
    rng = np.random.default_rng(0)
    xy = c + rng.uniform(-70, 70, (4000, 2))
    uv = geo.ground_to_pixel(cam, H, xy, strict=False)
    rng_m = np.linalg.norm(xy - c, axis=1)
    margin = 3.0  # px / m away from the image border and the range circle
    inside = (np.all(np.isfinite(uv), 1) & (uv[:, 0] > margin) & (uv[:, 0] < 639 - margin)
              & (uv[:, 1] > margin) & (uv[:, 1] < 479 - margin) & (rng_m < r_max - margin))
    outside = ~np.all(np.isfinite(uv), 1) | (uv[:, 0] < -margin) | (uv[:, 0] > 639 + margin) \
        | (uv[:, 1] < -margin) | (uv[:, 1] > 479 + margin) | (rng_m > r_max + margin)
    got = geo.point_in_polygon(xy, poly)
    assert inside.sum() > 200 and outside.sum() > 1000
    assert got[inside].all()
    assert not got[outside].any()


def test_fov_polygon_sky_and_full_disk() -> None:
    up = geo.CameraPose.from_look_at([0, 0, 8], [10, 0, 12])  # looking 22 deg above horizon
    cam = geo.CameraModel("pinhole", 640, 480, K, [])
    with pytest.raises(GeometryError, match="above the horizon"):
        geo.fov_polygon_m(cam, up.H_ground_to_cam(K), up.ground_point_m, 80.0)
    R = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])  # straight down from 50 m
    down = geo.CameraPose(R, [0.0, 0.0, 50.0])
    poly = geo.fov_polygon_m(cam, down.H_ground_to_cam(K), [0, 0], 5.0)
    assert geo.polygon_area(poly) == pytest.approx(PI * 25, rel=1e-3)  # whole disk visible


def test_yaw_quaternion_and_stamp_conventions_round_trip() -> None:
    """The one home of yaw <-> quaternion (rp.geometry) and stamp <-> (sec, nanosec)
    (rp.stamps), used by the ROS adapters and the bag writer alike."""
    from types import SimpleNamespace

    from roadside_perception.geometry import quaternion_to_yaw, yaw_to_quaternion
    from roadside_perception.stamps import split_stamp_ns, stamp_to_ns

    for yaw in (0.0, 0.5, -2.0, np.pi, -np.pi + 1e-9, 3.0):
        q = yaw_to_quaternion(yaw)
        assert np.isclose(np.linalg.norm(q), 1.0) and q[:2] == (0.0, 0.0)
        assert abs(geo.wrap_angle(quaternion_to_yaw(*q) - yaw)) < 1e-12
    assert quaternion_to_yaw(*yaw_to_quaternion(np.pi / 2)) == pytest.approx(np.pi / 2)
    for ns in (0, 1, 999_999_999, 1_700_000_000_123_456_789, -1):
        sec, nanosec = split_stamp_ns(ns)
        assert 0 <= nanosec < 10**9
        assert stamp_to_ns(SimpleNamespace(sec=sec, nanosec=nanosec)) == ns
    assert split_stamp_ns(1_700_000_000_123_456_789) == (1_700_000_000, 123_456_789)
