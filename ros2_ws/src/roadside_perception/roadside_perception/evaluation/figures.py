"""Result figures in the layout of the paper's Figs. 12-14 (matplotlib, Agg backend).

(a) top view: ground-truth trajectories grey, matched predictions in the vehicle's colour,
false positives as black dots, FoV shaded, camera marked; (b) a roadside frame with predicted
footprints (solid, vehicle colour), ground-truth footprints (grey dashed) and prediction trails
(dashed), drawn through the calibration (``ground_to_pixel``, raw pixels); (c) yaw and (d) speed
vs. time: ground truth light inside the FoV, grey outside, predictions dark, FoV entry points as
dots; (e) Δψ = ψ − ψ_gt (degrees, wrapped) and (f) Δv = v − v_gt vs. time.

Yaw curves are unwrapped per vehicle for display; a prediction is drawn at
``unwrapped ψ_gt + angle_diff(ψ, ψ_gt)`` so that it sits next to its ground truth.
Time axes are seconds since the first evaluated frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402

from ..geometry import angle_diff, footprint_corners  # noqa: E402
from .metrics import Frame, MatchRow  # noqa: E402

__all__ = ["Series", "gt_series", "color_of", "draw_topview", "draw_roadside", "draw_state",
           "draw_errors", "save_all"]


def color_of(vehicle_id: int) -> Any:
    return plt.get_cmap("tab10")(int(vehicle_id) % 10)


def _light(c: Any, f: float = 0.55) -> tuple[float, float, float]:
    return tuple(float(v) + (1.0 - float(v)) * f for v in c[:3])  # type: ignore[return-value]


@dataclass(frozen=True)
class Series:
    """One vehicle's ground truth over the evaluated frames (arrays of shape (n,))."""

    t_s: np.ndarray
    yaw_unwrapped_rad: np.ndarray
    speed_mps: np.ndarray
    in_fov: np.ndarray


def gt_series(frames: Sequence[Frame], in_fov: Sequence[np.ndarray]) -> dict[int, Series]:
    t0 = frames[0].stamp_ns if frames else 0
    acc: dict[int, list[tuple[float, float, float, bool]]] = {}
    for f, fov in zip(frames, in_fov, strict=True):
        for k, vid in enumerate(f.gt.ids.tolist()):
            acc.setdefault(vid, []).append(((f.stamp_ns - t0) * 1e-9, f.gt.yaw_rad[k],
                                            f.gt.speed_mps[k], bool(fov[k])))
    out = {}
    for vid, rows in sorted(acc.items()):
        a = np.array(rows, dtype=np.float64)
        out[vid] = Series(a[:, 0], np.unwrap(a[:, 1]), a[:, 2], a[:, 3].astype(bool))
    return out


def _masked(y: np.ndarray, keep: np.ndarray) -> np.ndarray:
    return np.where(keep, y, np.nan)


def draw_topview(ax: Axes, tracks_xy: dict[int, np.ndarray], rows: Sequence[MatchRow],
                 fov_poly: np.ndarray, camera_xy: np.ndarray | None) -> None:
    ax.fill(fov_poly[:, 0], fov_poly[:, 1], color="tab:blue", alpha=0.08, label="FoV")
    for xy in tracks_xy.values():
        ax.plot(xy[:, 0], xy[:, 1], color="0.6", lw=2.5, alpha=0.8)
    for vid in sorted({r.vehicle_id for r in rows if r.kind == "tp"}):
        pts = np.array([(r.x_m, r.y_m) for r in rows if r.kind == "tp" and r.vehicle_id == vid])
        ax.plot(pts[:, 0], pts[:, 1], ".", ms=2.5, color=color_of(vid), label=f"vehicle {vid}")
    fp = np.array([(r.x_m, r.y_m) for r in rows if r.kind == "fp"]).reshape(-1, 2)
    if len(fp):
        ax.plot(fp[:, 0], fp[:, 1], "k.", ms=1.5, alpha=0.5, label="false positive")
    if camera_xy is not None:
        ax.plot(*camera_xy, "r^", ms=9, label="camera")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (East)")
    ax.set_ylabel("y [m] (North)")
    ax.set_title("(a) top view")
    ax.legend(fontsize=6, loc="best")


def _poly_px(cal: Any, corners: np.ndarray) -> np.ndarray | None:
    uv = np.asarray(cal.ground_to_pixel(corners, strict=False), dtype=np.float64)
    return uv if np.all(np.isfinite(uv)) else None


