"""A hovering UAV's top-view video of a synthetic run, with exact truth (for `uav_extract`).

The drone films the intersection from above (nadir) like the paper's DJI Phantom 4: 1920x1080
at 60 Hz, about 0.05 m per pixel at the nominal altitude. It does not stand still: every frame
is the nominal view warped by the hover motion, a homography built from

- slow drift of the image centre (Ornstein-Uhlenbeck, tens of pixels, time constant seconds),
- yaw wobble (tenths of a degree) and altitude wobble (scale, a few tenths of a percent),
- a small tilt (perspective terms), and
- gusts: short raised-cosine pushes of 10-20 px at random times, plus sub-pixel jitter.

Frame 0 is the nominal view itself, so the video's **reference frame** (the one `uav_extract`
stabilises to) maps to F by ``top_view`` (a :class:`rp.geometry.TopViewTransform` written to
``top_view.yaml``). Vehicles are drawn with their cast shadows (sun of the run's lighting),
sensor noise is added after the warp, frames are encoded with the chosen codec.

Outputs in ``OUT``::

    video.avi | frames/NNNNNN.jpg     the footage (MJPG in AVI, or a JPEG sequence)
    top_view.yaml                     {top_view: {m_per_px, rotation_rad, origin_px}}
    hover.csv                         frame, t_s, h00..h22: reference px -> frame px (truth)
    truth.csv                         t_s, vehicle_id, x_m, y_m, yaw_rad, width_m, length_m,
                                      height_m, speed_mps, in_frame (1: the whole
                                      footprint is inside this frame)
    clean_plate.png                   the empty scene in reference pixels (what a user gets
                                      from footage taken before traffic arrives)
    uav_video.json                    settings and counts, written last (marks completion)

Everything is a pure function of (scenario, run, seed, HoverConfig).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from ..atomic import write_text
from ..errors import ConfigError, ImageError
from ..geometry import TopViewTransform, footprint_corners
from .background import M0_PER_PX
from .camera import Lighting
from .renderer import SceneObject
from .scenarios import build_scenario
from .scene import SceneConfig
from .topview import TopViewRenderer
from .traffic import TRAFFIC_SCENARIO, build_traffic
from .vehicles import fleet_appearance

__all__ = ["HoverConfig", "hover_homographies", "render_uav_video", "reference_top_view"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class HoverConfig:
    """Video size, rate and the hover motion's amplitudes (pixels at the nominal altitude)."""

    width: int = 1920
    height: int = 1080
    fps: float = 60.0
    duration_s: float = 20.0
    start_s: float = 0.0                 # scenario time of frame 0
    m_per_px: float = M0_PER_PX
    centre_m: tuple[float, float] = (0.0, 0.0)   # F point at the nominal view's centre
    drift_px: float = 18.0               # stationary std of the centre drift, per axis
    drift_tau_s: float = 6.0
    yaw_deg: float = 0.35                # std of the yaw wobble
    scale_rel: float = 0.003             # std of the altitude (scale) wobble
    tilt_per_px: float = 3e-7            # std of the perspective terms
    wobble_tau_s: float = 2.5
    gust_rate_hz: float = 0.15
    gust_px: float = 14.0
    gust_s: float = 1.2
    jitter_px: float = 0.25
    noise_sigma: float = 2.0             # grey levels after the warp
    codec: str = "mjpg"                  # "mjpg" (video.avi) or "jpg" (frames/)
    jpeg_quality: int = 92

    def __post_init__(self) -> None:
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise ConfigError(f"HoverConfig: {self.width!r}x{self.height!r}; expected 16..8192")
        if not (0 < self.fps <= 240 and 0 < self.duration_s <= 3600):
            raise ConfigError(f"HoverConfig: fps={self.fps!r} (0..240], duration_s="
                              f"{self.duration_s!r} (0..3600]")
        if not 0.005 <= self.m_per_px <= 1.0:
            raise ConfigError(f"HoverConfig.m_per_px {self.m_per_px!r}; expected 0.005..1.0")
        if len(self.centre_m) != 2 or not all(abs(float(c)) <= 1000 for c in self.centre_m):
            raise ConfigError(f"HoverConfig.centre_m {self.centre_m!r}; expected (x, y) in F, "
                              "metres, |x|, |y| <= 1000")
        if self.codec not in ("mjpg", "jpg"):
            raise ConfigError(f"HoverConfig.codec {self.codec!r}; expected 'mjpg' or 'jpg'")

    @property
    def n_frames(self) -> int:
        return max(1, int(np.floor(self.duration_s * self.fps + 1e-9)))


