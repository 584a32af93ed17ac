"""Fit and check a site calibration: per-point and leave-one-out errors over all points, FoV.

Loads CAL.yaml (format: see rp.calibration.schema), fits the ground -> image homography in raw
pixels through the lens model (unless the file gives one) and prints, per control point, the
raw-pixel and ground-metre errors and the leave-one-out errors, then median / p95 / max over all
points and the worst points. Exits 1 with one sentence naming the likely cause when the
calibration is not usable (the report and the figure are still written, to show why).

``--image FRAME`` draws on a real camera frame: the control points as given (circles) and as
reprojected from their ground positions (crosses), the residual vectors magnified, a 5 m ground
grid and the field-of-view polygon, next to the top view of the same.

Examples:
  calibrate site.yaml
  calibrate site.yaml --image frame.jpg                 # -> frame_calibration.png
  calibrate site.yaml --out report.json --plot fig.png
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import Calibration, check_calibration, load_calibration
from ..errors import CalibrationError, RoadsideError
from ..geometry import polygon_area

GRID_STEP_M = 5.0


def _fmt(v: float | None, spec: str) -> str:
    if v is None:
        return "-"
    if not np.isfinite(v):
        return "inf"
    return format(v, spec)


def summary_lines(cal: Calibration) -> list[str]:
    """Human-readable fit report: one line per control point, statistics over all points."""
    lines = [f"site {cal.site_id!r}: camera {cal.camera.describe()}; H "
             f"{'given' if cal.homography_given else 'fitted'}"]
    fit = cal.fit
    if fit is None:
        lines.append("no control points: nothing to report")
    else:
        lines.append(f"fit: {fit.method} on {int(fit.inliers.sum())} of {len(fit.err_px)} points"
                     f" (errors in raw pixels through the lens, and ground metres)")
        lines.append(f"{'#':>3} {'u_px':>8} {'v_px':>8} {'x_m':>8} {'y_m':>8} {'err_px':>7} "
                     f"{'err_m':>7} {'loo_px':>7} {'loo_m':>7} note")
        for i in range(len(fit.err_px)):
            loo_px = None if fit.loo_err_px is None else float(fit.loo_err_px[i])
            loo_m = None if fit.loo_err_m is None else float(fit.loo_err_m[i])
            note = "OUTLIER" if not fit.inliers[i] else ("SUSPECT" if i in fit.suspects else "")
            lines.append(f"{i:>3} {fit.pixel_px[i, 0]:8.1f} {fit.pixel_px[i, 1]:8.1f} "
                         f"{fit.ground_m[i, 0]:8.2f} {fit.ground_m[i, 1]:8.2f} "
                         f"{_fmt(fit.err_px[i], '7.3f')} {_fmt(fit.err_m[i], '7.3f')} "
                         f"{_fmt(loo_px, '7.3f')} {_fmt(loo_m, '7.3f')} {note}".rstrip())
        n = len(fit.err_px)
        for key, label, unit, spec in (("err_px", "error", "px", ".2f"),
                                       ("err_m", "error", "m", ".3f"),
                                       ("loo_err_px", "leave-one-out", "px", ".2f"),
                                       ("loo_err_m", "leave-one-out", "m", ".3f")):
            s = fit.summary().get(key)
            if s is not None:
                lines.append(f"{label} over all {n} points [{unit}]: median "
                             f"{_fmt(s['median'], spec)}, p95 {_fmt(s['p95'], spec)}, max "
                             f"{_fmt(s['max'], spec)}")
        e = fit.loo_err_m if fit.loo_err_m is not None else fit.err_m
        worst = ", ".join(f"#{i} ({_fmt(float(e[i]), '.2f')} m)" for i in fit.worst(3))
        lines.append(f"worst points: {worst}")
    try:
        pose = cal.camera_pose
        poly = cal.fov_polygon_m()
        lines.append(f"camera at {np.round(pose.position_m, 2).tolist()} m "
                     f"({'given' if cal.pose is not None else 'recovered from H'}); "
                     f"FoV polygon {len(poly)} vertices, {polygon_area(poly):.0f} m^2 within "
                     f"{cal.fov_max_range_m:g} m")
    except CalibrationError as err:
        lines.append(f"no camera pose / field of view: {err}")
    return lines


def report_dict(cal: Calibration) -> dict[str, Any]:
    """JSON report: calibration (as in the file), fitted H, fit report, FoV polygon."""
    try:
        pos: Any = cal.camera_pose.position_m.tolist()
        fov: Any = cal.fov_polygon_m().tolist()
    except CalibrationError:
        pos = fov = None
    return {"calibration": cal.to_dict(), "H_ground_to_cam": cal.H_ground_to_cam.tolist(),
            "camera_position_m": pos, "fit": None if cal.fit is None else cal.fit.to_dict(),
            "fov_polygon_m": fov}


def _grid_lines(extent: np.ndarray) -> list[np.ndarray]:
    """Ground lines every GRID_STEP_M metres over ``extent`` (x0, x1, y0, y1), finely sampled."""
    x0, y0 = (np.floor(extent[[0, 2]] / GRID_STEP_M) * GRID_STEP_M).tolist()
    x1, y1 = (np.ceil(extent[[1, 3]] / GRID_STEP_M) * GRID_STEP_M).tolist()
    out = [np.c_[np.full(200, x), np.linspace(y0, y1, 200)]
           for x in np.arange(x0, x1 + 1e-9, GRID_STEP_M)]
    out += [np.c_[np.linspace(x0, x1, 200), np.full(200, y)]
            for y in np.arange(y0, y1 + 1e-9, GRID_STEP_M)]
    return out


def _load_frame(image: Path, cal: Calibration) -> np.ndarray:
    import cv2

    img = cv2.imread(str(image), cv2.IMREAD_COLOR)
    if img is None:
        raise CalibrationError(f"{image}: cannot read the camera frame (expected a JPEG/PNG "
                               f"image)")
    h, w = img.shape[:2]
    if (w, h) != (cal.camera.width, cal.camera.height):
        raise CalibrationError(f"{image}: frame is {w}x{h} px but {cal.source} key "
                               f"'camera' says {cal.camera.width}x{cal.camera.height}")
    return np.asarray(img[:, :, ::-1])


def plot_calibration(cal: Calibration, path: Path, image: Path | None = None,
                     magnify: float | None = None) -> None:
    """Two panels: the camera image (``image`` or an empty frame) with the control points
    given and reprojected, magnified residuals, a 5 m ground grid and the FoV polygon; and the
    top view (points, pixels pulled back to the ground, FoV, camera, grid)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    frame = _load_frame(image, cal) if image is not None else None
    w, h = cal.camera.width, cal.camera.height
    fig = Figure(figsize=(14, 5.6))
    FigureCanvasAgg(fig)
    ax_img, ax_gnd = fig.subplots(1, 2, gridspec_kw={"width_ratios": [w / h, 1.0]})
    if frame is not None:
        ax_img.imshow(frame, extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    else:
        ax_img.plot([0, w - 1, w - 1, 0, 0], [0, 0, h - 1, h - 1, 0], "k-", lw=0.8)
    try:
        poly: np.ndarray | None = cal.fov_polygon_m()
        cam_xy: np.ndarray | None = cal.camera_pose.ground_point_m
    except CalibrationError:
        poly = cam_xy = None
    f = cal.fit
    # the grid covers the control points and the camera (10 m around), or else the grid
    near = [f.ground_m] if f is not None else []
    near += [cam_xy[None]] if cam_xy is not None else []
    near_pts = np.concatenate(near, axis=0) if near else np.array(
        [[cal.grid.x_min_m, cal.grid.y_min_m], [cal.grid.x_max_m, cal.grid.y_max_m]])
    extent = np.array([near_pts[:, 0].min() - 10, near_pts[:, 0].max() + 10,
                       near_pts[:, 1].min() - 10, near_pts[:, 1].max() + 10])
    view = np.concatenate([near_pts] + ([poly] if poly is not None else []), axis=0)
    for i, line in enumerate(_grid_lines(extent)):
        uv = cal.ground_to_pixel(line, strict=False)
        ax_img.plot(uv[:, 0], uv[:, 1], color="w", lw=0.6, alpha=0.7,
                    label=f"{GRID_STEP_M:g} m ground grid" if i == 0 else None)
        ax_gnd.plot(line[:, 0], line[:, 1], color="0.85", lw=0.5, zorder=0)
    if poly is not None:
        ring = np.concatenate([poly, poly[:1]])
        dense = np.concatenate([np.linspace(a, b, 20, endpoint=False)
                                for a, b in zip(ring[:-1], ring[1:], strict=True)])
        uv = cal.ground_to_pixel(dense, strict=False)
        ax_img.plot(uv[:, 0], uv[:, 1], color="tab:red", lw=1.5, label="FoV polygon")
        ax_gnd.fill(poly[:, 0], poly[:, 1], color="tab:red", alpha=0.15, label="FoV")
    if f is not None:
        res = f.reproj_px - f.pixel_px
        finite = np.all(np.isfinite(res), axis=1)
        if magnify is None:
            typical = float(np.median(np.linalg.norm(res[finite], axis=1))) if finite.any() \
                else 1.0
            magnify = float(np.clip(0.03 * w / max(typical, 1e-3), 1.0, 50.0))
        ax_img.scatter(f.pixel_px[:, 0], f.pixel_px[:, 1], s=40, facecolors="none",
                       edgecolors="yellow", lw=1.5, label="given pixel")
        ax_img.scatter(f.reproj_px[:, 0], f.reproj_px[:, 1], marker="x", c="cyan", s=30,
                       label="ground -> H -> lens")
        for i in np.flatnonzero(finite):
            p, r = f.pixel_px[i], res[i] * magnify
            ax_img.annotate("", xy=(p[0] + r[0], p[1] + r[1]), xytext=(p[0], p[1]),
                            arrowprops={"arrowstyle": "->", "color": "magenta", "lw": 1.2})
        ax_img.plot([], [], color="magenta", label=f"residual x{magnify:.0f}")
        bad = (~f.inliers) | np.isin(np.arange(len(f.err_px)), f.suspects)
        ax_img.scatter(f.pixel_px[bad, 0], f.pixel_px[bad, 1], s=160, facecolors="none",
                       edgecolors="r", lw=2, label="outlier / suspect")
        for i, (u, v) in enumerate(f.pixel_px):
            ax_img.annotate(str(i), (u, v), xytext=(4, -4), textcoords="offset points",
                            fontsize=7, color="yellow")
        ax_gnd.scatter(f.ground_m[:, 0], f.ground_m[:, 1], c="tab:blue", s=18,
                       label="control point")
        ax_gnd.scatter(f.back_m[:, 0], f.back_m[:, 1], c="tab:orange", marker="x", s=24,
                       label="pixel -> lens -> H^-1")
        for i, (x, y) in enumerate(f.ground_m):
            ax_gnd.annotate(str(i), (x, y), xytext=(3, 3), textcoords="offset points",
                            fontsize=7)
        s = f.summary().get("loo_err_m")
        if s is not None:
            ax_gnd.set_title(f"top view, frame {cal.frame_id!r}\nleave-one-out over all "
                             f"{len(f.err_px)} points: median {_fmt(s['median'], '.2f')} m, "
                             f"max {_fmt(s['max'], '.2f')} m", fontsize=9)
    if cam_xy is not None:
        ax_gnd.plot(cam_xy[0], cam_xy[1], "k^", label="camera")
    ax_img.set(xlim=(-0.5, w - 0.5), ylim=(h - 0.5, -0.5), xlabel="u [px]", ylabel="v [px]")
    ax_img.set_title(f"{cal.camera.kind} {w}x{h} (raw pixels), dist "
                     f"{np.round(cal.camera.dist, 4).tolist()}", fontsize=9)
    ax_gnd.set(xlabel="x east [m]", ylabel="y north [m]")
    ax_gnd.set_aspect("equal")
    ax_gnd.set_xlim(view[:, 0].min() - 5, view[:, 0].max() + 5)
    ax_gnd.set_ylim(view[:, 1].min() - 5, view[:, 1].max() + 5)
    ax_img.legend(fontsize=7, loc="lower left", framealpha=0.8)
    ax_gnd.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def run(calibration: Path, out: Path | None = None, plot: Path | None = None,
        image: Path | None = None) -> int:
    """Load/fit ``calibration``, print the report, optionally write JSON and a figure; 1 with
    one sentence on stderr when the calibration cannot be used."""
    if image is not None and plot is None:
        plot = image.with_name(f"{image.stem}_calibration.png")
    try:
        cal = load_calibration(calibration, check=False)
        for line in summary_lines(cal):
            print(line)
        if out is not None:
            out.write_text(json.dumps(report_dict(cal), indent=2) + "\n", encoding="utf-8")
            print(f"report written to {out}")
        if plot is not None:
            plot_calibration(cal, plot, image)
            print(f"figure written to {plot}")
        check_calibration(cal)
    except RoadsideError as err:
        print(f"calibrate: error: {err}", file=sys.stderr)
        return 1
    except OSError as err:
        print(f"calibrate: error: cannot write output: {err}", file=sys.stderr)
        return 1
    print("calibration usable")
    return 0


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="calibrate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("calibration", type=Path, metavar="CAL.yaml",
                        help="site calibration file")
    parser.add_argument("--out", type=Path, default=None, help="write the report as JSON here")
    parser.add_argument("--plot", type=Path, default=None,
                        help="write the figure (PNG) here (default with --image: "
                             "FRAME_calibration.png beside the frame)")
    parser.add_argument("--image", type=Path, default=None, metavar="FRAME",
                        help="a camera frame (JPEG/PNG, the calibration's image size) to draw "
                             "the control points, residuals, ground grid and FoV on")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    sys.exit(run(**vars(args)))


if __name__ == "__main__":
    main()