def draw_roadside(ax: Axes, image_bgr: np.ndarray | None, cal: Any, frame: Frame,
                  rows: Sequence[MatchRow], trail_s: float = 3.0) -> None:
    if image_bgr is not None:
        ax.imshow(image_bgr[:, :, ::-1])
    else:
        ax.set_facecolor("0.2")
    ax.set_xlim(0, cal.camera.width)
    ax.set_ylim(cal.camera.height, 0)
    g = frame.gt
    for k in range(len(g)):
        c = footprint_corners(g.xy_m[k, 0], g.xy_m[k, 1], g.yaw_rad[k], g.width_m[k],
                              g.length_m[k])
        uv = _poly_px(cal, np.asarray(c))
        if uv is not None:
            ax.fill(uv[:, 0], uv[:, 1], fill=False, ec="0.8", ls="--", lw=1)
    vid_of = {r.track_id: r.vehicle_id for r in rows if r.frame == frame.index and r.kind == "tp"}
    p = frame.pred
    for k in range(len(p)):
        col = color_of(vid_of[int(p.ids[k])]) if int(p.ids[k]) in vid_of else "k"
        c = footprint_corners(p.xy_m[k, 0], p.xy_m[k, 1], p.yaw_rad[k], p.width_m[k],
                              p.length_m[k])
        uv = _poly_px(cal, np.asarray(c))
        if uv is not None:
            ax.fill(uv[:, 0], uv[:, 1], fill=False, ec=col, lw=1.5)
        trail = np.array([(r.x_m, r.y_m) for r in rows
                          if r.track_id == int(p.ids[k]) and r.kind in ("tp", "fp", "ignored")
                          and 0 <= (frame.stamp_ns - r.stamp_ns) * 1e-9 <= trail_s])
        tuv = _poly_px(cal, trail.reshape(-1, 2)) if len(trail) > 1 else None
        if tuv is not None:
            ax.plot(tuv[:, 0], tuv[:, 1], "--", color=col, lw=1)
    ax.set_title(f"(b) roadside frame {frame.index}")
    ax.axis("off")


def draw_state(ax: Axes, series: dict[int, Series], rows: Sequence[MatchRow], t0_ns: int,
               entries: dict[int, list[int]], what: str) -> None:
    """(c) yaw in degrees or (d) speed in m/s vs time."""
    for vid, s in series.items():
        col = color_of(vid)
        y = np.degrees(s.yaw_unwrapped_rad) if what == "yaw" else s.speed_mps
        ax.plot(s.t_s, _masked(y, ~s.in_fov), color="0.7", lw=1.5)
        ax.plot(s.t_s, _masked(y, s.in_fov), color=_light(col), lw=2.5)
        for e in entries.get(vid, []):
            t = (e - t0_ns) * 1e-9
            ax.plot([t], [np.interp(t, s.t_s, y)], "o", color=col, ms=5)
        tp = [r for r in rows if r.kind == "tp" and r.vehicle_id == vid]
        if not tp:
            continue
        t = np.array([(r.stamp_ns - t0_ns) * 1e-9 for r in tp])
        if what == "yaw":
            ref = np.interp(t, s.t_s, s.yaw_unwrapped_rad)
            yp = np.degrees(ref + np.array([angle_diff(r.yaw_rad, r.gt_yaw_rad) for r in tp]))
        else:
            yp = np.array([r.speed_mps for r in tp])
        ax.plot(t, yp, ".", color=col, ms=2)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("yaw ψ [deg]" if what == "yaw" else "speed v [m/s]")
    ax.set_title("(c) yaw angle" if what == "yaw" else "(d) speed")


def draw_errors(ax: Axes, rows: Sequence[MatchRow], t0_ns: int, what: str) -> None:
    """(e) Δψ in degrees or (f) Δv in m/s vs time, per vehicle."""
    for vid in sorted({r.vehicle_id for r in rows if r.kind == "tp"}):
        tp = [r for r in rows if r.kind == "tp" and r.vehicle_id == vid]
        t = np.array([(r.stamp_ns - t0_ns) * 1e-9 for r in tp])
        e = (np.degrees([r.yaw_error_rad for r in tp]) if what == "yaw"
             else np.array([r.speed_error_mps for r in tp]))
        ax.plot(t, e, ".", ms=2, color=color_of(vid), label=f"vehicle {vid}")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("Δψ [deg]" if what == "yaw" else "Δv [m/s]")
    ax.set_title("(e) yaw error" if what == "yaw" else "(f) speed error")


def save_all(out_dir: Path, ctx: dict[str, Any], writer: Any) -> dict[str, str]:
    """Render panels a-f (one PNG each) and the 3x2 composite; returns name -> file name.

    ``writer(path, fig)`` saves a figure atomically (report.py).
    """
    panels = {
        "a_topview": lambda ax: draw_topview(ax, ctx["tracks_xy"], ctx["rows"], ctx["fov"],
                                             ctx["camera_xy"]),
        "b_roadside": lambda ax: draw_roadside(ax, ctx["image"], ctx["cal"], ctx["frame"],
                                               ctx["rows"]),
        "c_yaw": lambda ax: draw_state(ax, ctx["series"], ctx["rows"], ctx["t0_ns"],
                                       ctx["entries"], "yaw"),
        "d_speed": lambda ax: draw_state(ax, ctx["series"], ctx["rows"], ctx["t0_ns"],
                                         ctx["entries"], "speed"),
        "e_yaw_error": lambda ax: draw_errors(ax, ctx["rows"], ctx["t0_ns"], "yaw"),
        "f_speed_error": lambda ax: draw_errors(ax, ctx["rows"], ctx["t0_ns"], "speed"),
    }
    files: dict[str, str] = {}
    fig_all, axes = plt.subplots(3, 2, figsize=(12, 14))
    for (name, draw), ax in zip(panels.items(), axes.ravel(), strict=True):
        fig, single = plt.subplots(figsize=(6, 4.5))
        draw(single)
        fig.tight_layout()
        files[name] = f"fig_{name}.png"
        writer(out_dir / files[name], fig)
        plt.close(fig)
        draw(ax)
    fig_all.tight_layout()
    files["composite"] = "fig_results.png"
    writer(out_dir / files["composite"], fig_all)
    plt.close(fig_all)
    return files
