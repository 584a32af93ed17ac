"""Fakes for the ground-truth tests: known vehicle motion, a camera, and a tiny run directory.

Imported by the other test_ground_truth_*.py files (pytest puts tests/ on sys.path); the few
tests here check that the fakes themselves are what the other tests assume.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import yaml
from roadside_perception.calibration import Calibration
from roadside_perception.geometry import (
    CameraModel,
    CameraPose,
    GridBounds,
    TopViewTransform,
    angle_diff,
    wrap_angle,
)

UAV_HZ = 60.0
K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
CAM_POS = np.array([-30.0, -30.0, 12.0])
TOP_VIEW = TopViewTransform(m_per_px=0.05, rotation_rad=0.3, origin_px=(960.0, 540.0))


def trajectory(duration_s: float = 20.0, hz: float = UAV_HZ, x0: float = -30.0, y0: float = 2.0,
               yaw0: float = 3.0, turn: float = 1 / 15, v0: float = 3.0, v1: float = 11.0,
               sub: int = 20) -> dict[str, np.ndarray]:
    """Accelerating vehicle with a smooth left turn, integrated ``sub`` times finer than ``hz``.

    Returns exact samples at ``hz``: t_s, x_m, y_m, yaw_rad (wrapped), speed_mps, vx_mps, vy_mps,
    yaw_rate_rps. ``yaw0 = 3.0`` makes the heading cross +-pi during the turn.
    """
    dt = 1.0 / (hz * sub)
    t = np.arange(0.0, duration_s + 1e-9, dt)
    v = v0 + (v1 - v0) / (1.0 + np.exp(-(t - 0.2 * duration_s)))
    kappa = np.convolve(np.where((t > 0.4 * duration_s) & (t < 0.6 * duration_s), turn, 0.0),
                        np.ones(301) / 301, mode="same")
    w = v * kappa
    cum = lambda a: np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * dt)])  # noqa: E731
    psi = yaw0 + cum(w)
    vx, vy = v * np.cos(psi), v * np.sin(psi)
    s = slice(None, None, sub)
    return {"t_s": t[s], "x_m": (x0 + cum(vx))[s], "y_m": (y0 + cum(vy))[s],
            "yaw_rad": np.asarray(wrap_angle(psi))[s], "yaw_unwrapped_rad": psi[s],
            "speed_mps": v[s], "vx_mps": vx[s], "vy_mps": vy[s], "yaw_rate_rps": w[s]}


def noisy(tr: dict[str, np.ndarray], rng: np.random.Generator, pos_std_m: float = 0.05,
          yaw_std_deg: float = 0.5) -> dict[str, np.ndarray]:
    n = len(tr["t_s"])
    return {**tr, "x_m": tr["x_m"] + rng.normal(0, pos_std_m, n),
            "y_m": tr["y_m"] + rng.normal(0, pos_std_m, n),
            "yaw_rad": np.asarray(wrap_angle(tr["yaw_rad"]
                                             + np.deg2rad(rng.normal(0, yaw_std_deg, n))))}


def write_tracks_csv(path: Path, vehicles: dict[int, dict[str, np.ndarray]],
                     sizes: dict[int, tuple[float, float]] | None = None,
                     heights: dict[int, float] | None = None) -> Path:
    """uav_tracks.csv in the synth format (plus height_m when ``heights`` is given)."""
    cols = "t_s,vehicle_id,x_m,y_m,yaw_rad,width_m,length_m" + (",height_m" if heights else "")
    lines = [cols]
    for vid, tr in vehicles.items():
        w, ln = (sizes or {}).get(vid, (1.8, 4.5))
        for i in range(len(tr["t_s"])):
            row = (f"{tr['t_s'][i]:.6f},{vid},{tr['x_m'][i]:.5f},{tr['y_m'][i]:.5f},"
                   f"{tr['yaw_rad'][i]:.6f},{w},{ln}")
            lines.append(row + (f",{heights[vid]}" if heights else ""))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def calibration(width: int = 640, height: int = 480, cam_pos: np.ndarray = CAM_POS,
                target: tuple[float, float, float] = (0.0, 0.0, 0.0),
                grid: GridBounds | None = None) -> Calibration:
    """Pinhole camera on a pole SW of the intersection looking at its centre."""
    pose = CameraPose.from_look_at(cam_pos, target)
    cam = CameraModel("pinhole", width, height, K, np.zeros(5))
    return Calibration(site_id="test-site", frame_id="intersection", camera=cam,
                       H_ground_to_cam=pose.H_ground_to_cam(K), pose=pose, top_view=TOP_VIEW,
                       grid=grid or GridBounds(-32.0, 32.0, -32.0, 32.0), fov_max_range_m=80.0,
                       homography_given=True)


def write_calibration(path: Path, cal: Calibration) -> Path:
    path.write_text(yaml.safe_dump(cal.to_dict(), sort_keys=False), encoding="utf-8")
    return path


def write_run(run_dir: Path, scenario: int, run: int, vehicles: dict[int, dict[str, np.ndarray]],
              n_frames: int = 12, fps: float = 10.0, t0_ns: int = 1_700_000_000_000_000_000,
              uav_t0_ns: int | None = None, cal: Calibration | None = None) -> Path:
    """A run directory: bag/ (JPEG frames at ``fps`` from t0_ns), CSV, calibration, run.json."""
    from roadside_perception.bag.writer import COMPRESSED_IMAGE, BagWriter, compressed_image
    run_dir.mkdir(parents=True, exist_ok=True)
    cal = cal or calibration()
    write_calibration(run_dir / "calibration.yaml", cal)
    write_tracks_csv(run_dir / "uav_tracks.csv", vehicles)
    uav_t0_ns = t0_ns - 2_000_000_000 if uav_t0_ns is None else uav_t0_ns
    (run_dir / "run.json").write_text(json.dumps(
        {"scenario": scenario, "run": run, "seed": 0, "fps": fps, "uav_t0_stamp_ns": uav_t0_ns,
         "duration_s": n_frames / fps}), encoding="utf-8")
    topic = "/camera/image_raw/compressed"
    rng = np.random.default_rng(scenario * 10 + run)
    with BagWriter(run_dir / "bag") as bag:
        bag.add_topic(topic, COMPRESSED_IMAGE)
        for i in range(n_frames):
            stamp = t0_ns + int(round(i * 1e9 / fps))
            img = rng.integers(0, 255, (cal.camera.height, cal.camera.width, 3), dtype=np.uint8)
            ok, buf = cv2.imencode(".jpg", img)
            assert ok
            bag.write(topic, stamp, compressed_image(stamp, "roadside_camera", buf.tobytes()))
    return run_dir


def two_vehicles(rng: np.random.Generator | None = None) -> dict[int, dict[str, np.ndarray]]:
    """Vehicle 1 turning through the intersection, vehicle 2 crossing northwards."""
    a = trajectory(duration_s=8.0, x0=20.0, y0=-2.0, yaw0=3.0, v0=4.0, v1=6.0)
    b = trajectory(duration_s=8.0, x0=2.0, y0=-25.0, yaw0=np.pi / 2, turn=0.0, v0=5.0, v1=5.0)
    if rng is not None:
        a, b = noisy(a, rng), noisy(b, rng)
    return {1: a, 2: b}


# ------------------------------------------------------------------- tests of the fakes
def test_trajectory_is_consistent() -> None:
    tr = trajectory()
    dt = np.diff(tr["t_s"])
    vx = np.diff(tr["x_m"]) / dt
    mid = 0.5 * (tr["vx_mps"][1:] + tr["vx_mps"][:-1])
    assert np.max(np.abs(vx - mid)) < 1e-3
    dyaw = np.asarray(angle_diff(tr["yaw_rad"][1:], tr["yaw_rad"][:-1])) / dt
    assert np.max(np.abs(dyaw - 0.5 * (tr["yaw_rate_rps"][1:] + tr["yaw_rate_rps"][:-1]))) < 1e-2
    assert np.any(np.abs(np.diff(tr["yaw_rad"])) > np.pi)  # crosses +-pi


def test_calibration_sees_the_intersection() -> None:
    cal = calibration()
    assert cal.in_fov(np.array([[0.0, 0.0], [10.0, 5.0]])).all()
    assert not cal.in_fov(np.array([[-40.0, -40.0]])).any()  # behind the camera
    uv = cal.ground_to_pixel(np.array([[0.0, 0.0]]))
    assert np.allclose(uv, [[320.0, 240.0]], atol=1e-6)
