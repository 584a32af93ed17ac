"""Registration of every UAV frame to one reference frame (never chained frame to frame).

Per frame, against the reference (the chosen reference frame, or its background image once the
background is known), never against the previous frame:

1. **Initial estimate**: the previous frame's reference-registered ``H`` (a guess only), or,
   when that fails or for the first frame, ORB features of the frame (at ``feature_scale``)
   matched to the reference's (Hamming, Lowe ratio test) and a robust homography by MAGSAC++
   (``cv2.USAC_MAGSAC``); moving vehicles are outliers.
2. **Sub-pixel refinement** ("ECC or equivalent"): ``n_points`` well-spread corners of the static
   reference (Shi-Tomasi, vehicles masked out) are located in the frame by pyramidal Lucas-Kanade
   started at the initial estimate (``cv2.calcOpticalFlowPyrLK``), a robust homography rejects
   points covered by vehicles (RANSAC, ``refine_threshold_px``), and the final ``H`` is the
   least-squares fit on the inliers.

The result is ``H`` (reference px -> frame px), the number of inlier points and their RMS
residual under ``H`` in frame pixels (the per-frame stabilisation residual). A frame with too
few inliers or a residual above ``max_residual_px`` is **flagged** (``ok=False``, with the reason):
its ``H`` is the best estimate, but `uav_extract` skips flagged frames and counts them.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from ...errors import ConfigError
from ...geometry import apply_homography

__all__ = ["StabiliseConfig", "Registration", "Stabiliser", "to_gray"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class StabiliseConfig:
    feature_scale: float = 0.5
    n_features: int = 5000
    ratio: float = 0.8
    magsac_threshold_px: float = 1.5          # at feature scale
    n_points: int = 600
    point_spacing_px: int = 40
    lk_window_px: int = 21
    lk_levels: int = 3
    refine_threshold_px: float = 0.8
    min_inliers: int = 40
    max_residual_px: float = 0.8

    def __post_init__(self) -> None:
        if not 0.1 <= self.feature_scale <= 1:
            raise ConfigError(f"StabiliseConfig: feature_scale {self.feature_scale!r} must be "
                              "in [0.1, 1]")


@dataclass(frozen=True)
class Registration:
    H: Array                 # reference px -> frame px (3x3, H[2,2] = 1)
    n_inliers: int
    residual_px: float       # RMS of the refinement inliers under H, frame px
    ok: bool
    reason: str = ""
    used_features: bool = False


def to_gray(img: NDArray[np.uint8]) -> NDArray[np.uint8]:
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def _scale(H: Array, s: float) -> Array:
    S = np.diag([s, s, 1.0])
    out = S @ H @ np.linalg.inv(S)
    return out / out[2, 2]


class Stabiliser:
    """Registers frames to ``reference`` (BGR or gray, the reference frame itself)."""

    def __init__(self, reference: NDArray[np.uint8], cfg: StabiliseConfig | None = None) -> None:
        self.cfg = cfg or StabiliseConfig()
        self.ref_gray = to_gray(reference)
        self.size = (self.ref_gray.shape[1], self.ref_gray.shape[0])
        self.orb = cv2.ORB_create(self.cfg.n_features, fastThreshold=7)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self._ref_small = self._small(self.ref_gray, self.cfg.feature_scale)
        self.set_static_mask(None)
        self.target = self.ref_gray
        self.target_mask: NDArray[np.uint8] | None = None

    @staticmethod
    def _small(g: NDArray[np.uint8], s: float) -> NDArray[np.uint8]:
        if s == 1.0:
            return g
        return cv2.resize(g, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)

    def set_static_mask(self, mask: NDArray[np.uint8] | None) -> None:
        """Reference keypoints only where ``mask`` (reference px, 255 = static scene)."""
        m = None if mask is None else self._small(mask, self.cfg.feature_scale)
        kp, des = self.orb.detectAndCompute(self._ref_small, m)
        if des is None or len(kp) < 8:
            raise ConfigError(f"the reference frame has only {len(kp)} usable features; it "
                              "needs a textured static scene")
        self._ref_kp = np.array([k.pt for k in kp], np.float32)
        self._ref_des = des

    def set_target(self, background: NDArray[np.uint8], mask: NDArray[np.uint8] | None) -> None:
        """Refinement target: the static scene in reference px (background image) and where it
        is valid and free of vehicles (``mask`` 255); picks the refinement corners there."""
        self.target = to_gray(background)
        self.target_mask = mask
        pts = cv2.goodFeaturesToTrack(self.target, self.cfg.n_points, 0.01,
                                      self.cfg.point_spacing_px, mask=mask, blockSize=7)
        if pts is None or len(pts) < self.cfg.min_inliers:
            raise ConfigError(f"the background has only {0 if pts is None else len(pts)} corners "
                              f"to register against (need >= {self.cfg.min_inliers})")
        self._pts = pts.reshape(-1, 2).astype(np.float32)

    def features(self, gray: NDArray[np.uint8]) -> Array | None:
        """Robust H (reference px -> frame px, full resolution) from ORB features, or None."""
        s = self.cfg.feature_scale
        kp, des = self.orb.detectAndCompute(self._small(gray, s), None)
        if des is None or len(kp) < 8:
            return None
        knn = self.matcher.knnMatch(self._ref_des, des, k=2)
        pairs = [(k[0].queryIdx, k[0].trainIdx) for k in knn
                 if len(k) == 2 and k[0].distance < self.cfg.ratio * k[1].distance]
        if len(pairs) < 8:
            return None
        q, t = np.array(pairs).T
        src = self._ref_kp[q] / s
        dst = np.array([kp[i].pt for i in t], np.float32) / s
        H, inl = cv2.findHomography(src, dst, cv2.USAC_MAGSAC,
                                    self.cfg.magsac_threshold_px / s, maxIters=5000,
                                    confidence=0.9999)
        if H is None or int(inl.sum()) < self.cfg.min_inliers:
            return None
        return H / H[2, 2]

    def refine(self, gray: NDArray[np.uint8], H0: Array) -> tuple[Array, int, float]:
        """Sub-pixel H from Lucas-Kanade on the static corners, started at ``H0``."""
        p = np.c_[self._pts, np.ones(len(self._pts))] @ H0.T
        pred = (p[:, :2] / p[:, 2:]).astype(np.float32)
        w = self.cfg.lk_window_px
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(
            self.target, gray, self._pts.copy(), pred.copy(), winSize=(w, w),
            maxLevel=self.cfg.lk_levels, flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
            criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.005))
        ok = st.ravel().astype(bool) & np.all(np.isfinite(nxt), axis=1)
        h, wd = gray.shape
        ok &= (nxt[:, 0] > w) & (nxt[:, 0] < wd - w) & (nxt[:, 1] > w) & (nxt[:, 1] < h - w)
        src, dst = self._pts[ok], nxt[ok]
        if len(src) < self.cfg.min_inliers:
            return H0, len(src), float("nan")
        H, inl = cv2.findHomography(src, dst, cv2.RANSAC, self.cfg.refine_threshold_px,
                                    maxIters=2000, confidence=0.999)
        if H is None:
            return H0, 0, float("nan")
        m = inl.ravel().astype(bool)
        H, _ = cv2.findHomography(src[m], dst[m], 0)
        q = np.c_[src[m], np.ones(int(m.sum()))] @ H.T
        resid = float(np.sqrt(np.mean(np.sum((q[:, :2] / q[:, 2:] - dst[m]) ** 2, 1))))
        return H / H[2, 2], int(m.sum()), resid

    def register(self, frame: NDArray[np.uint8], init: Array | None = None) -> Registration:
        """Register one frame; ``init``: a guess (the previous frame's H), never the result."""
        if not hasattr(self, "_pts"):
            self.set_target(self.ref_gray, None)
        gray = to_gray(frame)
        tries: list[tuple[Array | None, bool]] = [(init, False)] if init is not None else []
        tries.append((None, True))
        best = None
        for H0, feat in tries:
            if feat:
                H0 = self.features(gray)
                if H0 is None:
                    continue
            H, n_in, resid = self.refine(gray, H0)
            reason = ""
            if n_in < self.cfg.min_inliers:
                reason = f"{n_in} refinement inliers (< {self.cfg.min_inliers})"
            elif not resid <= self.cfg.max_residual_px:
                reason = f"residual {resid:.2f} px (> {self.cfg.max_residual_px})"
            best = Registration(H, n_in, resid, not reason, reason, feat)
            if not reason:
                return best
        return best or Registration(np.eye(3) if init is None else init, 0, float("nan"),
                                    False, "no feature match with the reference", True)

    def warp_to_reference(self, frame: NDArray[np.uint8], H: Array,
                          border: int = cv2.BORDER_CONSTANT) -> NDArray[np.uint8]:
        """The frame resampled into reference pixels (``H``: reference -> frame)."""
        return cv2.warpPerspective(frame, H, self.size, flags=cv2.INTER_LINEAR |
                                   cv2.WARP_INVERSE_MAP, borderMode=border)

    def coverage(self, H: Array, shape: tuple[int, int], margin: int = 2) -> NDArray[np.uint8]:
        """255 where the reference pixel is seen by the frame (``shape`` = frame h, w), at
        least ``margin`` px inside its border: the frame's outline mapped into the reference
        (a homography keeps it a convex quadrilateral), drawn instead of warping a full image."""
        h, w = shape
        m = float(margin)
        quad = np.array([[m, m], [w - 1 - m, m], [w - 1 - m, h - 1 - m], [m, h - 1 - m]])
        ref = apply_homography(np.linalg.inv(H), quad, strict=False)
        cov = np.zeros((self.size[1], self.size[0]), np.uint8)
        if np.all(np.isfinite(ref)):
            cv2.fillConvexPoly(cov, np.round(ref * 16).astype(np.int32), 255, cv2.LINE_8, 4)
        return cov
