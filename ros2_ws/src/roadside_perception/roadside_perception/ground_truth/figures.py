"""Ground-truth pictures (paper Figs. 2, 5, 6), drawn with matplotlib's Agg canvas and OpenCV.

- :func:`draw_ground_truth` (Fig. 5): the 3-D boxes of the UAV ground truth and the vehicles'
  past trajectories (ground points, last ``history_s`` seconds) drawn on a roadside frame through
  the calibration. Kept labels: solid, in the vehicle's colour; dropped labels: thin grey with
  the drop reason.
- :func:`plot_top_view` (Fig. 6): frame F seen from above (x East right, y North up), the
  camera's field of view shaded red, each trajectory coloured where its centre is inside the FoV
  and grey outside, the camera position, and the detector grid as a dashed rectangle.
- :func:`plot_kinematics` (Fig. 2): yaw (degrees) and speed against UAV time, raw (grey; speed
  from the paper's backward differences) and Savitzky–Golay smoothed (purple).

No pyplot: figures are ``matplotlib.figure.Figure`` objects rendered by ``FigureCanvasAgg``, so
nothing global (backend, current figure) is touched.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..errors import ImageError
from ..geometry import box_corners_3d, wrap_angle
from .align import uav_time_s
from .runs import FrameLabels, RunInputs, RunLabeller, image_topic_info, iter_image_frames
from .smoothing import SmoothedVehicle
from .visibility import default_height_m

__all__ = ["vehicle_colour", "draw_ground_truth", "plot_top_view", "plot_kinematics",
           "write_run_figures"]

log = logging.getLogger(__name__)

_EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
          (0, 4), (1, 5), (2, 6), (3, 7)]
_PURPLE = "#7b2cbf"


def vehicle_colour(vehicle_id: int) -> tuple[float, float, float]:
    """A stable RGB colour (0..1) per vehicle id (matplotlib tab10)."""
    from matplotlib import colormaps
    return tuple(colormaps["tab10"](int(vehicle_id) % 10)[:3])  # type: ignore[return-value]


def _bgr(vehicle_id: int) -> tuple[int, int, int]:
    r, g, b = vehicle_colour(vehicle_id)
    return int(b * 255), int(g * 255), int(r * 255)


def _polyline(img: np.ndarray, uv: np.ndarray, colour: tuple[int, int, int], thick: int) -> None:
    """Draw ``uv`` (K, 2), split where points are NaN."""
    ok = np.all(np.isfinite(uv), axis=1) & np.all(np.abs(uv) < 1e5, axis=1)
    runs = np.split(np.arange(len(uv)), np.flatnonzero(np.diff(ok.astype(int))) + 1)
    for idx in runs:
        if len(idx) > 1 and ok[idx[0]]:
            pts = np.round(uv[idx]).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(img, [pts], False, colour, thick, cv2.LINE_AA)


def draw_ground_truth(image_bgr: np.ndarray, cal: Any, fl: FrameLabels,
                      history_xy: dict[int, np.ndarray] | None = None) -> np.ndarray:
    """A copy of ``image_bgr`` with the frame's ground truth drawn (see the module docstring)."""
    if image_bgr.ndim != 3 or image_bgr.shape[2] != 3:
        raise ImageError(f"draw_ground_truth: expected an (H, W, 3) BGR image, got shape "
                         f"{image_bgr.shape!r}")
    img = image_bgr.copy()
    for vid, xy in (history_xy or {}).items():
        _polyline(img, cal.ground_to_pixel(xy, strict=False), _bgr(vid), 2)
    st, vis = fl.states, fl.visibility
    heights = np.where(np.isfinite(st.height_m), st.height_m, default_height_m(st.length_m))
    for i, vid in enumerate(st.vehicle_id.tolist()):
        c = box_corners_3d(st.x_m[i], st.y_m[i], st.yaw_rad[i], st.width_m[i], st.length_m[i],
                           heights[i])
        uv = cal.project_points(c)
        kept = bool(vis.keep[i])
        colour, thick = (_bgr(vid), 2) if kept else ((160, 160, 160), 1)
        for a, b in _EDGES:
            _polyline(img, uv[[a, b]], colour, thick)
        base = uv[np.all(np.isfinite(uv), axis=1)]
        if len(base):
            org = tuple(int(v) for v in np.clip(base.min(axis=0), 0, 1e4))
            text = f"{vid}" if kept else f"{vid} {vis.reason[i]}"
            cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
    return img


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=120)
    return path


