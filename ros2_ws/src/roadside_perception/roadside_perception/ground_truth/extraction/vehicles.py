"""Vehicles on stabilised top-view frames: background, foreground blobs, template-matched tracks.

All geometry here is in **reference pixels** (u right, v down) of the stabilised footage; an
angle ``phi`` is the image angle of a vehicle's front direction, ``atan2(dv, du)``. The caller
converts to F with the calibration's ``top_view``.

- **Background**: the per-pixel median of frames spread over the footage (moving vehicles
  vanish), or, when the user has one, a *clean plate* (the empty scene in reference pixels)
  matched to the footage's exposure by one gain per channel. A vehicle that stands for more than
  half the footage is part of a median background and cannot be separated from it: give a clean
  plate (the paper's experiments start with an empty intersection), which makes every vehicle
  foreground, parked ones included.
- **Foreground**: the largest channel difference to the background above ``diff_threshold``,
  minus cast shadows (a pixel darker than the background by a common ratio on all channels that
  keeps the background's texture: local normalised cross-correlation with the background), then
  morphological opening/closing; blobs are connected components with an oriented box
  (``cv2.minAreaRect``).
- **Tracks**: a blob that no track explains, fully inside the view, of vehicle size, starts a
  track with its box as a template (the canonical crop: front along +u). In every later frame
  the track is found by normalised cross-correlation (``cv2.matchTemplate``) over position and a
  fan of yaw offsets around its constant-velocity prediction, with sub-pixel / sub-step parabolic
  peaks: the paper's correlation-based template matching. Templates and frames are matched
  with the background's fine static structure (markings, kerbs) taken out where the ground
  shows, so that a flat (dark) body cannot be pinned to a marking next to it; the yaw fan grows
  towards its better end up to ``max_yaw_rate_dps`` per frame time. Blobs only start tracks,
  so vehicles that merge into one blob or split again keep their tracks; a track ends when its
  footprint leaves the view or it is not found for ``max_misses`` frames.
- **Final pose and size** (when a track ends): the crops of all its frames, aligned by the
  matched poses, are averaged (and those of the background at the same poses); the vehicle's
  rectangle in that sharp mean image gives the robust size and a constant correction of the
  centre and yaw of the template's first guess: its sides lie where each pixel's unmixed body
  fraction crosses one half (:meth:`TemplateTracker._body_fraction`), so the pixels an edge
  only partly covers count by how much, not whole. A pose is in view when that rectangle lies
  within the frame's border (the tracking box, the first blob's, is a pixel or two larger).
  The heading (front vs back) is resolved by the track's motion along its axis; a track that
  never moves more than ``resolve_motion_px`` along it keeps the blob's orientation
  (:func:`uav_extract` then asks the traffic of its lane) and is reported as unresolved.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from ...geometry import angle_diff, footprint_corners, wrap_angle

__all__ = ["ExtractConfig", "Blob", "TrackPose", "VehicleTrackPx", "median_background",
           "match_plate", "foreground", "segment", "blobs", "TemplateTracker"]

Array = NDArray[np.float64]
U8 = NDArray[np.uint8]
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExtractConfig:
    m_per_px: float = 0.05
    diff_threshold: int = 28
    shadow_ratio: tuple[float, float] = (0.25, 0.93)
    shadow_ratio_tol: float = 0.05
    shadow_spread: float = 0.14
    shadow_texture_ncc: float = 0.45
    regrow: float = 1.15
    regrow_young_frames: int = 15
    fit_mask_level: float = 0.6
    min_area_m2: float = 2.0
    max_width_m: float = 3.3
    max_length_m: float = 13.0
    min_fill: float = 0.75
    border_margin_px: int = 6
    pad_px: int = 4
    search_px: int = 6
    max_speed_mps: float = 20.0
    yaw_step_deg: float = 0.6
    yaw_steps: int = 3
    min_score: float = 0.35
    min_support: float = 0.3
    min_aspect: float = 1.5
    max_aspect: float = 5.5
    min_length_m: float = 2.8
    match_blur_sigma: float = 1.0
    max_misses: int = 15
    resolve_motion_px: float = 10.0
    fit_margin_m: float = 1.2
    backtrack_s: float = 0.5
    backtrack_max_frames: int = 30
    body_min_bg_std: float = 3.0
    body_min_frames: int = 8
    body_ratio_tol: float = 0.08
    body_gap_m: float = 0.6
    mix_band_px: int = 1
    ground_ratio_tol: float = 0.04
    birth_clear_px: int = 4
    max_yaw_rate_dps: float = 60.0
    edge_motion_s: float = 0.5
    edge_min_seen: float = 0.4


@dataclass(frozen=True)
class Blob:
    centre: tuple[float, float]
    size: tuple[float, float]        # (length, width) px, length >= width
    phi: float                       # long-axis image angle (mod pi)
    area_px: int
    bbox: tuple[int, int, int, int]  # x, y, w, h


@dataclass
class TrackPose:
    frame: int
    t_s: float
    u: float
    v: float
    phi: float
    score: float
    inside: bool


@dataclass
class VehicleTrackPx:
    """A finished track in reference pixels (final poses, sizes, flags)."""

    track_id: int
    poses: list[TrackPose]
    length_px: float
    width_px: float
    heading_resolved: bool


def median_background(frames: list[U8]) -> U8:
    """Per-pixel median of stabilised frames (uint8, same shape)."""
    return np.median(np.stack(frames), axis=0).astype(np.uint8)


def match_plate(plate: U8, median_bg: U8, valid: U8 | None = None) -> U8:
    """The clean plate scaled per channel to the footage's exposure (robust gain)."""
    p = plate.astype(np.float32) + 1.0
    m = median_bg.astype(np.float32) + 1.0
    sel = np.all(np.abs(m - p) < 40, axis=2)
    if valid is not None:
        sel &= valid > 0
    if sel.sum() < 1000:
        return plate
    gain = np.median(m[sel] / p[sel], axis=0)
    return np.clip(plate.astype(np.float32) * gain, 0, 255).astype(np.uint8)


def _local_ncc(a: NDArray[np.float32], b: NDArray[np.float32], k: int = 9
               ) -> NDArray[np.float32]:
    box = (k, k)
    ma, mb = cv2.blur(a, box), cv2.blur(b, box)
    cov = cv2.blur(a * b, box) - ma * mb
    va = cv2.blur(a * a, box) - ma * ma
    vb = cv2.blur(b * b, box) - mb * mb
    return cov / np.sqrt(np.maximum(va * vb, 1e-3))


def _shadow_cues(img: U8, bg: U8, cfg: ExtractConfig, shadow_k: float | None = None
                 ) -> tuple[NDArray[np.bool_], NDArray[np.float32], NDArray[np.bool_],
                            NDArray[np.bool_]]:
    """(foreground before shadow removal, mean ratio to the background, confirmed shadow,
    shadow candidates). Candidates darken all channels by one common ratio (the scene's
    ``shadow_k`` within ``shadow_ratio_tol`` once known); confirmed ones also keep the
    background's texture (local normalised cross-correlation)."""
    d = cv2.absdiff(img, bg)
    fg = np.maximum(np.maximum(d[..., 0], d[..., 1]), d[..., 2]) > cfg.diff_threshold
    r = (img.astype(np.float32) + 1.0) / (bg.astype(np.float32) + 1.0)
    rmin = np.minimum(np.minimum(r[..., 0], r[..., 1]), r[..., 2])
    rmax = np.maximum(np.maximum(r[..., 0], r[..., 1]), r[..., 2])
    rm = cv2.blur((r[..., 0] + r[..., 1] + r[..., 2]) / 3.0, (3, 3))   # less sensor noise
    lo, hi = cfg.shadow_ratio
    cand = fg & (rmax < hi) & (rmin > lo) & (rmax - rmin < cfg.shadow_spread)
    if shadow_k is not None:
        cand &= np.abs(rm - shadow_k) < cfg.shadow_ratio_tol
    like = cand.copy()
    if like.any():
        g1 = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
        g0 = cv2.cvtColor(bg, cv2.COLOR_BGR2GRAY).astype(np.float32)
        like &= _local_ncc(g1, g0) > cfg.shadow_texture_ncc
    return fg, rm, like, cand


