"""Synthetic-run generation speed on one core: setup, per-frame render, render + JPEG, and a
whole recorded run (bag, truth, CSVs) in frames/s.

Usage: python benchmarks/bench_synth.py [--width 640 --height 480 --frames 100 --fisheye]
(the committed numbers: benchmarks/results/bench_synth.txt).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from roadside_perception.synth.camera import CameraConfig, Lighting  # noqa: E402
from roadside_perception.synth.recorder import RunConfig, record_run  # noqa: E402
from roadside_perception.synth.renderer import (  # noqa: E402
    RoadsideRenderer,
    SceneObject,
    default_props,
)
from roadside_perception.synth.scenarios import build_scenario  # noqa: E402
from roadside_perception.synth.scene import SceneConfig  # noqa: E402
from roadside_perception.synth.vehicles import fleet_appearance, vehicle_class  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--fisheye", action="store_true")
    a = ap.parse_args()
    cv2.setNumThreads(1)
    cam = CameraConfig(width=a.width, height=a.height, fisheye=a.fisheye)
    scene = SceneConfig()
    t = time.perf_counter()
    r = RoadsideRenderer(cam.model(), cam.pose(), scene, Lighting(), n_sub=cam.edge_subdivisions,
                         props=default_props(scene), seed=0)
    setup_s = time.perf_counter() - t
    sim = build_scenario(1, 1, 0, a.frames / 10.0)
    rng = np.random.default_rng(0)
    apps = {tr.plan.vehicle_id: fleet_appearance(tr.plan.vehicle_id, rng)
            for tr in sim.trajectories}
    times = np.arange(a.frames) / 10.0
    states = [tr.states(times) for tr in sim.trajectories]
    frames = [[SceneObject(tr.plan.vehicle_id, vehicle_class(tr.plan.class_name).mesh,
                           apps[tr.plan.vehicle_id], float(st.x_m[i]), float(st.y_m[i]),
                           float(st.yaw_rad[i]))
               for tr, st in zip(sim.trajectories, states, strict=True)]
              for i in range(a.frames)]
    t = time.perf_counter()
    for objs in frames:
        r.render(objs, rng)
    render_fps = a.frames / (time.perf_counter() - t)
    t = time.perf_counter()
    for objs in frames:
        cv2.imencode(".jpg", r.render(objs, rng).image_bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])
    jpeg_fps = a.frames / (time.perf_counter() - t)
    stamps: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        cfg = RunConfig(1, 1, duration_s=a.frames / 10.0, camera=cam)
        t = time.perf_counter()
        record_run(cfg, Path(tmp) / "s1_r1", progress=lambda i, n: stamps.append(
            time.perf_counter()))
        total_s = time.perf_counter() - t
        size = sum(f.stat().st_size for f in (Path(tmp) / "s1_r1").rglob("*") if f.is_file())
    run_fps = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    print(f"bench_synth: {a.width}x{a.height} {'fisheye' if a.fisheye else 'pinhole'}, "
          f"{a.frames} frames, 1 thread (cv2.setNumThreads(1)), python {platform.python_version()}"
          f", opencv {cv2.__version__}, {platform.machine()}")
    print(f"  setup (texture pyramid + per-pixel ground map + background): {setup_s:.2f} s")
    print(f"  render only (5 vehicles + props, shadows, id buffer, noise): {render_fps:.1f} "
          f"frames/s")
    print(f"  render + JPEG q90:                                  {jpeg_fps:.1f} frames/s")
    print(f"  record_run (render, JPEG, bag, truth; after setup):  {run_fps:.1f} frames/s")
    print(f"  record_run total incl. setup: {total_s:.2f} s; run directory {size / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
