"""Fit the ground -> roadside-image homography where the measurement is, and say how good it is.

The measurements are raw (distorted) pixels, so the fit minimises the raw-pixel reprojection
error through the lens model (:class:`rp.geometry.CameraModel`), not an error in undistorted
pixels (near a fisheye's rim one raw pixel is 3-10 undistorted ones):

1. Linear start: a DLT on the pixels' viewing *rays* (``B g ~ ray`` for ground points
   g = (x, y, 1), B = K^-1 H), so fisheye rays at or beyond 90 deg off-axis take part too.
2. Refinement: Levenberg-Marquardt on |project(B g) - pixel| over the 8 degrees of freedom of B.
3. Robust fitting only on request (``method: ransac`` / ``lmeds``) or for many points
   (``method: auto`` with >= ``ROBUST_AUTO_MIN_POINTS``): minimal 4-point samples, residuals
   and the threshold in raw pixels, then steps 1-2 on the inliers. Outliers are reported.

:func:`evaluate` reports every point (raw-pixel error of ground -> pixel, metre error of
pixel -> ground) and the leave-one-out errors (refit without point i on the other inliers),
with median / p95 / max over *all* points and the worst points named. :func:`check_usable`
raises :class:`~rp.errors.CalibrationError` with one sentence naming the likely cause when the
fit is not usable: points behind the camera / above the horizon (naming the lens model and its
coefficients), a camera below the ground, points that disagree with all the others (swapped or
mis-clicked), or a leave-one-out median above ``max_loo_median_m``; for the last one it tries
the other lens kind and a rescaled focal length and says which one fits.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from .. import geometry as geo
from ..errors import CalibrationError, GeometryError

__all__ = ["FitOptions", "FitReport", "fit_homography", "evaluate", "check_usable",
           "METHODS", "ROBUST_AUTO_MIN_POINTS", "COLLINEAR_RATIO"]

Array = NDArray[np.float64]
METHODS = ("auto", "lsq", "ransac", "lmeds")
ROBUST_AUTO_MIN_POINTS = 50   # "auto" fits robustly from this many points on
COLLINEAR_RATIO = 1e-3        # smallest / largest singular value of the centred ground points
SUSPECT_FACTOR = 5.0          # leave-one-out error this many times the median: looks wrong
LENS_DOUBT_FACTOR = 2.0       # LOO median above this many pixel sigmas: try other lenses
ALT_RMS_RATIO = 0.75          # another lens is a candidate below this raw-pixel RMS ratio ...
ALT_LOO_RATIO = 0.8           # ... and named as the cause below this leave-one-out ratio
_RANSAC_SAMPLES = 2000
_DIAG_SAMPLES = 600      # LMedS samples of the suspect diagnosis


@dataclass(frozen=True)
class FitOptions:
    """The ``fit:`` section. Thresholds in raw pixels / ground metres."""

    method: str = "auto"
    threshold_px: float = 3.0         # robust inlier threshold; floor of "looks wrong" in px
    max_loo_median_m: float = 1.0     # usable: leave-one-out ground error median over all points
    max_loo_median_px: float | None = None   # optional gate in raw pixels
    pixel_sigma_px: float = 1.0       # expected pixel noise of a clicked point (1 sigma)
    ground_sigma_m: float = 0.0       # expected ground noise (map tool: ~0.3 m); weights

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise CalibrationError(f"fit.method: expected one of {METHODS!r}, got "
                                   f"{self.method!r}")

    def robust(self, n: int) -> bool:
        return self.method in ("ransac", "lmeds") or (self.method == "auto"
                                                      and n >= ROBUST_AUTO_MIN_POINTS)


# ------------------------------------------------------------------------------- fitting
def check_conditioning(ground_m: Array, where: str) -> None:
    if len(ground_m) < 4:
        raise CalibrationError(f"{where}: {len(ground_m)} control points; need >= 4 "
                               f"(non-collinear) to fit a homography")
    s = np.linalg.svd(ground_m - ground_m.mean(axis=0), compute_uv=False)
    if s[0] <= 0 or s[1] / s[0] < COLLINEAR_RATIO:
        raise CalibrationError(f"{where}: control points are (nearly) collinear on the ground: "
                               f"singular values {s.tolist()!r}, ratio < {COLLINEAR_RATIO!r}")


def check_invertible(H: Array, where: str) -> None:
    if not np.all(np.isfinite(H)):
        raise CalibrationError(f"{where}: homography has non-finite entries {H.tolist()!r}")
    s = np.linalg.svd(H, compute_uv=False)
    if s[-1] <= 1e-12 * s[0]:
        raise CalibrationError(f"{where}: homography is not invertible (singular values "
                               f"{s.tolist()!r}): {H.tolist()!r}")


def _dlt(rays: Array, gnd: Array) -> Array | None:
    """B (3, 3), unit Frobenius norm, with B (x, y, 1) parallel to each ray (sign: along it)."""
    c = gnd.mean(axis=0)
    s = np.sqrt(2.0) / max(float(np.mean(np.linalg.norm(gnd - c, axis=1))), 1e-12)
    T = np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])
    g = np.c_[gnd, np.ones(len(gnd))] @ T.T
    rows = []
    for d, gi in zip(rays, g, strict=True):
        cx = np.array([[0.0, -d[2], d[1]], [d[2], 0.0, -d[0]], [-d[1], d[0], 0.0]])
        rows.append(cx @ np.kron(np.eye(3), gi))
    try:
        _, sv, vt = np.linalg.svd(np.concatenate(rows, axis=0))
    except np.linalg.LinAlgError:
        return None
    B = vt[-1].reshape(3, 3) @ T
    B /= np.linalg.norm(B)
    if np.sum(np.einsum("ij,ij->i", np.c_[gnd, np.ones(len(gnd))] @ B.T, rays)) < 0:
        B = -B
    return np.asarray(B)


def _reproject(cam: geo.CameraModel, B: Array, gnd: Array) -> Array:
    return cam.project(np.c_[gnd, np.ones(len(gnd))] @ B.T)


def _px_per_m(cam: geo.CameraModel, B: Array, gnd: Array) -> Array:
    """RMS singular value of d(raw pixel)/d(ground) at each ground point, px per metre."""
    h = 0.01
    p0 = _reproject(cam, B, gnd)
    jx = (_reproject(cam, B, gnd + [h, 0.0]) - p0) / h
    jy = (_reproject(cam, B, gnd + [0.0, h]) - p0) / h
    s = np.sqrt(0.5 * (np.sum(jx ** 2, axis=1) + np.sum(jy ** 2, axis=1)))
    return np.where(np.isfinite(s), s, 0.0)


def _refine(cam: geo.CameraModel, B0: Array, px: Array, gnd: Array,
            opts: FitOptions) -> Array:
    """LM on the raw-pixel reprojection error over the 8 dof orthogonal to B0.

    Each point's residual is divided by its expected size, sqrt(sigma_px^2 + (s_i sigma_m)^2)
    with s_i its px-per-metre scale (the ground side is noisy too: a point near the camera
    maps 0.3 m of map error to many pixels); weights from the start, then once from the fit.
    """
    if len(px) < 5:  # 2N residuals >= 9 unknowns for LM; 4 points are fitted exactly anyway
        return B0
    big = 1e3 * float(cam.K[0, 0])
    B = B0
    for _ in range(2 if opts.ground_sigma_m > 0 else 1):
        w = 1.0 / np.sqrt(opts.pixel_sigma_px ** 2
                          + (_px_per_m(cam, B, gnd) * opts.ground_sigma_m) ** 2)
        b0 = B.ravel()
        U = np.linalg.svd(b0[None, :])[2][1:].T          # (9, 8) orthonormal, orthogonal to b0

        def resid(delta: Array, b0: Array = b0, U: Array = U, w: Array = w) -> Array:
            r = (_reproject(cam, (b0 + U @ delta).reshape(3, 3), gnd) - px) * w[:, None]
            return np.where(np.isfinite(r), r, big).ravel()

        sol = least_squares(resid, np.zeros(8), method="lm", x_scale="jac", xtol=1e-12,
                            ftol=1e-12, gtol=1e-12, max_nfev=2000)
        B = (b0 + U @ sol.x).reshape(3, 3)
        B = B / np.linalg.norm(B)
    return np.asarray(B)


def _fit_lsq(cam: geo.CameraModel, px: Array, gnd: Array, rays: Array,
             opts: FitOptions) -> Array | None:
    B = _dlt(rays, gnd)
    return None if B is None else _refine(cam, B, px, gnd, opts)


def _pixel_errors(cam: geo.CameraModel, B: Array, px: Array, gnd: Array) -> Array:
    e = np.linalg.norm(_reproject(cam, B, gnd) - px, axis=1)
    return np.where(np.isfinite(e), e, np.inf)


def _robust_inliers(cam: geo.CameraModel, px: Array, gnd: Array, rays: Array, method: str,
                    thr: float) -> NDArray[np.bool_]:
    """RANSAC (most points within thr raw px) or LMedS (least median) over 4-point samples."""
    n = len(px)
    if method == "lmeds":
        e = _lmeds_errors(cam, px, gnd, rays)
        return np.asarray(e <= max(2.5 * _lmeds_sigma(e, n), 1e-9))
    best: tuple[float, float] = (-np.inf, -np.inf)
    best_e = np.full(n, np.inf)
    for e in _sample_errors(cam, px, gnd, rays, _RANSAC_SAMPLES):
        score = (float(np.sum(e <= thr)), -float(np.sum(np.minimum(e, thr))))
        if score > best:
            best, best_e = score, e
    return np.asarray(best_e <= thr)


def _to_H(cam: geo.CameraModel, B: Array) -> Array:
    H = cam.K @ B
    scale = abs(H[2, 2]) if abs(H[2, 2]) > 1e-9 * np.linalg.norm(H) else np.linalg.norm(H)
    return np.asarray(H / scale)


def fit_homography(cam: geo.CameraModel, px: Array, gnd: Array, opts: FitOptions,
                   where: str = "fit") -> tuple[Array, NDArray[np.bool_]]:
    """(H_ground_to_cam, inlier mask (N,)) fitted to raw pixels ``px`` <-> ``gnd`` metres.

    H is scaled so that w > 0 in front of the camera (``rp.geometry`` conventions).
    """
    check_conditioning(gnd, where)
    rays = cam.rays(px)
    bad = np.flatnonzero(~np.all(np.isfinite(rays), axis=1))
    if len(bad):
        raise CalibrationError(
            f"{where}: control point pixels {bad.tolist()!r} lie beyond the field of view of "
            f"the lens model ({np.degrees(cam.max_theta_rad):.0f} deg off-axis for "
            f"{cam.describe()}); check camera.model, camera.K and camera.dist")
    inl = np.ones(len(px), bool)
    if opts.robust(len(px)):
        inl = _robust_inliers(cam, px, gnd, rays, "lmeds" if opts.method == "lmeds" else
                              "ransac", opts.threshold_px)
        if inl.sum() < 4:
            raise CalibrationError(f"{where}: robust fit ({opts.method}) found only "
                                   f"{int(inl.sum())} of {len(px)} points within "
                                   f"{opts.threshold_px:g} raw px of any homography; need >= 4")
    B = _fit_lsq(cam, px[inl], gnd[inl], rays[inl], opts)
    if B is None:
        raise CalibrationError(f"{where}: the linear fit of {int(inl.sum())} points failed")
    H = _to_H(cam, B)
    check_invertible(H, where)
    return H, inl


# ------------------------------------------------------------------------------ the report
def _stats(e: Array | None) -> dict[str, float | None]:
    if e is None or len(e) == 0:
        return {"median": None, "p95": None, "max": None}
    def val(x: float) -> float | None:
        return float(x) if np.isfinite(x) else None
    with np.errstate(invalid="ignore"):   # inf entries (unmappable points) stay inf / None
        return {"median": val(np.median(e)), "p95": val(np.percentile(e, 95)),
                "max": val(np.max(e))}


def _rms(e: Array) -> float:
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e ** 2))) if len(e) else float("nan")


@dataclass(frozen=True, eq=False)
class FitReport:
    """Quality of H on the control points, over all of them. Arrays are float64 (N,) unless
    noted; an error is ``inf`` where the point cannot be mapped at all (behind the camera /
    above the horizon).

    ``err_px``: |ground -> H -> lens - pixel| in raw pixels; ``err_m``: |pixel -> ray -> H^-1 -
    ground| in metres; ``inliers`` bool (N,) (all True unless a robust method was used);
    ``loo_err_px``/``loo_err_m``: the same errors of point i for H refitted without it (None
    when H was given); ``suspects``: points whose leave-one-out error is far above the others'.
    """

    pixel_px: Array            # (N, 2)
    ground_m: Array            # (N, 2)
    reproj_px: Array           # (N, 2) ground -> raw pixel through H (NaN: cannot be mapped)
    back_m: Array              # (N, 2) pixel -> ground through H (NaN: above the horizon)
    err_px: Array
    err_m: Array
    inliers: NDArray[np.bool_]
    loo_err_px: Array | None
    loo_err_m: Array | None
    fitted: bool
    method: str
    options: FitOptions
    suspects: tuple[int, ...] = ()
    # per suspect: (px, m) error under the fit of the others, and that fit's LOO median (px, m)
    suspect_err: tuple[tuple[float, ...], ...] = ()

    @property
    def rms_px(self) -> float:
        return _rms(self.err_px[self.inliers])

    @property
    def rms_m(self) -> float:
        return _rms(self.err_m[self.inliers])

    @property
    def ransac_reproj_threshold_px(self) -> float:
        return self.options.threshold_px

    def summary(self) -> dict[str, dict[str, float | None]]:
        """median / p95 / max over all points of each error (None where not finite)."""
        out = {"err_px": _stats(self.err_px), "err_m": _stats(self.err_m)}
        if self.loo_err_px is not None and self.loo_err_m is not None:
            out |= {"loo_err_px": _stats(self.loo_err_px), "loo_err_m": _stats(self.loo_err_m)}
        return out

    def worst(self, k: int = 3) -> list[int]:
        """Indices of the ``k`` worst points (leave-one-out metres, else metres)."""
        e = self.loo_err_m if self.loo_err_m is not None else self.err_m
        return [int(i) for i in np.argsort(-np.nan_to_num(e, nan=np.inf), kind="stable")[:k]]

    def to_dict(self) -> dict[str, Any]:
        def lst(a: Array | None) -> Any:
            return None if a is None else [None if not np.isfinite(v) else float(v)
                                           for v in np.ravel(a)]

        def rows(a: Array) -> list[list[float | None]]:
            return [[None if not np.isfinite(v) else float(v) for v in r] for r in a]
        loo = {} if self.loo_err_px is None else {
            "loo_err_px": lst(self.loo_err_px), "loo_err_m": lst(self.loo_err_m),
            "loo_rms_px": _rms(self.loo_err_px), "loo_rms_m": _rms(
                self.loo_err_m if self.loo_err_m is not None else np.zeros(0))}
        return {"n_points": len(self.err_px), "n_inliers": int(self.inliers.sum()),
                "fitted": self.fitted, "method": self.method,
                "ransac_reproj_threshold_px": self.options.threshold_px,
                "rms_px": self.rms_px, "rms_m": self.rms_m, "summary": self.summary(),
                "worst": self.worst(), "suspects": list(self.suspects),
                "pixel_px": self.pixel_px.tolist(), "ground_m": self.ground_m.tolist(),
                "reproj_px": rows(self.reproj_px), "back_m": rows(self.back_m),
                "err_px": lst(self.err_px), "err_m": lst(self.err_m),
                "inliers": [bool(b) for b in self.inliers], **loo}


def _errors(cam: geo.CameraModel, H: Array, px: Array,
            gnd: Array) -> tuple[Array, Array, Array, Array]:
    reproj = geo.ground_to_pixel(cam, H, gnd, strict=False)
    back = geo.pixel_to_ground(cam, H, px, strict=False)
    e_px = np.linalg.norm(reproj - px, axis=1)
    e_m = np.linalg.norm(back - gnd, axis=1)
    return reproj, back, np.where(np.isfinite(e_px), e_px, np.inf), \
        np.where(np.isfinite(e_m), e_m, np.inf)


def _loo(cam: geo.CameraModel, px: Array, gnd: Array, inl: NDArray[np.bool_],
         opts: FitOptions) -> tuple[Array, Array]:
    """Error of each point under the least-squares fit of the other inliers."""
    n = len(px)
    e_px, e_m = np.full(n, np.inf), np.full(n, np.inf)
    lsq = replace(opts, method="lsq")
    for i in range(n):
        keep = inl & (np.arange(n) != i)
        try:
            H, _ = fit_homography(cam, px[keep], gnd[keep], lsq, where=f"leave-one-out {i}")
        except CalibrationError:
            continue
        _, _, a, b = _errors(cam, H, px[i:i + 1], gnd[i:i + 1])
        e_px[i], e_m[i] = a[0], b[0]
    return e_px, e_m


def _suspects(cam: geo.CameraModel, px: Array, gnd: Array, lo_px: Array, lo_m: Array,
              opts: FitOptions) -> tuple[tuple[int, ...], tuple[tuple[float, ...], ...]]:
    """Points that disagree with all the others, and per suspect (px, m) errors under the fit
    of the others plus that fit's leave-one-out medians (px, m).

    A least-squares fit is pulled towards a wrong point, so its leave-one-out errors blur the
    picture: candidates come from a least-median-of-squares consensus (at most a quarter of
    the points), and a candidate is a suspect when, under the fit of the remaining points, its
    error is ``SUSPECT_FACTOR`` times their leave-one-out median both in raw pixels (at least
    3 x ``threshold_px``) and in metres (at least 0.5 m).
    """
    n = len(px)
    if n < 6 or not np.max(lo_px) > max(SUSPECT_FACTOR * np.median(lo_px),
                                        3.0 * opts.threshold_px):
        return (), ()
    rays = cam.rays(px)
    e = _lmeds_errors(cam, px, gnd, rays)
    order = [int(i) for i in np.argsort(-e) if e[i] > 2.5 * _lmeds_sigma(e, n)][:n // 4]
    if not order:
        order = [int(np.argmax(lo_px))]
    clean = np.ones(n, bool)
    clean[order] = False
    try:
        H, _ = fit_homography(cam, px[clean], gnd[clean], replace(opts, method="lsq"))
    except CalibrationError:
        return (), ()
    c_px, c_m = _loo(cam, px[clean], gnd[clean], np.ones(int(clean.sum()), bool), opts)
    _, _, e_px, e_m = _errors(cam, H, px, gnd)
    bad = [i for i in order
           if e_px[i] > max(SUSPECT_FACTOR * np.median(c_px), 3.0 * opts.threshold_px)
           and e_m[i] > max(SUSPECT_FACTOR * np.median(c_m), 0.5)]
    others = (float(np.median(c_px)), float(np.median(c_m)))
    return tuple(sorted(bad)), tuple((float(e_px[i]), float(e_m[i]), *others)
                                     for i in sorted(bad))


def _sample_errors(cam: geo.CameraModel, px: Array, gnd: Array, rays: Array,
                   max_samples: int) -> Iterator[Array]:
    """Raw-pixel errors of all points under each non-degenerate 4-point homography: every
    4-subset, or ``max_samples`` seeded random ones when there are more."""
    n = len(px)
    combos: Any = itertools.combinations(range(n), 4)
    if math.comb(n, 4) > max_samples:
        rng = np.random.default_rng(0)
        combos = (rng.choice(n, 4, replace=False) for _ in range(max_samples))
    for idx in combos:
        sub = list(idx)
        s = np.linalg.svd(gnd[sub] - gnd[sub].mean(axis=0), compute_uv=False)
        if s[1] < COLLINEAR_RATIO * s[0]:
            continue
        B = _dlt(rays[sub], gnd[sub])
        if B is not None:
            yield _pixel_errors(cam, B, px, gnd)


def _lmeds_errors(cam: geo.CameraModel, px: Array, gnd: Array, rays: Array) -> Array:
    """Raw-pixel errors of all points under the 4-point homography with the least median."""
    best, best_e = np.inf, np.full(len(px), np.inf)
    for e in _sample_errors(cam, px, gnd, rays, _DIAG_SAMPLES):
        m = float(np.median(e))
        if m < best:
            best, best_e = m, e
    return best_e


def _lmeds_sigma(e: Array, n: int) -> float:
    return 1.4826 * (1 + 5.0 / max(n - 4, 1)) * float(np.sqrt(np.median(e ** 2)))


def evaluate(cam: geo.CameraModel, H: Array, px: Array, gnd: Array,
             inliers: NDArray[np.bool_] | None, opts: FitOptions) -> FitReport:
    """Report of H on the points; ``inliers`` None means H was given (no leave-one-out)."""
    reproj, back, e_px, e_m = _errors(cam, H, px, gnd)
    fitted = inliers is not None
    inl = np.ones(len(px), bool) if inliers is None else inliers
    sus: tuple[int, ...] = ()
    sus_err: tuple[tuple[float, ...], ...] = ()
    lo_px = lo_m = None
    if fitted:
        lo_px, lo_m = _loo(cam, px, gnd, inl, opts)
        if opts.robust(len(px)):
            sus = tuple(int(i) for i in np.flatnonzero(~inl))
            med = (float(np.median(lo_px[inl])), float(np.median(lo_m[inl])))
            sus_err = tuple((float(e_px[i]), float(e_m[i]), *med) for i in sus)
        else:
            sus, sus_err = _suspects(cam, px, gnd, lo_px, lo_m, opts)
    method = ("lmeds" if opts.method == "lmeds" else "ransac") if opts.robust(len(px)) \
        else "lsq"
    return FitReport(px, gnd, reproj, back, e_px, e_m, inl, lo_px, lo_m, fitted,
                     method if fitted else "given", opts, sus, sus_err)


# ----------------------------------------------------------------------------- usability
def _fmt_idx(idx: list[int] | tuple[int, ...]) -> str:
    return ", ".join(str(i) for i in idx)


def _off(e: tuple[float, ...]) -> str:
    m = f"{e[1]:.2f} m" if np.isfinite(e[1]) else "above the horizon"
    return f"{m} / {e[0]:.0f} px" if np.isfinite(e[0]) else f"{m}, behind the camera"


def _unmapped(rep: FitReport) -> list[int]:
    bad = ~np.isfinite(rep.err_px + rep.err_m) & rep.inliers
    return [int(i) for i in np.flatnonzero(bad)]


def _behind_message(cam: geo.CameraModel, idx: list[int], fitted: bool, where: str) -> str:
    return (f"{where}: control points [{_fmt_idx(idx)}] are behind the camera / above the "
            f"horizon under the {'fitted' if fitted else 'given'} homography with the lens "
            f"model {cam.describe()}; a wrong lens model or coefficients is the usual cause (a "
            f"pure equidistant fisheye is 'model: fisheye' with 'dist: [0, 0, 0, 0]'), else "
            f"check these points' pixel/ground pairing")


def check_mapped(cam: geo.CameraModel, H: Array, rep: FitReport, where: str) -> None:
    """Every point must map both ways and the camera must be above the ground."""
    bad = _unmapped(rep)
    if bad:
        raise CalibrationError(_behind_message(cam, bad, rep.fitted, where))
    try:
        geo.CameraPose.from_homography(H, cam.K)
    except GeometryError as err:
        raise CalibrationError(f"{where}: the homography puts no camera above the ground "
                               f"({err}); the pixel/ground pairing is probably mirrored or "
                               f"scrambled") from err


def replace_focal(cam: geo.CameraModel, scale: float) -> geo.CameraModel:
    K = np.array(cam.K)
    K[0, 0] *= scale
    K[1, 1] *= scale
    K[0, 1] *= scale
    return replace(cam, K=K)


def best_alternative(cam: geo.CameraModel, px: Array, gnd: Array,
                     opts: FitOptions) -> tuple[str, geo.CameraModel, float] | None:
    """The lens that fits best among the other kind (zero coefficients) and both kinds with
    a rescaled focal length (0.4x .. 2.5x), by raw-pixel RMS: (what to change, that camera,
    its leave-one-out median in metres); None if nothing else fits better."""
    lsq = replace(opts, method="lsq")

    def rms(c: geo.CameraModel) -> float:
        try:
            H, _ = fit_homography(c, px, gnd, lsq)
        except CalibrationError:
            return np.inf
        e = _errors(c, H, px, gnd)[2]
        return float(np.sqrt(np.mean(e ** 2)))

    other = "pinhole" if cam.kind == "fisheye" else "fisheye"
    alt = geo.CameraModel(other, cam.width, cam.height, cam.K,
                          np.zeros(4) if other == "fisheye" else np.zeros(0))
    scales = np.geomspace(0.4, 2.5, 25)
    cands = [(cam, 1.0)] + [(replace_focal(c, float(k)), float(k)) for c in (cam, alt)
                            for k in scales] + [(alt, 1.0)]
    errs = [rms(c) for c, _ in cands]
    j = int(np.argmin(errs))
    if j == 0 or not errs[j] < ALT_RMS_RATIO * errs[0]:
        return None
    c, k = cands[j]
    what = []
    if c.kind != cam.kind:
        what.append(f"camera.model: {c.kind} with dist {c.dist.tolist()!r}")
    if abs(np.log(k)) > 1e-9:
        what.append(f"f ~ {c.K[0, 0]:.0f} px instead of {cam.K[0, 0]:.0f} px")
    lo_m = _loo(c, px, gnd, np.ones(len(px), bool), lsq)[1]
    return " and ".join(what), c, float(np.median(lo_m))


def check_usable(cam: geo.CameraModel, H: Array, rep: FitReport, where: str) -> None:
    """Raise one sentence naming the likely cause when the fitted calibration is unusable:
    a lens model that does not fit (another kind or focal length would), points that disagree
    with the others, points behind the camera, or a leave-one-out median above the limit.

    Other lenses are tried (:func:`best_alternative`) only when something is wrong or the
    leave-one-out median in raw pixels exceeds ``LENS_DOUBT_FACTOR`` x ``pixel_sigma_px``; a
    lens whose raw-pixel RMS is below ``ALT_RMS_RATIO`` and whose leave-one-out median in
    metres is below ``ALT_LOO_RATIO`` times ours is then named as the cause (with the right
    lens no candidate passed the first test on 20 map-noise seeds).
    """
    if rep.loo_err_m is None or rep.loo_err_px is None:
        check_mapped(cam, H, rep, where)
        return
    opts = rep.options
    n = len(rep.err_px)
    med_m = float(np.median(rep.loo_err_m))
    med_px = float(np.median(rep.loo_err_px))
    unmapped = _unmapped(rep)
    suspects = list(rep.suspects) if not opts.robust(n) else []
    too_px = opts.max_loo_median_px is not None and med_px > opts.max_loo_median_px
    too_far = med_m > opts.max_loo_median_m or too_px
    # residuals well above the pixel noise: the lens may be wrong even if the fit looks usable
    lens_doubt = med_px > LENS_DOUBT_FACTOR * opts.pixel_sigma_px
    if not (suspects or unmapped or too_far or lens_doubt):
        check_mapped(cam, H, rep, where)
        return
    alt = best_alternative(cam, rep.pixel_px[rep.inliers], rep.ground_m[rep.inliers], opts)
    if alt is not None and alt[2] < min(ALT_LOO_RATIO * med_m, opts.max_loo_median_m):
        what, _, m = alt
        off = f"; points [{_fmt_idx(unmapped)}] land behind the camera" if unmapped else ""
        raise CalibrationError(
            f"{where}: the lens model does not fit the control points: leave-one-out ground "
            f"error median {med_m:.2f} m ({med_px:.1f} raw px) over all {n} points with "
            f"{cam.describe()}{off}; with {what} it would be {m:.2f} m, so check camera.model, "
            f"camera.K and camera.dist")
    if suspects:
        raise CalibrationError(
            f"{where}: control points [{_fmt_idx(suspects)}] disagree with the other "
            f"{n - len(suspects)} (off by "
            f"{', '.join(_off(e) for e in rep.suspect_err)} under the "
            f"fit of the others, whose leave-one-out median is {rep.suspect_err[0][3]:.2f} m / "
            f"{rep.suspect_err[0][2]:.1f} px): check their pixel/ground pairing (swapped or "
            f"mis-clicked points), or remove them")
    if unmapped:
        raise CalibrationError(_behind_message(cam, unmapped, True, where))
    if not too_far:
        check_mapped(cam, H, rep, where)
        return
    limit = f"{opts.max_loo_median_m:g} m" + (
        f" / {opts.max_loo_median_px:g} px" if opts.max_loo_median_px is not None else "")
    raise CalibrationError(
        f"{where}: the fit is not usable: leave-one-out ground error median {med_m:.2f} m "
        f"({med_px:.1f} raw px) over all {n} points exceeds {limit} with the lens model "
        f"{cam.describe()}; check camera.model, camera.K and camera.dist (the usual cause) "
        f"and the points' pairing")