def _mode_ratio(samples: NDArray[np.float32]) -> float | None:
    if len(samples) < 200:
        return None
    h, e = np.histogram(samples, bins=70, range=(0.25, 0.95))
    k = int(np.argmax(np.convolve(h, np.ones(3), "same")))
    return float(0.5 * (e[k] + e[k + 1]))


def segment(img: U8, bg: U8, valid: U8 | None, cfg: ExtractConfig,
            shadow_k: float | None = None) -> tuple[U8, float | None]:
    """(255 where a vehicle, not its shadow, covers the background; this frame's estimate of
    the scene's shadow ratio or None). ``shadow_k``, the running estimate (one sun for the
    scene), keeps dark vehicles whose ratio differs from the shadows'. Only the regions that
    differ from the background are examined (cheap on sparse traffic)."""
    d = cv2.absdiff(img, bg)
    fg = (np.maximum(np.maximum(d[..., 0], d[..., 1]), d[..., 2]) > cfg.diff_threshold) \
        .astype(np.uint8)
    if valid is not None:
        fg &= (valid > 0).astype(np.uint8)
    out = np.zeros_like(fg)
    n, _, stats, _ = cv2.connectedComponentsWithStats(cv2.dilate(fg, np.ones((7, 7), np.uint8)),
                                                      connectivity=8)
    min_px = 0.3 * cfg.min_area_m2 / cfg.m_per_px ** 2
    h, w = fg.shape
    samples = []
    for k in range(1, n):
        x, y, bw, bh, area = (int(v) for v in stats[k])
        if area < min_px:
            continue
        x0, y0, x1, y1 = max(x - 8, 0), max(y - 8, 0), min(x + bw + 8, w), min(y + bh + 8, h)
        sub_fg, rm, like, cand = _shadow_cues(img[y0:y1, x0:x1], bg[y0:y1, x0:x1], cfg,
                                              shadow_k)
        samples.append(rm[like])
        # texture confirms shadow away from the vehicle's edge; the pixels next to the body
        # (where the texture window straddles it) join through the ratio test alone
        nl, lab = cv2.connectedComponents(cand.astype(np.uint8), connectivity=8)
        keep = np.zeros(nl, bool)
        keep[np.unique(lab[like])] = True
        keep[0] = False
        shadow = keep[lab]
        m = (sub_fg & ~shadow).astype(np.uint8) * 255
        if valid is not None:
            m &= valid[y0:y1, x0:x1]
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
        out[y0:y1, x0:x1] |= m
    est = _mode_ratio(np.concatenate(samples)) if samples else None
    return out, est


def foreground(img: U8, bg: U8, valid: U8 | None, cfg: ExtractConfig,
               shadow_k: float | None = None) -> U8:
    """The vehicle mask of :func:`segment` alone."""
    return segment(img, bg, valid, cfg, shadow_k)[0]


