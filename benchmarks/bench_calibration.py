"""Benchmark the calibration fit on a pole-mounted equidistant fisheye (issue 8).

The site of ``tests/test_calibration_fisheye.py``: 1280x960, f = 340 px, dist [0, 0, 0, 0],
10 m pole at (-16, -14) looking at the centre, 17 control points over the intersection. Two
noise levels: "synthetic" (0.3 px pixel, 0.1 m ground; the issue's done-when) and "map-picked"
(1.0 px, 0.45 m per axis, like points taken from a map tool). Per seed, leave-one-out ground
error over all points (median and max), compared variants run interleaved on the same points:

- ``raw-px lsq``     rp.calibration (default): ray DLT + LM on the raw-pixel error, all points.
- ``weighted 0.3 m`` rp.calibration with ``fit.ground_sigma_m: 0.3`` (residuals weighted by
                     the expected size of pixel + ground noise at each point).
- ``raw-px ransac``  rp.calibration with ``fit.method: ransac`` (3 raw px).
- ``undist lsq``     the standard method: undistort with cv2.fisheye, then cv2.findHomography
                     least squares (method 0) on undistorted pixels.
- ``undist ransac``  the same with RANSAC at 3 *undistorted* px (the project's old default).
- ``pinhole model``  rp.calibration told the lens is a pinhole with zero distortion (the
                     mistake of issue 8): refused or not, and its leave-one-out median.

Prints medians over seeds of the per-seed LOO median / max, the refusals, the time of one
calibration (fit + leave-one-out), and the load average. Example::

    python benchmarks/bench_calibration.py --seeds 20 \
        --out benchmarks/results/bench_calibration.txt
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from roadside_perception import geometry as geo  # noqa: E402
from roadside_perception.calibration import Calibration  # noqa: E402
from roadside_perception.errors import CalibrationError  # noqa: E402

GEOD = (42.30, -83.70)
K = np.array([[340.0, 0.0, 639.5], [0.0, 340.0, 479.5], [0.0, 0.0, 1.0]])
CAM = geo.CameraModel("fisheye", 1280, 960, K, [0.0, 0.0, 0.0, 0.0])
POLE = np.array([-16.0, -14.0, 10.0])
POSE = geo.CameraPose.from_look_at(POLE, [0.0, 0.0, 0.0])


def points(seed: int, noise_px: float, noise_m: float) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    px, gnd = [], []
    while len(px) < 17:
        g = rng.uniform(-22.0, 22.0, 2)
        uv = CAM.project(POSE.world_to_cam(np.r_[g, 0.0][None]))[0]
        if np.all(np.isfinite(uv)) and 10 < uv[0] < 1269 and 10 < uv[1] < 949 \
                and np.hypot(*(g - POLE[:2])) > 6.0:
            px.append(uv + rng.normal(0.0, noise_px, 2))
            gnd.append(g + rng.normal(0.0, noise_m, 2))
    return np.array(px), np.array(gnd)


def doc(px: np.ndarray, gnd: np.ndarray, cam: geo.CameraModel, **fit: object) -> dict:
    ll = geo.wgs84_from_enu(gnd, *GEOD)
    d = {"format": "roadside-calibration", "version": 1, "site_id": "bench",
         "camera": cam.to_dict(), "geodetic": {"lat0_deg": GEOD[0], "lon0_deg": GEOD[1]},
         "control_points": [{"pixel": p.tolist(), "latlon_deg": q.tolist()}
                            for p, q in zip(px, ll, strict=True)],
         "grid": {"x_min_m": -32, "x_max_m": 32, "y_min_m": -32, "y_max_m": 32}}
    if fit:
        d["fit"] = dict(fit)
    return d


def rp_loo(px: np.ndarray, gnd: np.ndarray, cam: geo.CameraModel,
           **fit: object) -> tuple[np.ndarray | None, str]:
    try:
        cal = Calibration.from_dict(doc(px, gnd, cam, **fit))
    except CalibrationError as err:
        return None, str(err).split(": ", 2)[-1][:60]
    assert cal.fit is not None and cal.fit.loo_err_m is not None
    return cal.fit.loo_err_m, ""


def undist_loo(px: np.ndarray, gnd_enu: np.ndarray, ransac: bool) -> np.ndarray:
    """The standard method: undistort (cv2.fisheye), homography on undistorted pixels."""
    und = cv2.fisheye.undistortPoints(px.reshape(-1, 1, 2), K, CAM.dist, R=np.eye(3),
                                      P=K).reshape(-1, 2)
    n = len(px)
    out = np.full(n, np.inf)
    for i in range(n):
        keep = np.arange(n) != i
        H, _ = cv2.findHomography(gnd_enu[keep], und[keep], cv2.RANSAC if ransac else 0, 3.0)
        if H is None:
            continue
        q = np.linalg.inv(H) @ np.r_[und[i], 1.0]
        if q[2] != 0:
            out[i] = float(np.hypot(*(q[:2] / q[2] - gnd_enu[i])))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    pinhole = geo.CameraModel("pinhole", 1280, 960, K, [])
    lines = [f"bench_calibration: 1280x960 equidistant fisheye f=340 px dist 0, 10 m pole, "
             f"17 points, {args.seeds} seeds; load average {os.getloadavg()[0]:.2f}"]
    for label, npx, nm in (("synthetic (0.3 px, 0.1 m)", 0.3, 0.1),
                           ("map-picked (1.0 px, 0.45 m)", 1.0, 0.45)):
        res: dict[str, list[np.ndarray | None]] = {k: [] for k in (
            "raw-px lsq", "weighted 0.3 m", "raw-px ransac", "undist lsq", "undist ransac",
            "pinhole model")}
        why: list[str] = []
        t: dict[str, float] = dict.fromkeys(res, 0.0)
        for seed in range(args.seeds):
            px, gnd = points(seed, npx, nm)
            for name in res:   # interleaved: every variant on the same points
                t0 = time.perf_counter()
                if name == "raw-px lsq":
                    e, _ = rp_loo(px, gnd, CAM)
                elif name == "weighted 0.3 m":
                    e, _ = rp_loo(px, gnd, CAM, ground_sigma_m=0.3)
                elif name == "raw-px ransac":
                    e, _ = rp_loo(px, gnd, CAM, method="ransac")
                elif name == "pinhole model":
                    e, msg = rp_loo(px, gnd, pinhole)
                    if msg:
                        why.append(msg)
                else:
                    e = undist_loo(px, gnd, ransac=name.endswith("ransac"))
                t[name] += time.perf_counter() - t0
                res[name].append(e)
        lines.append(f"\n{label}")
        lines.append(f"  {'variant':<15} {'LOO median [m]':>15} {'LOO max [m]':>12} "
                     f"{'worst median':>13} {'refused':>8} {'ms/calibration':>15}")
        for name, es in res.items():
            ok = [e for e in es if e is not None]
            med = np.array([np.median(e) for e in ok]) if ok else np.array([np.nan])
            mx = np.array([np.max(e) for e in ok]) if ok else np.array([np.nan])
            lines.append(f"  {name:<15} {np.median(med):15.3f} {np.median(mx):12.3f} "
                         f"{np.max(med):13.3f} {len(es) - len(ok):>8d} "
                         f"{1000 * t[name] / len(es):15.0f}")
        if why:
            lines.append(f"  pinhole model refused with: {why[0]}...")
    lines.append(f"load average after: {os.getloadavg()[0]:.2f}")
    text = "\n".join(lines)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