def reference_top_view(hc: HoverConfig) -> TopViewTransform:
    """Reference (= frame 0, nominal) pixels <-> F: north up, ``hc.centre_m`` (default F's
    origin) at the image centre."""
    cx, cy = (float(c) for c in hc.centre_m)
    return TopViewTransform(hc.m_per_px, 0.0, ((hc.width - 1) / 2.0 - cx / hc.m_per_px,
                                               (hc.height - 1) / 2.0 + cy / hc.m_per_px))


def _ou(rng: np.random.Generator, n: int, dt: float, tau: float, std: float,
        smooth_s: float = 0.4) -> Array:
    """A smooth stationary random process (n,) of standard deviation ~``std`` and correlation
    time ~``tau``, started at 0 (frame 0 is nominal): an Ornstein-Uhlenbeck process low-passed
    by a Gaussian of ``smooth_s`` (a drone's drift has inertia; white steps would not)."""
    from scipy.ndimage import gaussian_filter1d
    a = np.exp(-dt / tau)
    pad = int(4 * smooth_s / dt) + 1
    e = rng.normal(0.0, std * np.sqrt(1 - a * a), n + 2 * pad)
    out = np.zeros(n + 2 * pad)
    out[0] = rng.normal(0.0, std)
    for i in range(1, len(out)):
        out[i] = a * out[i - 1] + e[i]
    sm = gaussian_filter1d(out, smooth_s / dt)[pad:pad + n]
    sd = float(np.std(sm)) or 1.0
    sm *= min(std / sd, 3.0) if n > 10 * tau / dt else 1.0
    return sm - sm[0]


def hover_homographies(hc: HoverConfig, seed: int) -> NDArray[np.float64]:
    """(n_frames, 3, 3) true homographies reference px -> frame px; H[0] = identity."""
    rng = np.random.default_rng([seed, 4711])
    n, dt = hc.n_frames, 1.0 / hc.fps
    t = np.arange(n) * dt
    dx = _ou(rng, n, dt, hc.drift_tau_s, hc.drift_px)
    dy = _ou(rng, n, dt, hc.drift_tau_s, hc.drift_px)
    yaw = np.radians(_ou(rng, n, dt, hc.wobble_tau_s, hc.yaw_deg))
    sc = 1.0 + _ou(rng, n, dt, hc.wobble_tau_s, hc.scale_rel)
    g1 = _ou(rng, n, dt, hc.wobble_tau_s, hc.tilt_per_px)
    g2 = _ou(rng, n, dt, hc.wobble_tau_s, hc.tilt_per_px)
    n_gusts = rng.poisson(hc.gust_rate_hz * n * dt)
    for _ in range(n_gusts):
        t0, ang = rng.uniform(0.5, max(0.6, n * dt)), rng.uniform(-np.pi, np.pi)
        amp = hc.gust_px * rng.uniform(0.6, 1.4)
        ph = np.clip((t - t0) / hc.gust_s, 0.0, 1.0)
        bump = amp * 0.5 * (1 - np.cos(np.pi * ph))        # a push that stays (re-centred by OU)
        bump *= np.exp(-np.maximum(t - t0 - hc.gust_s, 0.0) / hc.drift_tau_s)
        dx += bump * np.cos(ang)
        dy += bump * np.sin(ang)
    jit = rng.normal(0.0, hc.jitter_px, (n, 2))
    jit[0] = 0.0
    cx, cy = (hc.width - 1) / 2.0, (hc.height - 1) / 2.0
    T0 = np.array([[1, 0, -cx], [0, 1, -cy], [0, 0, 1.0]])
    Hs = np.empty((n, 3, 3))
    for i in range(n):
        c, s = np.cos(yaw[i]) * sc[i], np.sin(yaw[i]) * sc[i]
        A = np.array([[c, -s, cx + dx[i] + jit[i, 0]], [s, c, cy + dy[i] + jit[i, 1]],
                      [g1[i], g2[i], 1.0]])
        H = A @ T0
        Hs[i] = H / H[2, 2]
    Hs[0] = np.eye(3)
    return Hs


