"""From a hovering UAV's top-view footage to the UAV track CSV (the paper's first step).

Three passes over the footage, each with progress:

1. **stabilise** every frame to the reference frame (:mod:`.stabilise`); per-frame ``H``,
   inlier count, residual and flag go to ``stabilisation.csv`` as they are computed, so an
   interrupted run **resumes** after the last frame written;
2. **background**: the median of ``n_background`` registered frames spread over the footage, or
   the user's clean plate matched to its exposure (``background.png``);
3. **vehicles** (:mod:`.vehicles`): foreground blobs start template-matched tracks; finished
   tracks are converted to F with the calibration's ``top_view`` and written as
   ``uav_tracks.csv`` in the columns ``make_dataset`` reads
   (``t_s,vehicle_id,x_m,y_m,yaw_rad,width_m,length_m``), stamps on the footage's clock.

Flagged frames are skipped and counted, never guessed; ``summary.json`` holds the counts, the
residual statistics and the tracks with unresolved heading. ``qa.png`` shows a stabilised frame
with the extracted boxes and the residual over time.
"""

from __future__ import annotations

import csv
import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ...atomic import atomic_open
from ...errors import ConfigError, GroundTruthError
from ...geometry import TopViewTransform, apply_homography, footprint_corners, wrap_angle
from .sources import FrameSource, open_frames
from .stabilise import Registration, StabiliseConfig, Stabiliser
from .vehicles import (
    ExtractConfig,
    TemplateTracker,
    VehicleTrackPx,
    blobs,
    match_plate,
    median_background,
    segment,
)

__all__ = ["ExtractionConfig", "ExtractionResult", "extract_uav_tracks", "open_frames",
           "load_top_view", "STAB_COLUMNS", "TRACK_COLUMNS"]

log = logging.getLogger(__name__)

STAB_COLUMNS = ("frame", "t_s", "ok", "n_inliers", "residual_px", "used_features", "reason") \
    + tuple(f"h{r}{c}" for r in range(3) for c in range(3))
TRACK_COLUMNS = ("t_s", "vehicle_id", "x_m", "y_m", "yaw_rad", "width_m", "length_m")
Progress = Callable[[str, int, int | None], None]


@dataclass(frozen=True)
class ExtractionConfig:
    reference_frame: int = 0
    n_background: int = 41
    stabilise: StabiliseConfig = field(default_factory=StabiliseConfig)
    vehicles: ExtractConfig = field(default_factory=ExtractConfig)
    min_track_frames: int = 10
    #: opt-in front/back of a vehicle that never moved and that no traffic passed along its
    #: axis: "right" (or "left") hand traffic puts F's origin, the intersection's centre, on
    #: the driver's left (right) side; None: such tracks stay unresolved (reported)
    traffic_side: str | None = None

    def __post_init__(self) -> None:
        if self.traffic_side not in (None, "right", "left"):
            raise ConfigError(f"ExtractionConfig.traffic_side {self.traffic_side!r}; expected "
                              "None, 'right' or 'left'")


@dataclass
class ExtractionResult:
    out_dir: Path
    tracks_csv: Path
    n_frames: int
    n_flagged: int
    residual_px_rms: float
    residual_px_max: float
    n_tracks: int
    unresolved_heading: list[int]
    summary: dict[str, Any]


def load_top_view(path: str | Path) -> TopViewTransform:
    """The ``top_view`` of a calibration YAML (or of a file holding only ``top_view``)."""
    import yaml
    p = Path(path)
    try:
        d = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise ConfigError(f"{str(p)!r}: cannot read the top-view file ({err})") from err
    tv = d.get("top_view") if isinstance(d, dict) else None
    if not isinstance(tv, dict):
        raise ConfigError(f"{str(p)!r}: no 'top_view' mapping (expected top_view: {{m_per_px, "
                          f"rotation_rad, origin_px}}, as in a calibration file)")
    try:
        return TopViewTransform(float(tv["m_per_px"]), float(tv.get("rotation_rad", 0.0)),
                                tuple(tv["origin_px"]))
    except (KeyError, TypeError, ValueError) as err:
        raise ConfigError(f"{str(p)!r}: top_view {tv!r}; expected m_per_px, rotation_rad, "
                          f"origin_px [u0, v0] ({err})") from err