def plot_top_view(cal: Any, vehicles: dict[int, SmoothedVehicle], path: str | Path,
                  title: str = "") -> Path:
    """Fig. 6: FoV shaded red, trajectories coloured inside / grey outside; writes ``path``."""
    fig = Figure(figsize=(6.4, 6.4))
    ax = fig.add_subplot(1, 1, 1)
    fov = np.asarray(cal.fov_polygon_m())
    ax.fill(fov[:, 0], fov[:, 1], color="red", alpha=0.2, lw=0, label="camera FoV")
    for vid, veh in vehicles.items():
        x, y = veh.concat("x_m"), veh.concat("y_m")
        if x.size == 0:
            continue
        inside = np.asarray(cal.in_fov(np.stack([x, y], axis=1)))
        ax.plot(x, y, color="0.6", lw=1.0)
        ax.plot(np.where(inside, x, np.nan), np.where(inside, y, np.nan),
                color=vehicle_colour(vid), lw=2.0, label=f"vehicle {vid}")
    g = cal.grid
    ax.plot([g.x_min_m, g.x_max_m, g.x_max_m, g.x_min_m, g.x_min_m],
            [g.y_min_m, g.y_min_m, g.y_max_m, g.y_max_m, g.y_min_m], "k--", lw=0.8, label="grid")
    cam = np.asarray(cal.camera_pose.position_m)
    ax.plot(cam[0], cam[1], "r^", ms=10, label="camera")
    ax.set(xlabel="x (East) [m]", ylabel="y (North) [m]", aspect="equal", title=title)
    xs = [g.x_min_m, g.x_max_m, cam[0]] + [f(v.concat("x_m")) for v in vehicles.values()
                                          if v.segments for f in (np.min, np.max)]
    ys = [g.y_min_m, g.y_max_m, cam[1]] + [f(v.concat("y_m")) for v in vehicles.values()
                                          if v.segments for f in (np.min, np.max)]
    pad = 3.0
    ax.set_xlim(min(xs) - pad, max(xs) + pad)
    ax.set_ylim(min(ys) - pad, max(ys) + pad)
    ax.legend(loc="upper right", fontsize=7)
    return _save(fig, Path(path))


def plot_kinematics(veh: SmoothedVehicle, path: str | Path, title: str = "") -> Path:
    """Fig. 2: (a) yaw, (b) speed, raw (grey) vs smoothed (purple); writes ``path``."""
    fig = Figure(figsize=(7.0, 5.0))
    ax1, ax2 = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2, sharex=None)
    for k, seg in enumerate(veh.segments):
        lab = (lambda s: s) if k == 0 else (lambda s: None)  # noqa: E731  legend once
        ref = seg.yaw_unwrapped_rad
        raw_u = ref + np.asarray(wrap_angle(seg.raw_yaw_rad - ref))  # raw on the same branch
        ax1.plot(seg.t_s, np.rad2deg(raw_u), color="0.6", lw=0.8, label=lab("raw"))
        ax1.plot(seg.t_s, np.rad2deg(ref), color=_PURPLE, lw=1.5, label=lab("Savitzky-Golay"))
        ax2.plot(seg.t_s, seg.raw_speed_mps, color="0.6", lw=0.8, label=lab("raw"))
        ax2.plot(seg.t_s, seg.speed_mps, color=_PURPLE, lw=1.5, label=lab("Savitzky-Golay"))
    ax1.set(ylabel="(a) yaw [deg]", title=title or f"vehicle {veh.vehicle_id}")
    ax2.set(ylabel="(b) speed [m/s]", xlabel="UAV time [s]")
    if veh.segments:
        top = float(np.nanpercentile(veh.concat("raw_speed_mps"), 99))
        ax2.set_ylim(0, max(top, float(np.max(veh.concat("speed_mps")))) * 1.1 + 0.1)
    ax1.legend(fontsize=7)
    ax2.legend(fontsize=7)
    return _save(fig, Path(path))


def _history(labeller: RunLabeller, t_s: float, history_s: float) -> dict[int, np.ndarray]:
    out = {}
    for vid, veh in labeller.vehicles.items():
        t = veh.concat("t_s")
        sel = (t <= t_s) & (t >= t_s - history_s)
        if np.count_nonzero(sel) > 1:
            out[vid] = np.stack([veh.concat("x_m")[sel], veh.concat("y_m")[sel]], axis=1)
    return out


def write_run_figures(inputs: RunInputs, out_dir: str | Path, cfg: Any, n_overlays: int = 3,
                      history_s: float = 10.0) -> list[Path]:
    """Top view, per-vehicle kinematics and ``n_overlays`` roadside overlays of one run."""
    out = Path(out_dir)
    labeller = RunLabeller(inputs, cfg.labels)
    paths = [plot_top_view(labeller.cal, labeller.vehicles, out / "top_view.png",
                           title=f"{inputs.name}: trajectories and camera FoV")]
    for vid, veh in labeller.vehicles.items():
        paths.append(plot_kinematics(veh, out / f"kinematics_vehicle{vid}.png",
                                     title=f"{inputs.name} vehicle {vid}: raw vs smoothed"))
    count = image_topic_info(inputs.bag, cfg.image_topic).count
    wanted = set(np.linspace(0, count - 1, n_overlays + 2)[1:-1].round().astype(int).tolist())
    for img in iter_image_frames(inputs.bag, cfg.image_topic, 1):
        if img.frame not in wanted:
            continue
        bgr = cv2.imdecode(np.frombuffer(img.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            log.warning("%s frame %d: JPEG does not decode; no overlay", inputs.name, img.frame)
            continue
        fl = labeller.label(img.frame, img.stamp_ns)
        t = float(uav_time_s(img.stamp_ns, inputs.uav_t0_stamp_ns))
        pic = draw_ground_truth(bgr, labeller.cal, fl, _history(labeller, t, history_s))
        p = out / f"overlay_{img.frame:06d}.jpg"
        cv2.imwrite(str(p), pic)
        paths.append(p)
    return paths