def _noise_bank(hc: HoverConfig, seed: int, k: int = 4) -> list[NDArray[np.int16]]:
    rng = np.random.default_rng([seed, 4712])
    return [np.clip(rng.normal(0.0, hc.noise_sigma, (hc.height + 32, hc.width + 32)),
                    -127, 127).astype(np.int16) for _ in range(k)]


def render_uav_video(scenario: int, run: int, seed: int, hc: HoverConfig, out: Path | str,
                     scene: SceneConfig | None = None, density: str | None = None,
                     progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Render the hover video of (scenario, run, seed) into ``out``; returns the meta dict.
    Scenarios 1-4 are the paper's; ``scenario >= TRAFFIC_SCENARIO`` is random traffic of
    ``density`` (rp.synth.traffic, without cyclists: the CSV holds vehicles only)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    meta_path = out / "uav_video.json"
    if meta_path.exists():
        meta_path.unlink()
    scene = scene or SceneConfig()
    rng = np.random.default_rng([seed, scenario, run, 2])
    light = Lighting.sample(rng)
    if scenario >= TRAFFIC_SCENARIO:     # random traffic (rp.synth.traffic), its own catalogue
        sim = build_traffic(run, seed, hc.start_s + hc.duration_s, scene, scenario=scenario,
                            density=density, cyclists=False)
    else:
        sim = build_scenario(scenario, run, seed, hc.start_s + hc.duration_s, scene)
    if sim.appearances is not None:
        apps = dict(sim.appearances)
    else:
        apps = {tr.plan.vehicle_id: fleet_appearance(tr.plan.vehicle_id, rng)
                for tr in sim.trajectories}
    ref = reference_top_view(hc)
    half = hc.m_per_px * (np.hypot(hc.width, hc.height) / 2 + 4 * hc.drift_px + 64) \
        + float(np.abs(np.asarray(hc.centre_m, np.float64)).max())
    # drawn at the drone's resolution: the warp to each frame then only shifts and turns by
    # the hover (a 2x downsampling warp would point-sample the vehicles' exact coverage)
    top = TopViewRenderer(scene, light, seed, half_extent_m=float(half), m_per_px=hc.m_per_px)
    # texture px -> reference px: same orientation, scale texture m/px over reference m/px
    tex_o = np.asarray(top.tex.top_view.origin_px)
    k = top.tex.m_per_px / hc.m_per_px
    T_ref_tex = np.array([[k, 0, ref.origin_px[0] - k * tex_o[0]],
                          [0, k, ref.origin_px[1] - k * tex_o[1]], [0, 0, 1.0]])
    Hs = hover_homographies(hc, seed)
    noise = _noise_bank(hc, seed)
    nrng = np.random.default_rng([seed, 4713])
    n = hc.n_frames
    t_video = np.arange(n) / hc.fps
    states = [tr.states(hc.start_s + t_video) for tr in sim.trajectories]
    size = (hc.width, hc.height)
    clean = cv2.warpPerspective(top.background, T_ref_tex, size, flags=cv2.INTER_LINEAR)
    cv2.imwrite(str(out / "clean_plate.png"), clean)
    (out / "top_view.yaml").write_text(yaml.safe_dump({"top_view": ref.to_dict()}),
                                       encoding="utf-8")
    writer = None
    if hc.codec == "mjpg":
        writer = cv2.VideoWriter(str(out / "video.avi"), cv2.VideoWriter_fourcc(*"MJPG"),
                                 hc.fps, size)
        if not writer.isOpened():
            raise ImageError(f"OpenCV cannot write MJPG video {out / 'video.avi'}")
    else:
        (out / "frames").mkdir(exist_ok=True)
    truth_rows, hover_rows = [], []
    try:
        for i in range(n):
            objs = []
            for tr, st in zip(sim.trajectories, states, strict=True):
                vid = tr.plan.vehicle_id
                objs.append(SceneObject(vid, sim.vehicle(vid, tr.plan.class_name).mesh, apps[vid],
                                        float(st.x_m[i]), float(st.y_m[i]),
                                        float(st.yaw_rad[i])))
            img = top.background.copy()
            top.draw_shadows(img, objs)
            top.draw(img, objs)
            frame = cv2.warpPerspective(img, Hs[i] @ T_ref_tex, size, flags=cv2.INTER_LINEAR,
                                        borderMode=cv2.BORDER_REPLICATE)
            nz = noise[i % len(noise)]
            oy, ox = nrng.integers(0, 32, 2)
            f16 = frame.astype(np.int16) + nz[oy:oy + hc.height, ox:ox + hc.width, None]
            frame = np.clip(f16, 0, 255).astype(np.uint8)
            if writer is not None:
                writer.write(frame)
            else:
                cv2.imwrite(str(out / "frames" / f"{i:06d}.jpg"), frame,
                            [cv2.IMWRITE_JPEG_QUALITY, hc.jpeg_quality])
            hover_rows.append(f"{i},{t_video[i]:.6f}," +
                              ",".join(f"{v:.9g}" for v in Hs[i].ravel()) + "\n")
            for tr, st in zip(sim.trajectories, states, strict=True):
                vc = sim.vehicle(tr.plan.vehicle_id, tr.plan.class_name)
                fp = footprint_corners(st.x_m[i], st.y_m[i], st.yaw_rad[i], vc.width_m,
                                       vc.length_m)
                c_ref = ref.to_top(fp)
                c_fr = np.c_[c_ref, np.ones(4)] @ Hs[i].T
                c_fr = c_fr[:, :2] / c_fr[:, 2:]
                inside = bool(np.all((c_fr[:, 0] >= 0) & (c_fr[:, 0] <= hc.width - 1)
                                     & (c_fr[:, 1] >= 0) & (c_fr[:, 1] <= hc.height - 1)))
                truth_rows.append(
                    f"{t_video[i]:.6f},{tr.plan.vehicle_id},{st.x_m[i]:.4f},{st.y_m[i]:.4f},"
                    f"{st.yaw_rad[i]:.6f},{vc.width_m:.3f},{vc.length_m:.3f},"
                    f"{vc.height_m:.3f},{st.speed_mps[i]:.4f},{int(inside)}\n")
            if progress is not None:
                progress(i + 1, n)
    finally:
        if writer is not None:
            writer.release()
    (out / "hover.csv").write_text(
        "frame,t_s," + ",".join(f"h{r}{c}" for r in range(3) for c in range(3)) + "\n"
        + "".join(hover_rows), encoding="utf-8")
    (out / "truth.csv").write_text(
        "t_s,vehicle_id,x_m,y_m,yaw_rad,width_m,length_m,height_m,speed_mps,in_frame\n"
        + "".join(truth_rows), encoding="utf-8")
    meta = {"format": "roadside-uav-video", "version": 1, "scenario": scenario, "run": run,
            "seed": seed, "n_frames": n, "hover": asdict(hc),
            "video": "video.avi" if writer is not None else "frames",
            "lighting": {k: (list(v) if isinstance(v, tuple) else v)
                         for k, v in asdict(light).items()}}
    write_text(meta_path, json.dumps(meta, indent=1) + "\n")
    return meta