def blobs(mask: U8, cfg: ExtractConfig) -> list[Blob]:
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    min_px = cfg.min_area_m2 / cfg.m_per_px ** 2
    out = []
    for k in range(1, n):
        x, y, w, h, area = (int(v) for v in stats[k])
        if area < min_px:
            continue
        sub = (lab[y:y + h, x:x + w] == k).astype(np.uint8)
        cnts, _ = cv2.findContours(sub, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        pts = (np.vstack([c.reshape(-1, 2) for c in cnts]) + [x, y]).astype(np.float32)
        (cu, cv_), (a, b), ang = cv2.minAreaRect(pts)
        phi = np.radians(ang) if a >= b else np.radians(ang + 90.0)
        out.append(Blob((float(cu), float(cv_)), (float(max(a, b)), float(min(a, b))),
                        float(phi), area, (x, y, w, h)))
    return out


def _affine(c: tuple[float, float], phi: float, size: tuple[int, int]) -> NDArray[np.float64]:
    """2x3 map crop (col, row) -> reference px for a crop centred at c, +col along phi."""
    co, si = np.cos(phi), np.sin(phi)
    R = np.array([[co, -si], [si, co]])
    q0 = np.array([(size[0] - 1) / 2.0, (size[1] - 1) / 2.0])
    return np.c_[R, np.asarray(c) - R @ q0]


def crop(img: U8, c: tuple[float, float], phi: float, size: tuple[int, int]) -> U8:
    return cv2.warpAffine(img, _affine(c, phi, size), size,
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def _parabola(m1: float, m0: float, p1: float) -> float:
    d = m1 - 2 * m0 + p1
    return 0.0 if abs(d) < 1e-12 else float(np.clip(0.5 * (m1 - p1) / d, -0.5, 0.5))


def _footprint(u: float, v: float, phi: float, length: float, width: float) -> Array:
    """Box corners in reference pixels (the same rectangle maths as in F)."""
    return footprint_corners(u, v, phi, width, length)


@dataclass
class _Track:
    track_id: int
    template: U8
    length_px: float
    width_px: float
    poses: list[TrackPose] = field(default_factory=list)
    misses: int = 0
    sum_mask: NDArray[np.float32] | None = None
    n_sum: int = 0
    # per pixel of the fit crop: n, n of frame pairs, dI dB, dB dB, dI dI, I_bgr, B_bgr sums
    body_stats: NDArray[np.float64] | None = None
    prev: tuple[int, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None = \
        None                                         # the last frame's (frame, I, B, weight)
    birth_phi_ambiguous: bool = True
    backtrack_pending: bool = True   # followed back once it has a velocity (3 poses)
    edge_motion: NDArray[np.float64] | None = None   # du/dt, dv/dt, dphi/dt while at the edge


@dataclass
class _Frame:
    """What the tracker keeps of a recent frame (for tracking a newborn track backwards)."""

    frame: int
    t_s: float
    img: U8
    grey: U8
    valid: U8
    mask: U8
    outline: Array | None
    mimg: U8           # the image template matching sees (see TemplateTracker.match_image)


def _boxes_overlap(a: tuple[float, float, float, float, float],
                   b: tuple[float, float, float, float, float]) -> bool:
    """Two oriented boxes (u, v, phi, length, width) in px intersect."""
    ra = ((a[0], a[1]), (a[3], a[4]), float(np.degrees(a[2])))
    rb = ((b[0], b[1]), (b[3], b[4]), float(np.degrees(b[2])))
    return cv2.rotatedRectangleIntersection(ra, rb)[0] != cv2.INTERSECT_NONE


def _overlaps(tr: _Track, b: Blob, tol_px: float) -> bool:
    """The blob's centre lies within the track's last box grown by the blob's half size."""
    if not tr.poses:
        return False
    p = tr.poses[-1]
    d = np.array(b.centre) - [p.u, p.v]
    co, si = np.cos(p.phi), np.sin(p.phi)
    return bool(abs(d @ [co, si]) < tr.length_px / 2 + b.size[0] / 2 + tol_px
                and abs(d @ [-si, co]) < tr.width_px / 2 + b.size[1] / 2 + tol_px)


class TemplateTracker:
    """Template-matching tracker over stabilised frames (see the module docstring)."""

    def __init__(self, cfg: ExtractConfig, background: U8) -> None:
        self.cfg = cfg
        self.bg = background
        self._bg_grey = cv2.cvtColor(background, cv2.COLOR_BGR2GRAY)
        # template matching sees the ground as one flat grey (see match_image)
        self._bg1 = background.astype(np.float32) + 1.0
        self._flat = np.median(self._bg1.reshape(-1, 3), axis=0)
        g = 2 * cfg.mix_band_px + 1
        self._band = np.ones((g, g), np.uint8)
        self.active: list[_Track] = []
        self.finished: list[VehicleTrackPx] = []
        self._next_id = 1
        fm = int(round(cfg.fit_margin_m / cfg.m_per_px))
        self._fit_margin = fm
        self.shadow_k: float | None = None
        self._buf: deque[_Frame] = deque(maxlen=max(cfg.backtrack_max_frames, 0))
        # each recent frame's border in reference px (for the final in-view flags)
        self._outlines: dict[int, Array] = {}

    # -------------------------------------------------------------------------- per frame
    def step(self, frame: int, t_s: float, img: U8, valid: U8, found: list[Blob],
             mask: U8 | None = None, outline: Array | None = None) -> None:
        """One stabilised frame: its image, valid region, blobs and vehicle mask.
        ``outline``: the frame's border in reference px (4 x 2, a convex quadrilateral);
        a pose counts as inside the view when its whole footprint lies within it (within
        ``valid`` when not given)."""
        cfg = self.cfg
        mask = mask if mask is not None else np.zeros(img.shape[:2], np.uint8)
        cur = _Frame(frame, t_s, img, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), valid, mask,
                     None if outline is None else np.asarray(outline, np.float32),
                     self.match_image(img, mask))
        if cur.outline is not None:
            self._outlines[frame] = cur.outline
        matched: list[tuple[_Track, TrackPose]] = []
        for tr in list(self.active):
            pred = self._predict(tr)
            # near the view's edge a whole template no longer fits (the frame is black
            # beyond it) and its match slides back into the view, a little more each frame:
            # there only the template's pixels that the view shows are matched
            pose, seen = self._match(tr, cur.mimg, frame, t_s, pred,
                                     view=valid if len(tr.poses) >= 3 else None)
            at_edge = seen < 1.0
            if seen < cfg.edge_min_seen:
                # too little of it in view to match: follow the track's motion (as it moved
                # while wholly in view) until its centre leaves, and judge whether it is
                # still there by the part of it in view
                pose.u, pose.v, pose.phi = pred = self._edge_predict(tr, t_s)
                pose.score = self._score_in_view(tr, pred, cur)
            elif not at_edge:
                tr.edge_motion = None
            fp = _footprint(pose.u, pose.v, pose.phi, tr.length_px, tr.width_px)
            if not self._centre_in_view(pose.u, pose.v, valid):
                log.debug("track %d left the view at frame %d", tr.track_id, frame)
                self._finish(tr)
                continue
            support = self._support(tr, pose, mask, valid if at_edge else None)
            if support < cfg.min_support:      # nothing unlike the background there any more
                pose.score = min(pose.score, 0.0)
            if pose.score < cfg.min_score + 0.1:
                log.debug("track %d frame %d score %.2f phi %.1f", tr.track_id, frame,
                          pose.score, np.degrees(pose.phi))
            if pose.score < cfg.min_score:
                tr.misses += 1
                if tr.misses > cfg.max_misses:
                    log.debug("track %d lost at frame %d (score %.2f)", tr.track_id, frame,
                              pose.score)
                    self._finish(tr)
                continue
            tr.misses = 0
            pose.inside = self._in_view(fp, cur)
            tr.poses.append(pose)
            matched.append((tr, pose))
        m = 2 * self._fit_margin
        for tr, pose in matched:
            if not pose.inside:       # partly out of view: the match may slide, keep it out
                continue
            box = (pose.u, pose.v, pose.phi, tr.length_px + m, tr.width_px + m)
            near = [(p2.u, p2.v, p2.phi, t2.length_px, t2.width_px) for t2, p2 in matched
                    if t2 is not tr and _boxes_overlap(box, (p2.u, p2.v, p2.phi, t2.length_px,
                                                             t2.width_px))]
            self._accumulate(tr, pose, cur, near)
        for tr in self.active:
            if tr.backtrack_pending and len(tr.poses) >= 3:
                tr.backtrack_pending = False
                self._backtrack(tr)

        for b in found:
            owners = self._explained(b)
            if len(owners) == 1:
                self._maybe_regrow(owners[0], b, cur)
            if owners:
                continue
            if not self._vehicle_shaped(b):
                continue
            if not self._whole(b, valid):
                continue                               # entering: start when fully inside
            self._birth(b, cur)
        if self._buf.maxlen:
            self._buf.append(cur)
        # outlines are needed back to the oldest active track's first pose (and the frames a
        # newborn track may be followed back through)
        keep = min([tr.poses[0].frame for tr in self.active if tr.poses]
                   + [self._buf[0].frame if self._buf else frame])
        for f in [f for f in self._outlines if f < keep]:
            del self._outlines[f]

    def close(self) -> list[VehicleTrackPx]:
        for tr in list(self.active):
            self._finish(tr)
        return sorted(self.finished, key=lambda t: t.track_id)

    # ---------------------------------------------------------------------------- pieces
    def match_image(self, img: U8, mask: U8) -> U8:
        """The frame as template matching sees it: the vehicles on a flat, textureless ground.

        The background is known, so what shows of it is replaced by one flat grey ``c`` (the
        background's median colour): a ground pixel is ``I c / B`` (plain ground -> ``c``, a
        cast shadow -> ``k c``, whatever the markings, crossings, kerbs or asphalt texture
        under it). The vehicles are the vehicle mask with each vehicle's convex hull filled
        (pieces less than ``body_gap_m`` apart are one vehicle: a truck's cab and box), since
        a vehicle is convex from above and where its body looks like the ground under it (a
        white box over a white stripe) the mask has a notch; there the image is kept. Outside
        them a pixel is ground as far as its colour ratios to the background are all 1 or all
        ``k`` (within ``ground_ratio_tol``; a ramp to the image over as much again), so a
        body the mask missed stays in the image. Pixels within ``mix_band_px`` of a hull's
        edge are part vehicle, part ground: ``I = f V + (1 - f) s B`` with ``V`` the
        vehicle's colour next to it (its sure inside) and ``s`` the ratio of its sure outside
        (1 ground, ``k`` shadow), solved for the vehicle fraction ``f`` by least squares over
        the channels, and shown as ``f V + (1 - f) s c``. A template then carries only the
        vehicle and its shadow, and cannot be pulled by the ground texture it was cut from,
        nor pinned to a white line or a crossing: with the ground's fine structure only taken
        out and a raw ring kept around the mask, a flat dark body slid by 2-3 px along a
        crossing's stripes and a turning SUV lost its track; with the mask's notches taken
        for ground, trucks stuck to the stripes under their box."""
        mask = _hulls(mask, int(round(self.cfg.body_gap_m / self.cfg.m_per_px)))
        im = img.astype(np.float32) + 1.0
        b = self._bg1
        ratio = im / b
        out = ratio * self._flat
        tol = self.cfg.ground_ratio_tol
        if tol > 0:
            d = _chan_max(np.abs(ratio - 1.0))
            if self.shadow_k is not None:
                dk = _chan_max(np.abs(ratio - self.shadow_k))
                out = np.where((dk < d)[..., None], out / self.shadow_k, out)   # shadow: c
                d = np.minimum(d, dk)
            w = np.clip(2.0 - d / tol, 0.0, 1.0)[..., None]
            out = w * out + (1.0 - w) * im
        k3 = self._band
        inner = cv2.erode(mask, k3) > 0
        outer = cv2.dilate(mask, k3) == 0
        band = ~(inner | outer)
        out[inner] = im[inner]
        if band.any():
            box = (7, 7)
            wi = cv2.blur(inner.astype(np.float32), box)
            wo = cv2.blur(outer.astype(np.float32), box)
            vc = cv2.blur(im * inner[..., None], box)[band] / np.maximum(wi[band], 1e-3)[:, None]
            s = cv2.blur((ratio[..., 0] + ratio[..., 1] + ratio[..., 2]) / 3.0 * outer,
                         box)[band] / np.maximum(wo[band], 1e-3)
            s = np.where(wo[band] > 0.02, s, 1.0)[:, None]
            ib, bb = im[band], b[band]
            d = vc - s * bb
            f = np.clip(((ib - s * bb) * d).sum(axis=1, keepdims=True)
                        / np.maximum((d * d).sum(axis=1, keepdims=True), 1.0), 0.0, 1.0)
            f = np.where((wi[band] > 0.02)[:, None], f, 0.0)   # no inside near: ground
            out[band] = ib + (1.0 - f) * (self._flat - s * bb)
        return np.clip(out - 1.0, 0, 255).astype(np.uint8)

    def _vehicle_shaped(self, b: Blob) -> bool:
        """The blob looks like one whole vehicle from above: not wider or longer than one
        (merged blobs wait until they split), filled like a rectangle, not too short or
        stubby (part of a vehicle) nor a strip (a shadow's edge, half a body)."""
        cfg = self.cfg
        L, W = b.size
        return not (W * cfg.m_per_px > cfg.max_width_m or L * cfg.m_per_px > cfg.max_length_m
                    or b.area_px < cfg.min_fill * L * W
                    or L < cfg.min_aspect * W or L * cfg.m_per_px < cfg.min_length_m
                    or L > cfg.max_aspect * W)

    def _whole(self, b: Blob, valid: U8) -> bool:
        """The blob's box, grown by ``birth_clear_px``, lies inside the image and the valid
        region: a blob that reaches the edge of the view is a vehicle cut by it."""
        cfg = self.cfg
        g = 2 * cfg.birth_clear_px
        fp = _footprint(b.centre[0], b.centre[1], b.phi, b.size[0] + g, b.size[1] + g)
        return self._inside(fp, valid, margin=cfg.border_margin_px)

    @staticmethod
    def _inside(fp: Array, valid: U8, margin: float = 0.0) -> bool:
        """Every corner of the footprint at least ``margin`` px inside the image and valid."""
        h, w = valid.shape
        if np.any(fp[:, 0] < margin) or np.any(fp[:, 0] > w - 1 - margin) \
                or np.any(fp[:, 1] < margin) or np.any(fp[:, 1] > h - 1 - margin):
            return False
        iu = np.clip(np.round(fp[:, 0]).astype(int), 0, w - 1)
        iv = np.clip(np.round(fp[:, 1]).astype(int), 0, h - 1)
        return bool(np.all(valid[iv, iu] > 0))

    def _in_view(self, fp: Array, fr: _Frame) -> bool:
        """The whole footprint is seen by the frame (its outline), else within ``valid``."""
        if fr.outline is None:
            return self._inside(fp, fr.valid)
        return all(cv2.pointPolygonTest(fr.outline, (float(x), float(y)), False) >= 0
                   for x, y in fp)

    @staticmethod
    def _centre_in_view(u: float, v: float, valid: U8) -> bool:
        h, w = valid.shape
        iu, iv = int(round(u)), int(round(v))
        return bool(0 <= iu < w and 0 <= iv < h and valid[iv, iu] > 0)

    def _explained(self, b: Blob) -> list[_Track]:
        """The active tracks whose last box overlaps the blob (with a 10 px tolerance)."""
        return [tr for tr in self.active if _overlaps(tr, b, 10.0)]

    def _maybe_regrow(self, tr: _Track, b: Blob, fr: _Frame) -> None:
        """Restart the template of a track born on part of a vehicle (entering, or a dark
        vehicle before the shadow ratio was known) when its one blob is clearly larger."""
        cfg = self.cfg
        L, W = b.size
        if not (L > cfg.regrow * tr.length_px or W > cfg.regrow * tr.width_px):
            return
        b = self._body_blob(b, fr)                 # the blob less its shadow-like pixels
        if b is None or not self._vehicle_shaped(b):
            return
        L, W = b.size
        if not (L > cfg.regrow * tr.length_px or W > cfg.regrow * tr.width_px):
            return
        if L < 0.95 * tr.length_px or W < 0.95 * tr.width_px:
            return         # not the same vehicle seen larger (a shadow strip, a neighbour)
        if W * cfg.m_per_px > cfg.max_width_m or L * cfg.m_per_px > cfg.max_length_m:
            return
        if any(_overlaps(t2, b, 0.0) for t2 in self.active if t2 is not tr):
            return
        fp = _footprint(b.centre[0], b.centre[1], b.phi, L, W)
        if not self._whole(b, fr.valid):
            return
        phi = b.phi
        last = tr.poses[-1].phi if tr.poses else phi
        if np.cos(phi - last) < 0:
            phi += np.pi
        p = cfg.pad_px
        tr.template = self._smooth(crop(fr.mimg, b.centre, phi,
                                        (int(round(L)) + 2 * p, int(round(W)) + 2 * p)))
        old_size = self._fit_size(tr)
        tr.length_px, tr.width_px = L, W
        tr.prev = None
        frame, t_s = fr.frame, fr.t_s
        pose = TrackPose(frame, t_s, b.centre[0], b.centre[1], phi, 1.0,
                         self._in_view(fp, fr))
        young = len(tr.poses) <= cfg.regrow_young_frames
        ref = None if young else next((q for q in reversed(tr.poses) if q.frame == frame),
                                      None)
        if ref is None:
            tr.poses = tr.poses + [pose] if not young else [pose]
            tr.sum_mask = None     # a young track followed part of the vehicle: start again
            tr.body_stats = None
            tr.n_sum = 0
            self._accumulate(tr, pose, fr)
        else:
            # keep the older poses in the new template's convention: shift them by the new
            # centre's offset from this frame's match, expressed in the vehicle's axes, and
            # carry what was accumulated over them into the new fit crop (this frame's
            # included): a long track keeps its statistics
            co, si = np.cos(ref.phi), np.sin(ref.phi)
            d = np.array([b.centre[0] - ref.u, b.centre[1] - ref.v])
            da, db = d @ [co, si], d @ [-si, co]
            a_old = np.vstack([_affine((ref.u, ref.v), ref.phi, old_size), [0.0, 0.0, 1.0]])
            a_new = np.vstack([_affine(b.centre, phi, self._fit_size(tr)), [0.0, 0.0, 1.0]])
            self._remap_stats(tr, (np.linalg.inv(a_old) @ a_new)[:2])
            for q in tr.poses:
                c2, s2 = np.cos(q.phi), np.sin(q.phi)
                q.u, q.v = q.u + c2 * da - s2 * db, q.v + s2 * da + c2 * db
                q.phi += phi - ref.phi
            tr.poses[-1] = pose
        if young:
            tr.backtrack_pending = True
        log.debug("track %d regrown to %.0fx%.0f px at frame %d", tr.track_id, L, W, frame)

    def _body_blob(self, b: Blob, fr: _Frame) -> Blob | None:
        """The blob without the pixels whose colour ratios to the background are the scene's
        shadow's (:func:`_shadow_cues` candidates, by ratio alone: the vehicle mask keeps the
        cast shadow where the ground under it has no texture to confirm it), or None when
        too little is left. A template regrown from a blob that took in the shadow along a
        dark car carried it, 15 px wider than the car, and the car's pose swung by up to 8
        deg against it."""
        if self.shadow_k is None:
            return b
        x, y, w, h = b.bbox
        g = 2
        H, Wd = fr.mask.shape
        x0, y0, x1, y1 = max(x - g, 0), max(y - g, 0), min(x + w + g, Wd), min(y + h + g, H)
        sub = fr.mask[y0:y1, x0:x1] > 0
        _, _, _, cand = _shadow_cues(fr.img[y0:y1, x0:x1], self.bg[y0:y1, x0:x1], self.cfg,
                                     self.shadow_k)
        body = cv2.morphologyEx((sub & ~cand).astype(np.uint8), cv2.MORPH_OPEN,
                                np.ones((3, 3), np.uint8))
        n, lab, stats, _ = cv2.connectedComponentsWithStats(body, connectivity=8)
        if n < 2:
            return None
        k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        if stats[k, cv2.CC_STAT_AREA] >= b.area_px:
            return b
        found = blobs((lab == k).astype(np.uint8) * 255, self.cfg)
        if not found:
            return None
        c = found[0]
        bx, by, bw, bh = c.bbox
        return Blob((c.centre[0] + x0, c.centre[1] + y0), c.size, c.phi, c.area_px,
                    (bx + x0, by + y0, bw, bh))

    def _remap_stats(self, tr: _Track, m: NDArray[np.float64]) -> None:
        """Resample the track's accumulated mask and statistics into its new fit crop
        (``m``: new crop px -> old crop px); pixels the old crop did not cover are unseen."""
        size = self._fit_size(tr)
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP

        def warp(a: NDArray[np.floating]) -> NDArray[np.floating]:
            return cv2.warpAffine(a, m, size, flags=flags, borderMode=cv2.BORDER_CONSTANT,
                                  borderValue=0.0)
        if tr.sum_mask is not None:
            tr.sum_mask = warp(tr.sum_mask.astype(np.float32))
        if tr.body_stats is not None:
            tr.body_stats = np.stack([warp(c) for c in tr.body_stats])

    def _birth(self, b: Blob, fr: _Frame) -> None:
        L, W = b.size
        p = self.cfg.pad_px
        size = (int(round(L)) + 2 * p, int(round(W)) + 2 * p)
        tpl = self._smooth(crop(fr.mimg, b.centre, b.phi, size))
        tr = _Track(self._next_id, tpl, L, W)
        self._next_id += 1
        fp = _footprint(b.centre[0], b.centre[1], b.phi, L, W)
        pose = TrackPose(fr.frame, fr.t_s, b.centre[0], b.centre[1], b.phi, 1.0,
                         self._in_view(fp, fr))
        tr.poses.append(pose)
        self._accumulate(tr, pose, fr)
        self.active.append(tr)

    def _backtrack(self, tr: _Track) -> None:
        """Follow a newborn track backwards through the recent frames (the vehicle was in view
        before its blob first qualified: entering the frame, merged, or partly masked), while
        the template still matches, the vehicle mask supports it, no other track is there and
        the vehicle, moved back by its velocity, was wholly in view. Done once the track has
        three poses: at birth it has no velocity, and a template matched where the vehicle was
        still entering the view slides back inside it and sticks there (poses up to 1.6 m
        behind, a speed 2.5 m/s off at the track's start)."""
        cfg = self.cfg
        keep = tr.prev                 # frame pairs backwards; the forward pass goes on after
        for fr in reversed(self._buf):
            p0 = tr.poses[0]
            if fr.frame >= p0.frame:
                continue
            if p0.t_s - fr.t_s > cfg.backtrack_s or not self._centre_in_view(p0.u, p0.v,
                                                                                fr.valid):
                break
            if len(tr.poses) >= 2:
                p1 = tr.poses[1]
                k = (p0.frame - fr.frame) / max(p1.frame - p0.frame, 1)
                dphi = angle_diff(p0.phi, p1.phi)
                pred = (p0.u + (p0.u - p1.u) * k, p0.v + (p0.v - p1.v) * k, p0.phi + dphi * k)
                r = cfg.search_px
            else:
                pred = (p0.u, p0.v, p0.phi)
                r = max(cfg.search_px, min(int(np.ceil(cfg.max_speed_mps * (p0.t_s - fr.t_s)
                                                       / cfg.m_per_px)), 80))
            if len(tr.poses) >= 2 and not self._in_view(
                    _footprint(*pred, tr.length_px, tr.width_px), fr):
                break                                  # entering the view: it was partly out
            pose, _ = self._match(tr, fr.mimg, fr.frame, fr.t_s, pred, r)
            # only where the whole vehicle is seen: a template half outside the view slides
            pose.inside = self._in_view(_footprint(pose.u, pose.v, pose.phi, tr.length_px,
                                                   tr.width_px), fr)
            if pose.score < cfg.min_score or not pose.inside \
                    or self._support(tr, pose, fr.mask) < cfg.min_support \
                    or self._taken(tr, pose):
                break
            tr.poses.insert(0, pose)
            self._accumulate(tr, pose, fr)
        tr.prev = keep
        if tr.poses[0].frame != tr.poses[-1].frame:
            log.debug("track %d followed back to frame %d", tr.track_id, tr.poses[0].frame)

    def _taken(self, tr: _Track, pose: TrackPose) -> bool:
        """Another track's box at this frame overlaps this pose's box."""
        box = (pose.u, pose.v, pose.phi, tr.length_px, tr.width_px)
        others: list[tuple[list[TrackPose], float, float]] = \
            [(t.poses, t.length_px, t.width_px) for t in self.active if t is not tr]
        others += [(t.poses, t.length_px, t.width_px) for t in self.finished[-30:]]
        for poses, L, W in others:
            for q in reversed(poses):
                if q.frame < pose.frame:
                    break
                if q.frame == pose.frame and _boxes_overlap(box, (q.u, q.v, q.phi, L, W)):
                    return True
        return False

    def _support(self, tr: _Track, pose: TrackPose, mask: U8, valid: U8 | None = None
                 ) -> float:
        """Fraction of the track's box that this frame's vehicle mask covers (of its part
        within ``valid`` when given)."""
        size = (max(int(round(tr.length_px * 0.8)), 3), max(int(round(tr.width_px * 0.8)), 3))
        m = crop(mask, (pose.u, pose.v), pose.phi, size)
        if valid is None:
            return float(m.mean()) / 255.0
        seen = crop(valid, (pose.u, pose.v), pose.phi, size) > 127
        return float(m[seen].mean()) / 255.0 if seen.any() else 0.0

    def _edge_predict(self, tr: _Track, t_s: float) -> tuple[float, float, float]:
        """The pose of a track partly out of view: its last pose moved on by the motion it
        had over its last ``edge_motion_s`` wholly in view (a least-squares line in time;
        two frames' difference, extrapolated over many frames, let a standing vehicle's
        track wander off it)."""
        if tr.edge_motion is None:
            end = tr.poses[-1].t_s
            q = [p for p in tr.poses if p.inside and end - p.t_s <= self.cfg.edge_motion_s]
            if len(q) >= 3:
                t = np.array([p.t_s for p in q])
                a = np.c_[[p.u for p in q], [p.v for p in q],
                          np.unwrap([p.phi for p in q])]
                vel = np.polyfit(t - t[-1], a, 1)[0]
            else:
                p, o = tr.poses[-1], tr.poses[-3]
                dt = max(p.t_s - o.t_s, 1e-6)
                vel = np.array([(p.u - o.u) / dt, (p.v - o.v) / dt,
                                angle_diff(p.phi, o.phi) / dt])
            tr.edge_motion = vel
        p = tr.poses[-1]
        dt = t_s - p.t_s
        return (p.u + tr.edge_motion[0] * dt, p.v + tr.edge_motion[1] * dt,
                p.phi + tr.edge_motion[2] * dt)

    def _score_in_view(self, tr: _Track, pose: tuple[float, float, float], fr: _Frame
                       ) -> float:
        """Normalised cross-correlation (``TM_CCOEFF_NORMED``) of the track's template with
        the frame at ``pose``, over the template's pixels that the frame's valid region
        covers."""
        th, tw = tr.template.shape[:2]
        c = (pose[0], pose[1])
        seen = crop(fr.valid, c, pose[2], (tw, th)) > 127
        if seen.sum() < 0.25 * seen.size:
            return 0.0
        a = self._smooth(crop(fr.mimg, c, pose[2], (tw, th)))[seen].astype(np.float64)
        b = tr.template[seen].astype(np.float64)
        a -= a.mean(axis=0)
        b -= b.mean(axis=0)
        den = np.sqrt((a * a).sum() * (b * b).sum())
        return float((a * b).sum() / den) if den > 0 else 0.0

    def _smooth(self, img: U8) -> U8:
        """Sensor noise off flat vehicle bodies before correlation (edges carry the match)."""
        sg = self.cfg.match_blur_sigma
        return cv2.GaussianBlur(img, (0, 0), sg) if sg > 0 else img

    def _predict(self, tr: _Track) -> tuple[float, float, float]:
        p = tr.poses[-1]
        if len(tr.poses) < 3:
            return p.u, p.v, p.phi
        q = tr.poses[-3]
        k = (p.frame - q.frame) or 1
        gap = 1 + tr.misses
        du, dv = (p.u - q.u) / k * gap, (p.v - q.v) / k * gap
        dphi = angle_diff(p.phi, q.phi) / k * gap
        return p.u + du, p.v + dv, p.phi + dphi

    def _match(self, tr: _Track, img: U8, frame: int, t_s: float,
               pred: tuple[float, float, float] | None = None, r: int | None = None,
               view: U8 | None = None) -> tuple[TrackPose, float]:
        """The best pose over the search window and the yaw fan around ``pred``, and the
        fraction of the template matched: with ``view`` (the frame's valid region) given,
        where the search window reaches beyond it, only the template's pixels that lie
        within it at every offset of the window are compared (masked ``TM_CCOEFF_NORMED``);
        below ``edge_min_seen`` of them the pose is not matched (fraction returned only)."""
        cfg = self.cfg
        u, v, phi = pred if pred is not None else self._predict(tr)
        if r is None:
            r = cfg.search_px * (1 + min(tr.misses, 3))
            if len(tr.poses) < 3:      # no velocity yet: search as far as a vehicle can go
                dt = max(t_s - tr.poses[-1].t_s, 1e-3)
                r = max(r, min(int(np.ceil(cfg.max_speed_mps * dt / cfg.m_per_px)), 80))
        th, tw = tr.template.shape[:2]
        size = (tw + 2 * r, th + 2 * r)
        step = np.radians(cfg.yaw_step_deg)
        # the fan of yaw offsets grows towards its best end while the peak sits there, up to
        # what the vehicle can turn since its last pose (a track born in a turn has no yaw
        # rate to predict with yet)
        dt = abs(t_s - tr.poses[-1].t_s) if tr.poses else 0.0
        reach = max(cfg.yaw_steps, int(np.ceil(np.radians(cfg.max_yaw_rate_dps) * dt / step)))
        ks = list(range(-cfg.yaw_steps, cfg.yaw_steps + 1))
        evals: dict[int, tuple[float, tuple[int, int], NDArray[np.float32]]] = {}
        seen = 1.0
        if view is not None and crop(view, (u, v), phi, size).min() <= 127:
            # the search window reaches beyond the view: a template pixel counts when the
            # window pixel under it is seen at every offset (and at the fan's widest yaw)
            grow = int(np.ceil(0.5 * np.hypot(tw, th) * np.sin(reach * step))) + 1
            k = 2 * (r + grow) + 1
            win = crop(view, (u, v), phi, (tw + 2 * (r + grow), th + 2 * (r + grow))) > 127
            tmask = cv2.erode(win.astype(np.uint8), np.ones((k, k), np.uint8),
                              anchor=(0, 0), borderType=cv2.BORDER_CONSTANT,
                              borderValue=0)[:th, :tw]
            seen = float(tmask.mean())
            if seen < cfg.edge_min_seen:
                return TrackPose(frame, t_s, u, v, phi, 0.0, False), seen
        while True:
            for j in ks:
                if j not in evals:
                    s = self._smooth(crop(img, (u, v), phi + j * step, size))
                    res = cv2.matchTemplate(s, tr.template, cv2.TM_CCOEFF_NORMED) \
                        if seen == 1.0 else \
                        np.nan_to_num(cv2.matchTemplate(s, tr.template, cv2.TM_CCOEFF_NORMED,
                                                        mask=tmask), nan=-1.0, posinf=-1.0,
                                      neginf=-1.0)
                    _, mx, _, loc = cv2.minMaxLoc(res)
                    evals[j] = (mx, loc, res)
            jb = max(evals, key=lambda j: evals[j][0])
            lo, hi = min(evals), max(evals)
            if jb == hi and hi < reach:
                ks = list(range(hi + 1, min(hi + cfg.yaw_steps, reach) + 1))
            elif jb == lo and lo > -reach:
                ks = list(range(max(lo - cfg.yaw_steps, -reach), lo))
            else:
                break
        order = sorted(evals)
        offs = np.array(order, float) * step
        best = [evals[j] for j in order]
        scores = np.array([b[0] for b in best])
        k = int(np.argmax(scores))
        mx, (x, y), res = best[k]
        dx = _parabola(res[y, x - 1], res[y, x], res[y, x + 1]) if 0 < x < res.shape[1] - 1 \
            else 0.0
        dy = _parabola(res[y - 1, x], res[y, x], res[y + 1, x]) if 0 < y < res.shape[0] - 1 \
            else 0.0
        dk = _parabola(scores[k - 1], scores[k], scores[k + 1]) if 0 < k < len(scores) - 1 \
            else 0.0
        phi_b = phi + offs[k]
        a, b = x + dx - r, y + dy - r            # template offset in the crop axes
        co, si = np.cos(phi_b), np.sin(phi_b)
        cu, cv_ = u + co * a - si * b, v + si * a + co * b
        return TrackPose(frame, t_s, float(cu), float(cv_), float(phi_b + dk * step),
                         float(mx), False), seen

    def _fit_size(self, tr: _Track) -> tuple[int, int]:
        m = self._fit_margin
        return (int(round(tr.length_px)) + 2 * m, int(round(tr.width_px)) + 2 * m)

    def _accumulate(self, tr: _Track, pose: TrackPose, fr: _Frame,
                    others: list[tuple[float, float, float, float, float]] | None = None
                    ) -> None:
        """Add this frame around the track, aligned to its pose: the vehicle mask, and the
        statistics of the image against the background under it, per pixel of the vehicle's
        frame (see :meth:`_body_map`), except where the view ends or where ``others`` (the
        boxes u, v, phi, length, width of other vehicles in this frame) are."""
        size = self._fit_size(tr)
        c = (pose.u, pose.v)
        m = crop(fr.mask, c, pose.phi, size).astype(np.float32)
        if tr.sum_mask is None:
            tr.sum_mask = m
        else:
            tr.sum_mask += m
        tr.n_sum += 1
        w = (crop(fr.valid, c, pose.phi, size) > 127).astype(np.float64)
        if others:
            A = _affine(c, pose.phi, size)         # crop -> reference: invert for the boxes
            Rt, t0 = A[:, :2].T, A[:, 2]
            for u2, v2, ph2, L2, W2 in others:
                q = (_footprint(u2, v2, ph2, L2 + 6, W2 + 6) - t0) @ Rt.T
                cv2.fillConvexPoly(w, np.round(q * 16).astype(np.int32), 0.0, cv2.LINE_8, 4)
        i = crop(fr.grey, c, pose.phi, size).astype(np.float64)
        b = crop(self._bg_grey, c, pose.phi, size).astype(np.float64)
        ic = crop(fr.img, c, pose.phi, size).astype(np.float64)
        bc = crop(self.bg, c, pose.phi, size).astype(np.float64)
        # frame-to-frame changes, not raw values: a slow drift of the body's own brightness
        # (it turns in the sun) would correlate by chance with a slow drift of the ground
        if tr.prev is not None and abs(tr.prev[0] - fr.frame) <= 3:
            pw = w * tr.prev[3]
            di, db = i - tr.prev[1], b - tr.prev[2]
            pair = np.stack([pw, pw * di * db, pw * db * db, pw * di * di])
        else:
            pair = np.zeros((4,) + w.shape)
        tr.prev = (fr.frame, i, b, w)
        st = np.concatenate([w[None], pair, np.moveaxis(ic * w[..., None], 2, 0),
                             np.moveaxis(bc * w[..., None], 2, 0)])
        if tr.body_stats is None:
            tr.body_stats = st
        else:
            tr.body_stats += st

    def _body_map(self, tr: _Track, mean_mask: NDArray[np.float32]) -> U8:
        """255 on the vehicle's body in its own (track-aligned) frame.

        Where the background under a pixel of the vehicle's frame varied over the track (the
        vehicle moved over textured ground), the regression slope of the image's frame-to-
        frame changes on the background's decides, pixel by pixel and without any window
        straddling an edge: ~1 on the ground, ~k under a cast shadow (the ground's texture
        darkened by one ratio), ~0 on the body (it moves with the frame: the ground under it
        does not show through).
        Where the ground under it did not vary (plain asphalt, paint), the mean colour ratios
        to it do: all ~1 ground, all ~k shadow, else body; where the pixel was seen in too few
        frames, the mean per-frame mask.
        """
        cfg = self.cfg
        level = 255 * cfg.fit_mask_level
        by_mask = mean_mask > level
        st = tr.body_stats
        if st is None:
            return by_mask.astype(np.uint8) * 255
        n = np.maximum(st[0], 1.0)
        npair = np.maximum(st[1], 1.0)
        var_db = st[3] / npair               # mean square change of the ground per frame
        seen = st[0] >= cfg.body_min_frames
        det = seen & (st[1] >= cfg.body_min_frames) & (var_db > cfg.body_min_bg_std ** 2)
        slope = st[2] / np.where(det, st[3], 1.0)
        k = min(self.shadow_k if self.shadow_k is not None else 0.5, 1.0)
        # ground that did not vary under the pixel: the mean colour ratios to it, all ~1 on
        # the ground, all ~k under a shadow (one darkening on every channel), else the body
        ratio = (st[5:8] / n + 1.0) / (st[8:11] / n + 1.0)
        tol = cfg.body_ratio_tol
        flat = (np.abs(ratio - 1.0).max(axis=0) > tol) & (np.abs(ratio - k).max(axis=0) > tol)
        body = np.where(det, slope < 0.5 * k, np.where(seen, flat, by_mask))
        return body.astype(np.uint8) * 255

    def _body_fraction(self, tr: _Track, comp: U8) -> NDArray[np.float32]:
        """The body's fraction of each pixel of the vehicle's frame: 1 on ``comp`` (the body
        map's vehicle) more than ``2`` px inside its edge, 0 more than 1 px outside it, and in
        the band between the pixels' unmixed vehicle fraction ``f``, so that the rectangle's
        sides lie where ``f`` crosses 0.5 (:func:`_rect_edges`), not at the last pixel the
        body map counts whole. Where the ground under a pixel varied over the track (moving),
        its slope on it is ``(1 - f) s``, with ``s`` the mean slope of the sure outside next
        to it (1 ground, ~k shadow); where it did not (standing), its mean colour ratios to
        the ground are ``f V + (1 - f) s`` with ``V`` the mean ratios of the sure inside next
        to it and ``s`` those of the sure outside, solved for ``f`` by least squares over the
        channels (the match image's band, :meth:`match_image`). The body map's per-pixel tests
        count a pixel body once its colour differs from the ground's by a few per cent, which
        a pixel a tenth covered by a strongly coloured body does (and the video's half-
        resolution chroma spreads a colour edge by a pixel): a standing red car's rectangle
        came out 2.9 px (0.14 m) wider than the car; the slope test (``< k / 2``) counted a
        pixel body only from ``f`` ~0.76 on the sunny side, a moving car's 0.5-1 px narrow."""
        cfg = self.cfg
        cov = (comp > 0).astype(np.float32)
        st = tr.body_stats
        if st is None:
            return cov
        inner = cv2.erode(comp, np.ones((5, 5), np.uint8)) > 0
        near = cv2.dilate(comp, np.ones((3, 3), np.uint8)) > 0
        band = near & ~inner
        outer = ~near
        n = np.maximum(st[0], 1.0)
        npair = np.maximum(st[1], 1.0)
        seen = st[0] >= cfg.body_min_frames
        det = seen & (st[1] >= cfg.body_min_frames) & (st[3] / npair > cfg.body_min_bg_std ** 2)
        box = (7, 7)

        def local_mean(a: NDArray[np.float64], sel: NDArray[np.bool_]
                       ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
            w = cv2.blur(sel.astype(np.float32), box)
            m = cv2.blur(np.where(sel, a, 0.0).astype(np.float32), box)
            return m / np.maximum(w, 1e-3), w
        f = cov.copy()
        # moving: the slope of the pixel's changes on the ground's, against the outside's
        slope = (st[2] / np.where(det, st[3], 1.0)).astype(np.float32)
        s_sl, w_sl = local_mean(slope, outer & det)
        use = band & det & (w_sl > 0.02) & (s_sl > 0.2)
        f[use] = np.clip(1.0 - slope[use] / s_sl[use], 0.0, 1.0)
        # standing: the mean colour ratios, unmixed between the inside's and the outside's
        ratio = (st[5:8] / n + 1.0) / (st[8:11] / n + 1.0)
        flat = band & seen & ~det
        s_r, w_o = local_mean(ratio.mean(axis=0), outer & seen & ~det)
        vr = np.stack([local_mean(ratio[c], inner & seen)[0] for c in range(3)])
        w_i = cv2.blur((inner & seen).astype(np.float32), box)
        d = vr - s_r[None]
        dd = (d * d).sum(axis=0)
        fr = ((ratio - s_r[None]) * d).sum(axis=0) / np.maximum(dd, 1e-9)
        use = flat & (w_o > 0.02) & (w_i > 0.02) & (dd > cfg.body_ratio_tol ** 2)
        f[use] = np.clip(fr[use], 0.0, 1.0)
        f[inner] = 1.0
        f[outer] = 0.0
        return f

    def _finish(self, tr: _Track) -> None:
        self.active.remove(tr)
        if len(tr.poses) < 3 or tr.sum_mask is None:
            return
        mean_mask = tr.sum_mask / tr.n_sum
        fg = self._body_map(tr, mean_mask)
        # close first: a one-pixel crack of ground-like pixels across the body (a window's
        # edge whose colour ratio happens to equal the shadows') must not split it in two
        fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        da = db = dphi = 0.0
        length, width = tr.length_px, tr.width_px
        n, lab, stats, cents = cv2.connectedComponentsWithStats(fg, connectivity=8)
        if n > 1:
            h, w = fg.shape
            k = 1 + int(np.argmin([np.hypot(*(cents[j] - [(w - 1) / 2, (h - 1) / 2]))
                                   for j in range(1, n)]))
            # with it, the pieces that lie within the tracked box (a truck's box and cab,
            # parted where the ground shows between them); a shadow lies mostly outside
            box = np.zeros_like(fg)
            hl, hw = tr.length_px / 2 + 3, tr.width_px / 2 + 3
            box[max(int((h - 1) / 2 - hw), 0):int((h - 1) / 2 + hw) + 1,
                max(int((w - 1) / 2 - hl), 0):int((w - 1) / 2 + hl) + 1] = 1
            inside = np.bincount(lab.ravel(), weights=box.ravel().astype(np.float64),
                                 minlength=n) / np.maximum(stats[:, cv2.CC_STAT_AREA], 1)
            keep = inside >= 0.8
            keep[0], keep[k] = False, True
            comp = keep[lab].astype(np.uint8) * 255
            ys, xs = np.nonzero(comp)
            pts = np.c_[xs, ys].astype(np.float32)
            (cx, cy), (ra, rb), ang = cv2.minAreaRect(pts)
            if ra < rb:
                ra, rb, ang = rb, ra, ang + 90.0
            ang = (ang + 90.0) % 180.0 - 90.0             # long axis near the crop's +u
            if abs(ang) < 15 and ra > 0.5 * tr.length_px:
                phi_fit = float(np.radians(ang))
                fit = _rect_edges(self._body_fraction(tr, comp), (cx, cy), phi_fit, ra, rb,
                                  int(round(self.cfg.body_gap_m / self.cfg.m_per_px)))
                if fit is not None:
                    (cx, cy), ra, rb, phi_fit = fit
                else:
                    ra, rb = ra + 1.0, rb + 1.0
                length, width = float(ra), float(rb)
                da, db, dphi = cx - (w - 1) / 2, cy - (h - 1) / 2, phi_fit
            log.debug("track %d fit: %.1fx%.1f px -> %.1fx%.1f px, offset (%.2f, %.2f) px, "
                      "%.2f deg", tr.track_id, tr.length_px, tr.width_px, length, width, da, db,
                      np.degrees(dphi))
        poses = []
        for p in tr.poses:
            co, si = np.cos(p.phi), np.sin(p.phi)
            q = TrackPose(p.frame, p.t_s, p.u + co * da - si * db, p.v + si * da + co * db,
                          p.phi + dphi, p.score, p.inside)
            # in view: the fitted rectangle, not the tracking box (the blob's size: a pixel or
            # two longer and wider than the car, or a truck's front part before the template
            # was regrown), lies within the frame's border; where the frame's border is not
            # known, the tracking flag stays
            ol = self._outlines.get(p.frame)
            if ol is not None:
                q.inside = all(cv2.pointPolygonTest(ol, (float(x), float(y)), False) >= 0
                               for x, y in _footprint(q.u, q.v, q.phi, length, width))
            poses.append(q)
        # heading by the motion along the vehicle's axis: a net ``resolve_motion_px`` (0.5 m
        # at 5 cm/px, some 20 times the centres' error) is motion, not jitter; a car that
        # rolled 1.6 m up to a queue and stood there for the rest of the footage used to be
        # left unresolved (2 m needed)
        uv = np.array([[p.u, p.v] for p in poses])
        mov = np.diff(uv, axis=0)
        fwd = float((np.array([np.cos(p.phi) for p in poses[1:]]) * mov[:, 0]
                     + np.array([np.sin(p.phi) for p in poses[1:]]) * mov[:, 1]).sum()) \
            if len(poses) > 1 else 0.0
        resolved = abs(fwd) >= self.cfg.resolve_motion_px
        if resolved and fwd < 0:
            for p in poses:
                p.phi += np.pi
        for p in poses:
            p.phi = wrap_angle(p.phi)
        self.finished.append(VehicleTrackPx(tr.track_id, poses, length, width, resolved))


def _chan_max(a: NDArray[np.float32]) -> NDArray[np.float32]:
    """The largest of an image's three channels (``a.max(axis=2)``, several times faster)."""
    return np.maximum(np.maximum(a[..., 0], a[..., 1]), a[..., 2])


def _hulls(mask: U8, gap_px: int = 0) -> U8:
    """The mask with each vehicle's convex hull filled; pieces less than ``gap_px`` apart are
    one vehicle."""
    cnts, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = mask.copy()
    if not cnts:
        return out
    if gap_px > 0:
        r = (gap_px + 1) // 2
        near = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE,
                                                          (2 * r + 1, 2 * r + 1)))
        _, lab = cv2.connectedComponents(near, connectivity=8)
        groups: dict[int, list] = {}
        for c in cnts:
            x, y = c[0, 0]
            groups.setdefault(int(lab[y, x]), []).append(c)
        cnts = [np.vstack(g) for g in groups.values()]
    for c in cnts:
        cv2.fillConvexPoly(out, cv2.convexHull(c), 255)
    return out


def _edges(profile: NDArray[np.float64], gap: int = 0) -> tuple[float, float] | None:
    """The 0.5 crossings of a coverage profile either side of its middle (linear
    interpolation between pixel centres: a binary run of pixels i0..i1 gives i0 - 0.5 and
    i1 + 0.5), or None when the middle is not covered. A dip of at most ``gap`` px with
    coverage again beyond it is inside the body (where a truck's cab meets its box the ground
    shows through)."""
    c = (len(profile) - 1) // 2
    if profile[c] < 0.5:
        return None
    on = profile >= 0.5
    hi = c
    while hi + 1 < len(profile) and (on[hi + 1] or on[hi + 2:hi + 2 + gap].any()):
        hi += 1
    lo = c
    while lo > 0 and (on[lo - 1] or on[max(lo - 1 - gap, 0):lo - 1].any()):
        lo -= 1
    while not on[hi]:
        hi -= 1
    while not on[lo]:
        lo += 1
    if hi + 1 >= len(profile) or lo == 0:
        return None
    fh = hi + (profile[hi] - 0.5) / max(profile[hi] - profile[hi + 1], 1e-9)
    fl = lo - (profile[lo] - 0.5) / max(profile[lo] - profile[lo - 1], 1e-9)
    return float(fl), float(fh)


def _rect_edges(comp: NDArray[np.floating], c: tuple[float, float], phi: float, ra: float,
                rb: float, gap_px: int = 0
                ) -> tuple[tuple[float, float], float, float, float] | None:
    """Sub-pixel rectangle of a body's coverage (each pixel's body fraction, 0..1; a binary
    mask as 0 / 1) around its minimum-area rectangle (centre ``c``, long axis at ``phi``):
    the coverage resampled into the rectangle's axes, and each pair of sides from where the
    mean coverage across the middle half of the other axis drops below 0.5 (robust to a
    ragged pixel or a notch: the minimum-area rectangle is not)."""
    pad = 8
    sw, sh = int(np.ceil(ra)) + 2 * pad + 1, int(np.ceil(rb)) + 2 * pad + 1
    cov = comp.astype(np.float32)
    rect = crop(cov, c, phi, (sw, sh))
    dphi = _long_side_angle(rect, ra)
    if dphi is not None and abs(dphi) < np.radians(5.0):
        phi += dphi
        rect = crop(cov, c, phi, (sw, sh))
    ya, yb = int(round((sh - 1) / 2 - rb / 4)), int(round((sh - 1) / 2 + rb / 4)) + 1
    xa, xb = int(round((sw - 1) / 2 - ra / 4)), int(round((sw - 1) / 2 + ra / 4)) + 1
    ea = _edges(rect[ya:yb].mean(axis=0).astype(np.float64), gap_px)
    eb = _edges(rect[:, xa:xb].mean(axis=1).astype(np.float64))
    if ea is None or eb is None:
        return None
    oa = 0.5 * (ea[0] + ea[1]) - (sw - 1) / 2
    ob = 0.5 * (eb[0] + eb[1]) - (sh - 1) / 2
    co, si = np.cos(phi), np.sin(phi)
    return (c[0] + co * oa - si * ob, c[1] + si * oa + co * ob), ea[1] - ea[0], eb[1] - eb[0], \
        phi


def _long_side_angle(rect: NDArray[np.float32], ra: float) -> float | None:
    """The residual angle of a rectified body mask from its two long sides: per column of
    the middle 70 % of the length, the sub-pixel edge rows, a straight line through each
    side (refit without outliers), the two slopes weighted by how straight each side is (a
    side ragged by a shadow counts less). None when a side cannot be found."""
    sh, sw = rect.shape
    xs = np.arange(int(round((sw - 1) / 2 - 0.35 * ra)), int(round((sw - 1) / 2 + 0.35 * ra)) + 1)
    tops, bots, cols = [], [], []
    for x in xs:
        e = _edges(rect[:, x].astype(np.float64))
        if e is not None:
            tops.append(e[0])
            bots.append(e[1])
            cols.append(float(x))
    if len(cols) < 10:
        return None
    x = np.array(cols)
    fits = []
    for y in (np.array(tops), np.array(bots)):
        a, b = np.polyfit(x, y, 1)
        ok = np.abs(y - (a * x + b)) < 1.5
        if ok.sum() < 10:
            return None
        a, b = np.polyfit(x[ok], y[ok], 1)
        r = y[ok] - (a * x[ok] + b)
        fits.append((a, 1.0 / (float(np.mean(r ** 2)) + 0.05) * ok.mean()))
    slope = sum(a * w for a, w in fits) / sum(w for _, w in fits)
    return float(np.arctan(slope))
