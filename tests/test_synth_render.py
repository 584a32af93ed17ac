"""Synthetic renderer: projection agrees with the calibration, occlusion truth, background."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from roadside_perception.errors import ConfigError
from roadside_perception.synth.camera import CameraConfig, Lighting
from roadside_perception.synth.recorder import RunConfig, site_calibration
from roadside_perception.synth.renderer import RoadsideRenderer, SceneObject, default_props
from roadside_perception.synth.scene import SceneConfig, curb_distance_m, ground_texture
from roadside_perception.synth.vehicles import FLEET, fleet_appearance, vehicle_class

W, H = 320, 240


def _renderer(cam: CameraConfig, props: bool = False) -> RoadsideRenderer:
    scene = SceneConfig()
    return RoadsideRenderer(cam.model(), cam.pose(), scene, Lighting(),
                            n_sub=cam.edge_subdivisions,
                            props=default_props(scene) if props else (), seed=1)


@pytest.fixture(scope="module")
def cam() -> CameraConfig:
    return CameraConfig(width=W, height=H)


@pytest.fixture(scope="module")
def renderer(cam: CameraConfig) -> RoadsideRenderer:
    return _renderer(cam)


def _obj(vid: int, x: float, y: float, yaw: float, cls: str | None = None) -> SceneObject:
    vc = vehicle_class(cls or FLEET[vid])
    return SceneObject(vid, vc.mesh, fleet_appearance(min(vid, 5), np.random.default_rng(vid)),
                       x, y, yaw)


def test_vehicle_centre_projects_where_the_calibration_says(cam: CameraConfig,
                                                            renderer: RoadsideRenderer) -> None:
    cal = site_calibration(RunConfig(1, 1, camera=cam), cam.model(), cam.pose(), "test")
    assert cal.fit is not None and cal.fit.rms_px < 1.0
    for vid, (x, y, yaw) in enumerate([(0.0, -1.75, 0.0), (5.25, 8.0, 1.57), (-12.0, 5.0, 3.1),
                                       (14.0, -5.2, 0.2)], start=1):
        res = renderer.render([_obj(vid, x, y, yaw)], sensor=False)
        uv_true = cam.model().project(cam.pose().world_to_cam(np.array([[x, y, 0.0]])))[0]
        uv_cal = cal.ground_to_pixel(np.array([[x, y]]))[0]
        assert np.linalg.norm(uv_true - uv_cal) < 1.5
        u, v = (int(round(c)) for c in uv_cal)
        assert res.id_image[v, u] == vid        # the body covers its own ground centre
        assert res.visible_fraction(vid) == pytest.approx(1.0)
        assert renderer.in_image(np.array([[x, y]]))[0]


def test_vehicle_behind_truck_is_occluded(cam: CameraConfig, renderer: RoadsideRenderer) -> None:
    c = np.asarray(cam.position_m[:2])
    ray = (np.array([2.0, 2.0]) - c) / np.linalg.norm(np.array([2.0, 2.0]) - c)
    yaw = float(np.arctan2(ray[1], ray[0]) + np.pi / 2)        # broadside to the camera
    truck_xy = np.array([2.0, 2.0])
    car_xy = truck_xy + 4.0 * ray
    truck = _obj(1, *truck_xy, yaw)
    car = _obj(5, *car_xy, yaw)
    both = renderer.render([truck, car], sensor=False)
    alone = renderer.render([car], sensor=False)
    assert alone.visible_fraction(5) > 0.99
    assert both.visible_fraction(5) < 0.5
    assert both.visible_fraction(1) > 0.99
    assert both.silhouette_px[5] == alone.silhouette_px[5]
    # the id image and the colour image agree: where the car is hidden the truck is drawn
    hidden = (alone.id_image == 5) & (both.id_image == 1)
    assert hidden.sum() > 0.5 * alone.silhouette_px[5]
    assert not np.array_equal(both.image_bgr[hidden], alone.image_bgr[hidden])


def test_out_of_view_vehicle_has_no_silhouette(renderer: RoadsideRenderer) -> None:
    behind = _obj(3, -40.0, -40.0, 0.0)                        # behind the camera
    res = renderer.render([behind], sensor=False)
    assert res.silhouette_px[3] == 0 and res.visible_fraction(3) == 0.0
    assert not renderer.in_image(np.array([[-40.0, -40.0]]))[0]
    assert np.array_equal(res.image_bgr, renderer.background)


def test_partly_outside_vehicle_is_clipped_not_dropped(cam: CameraConfig,
                                                       renderer: RoadsideRenderer) -> None:
    # walk a sedan along the near road until it crosses the left image border
    xs = np.linspace(-40.0, 10.0, 60)
    inside = renderer.in_image(np.column_stack([xs, np.full_like(xs, -5.25)]))
    k = int(np.argmax(inside))                 # first centre inside the image
    res = renderer.render([_obj(4, float(xs[k]), -5.25, 0.0)], sensor=False)
    assert 0 < res.silhouette_px[4] and res.visible_fraction(4) == pytest.approx(1.0)
    assert (res.id_image[:, :3] == 4).any()    # it touches the image border


def test_fisheye_renderer(cam: CameraConfig) -> None:
    fe = replace(cam, fisheye=True)
    r = _renderer(fe, props=True)
    res = r.render([_obj(2, 0.0, -1.75, 0.0)], np.random.default_rng(0))
    assert res.image_bgr.shape == (H, W, 3) and res.silhouette_px[2] > 100
    uv = fe.model().project(fe.pose().world_to_cam(np.array([[0.0, -1.75, 0.0]])))[0]
    assert res.id_image[int(round(uv[1])), int(round(uv[0]))] == 2


def test_background_sky_and_ground(renderer: RoadsideRenderer) -> None:
    bg = renderer.background.astype(float)
    top, bottom = bg[:5].mean(axis=(0, 1)), bg[-5:].mean(axis=(0, 1))
    assert top[0] > top[2] + 20                  # blue sky (BGR)
    assert abs(bottom[0] - bottom[2]) < 25       # grey asphalt / concrete
    noisy = renderer.render([], np.random.default_rng(0)).image_bgr.astype(float)
    assert 0.5 < np.std(noisy - bg) < 6.0        # sensor noise, small


def test_texture_is_resolution_consistent() -> None:
    cfg = SceneConfig()
    fine = ground_texture(cfg, 0.2, 160.0).image_bgr.astype(float)
    coarse = ground_texture(cfg, 0.4, 320.0).image_bgr.astype(float)
    # the coarse level's central half equals the fine level downsampled (same geometry)
    c = coarse[400:1200, 400:1200]
    f = fine.reshape(800, 2, 800, 2, 3).mean(axis=(1, 3))
    assert np.abs(c - f).mean() < 12.0
    assert curb_distance_m(cfg, np.array([0.0]), np.array([30.0]))[0] < 0     # on the road
    assert curb_distance_m(cfg, np.array([20.0]), np.array([20.0]))[0] > 5     # in a block


def test_bad_object_id() -> None:
    vc = vehicle_class("sedan")
    with pytest.raises(ConfigError, match="object_id 0"):
        SceneObject(0, vc.mesh, fleet_appearance(4, np.random.default_rng(0)), 0.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="vehicle class 'bus'"):
        vehicle_class("bus")
