"""Fit and check a site calibration: per-point reprojection errors, leave-one-out, FoV.

Loads CAL.yaml (format: see rp.calibration), fits the ground -> image homography (unless the
file gives one) and prints, per control point, the raw-pixel and ground-metre errors, the
leave-one-out errors and the RMS values.

Examples:
  calibrate site.yaml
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

from ..calibration import Calibration, load_calibration
from ..errors import RoadsideError
from ..geometry import polygon_area


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None or not np.isfinite(v) else format(v, spec)


def summary_lines(cal: Calibration) -> list[str]:
    """Human-readable fit report (one line per control point, then RMS and FoV)."""
    lines = [f"site {cal.site_id!r}: camera {cal.camera.kind} {cal.camera.width}x"
             f"{cal.camera.height}, H {'given' if cal.homography_given else 'fitted'}"]
    fit = cal.fit
    if fit is None:
        lines.append("no control points: nothing to report")
    else:
        lines.append(f"{'#':>3} {'u_px':>8} {'v_px':>8} {'x_m':>8} {'y_m':>8} {'err_px':>7} "
                     f"{'err_m':>7} {'loo_px':>7} {'loo_m':>7} inlier")
        for i in range(len(fit.err_px)):
            loo_px = None if fit.loo_err_px is None else float(fit.loo_err_px[i])
            loo_m = None if fit.loo_err_m is None else float(fit.loo_err_m[i])
            lines.append(f"{i:>3} {fit.pixel_px[i, 0]:8.1f} {fit.pixel_px[i, 1]:8.1f} "
                         f"{fit.ground_m[i, 0]:8.2f} {fit.ground_m[i, 1]:8.2f} "
                         f"{_fmt(fit.err_px[i], '7.3f')} {_fmt(fit.err_m[i], '7.3f')} "
                         f"{_fmt(loo_px, '7.3f')} {_fmt(loo_m, '7.3f')} "
                         f"{'yes' if fit.inliers[i] else 'NO'}")
        d = fit.to_dict()
        lines.append(f"RMS (inliers {d['n_inliers']}/{d['n_points']}): {fit.rms_px:.3f} px, "
                     f"{fit.rms_m:.3f} m; leave-one-out RMS: {_fmt(d.get('loo_rms_px'), '.3f')} "
                     f"px, {_fmt(d.get('loo_rms_m'), '.3f')} m")
    pose = cal.camera_pose
    poly = cal.fov_polygon_m()
    area = polygon_area(poly)
    lines.append(f"camera at {np.round(pose.position_m, 2).tolist()} m "
                 f"({'given' if cal.pose is not None else 'recovered from H'}); "
                 f"FoV polygon {len(poly)} vertices, {area:.0f} m^2 within "
                 f"{cal.fov_max_range_m:g} m")
    return lines


def report_dict(cal: Calibration) -> dict[str, Any]:
    """JSON report: calibration (as in the file, fitted H added), fit report, FoV polygon."""
    return {"calibration": cal.to_dict(), "H_ground_to_cam": cal.H_ground_to_cam.tolist(),
            "camera_position_m": cal.camera_pose.position_m.tolist(),
            "fit": None if cal.fit is None else cal.fit.to_dict(),
            "fov_polygon_m": cal.fov_polygon_m().tolist()}


def plot_calibration(cal: Calibration, path: Path) -> None:
    """Two panels: image (control points, reprojections) and ground (points, FoV polygon)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_img, ax_gnd) = plt.subplots(1, 2, figsize=(12, 5))
    w, h = cal.camera.width, cal.camera.height
    ax_img.plot([0, w - 1, w - 1, 0, 0], [0, 0, h - 1, h - 1, 0], "k-", lw=0.8)
    poly = cal.fov_polygon_m()
    ax_gnd.fill(poly[:, 0], poly[:, 1], color="tab:red", alpha=0.2, label="FoV")
    if cal.fit is not None:
        f = cal.fit
        ax_img.scatter(f.pixel_px[:, 0], f.pixel_px[:, 1], c="tab:blue", s=18, label="measured")
        ax_img.scatter(f.reproj_px[:, 0], f.reproj_px[:, 1], c="tab:orange", marker="x", s=24,
                       label="ground -> H")
        for i, (u, v) in enumerate(f.pixel_px):
            ax_img.annotate(str(i), (u, v), fontsize=7)
        back = cal.pixel_to_ground(f.pixel_px, strict=False)
        ax_gnd.scatter(f.ground_m[:, 0], f.ground_m[:, 1], c="tab:blue", s=18, label="ground")
        ax_gnd.scatter(back[:, 0], back[:, 1], c="tab:orange", marker="x", s=24,
                       label="pixel -> H^-1")
        out = ~f.inliers
        ax_img.scatter(f.pixel_px[out, 0], f.pixel_px[out, 1], facecolors="none",
                       edgecolors="r", s=80, label="outlier")
    c = cal.camera_pose.ground_point_m
    ax_gnd.plot(c[0], c[1], "k^", label="camera")
    ax_img.set(xlim=(-20, w + 20), ylim=(h + 20, -20), title="roadside image (raw px)",
               xlabel="u [px]", ylabel="v [px]")
    ax_img.set_aspect("equal")
    ax_gnd.set(title=f"ground frame {cal.frame_id!r}", xlabel="x east [m]", ylabel="y north [m]")
    ax_gnd.set_aspect("equal")
    for ax in (ax_img, ax_gnd):
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run(calibration: Path, out: Path | None = None, plot: Path | None = None) -> int:
    """Load/fit ``calibration``, print the report, optionally write JSON and a figure."""
    try:
        cal = load_calibration(calibration)
        for line in summary_lines(cal):
            print(line)
        if out is not None:
            out.write_text(json.dumps(report_dict(cal), indent=2) + "\n", encoding="utf-8")
            print(f"report written to {out}")
        if plot is not None:
            plot_calibration(cal, plot)
            print(f"figure written to {plot}")
    except RoadsideError as err:
        print(f"calibrate: error: {err}", file=sys.stderr)
        return 1
    except OSError as err:
        print(f"calibrate: error: cannot write output: {err}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="calibrate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("calibration", type=Path, metavar="CAL.yaml",
                        help="site calibration file")
    parser.add_argument("--out", type=Path, default=None, help="write the report as JSON here")
    parser.add_argument("--plot", type=Path, default=None,
                        help="draw control points, reprojections and the FoV polygon (PNG)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    sys.exit(run(**vars(args)))


if __name__ == "__main__":
    main()