# ------------------------------------------------------------------------ stabilisation
def _read_stab(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    rows = []
    with path.open(newline="", encoding="utf-8") as f:
        for r in csv.DictReader(f):
            try:
                rows.append({"frame": int(r["frame"]), "t_s": float(r["t_s"]),
                             "ok": r["ok"] == "1", "n_inliers": int(r["n_inliers"]),
                             "residual_px": float(r["residual_px"]),
                             "used_features": r["used_features"] == "1",
                             "reason": r["reason"],
                             "H": np.array([float(r[c]) for c in STAB_COLUMNS[7:]]).reshape(3, 3)})
            except (KeyError, TypeError, ValueError):
                break                    # a torn last line from an interrupted run
    return rows


def _stabilise(src: FrameSource, out: Path, cfg: ExtractionConfig, progress: Progress | None
               ) -> tuple[list[dict[str, Any]], np.ndarray]:
    ref = None
    for _, _, img in src.frames(cfg.reference_frame):
        ref = img
        break
    if ref is None:
        raise GroundTruthError(f"footage {str(src.path)!r} has no frame {cfg.reference_frame}")
    cv2.imwrite(str(out / "reference.png"), ref)
    stab = Stabiliser(ref, cfg.stabilise)
    path = out / "stabilisation.csv"
    rows = _read_stab(path)
    if rows:
        log.info("resuming stabilisation after frame %d (%s)", rows[-1]["frame"], path)
        with path.open("w", newline="", encoding="utf-8") as f:   # drop a torn last line
            w = csv.writer(f)
            w.writerow(STAB_COLUMNS)
            for r in rows:
                w.writerow(_stab_row(r["frame"], r["t_s"], Registration(
                    r["H"], r["n_inliers"], r["residual_px"], r["ok"], r["reason"],
                    r["used_features"])))
    start = rows[-1]["frame"] + 1 if rows else 0
    prev = rows[-1]["H"] if rows and rows[-1]["ok"] else None
    new = not path.exists()
    with path.open("a", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        if new:
            w.writerow(STAB_COLUMNS)
        for i, t, img in src.frames(start):
            reg = stab.register(img, prev)
            prev = reg.H if reg.ok else prev
            w.writerow(_stab_row(i, t, reg))
            f.flush()
            rows.append({"frame": i, "t_s": t, "ok": reg.ok, "n_inliers": reg.n_inliers,
                         "residual_px": reg.residual_px, "used_features": reg.used_features,
                         "reason": reg.reason, "H": reg.H})
            if progress:
                progress("stabilise", i + 1, src.n_frames)
    return rows, ref


def _stab_row(i: int, t: float, reg: Registration) -> list[Any]:
    return [i, f"{t:.6f}", int(reg.ok), reg.n_inliers, f"{reg.residual_px:.4f}",
            int(reg.used_features), reg.reason] + [f"{v:.10g}" for v in reg.H.ravel()]


# -------------------------------------------------------------------------- background
def _background(src: FrameSource, rows: list[dict[str, Any]], stab: Stabiliser,
                cfg: ExtractionConfig, plate: np.ndarray | None, progress: Progress | None
                ) -> tuple[np.ndarray, float | None]:
    """(background in reference px, the scene's shadow ratio estimated on the samples)."""
    good = [r for r in rows if r["ok"]]
    if not good:
        raise GroundTruthError(f"no frame of {str(src.path)!r} could be registered to the "
                               "reference frame")
    pick = {good[int(k)]["frame"] for k in np.linspace(0, len(good) - 1,
                                                        min(cfg.n_background, len(good)))}
    by_frame = {r["frame"]: r for r in rows}
    imgs = []
    for i, _, img in src.frames(0):
        if i in pick:
            imgs.append(stab.warp_to_reference(img, by_frame[i]["H"], cv2.BORDER_REPLICATE))
            if progress:
                progress("background", len(imgs), len(pick))
        if len(imgs) == len(pick):
            break
    med = median_background(imgs)
    bg = med
    if plate is not None:
        if plate.shape != med.shape:
            raise ConfigError(f"clean plate is {plate.shape[1]}x{plate.shape[0]}; expected the "
                              f"reference frame's {med.shape[1]}x{med.shape[0]}")
        bg = match_plate(plate, med)
    ks = [k for k in (segment(im, bg, None, cfg.vehicles)[1] for im in imgs) if k is not None]
    return bg, (float(np.median(ks)) if ks else None)


# ----------------------------------------------------------------------------- vehicles
def _vehicles(src: FrameSource, rows: list[dict[str, Any]], stab: Stabiliser, bg: np.ndarray,
              shadow_k: float | None, cfg: ExtractionConfig, progress: Progress | None
              ) -> list[VehicleTrackPx]:
    vc = cfg.vehicles
    tracker = TemplateTracker(vc, bg)
    tracker.shadow_k = shadow_k
    by_frame = {r["frame"]: r for r in rows}
    for i, t, img in src.frames(0):
        r = by_frame.get(i)
        if r is None or not r["ok"]:
            continue
        ref_img = stab.warp_to_reference(img, r["H"])
        valid = stab.coverage(r["H"], img.shape[:2], margin=vc.border_margin_px)
        fg, k = segment(ref_img, bg, valid, vc, tracker.shadow_k)
        if k is not None:        # one sun: a running estimate of the shadow darkening
            tracker.shadow_k = k if tracker.shadow_k is None else \
                0.9 * tracker.shadow_k + 0.1 * k
        h, w = img.shape[:2]     # the frame's border in the reference: what "in view" means
        outline = apply_homography(np.linalg.inv(r["H"]), np.array(
            [[0.0, 0.0], [w - 1.0, 0.0], [w - 1.0, h - 1.0], [0.0, h - 1.0]]), strict=False)
        tracker.step(i, t, ref_img, valid, blobs(fg, vc), fg, outline)
        if progress:
            progress("vehicles", i + 1, src.n_frames)
    tracks = [tr for tr in tracker.close()
              if sum(p.inside for p in tr.poses) >= cfg.min_track_frames]
    _resolve_by_flow(tracks, vc.m_per_px)
    return tracks


def _resolve_by_flow(tracks: list[VehicleTrackPx], m_per_px: float, lane_half_m: float = 1.0,
                     lane_reach_m: float = 25.0) -> None:
    """Front/back of vehicles that never moved, from the traffic that moved along the same lane
    (lanes are one-way): a majority vote of the resolved poses, parallel to the vehicle's axis
    (within 18 deg), on the line through it along that axis (within ``lane_half_m`` of it) and
    at most ``lane_reach_m`` ahead or behind: the car queued behind it that rolled up to the
    stop, the traffic that passed through before. A disc around the vehicle (3 m before)
    missed the queue behind it and could take in the next lane, 3 m across, whose traffic may
    run the other way. Tracks with no such traffic stay unresolved (reported in summary.json)."""
    moved = [p for t in tracks if t.heading_resolved for p in t.poses[::5]]
    if not moved:
        return
    uv = np.array([[p.u, p.v] for p in moved])
    ph = np.array([p.phi for p in moved])
    for t in tracks:
        if t.heading_resolved:
            continue
        c = np.mean([[p.u, p.v] for p in t.poses], axis=0)
        phi = float(np.median([p.phi for p in t.poses]))
        d = uv - c
        along = d @ [np.cos(phi), np.sin(phi)]
        across = d @ [-np.sin(phi), np.cos(phi)]
        near = (np.abs(across) < lane_half_m / m_per_px) \
            & (np.abs(along) < lane_reach_m / m_per_px)
        cosd = np.cos(ph[near] - phi)
        aligned = np.abs(cosd) > 0.95
        if aligned.sum() < 3:
            continue
        if np.sum(np.sign(cosd[aligned])) < 0:
            for p in t.poses:
                p.phi = wrap_angle(p.phi + np.pi)
        t.heading_resolved = True


def _resolve_by_traffic_side(tracks: list[VehicleTrackPx], top: TopViewTransform, side: str,
                             min_offset_m: float = 1.0) -> list[int]:
    """Front/back of the tracks still unresolved, from the side of the road traffic keeps to:
    a vehicle standing in its lane (at a stop line, parked at the kerb) has the road's middle
    and so F's origin, the intersection's centre, on the driver's left in right-hand traffic.
    Only where the origin lies at least ``min_offset_m`` beside the vehicle's axis (not for one
    pointing at the centre). Returns the ids resolved this way."""
    done = []
    for t in tracks:
        if t.heading_resolved:
            continue
        c = top.to_ground(np.mean([[p.u, p.v] for p in t.poses], axis=0)[None])[0]
        phi = float(np.angle(np.mean(np.exp(1j * np.array([p.phi for p in t.poses])))))
        yaw = -phi + top.rotation_rad                     # as _write_tracks converts it
        left = np.cos(yaw) * -c[1] - np.sin(yaw) * -c[0]  # > 0: the origin on the left
        if abs(left) < min_offset_m:
            continue
        if (left < 0) == (side == "right"):
            for p in t.poses:
                p.phi = wrap_angle(p.phi + np.pi)
        t.heading_resolved = True
        done.append(t.track_id)
    return done


def _write_tracks(path: Path, tracks: list[VehicleTrackPx], top: TopViewTransform,
                  m_per_px: float) -> int:
    rows = []
    for tr in tracks:
        uv = np.array([[p.u, p.v] for p in tr.poses])
        xy = top.to_ground(uv)
        for p, (x, y) in zip(tr.poses, xy, strict=True):
            if not p.inside:
                continue
            yaw = float(wrap_angle(-p.phi + top.rotation_rad))
            rows.append((p.t_s, tr.track_id, x, y, yaw, tr.width_px * m_per_px,
                         tr.length_px * m_per_px))
    rows.sort(key=lambda r: (r[0], r[1]))
    with atomic_open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRACK_COLUMNS)
        for t, vid, x, y, yaw, wd, ln in rows:
            w.writerow([f"{t:.6f}", vid, f"{x:.4f}", f"{y:.4f}", f"{yaw:.6f}", f"{wd:.3f}",
                        f"{ln:.3f}"])
    return len(rows)


def _qa_figure(path: Path, src: FrameSource, rows: list[dict[str, Any]], stab: Stabiliser,
               tracks: list[VehicleTrackPx]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    good = [r for r in rows if r["ok"]]
    if not good:
        return
    counts: dict[int, int] = {}
    for tr in tracks:
        for p in tr.poses:
            if p.inside:
                counts[p.frame] = counts.get(p.frame, 0) + 1
    frame = max(counts, key=lambda k: counts[k]) if counts else good[len(good) // 2]["frame"]
    img = None
    for i, _, im in src.frames(frame):
        img = stab.warp_to_reference(im, {r["frame"]: r for r in rows}[i]["H"])
        break
    if img is None:
        return
    for tr in tracks:
        for p in tr.poses:
            if p.frame != frame:
                continue
            c = np.array([p.u, p.v])
            f = np.array([np.cos(p.phi), np.sin(p.phi)]) * tr.length_px / 2
            box = footprint_corners(p.u, p.v, p.phi, tr.width_px, tr.length_px).astype(np.int32)
            cv2.polylines(img, [box], True, (0, 255, 255) if p.inside else (0, 0, 255), 2,
                          cv2.LINE_AA)
            tip = (c + f * 1.3).astype(int)
            cv2.line(img, tuple(c.astype(int)), tuple(tip), (0, 255, 255), 2, cv2.LINE_AA)
            cv2.putText(img, str(tr.track_id), tuple((c + [8, -8]).astype(int)),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.9, (255, 255, 255), 2, cv2.LINE_AA)
    fig, ax = plt.subplots(2, 1, figsize=(11, 8.5), gridspec_kw={"height_ratios": [3, 1]})
    ax[0].imshow(img[..., ::-1])
    ax[0].set_title(f"stabilised frame {frame}: extracted vehicles (yellow: fully in view; "
                    f"line: heading)")
    ax[0].axis("off")
    fr = np.array([r["frame"] for r in rows])
    res = np.array([r["residual_px"] for r in rows])
    ok = np.array([r["ok"] for r in rows])
    ax[1].plot(fr[ok], res[ok], ".", ms=2, label="registered")
    if (~ok).any():
        ax[1].plot(fr[~ok], np.nan_to_num(res[~ok], nan=0.0), "rx", ms=4, label="flagged")
    ax[1].set_xlabel("frame")
    ax[1].set_ylabel("residual [px]")
    ax[1].legend(loc="upper right")
    ax[1].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def extract_uav_tracks(footage: str | Path, top_view: TopViewTransform, out_dir: str | Path, *,
                       topic: str | None = None, fps: float | None = None,
                       clean_plate: str | Path | None = None,
                       cfg: ExtractionConfig | None = None, qa: bool = True,
                       progress: Progress | None = None) -> ExtractionResult:
    """Run the three passes; ``out_dir`` keeps ``stabilisation.csv`` for resuming."""
    cfg = cfg or ExtractionConfig()
    if abs(cfg.vehicles.m_per_px - top_view.m_per_px) > 1e-12:
        from dataclasses import replace
        cfg = replace(cfg, vehicles=replace(cfg.vehicles, m_per_px=top_view.m_per_px))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    src = open_frames(footage, topic=topic, fps=fps)
    plate = None
    if clean_plate is not None:
        plate = cv2.imread(str(clean_plate), cv2.IMREAD_COLOR)
        if plate is None:
            raise ConfigError(f"clean plate {str(clean_plate)!r} cannot be read as an image")
    rows, ref = _stabilise(src, out, cfg, progress)
    stab = Stabiliser(ref, cfg.stabilise)
    bg, shadow_k = _background(src, rows, stab, cfg, plate, progress)
    cv2.imwrite(str(out / "background.png"), bg)
    tracks = _vehicles(src, rows, stab, bg, shadow_k, cfg, progress)
    by_side = _resolve_by_traffic_side(tracks, top_view, cfg.traffic_side) \
        if cfg.traffic_side else []
    csv_path = out / "uav_tracks.csv"
    n_rows = _write_tracks(csv_path, tracks, top_view, top_view.m_per_px)
    res = np.array([r["residual_px"] for r in rows if r["ok"]])
    flagged = [r for r in rows if not r["ok"]]
    reasons: dict[str, int] = {}
    for r in flagged:
        key = r["reason"].split("(")[0].strip() or "unknown"
        reasons[key] = reasons.get(key, 0) + 1
    unresolved = [t.track_id for t in tracks if not t.heading_resolved]
    summary = {"footage": str(footage), "kind": src.kind, "fps": src.fps, "n_frames": len(rows),
               "n_flagged": len(flagged), "flagged_reasons": reasons,
               "residual_px": {"rms": float(np.sqrt(np.mean(res ** 2))) if len(res) else None,
                               "median": float(np.median(res)) if len(res) else None,
                               "max": float(res.max()) if len(res) else None},
               "shadow_ratio": shadow_k, "n_tracks": len(tracks), "n_rows": n_rows,
               "unresolved_heading": unresolved, "heading_by_traffic_side": by_side,
               "clean_plate": str(clean_plate) if clean_plate else None,
               "config": json.loads(json.dumps(asdict(cfg)))}
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    if qa:
        _qa_figure(out / "qa.png", src, rows, stab, tracks)
    return ExtractionResult(out, csv_path, len(rows), len(flagged),
                            summary["residual_px"]["rms"] or float("nan"),
                            summary["residual_px"]["max"] or float("nan"), len(tracks),
                            unresolved, summary)
