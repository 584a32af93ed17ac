"""Write one synthetic run directory ``OUT/s{S}_r{R}/`` exactly as DESIGN.md specifies.

Layout::

    bag/              rosbag2 (MCAP) via rp.bag.writer: /camera/image_raw/compressed (JPEG)
                      and /camera/camera_info, header.frame_id roadside_camera,
                      header stamp = bag time = capture time
    truth.csv         exact states of every truth vehicle at every roadside frame; with
                      distractors also of every pedestrian (class ``pedestrian``, ids 200+)
                      and cyclist (class ``bicycle``, ids 150+), after the vehicles
    uav_tracks.csv    60 Hz noisy UAV tracks in the UAV clock (t_s), + height_m column; a run
                      with pedestrians / cyclists adds a last column ``class`` (the road-user
                      class of every track, :func:`rp.synth.vehicles.road_user_class`), so a
                      standard run's file is exactly what it was before road users had truth
    calibration.yaml  rp.calibration file: control points (roadside pixels with noise <->
                      top-view pixels), pose, top_view, grid (identical for every run)
    topview/NNNNNN.jpg  optional UAV frames at the roadside frame times (``topview=True``)
    run.json          scenario, run, seed, fps, uav_t0_stamp_ns, duration_s, vehicles, ...
                      written last (atomically): its presence marks the run complete

Clocks: roadside stamps start at ``EPOCH_NS`` + a (scenario, run) offset; frame i (scenario
time ``start_s + i / fps``) is at
``first_stamp_ns + round(i / fps * 1e9)`` plus a capture jitter (sigma 0.3 ms). The UAV starts
recording ``lead`` seconds earlier: ``t_s = (stamp_ns - uav_t0_stamp_ns) * 1e-9``. The truth
is evaluated at each frame's exact stamp. Everything is a pure function of the
:class:`RunConfig` (same config -> byte-identical files).
"""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np

from ..atomic import write_text
from ..bag.writer import CAMERA_INFO, COMPRESSED_IMAGE, BagWriter, camera_info, compressed_image
from ..calibration import Calibration, save_calibration
from ..errors import ConfigError, ImageError
from ..geometry import CameraModel, CameraPose, TopViewTransform, wgs84_from_enu, wrap_angle
from .background import M0_PER_PX, TEX_PX
from .camera import CameraConfig, Lighting, Look
from .catalogue import CYCLIST_HEIGHT_M, CYCLIST_SIZE_M, cyclist_mesh
from .motion import States
from .renderer import RoadsideRenderer, SceneObject, default_props
from .scenarios import SCENARIOS, ScenarioRun, build_scenario
from .scene import SceneConfig, control_point_candidates
from .topview import TopViewRenderer
from .traffic import DENSITIES, TRAFFIC_SCENARIO, VRU_LAYOUTS, Walker, build_traffic, walkers
from .vehicles import (
    PEDESTRIAN_SIZE_M,
    Appearance,
    fleet_appearance,
    pedestrian_mesh,
    road_user_class,
)

__all__ = ["RunConfig", "RoadUser", "record_run", "road_users", "site_calibration",
           "uav_top_view", "run_dir_name",
           "run_complete", "EPOCH_NS", "IMAGE_TOPIC", "INFO_TOPIC", "FRAME_ID", "TRUTH_COLUMNS",
           "UAV_COLUMNS"]

log = logging.getLogger(__name__)

EPOCH_NS = 1_700_000_000 * 1_000_000_000
IMAGE_TOPIC = "/camera/image_raw/compressed"
INFO_TOPIC = "/camera/camera_info"
FRAME_ID = "roadside_camera"
TRUTH_COLUMNS = ("frame", "stamp_ns", "vehicle_id", "class", "x_m", "y_m", "yaw_rad", "width_m",
                 "length_m", "height_m", "speed_mps", "vx_mps", "vy_mps", "yaw_rate_rps",
                 "in_fov", "visible_fraction")
UAV_COLUMNS = ("t_s", "vehicle_id", "x_m", "y_m", "yaw_rad", "width_m", "length_m", "height_m")
RUN_FORMAT = "roadside-synth-run"
SYNTH_GEODETIC_DEG = (42.30, -83.70)   # WGS84 origin of F of the synthetic fisheye site
FISHEYE_GROUND_SIGMA_M = 0.1           # map-tool noise of its lat/lon control points


@dataclass(frozen=True)
class RunConfig:
    """Everything that determines a run's files."""

    scenario: int
    run: int
    seed: int = 0
    duration_s: float = 20.0
    fps: float = 10.0
    start_s: float = 0.0            # scenario time of the first frame (skip the approach)
    camera: CameraConfig = field(default_factory=CameraConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    jpeg_quality: int = 90
    topview: bool = False
    distractors: bool = False
    props: bool = True
    uav_rate_hz: float = 60.0
    uav_pos_sigma_m: float = 0.05
    uav_yaw_sigma_rad: float = float(np.radians(0.5))
    uav_half_extent_m: float = 40.0
    grid_m: tuple[float, float, float, float] = (-24.0, 40.0, -24.0, 40.0)
    n_control_points: int = 12
    control_sigma_px: float = 0.3
    site_id: str = "synthetic-4way"
    traffic: str = "paper"          # "paper": scenarios 1-4; "random": rp.synth.traffic
    look: str = "standard"          # "standard" or "random" (Lighting.sample_wide + Look)
    density: str | None = None      # random traffic: one of traffic.DENSITIES (None: drawn)
    vru_layout: str = "near"        # random traffic + distractors: one of traffic.VRU_LAYOUTS

    def __post_init__(self) -> None:
        if self.traffic not in ("paper", "random") or self.look not in ("standard", "random"):
            raise ConfigError(f"RunConfig: traffic={self.traffic!r} (paper|random), look="
                              f"{self.look!r} (standard|random)")
        if self.traffic == "paper" and (self.scenario not in SCENARIOS or self.run < 1):
            raise ConfigError(f"RunConfig: scenario={self.scenario!r} run={self.run!r}; "
                              f"expected scenario in {SCENARIOS!r} and run >= 1")
        if self.traffic == "random" and (self.scenario < TRAFFIC_SCENARIO or self.run < 1):
            raise ConfigError(f"RunConfig: random traffic scenario={self.scenario!r} run="
                              f"{self.run!r}; expected scenario >= {TRAFFIC_SCENARIO} (so it "
                              f"never names a paper scenario) and run >= 1")
        if self.density is not None and (self.traffic != "random"
                                         or self.density not in DENSITIES):
            raise ConfigError(f"RunConfig.density {self.density!r}: only with random traffic, "
                              f"one of {DENSITIES!r}")
        if self.vru_layout not in VRU_LAYOUTS or (self.vru_layout != "near" and not (
                self.traffic == "random" and self.distractors)):
            raise ConfigError(f"RunConfig.vru_layout {self.vru_layout!r}: one of "
                              f"{VRU_LAYOUTS!r}, other than 'near' only with random traffic "
                              "and distractors")
        if not 0 < self.fps <= 120 or not 0 < self.duration_s <= 600 \
                or not 0 <= self.start_s <= 600:
            raise ConfigError(f"RunConfig: fps={self.fps!r} (0..120], duration_s="
                              f"{self.duration_s!r} (0..600], start_s={self.start_s!r} [0..600]")
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"RunConfig.jpeg_quality {self.jpeg_quality!r}; expected 1..100")

    @property
    def n_frames(self) -> int:
        return max(1, int(np.floor(self.duration_s * self.fps + 1e-9)))

    def to_dict(self) -> dict[str, Any]:
        """Plain data; the twin's fields are left out at their defaults, so a standard run's
        run.json is the same as before they existed."""
        d = json.loads(json.dumps(asdict(self)))
        for sub, defaults in ((d, _TWIN_DEFAULTS), (d["scene"], _SCENE_DEFAULTS),
                              (d["camera"], _CAMERA_DEFAULTS)):
            for key, default in defaults.items():
                if sub.get(key) == default:
                    sub.pop(key)
        return d


_TWIN_DEFAULTS: dict[str, Any] = {"traffic": "paper", "look": "standard", "density": None,
                                  "vru_layout": "near"}
_SCENE_DEFAULTS: dict[str, Any] = {"median_m": 0.0, "ns_lanes_per_direction": None,
                                   "ns_lane_width_m": None, "ns_median_m": None,
                                   "skew_deg": 0.0, "missing_leg": None, "crosswalks": True}
_CAMERA_DEFAULTS: dict[str, Any] = {"K": None, "R_world_cam": None}


def run_dir_name(scenario: int, run: int) -> str:
    return f"s{scenario}_r{run}"


def run_complete(run_dir: Path, cfg: RunConfig) -> bool:
    """True when ``run_dir`` holds a finished run generated with exactly ``cfg``."""
    meta = run_dir / "run.json"
    try:
        d = json.loads(meta.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    files = [run_dir / f for f in d.get("files", [])]
    return d.get("generator") == cfg.to_dict() and all(f.exists() for f in files)


# ---------------------------------------------------------------------------- pieces
def _stamps(cfg: RunConfig, rng: np.random.Generator) -> tuple[np.ndarray, int, int]:
    first = EPOCH_NS + ((cfg.scenario - 1) * 3600 + (cfg.run - 1) * 600) * 1_000_000_000 \
        + int(rng.integers(0, 1_000_000_000))
    i = np.arange(cfg.n_frames)
    jitter = np.clip(rng.normal(0.0, 3e5, len(i)), -1e6, 1e6).astype(np.int64)
    jitter[0] = 0
    stamps = first + np.round(i * 1e9 / cfg.fps).astype(np.int64) + jitter
    lead_ns = int(round(rng.uniform(1.0, 3.5) * 1e9))
    return stamps, first, first - lead_ns


def site_calibration(cfg: RunConfig, model: CameraModel, pose: CameraPose,
                     src: str = "<synth>") -> Calibration:
    """The site calibration the renderer implies: ``n_control_points`` well-spread marking
    corners projected with ``control_sigma_px`` noise <-> their exact UAV top-view pixels
    (pinhole), or, for a fisheye, <-> WGS84 lat/lon as a map tool gives them (origin
    ``SYNTH_GEODETIC_DEG``, ``FISHEYE_GROUND_SIGMA_M`` ground noise; at least 17 points); H
    fitted by rp.calibration. Seeded by ``cfg.seed`` only, so every run of a site shares it."""
    rng = np.random.default_rng([cfg.seed, 99])
    cand = control_point_candidates(cfg.scene)
    uv = model.project(pose.world_to_cam(np.column_stack([cand, np.zeros(len(cand))])))
    rng_m = np.hypot(*(cand - pose.position_m[:2]).T)
    ok = np.all(np.isfinite(uv), axis=1) & (uv[:, 0] > 8) & (uv[:, 0] < model.width - 9) \
        & (uv[:, 1] > 8) & (uv[:, 1] < model.height - 9) & (rng_m < 50.0)
    idx = np.flatnonzero(ok)
    if len(idx) < 4:
        raise ConfigError(f"camera sees only {len(idx)} control-point candidates; expected "
                          f">= 4 (camera {cfg.camera!r})")
    chosen = [int(idx[np.argmin(np.linalg.norm(uv[idx] - model.K[:2, 2], axis=1))])]
    n_points = max(cfg.n_control_points, 17) if model.kind == "fisheye" else cfg.n_control_points
    while len(chosen) < min(n_points, len(idx)):   # farthest-point sampling
        d = np.min(np.linalg.norm(uv[idx, None] - uv[None, chosen], axis=2), axis=1)
        chosen.append(int(idx[np.argmax(d)]))
    top = uav_top_view()
    px = uv[chosen] + rng.normal(0.0, cfg.control_sigma_px, (len(chosen), 2))
    gx0, gx1, gy0, gy1 = cfg.grid_m
    d = {"format": "roadside-calibration", "version": 1, "site_id": cfg.site_id,
         "frame_id": "intersection", "camera": model.to_dict(),
         "pose": {"position_m": pose.position_m.tolist(),
                  "R_world_cam": pose.R_world_cam.tolist()},
         "top_view": top.to_dict()}
    if model.kind == "fisheye":  # as from a map tool: WGS84 points with 0.1 m ground noise
        gnd = cand[chosen] + rng.normal(0.0, FISHEYE_GROUND_SIGMA_M, (len(chosen), 2))
        ll = wgs84_from_enu(gnd, *SYNTH_GEODETIC_DEG)
        d["geodetic"] = {"lat0_deg": SYNTH_GEODETIC_DEG[0], "lon0_deg": SYNTH_GEODETIC_DEG[1]}
        d["control_points"] = [{"pixel": [round(float(a), 3) for a in p],
                                "latlon_deg": [round(float(b), 9) for b in q]}
                               for p, q in zip(px, ll, strict=True)]
    else:
        tv = top.to_top(cand[chosen])
        d["control_points"] = [{"pixel": [round(float(a), 3) for a in p],
                                "top_view_px": [round(float(b), 3) for b in q]}
                               for p, q in zip(px, tv, strict=True)]
    d |= {"fit": {"ransac_reproj_threshold_px": 3.0}, "fov": {"max_range_m": 80.0},
          "grid": {"x_min_m": gx0, "x_max_m": gx1, "y_min_m": gy0, "y_max_m": gy1}}
    return Calibration.from_dict(d, source=src)


def uav_top_view() -> TopViewTransform:
    """The UAV image's TopViewTransform (pixel centres; north up), without rendering it."""
    return TopViewTransform(M0_PER_PX, 0.0, ((TEX_PX - 1) / 2.0, (TEX_PX - 1) / 2.0))


def _pedestrians(cfg: SceneConfig, rng: np.random.Generator, n: int = 4
                 ) -> list[tuple[np.ndarray, np.ndarray, Appearance]]:
    """(start xy, velocity xy, appearance) of walkers on the sidewalks."""
    side = cfg.half_width_m + cfg.curb_width_m + cfg.verge_m + cfg.sidewalk_width_m / 2
    out = []
    for _ in range(n):
        sx, sy = rng.choice([-1.0, 1.0], 2)
        speed = rng.uniform(1.0, 1.6) * rng.choice([-1.0, 1.0])
        along = rng.uniform(-35, 35)
        if rng.random() < 0.5:
            p0, vel = np.array([along, sy * side]), np.array([speed, 0.0])
        else:
            p0, vel = np.array([sx * side, along]), np.array([0.0, speed])
        clothes = tuple(float(c) for c in rng.uniform(30, 220, 3))
        out.append((p0, vel, Appearance({"clothes": clothes})))
    return out


_OUTPUTS = ("run.json", ".run.json.tmp", "bag", ".bag.partial", "truth.csv", "uav_tracks.csv",
            "calibration.yaml", "topview")


def _clear(run_dir: Path) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    for name in _OUTPUTS:          # run.json first: an interrupted clear is never "complete"
        p = run_dir / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()


def _write_csv(path: Path, header: tuple[str, ...], rows: list[str]) -> None:
    path.write_text(",".join(header) + "\n" + "".join(rows), encoding="utf-8")


class RoadUser(NamedTuple):
    """A pedestrian or cyclist of a run: not a truth vehicle, but a road user with truth rows."""

    object_id: int          # renderer id: walkers 200 + k, cyclists traffic.CYCLIST_ID0 + k
    name: str               # truth.csv class and road-user class: "pedestrian" | "bicycle"
    size_m: tuple[float, float, float]   # width, length, height
    walker: Any = None      # a traffic.Walker or the paper layout's (p0, v, appearance)
    trajectory: Any = None  # a cyclist's motion.Trajectory

    def states(self, t_s: np.ndarray) -> States:
        """Exact states at scenario times ``t_s`` (the poses the renderer draws)."""
        if self.trajectory is not None:
            return self.trajectory.states(t_s)
        t = np.asarray(t_s, dtype=np.float64)
        if isinstance(self.walker, Walker):
            x, y, yaw, vx, vy = self.walker.track(t)
        else:
            p0, vel = np.asarray(self.walker[0], float), np.asarray(self.walker[1], float)
            x, y = p0[0] + vel[0] * t, p0[1] + vel[1] * t
            yaw = np.full(t.shape, float(np.arctan2(vel[1], vel[0])))
            vx, vy = np.full(t.shape, vel[0]), np.full(t.shape, vel[1])
        return States(t_s=t, x_m=x, y_m=y, yaw_rad=yaw, speed_mps=np.hypot(vx, vy),
                      vx_mps=vx, vy_mps=vy, yaw_rate_rps=np.zeros(t.shape))


def road_users(sim: ScenarioRun, walkers: list[Any]) -> list[RoadUser]:
    """The run's pedestrians and cyclists, by renderer id (as :func:`_frame_objects` draws
    them): cyclists (``sim.others``) first, then the walkers."""
    w, ln = CYCLIST_SIZE_M
    out = [RoadUser(tr.plan.vehicle_id, "bicycle", (w, ln, CYCLIST_HEIGHT_M), trajectory=tr)
           for tr in sim.others]
    out += [RoadUser(200 + k, "pedestrian", PEDESTRIAN_SIZE_M, walker=p)
            for k, p in enumerate(walkers)]
    return sorted(out, key=lambda u: u.object_id)


def _uav_rows(cfg: RunConfig, sim: ScenarioRun, first: int, uav_t0: int,
              rng: np.random.Generator, users: list[RoadUser] = ()  # type: ignore[assignment]
              ) -> list[str]:
    """UAV rows of the vehicles, then of ``users`` (their noise is drawn after the vehicles',
    so a vehicle's row is the same with or without road users); with ``users`` every row ends
    in its road-user class (the ``class`` column)."""
    t_end = (first - uav_t0) * 1e-9 + cfg.duration_s + 0.5
    t_uav = np.arange(0.0, t_end, 1.0 / cfg.uav_rate_hz)
    t_sim = t_uav + (uav_t0 - first) * 1e-9 + cfg.start_s
    n = len(t_uav)
    half = cfg.uav_half_extent_m
    boxes = [(tr.plan.vehicle_id, sim.vehicle(tr.plan.vehicle_id, tr.plan.class_name),
              tr.states(t_sim)) for tr in sim.trajectories]
    objs = [(vid, (vc.width_m, vc.length_m, vc.height_m), road_user_class(vc.name), st)
            for vid, vc, st in boxes]
    objs += [(u.object_id, u.size_m, u.name, u.states(t_sim)) for u in users]
    cols = []
    for vid, size, cls, st in objs:
        x = st.x_m + rng.normal(0.0, cfg.uav_pos_sigma_m, n)
        y = st.y_m + rng.normal(0.0, cfg.uav_pos_sigma_m, n)
        yaw = np.asarray(wrap_angle(st.yaw_rad + rng.normal(0.0, cfg.uav_yaw_sigma_rad, n)))
        seen = (np.abs(st.x_m) <= half) & (np.abs(st.y_m) <= half)
        tail = f",{cls}\n" if users else "\n"
        cols.append((vid, "{:.3f},{:.3f},{:.3f}".format(*size) + tail, x, y, yaw, seen))
    rows = []
    for k, t in enumerate(t_uav):
        for vid, size_tail, x, y, yaw, seen in cols:
            if seen[k]:
                rows.append(f"{t:.6f},{vid},{x[k]:.4f},{y[k]:.4f},{yaw[k]:.6f},{size_tail}")
    return rows


# ------------------------------------------------------------------------------- main
@dataclass(frozen=True, eq=False)
class _Run:
    """Everything prepared for the frame loop of one run."""

    sim: ScenarioRun
    model: CameraModel
    renderer: RoadsideRenderer
    top: TopViewRenderer | None
    light: Lighting
    look: Look | None
    apps: dict[int, Appearance]
    walkers: list[Any]
    road_users: list[RoadUser]
    stamps: np.ndarray
    first_ns: int
    uav_t0_ns: int
    t_frames: np.ndarray
    states: list[Any]
    other_states: list[Any]
    road_user_states: list[Any]
    jpeg_quality: int


def _prepare(cfg: RunConfig, run_dir: Path) -> _Run:
    rng = np.random.default_rng([cfg.seed, cfg.scenario, cfg.run, 2])
    stamps, first, uav_t0 = _stamps(cfg, rng)
    if cfg.traffic == "paper":
        sim = build_scenario(cfg.scenario, cfg.run, cfg.seed, cfg.start_s + cfg.duration_s,
                             cfg.scene)
    else:
        sim = build_traffic(cfg.run, cfg.seed, cfg.start_s + cfg.duration_s, cfg.scene,
                            scenario=cfg.scenario, density=cfg.density,
                            cyclists=cfg.distractors, vru_layout=cfg.vru_layout)
    model, pose = cfg.camera.model(), cfg.camera.pose()
    cal = site_calibration(cfg, model, pose, str(run_dir / "calibration.yaml"))
    save_calibration(cal, run_dir / "calibration.yaml")
    look: Look | None = None
    scene = cfg.scene
    if cfg.look == "random":          # own stream: the standard look's draws stay untouched
        look_rng = np.random.default_rng([cfg.seed, cfg.scenario, cfg.run, 5])
        light = Lighting.sample_wide(look_rng)
        look = Look.sample(look_rng, cfg.run)
        scene = replace(cfg.scene, texture_seed=look.texture_seed)
    else:
        light = Lighting.sample(rng)
    props = default_props(cfg.scene, cfg.camera.position_m[:2]) if cfg.props else ()
    renderer = RoadsideRenderer(model, pose, scene, light, n_sub=cfg.camera.edge_subdivisions,
                                props=props, seed=int(rng.integers(1 << 31)), look=look)
    if sim.appearances is not None:
        apps = dict(sim.appearances)
    else:
        apps = {tr.plan.vehicle_id: fleet_appearance(tr.plan.vehicle_id, rng)
                for tr in sim.trajectories}
    if not cfg.distractors:
        people: list[Any] = []
    elif cfg.traffic == "paper" and cfg.scene.is_standard_layout:
        people = _pedestrians(cfg.scene, rng)
    else:
        people = walkers(cfg.scene, np.random.default_rng([cfg.seed, cfg.scenario, cfg.run, 6]),
                         sim.t0_s, sim.t1_s, layout=cfg.vru_layout, extent_m=cfg.grid_m)
    top = TopViewRenderer(cfg.scene, light, cfg.seed) if cfg.topview else None
    t_frames = cfg.start_s + (stamps - first) * 1e-9
    users = road_users(sim, people)
    return _Run(sim, model, renderer, top, light, look, apps, people, users, stamps, first,
                uav_t0, t_frames, [tr.states(t_frames) for tr in sim.trajectories],
                [tr.states(t_frames) for tr in sim.others],
                [u.states(t_frames) for u in users],
                cfg.jpeg_quality if look is None else look.jpeg_quality)


def _write_frames(cfg: RunConfig, run_dir: Path, r: _Run,
                  progress: Callable[[int, int], None] | None) -> list[str]:
    """Render every frame into the bag (and topview/); returns the truth.csv rows."""
    frame_rng = np.random.default_rng([cfg.seed, cfg.scenario, cfg.run, 3])
    truth: list[str] = []
    m = r.model
    dm = "equidistant" if m.kind == "fisheye" else "plumb_bob"
    if r.top is not None:
        (run_dir / "topview").mkdir()
    with BagWriter(run_dir / "bag", storage="mcap") as bag:
        bag.add_topic(IMAGE_TOPIC, COMPRESSED_IMAGE)
        bag.add_topic(INFO_TOPIC, CAMERA_INFO)
        for i, stamp in enumerate(int(s) for s in r.stamps):
            objs = _frame_objects(i, float(r.t_frames[i]), r.sim, r.states, r.apps, r.walkers,
                                  r.other_states)
            res = r.renderer.render(objs, frame_rng)
            ok, buf = cv2.imencode(".jpg", res.image_bgr,
                                   [cv2.IMWRITE_JPEG_QUALITY, r.jpeg_quality])
            if not ok:
                raise ImageError(f"JPEG encoding of frame {i} of {run_dir} failed")
            bag.write(INFO_TOPIC, stamp,
                      camera_info(stamp, FRAME_ID, m.width, m.height, m.K, m.dist, dm))
            bag.write(IMAGE_TOPIC, stamp, compressed_image(stamp, FRAME_ID, buf.tobytes()))
            truth.extend(_truth_rows(i, stamp, r.sim, r.states, r.renderer, res,
                                     r.road_users, r.road_user_states))
            if r.top is not None:
                cv2.imwrite(str(run_dir / "topview" / f"{i:06d}.jpg"), r.top.render(objs),
                            [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
            if progress is not None:
                progress(i + 1, cfg.n_frames)
    return truth


def record_run(cfg: RunConfig, run_dir: Path | str,
               progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Generate the run into ``run_dir``; returns the run.json dict.

    Files of an earlier run there (only the names this module writes) are replaced; other
    files (a README) are left alone. ``progress(frames_done, n_frames)`` after each frame.
    """
    run_dir = Path(run_dir)
    _clear(run_dir)
    r = _prepare(cfg, run_dir)
    _write_csv(run_dir / "truth.csv", TRUTH_COLUMNS, _write_frames(cfg, run_dir, r, progress))
    uav_rng = np.random.default_rng([cfg.seed, cfg.scenario, cfg.run, 4])
    _write_csv(run_dir / "uav_tracks.csv", UAV_COLUMNS + (("class",) if r.road_users else ()),
               _uav_rows(cfg, r.sim, r.first_ns, r.uav_t0_ns, uav_rng, r.road_users))
    meta = _run_meta(cfg, r.sim, r.first_ns, r.uav_t0_ns, r.light, r.apps, r.top is not None)
    if r.road_users:
        meta["road_users"] = [{"vehicle_id": u.object_id, "class": u.name,
                               "width_m": u.size_m[0], "length_m": u.size_m[1],
                               "height_m": u.size_m[2]} for u in r.road_users]
    if r.look is not None:
        meta["look"] = {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in asdict(r.look).items()}
    if r.sim.info:
        meta["traffic"] = dict(r.sim.info)
    write_text(run_dir / "run.json", json.dumps(meta, indent=1, sort_keys=True) + "\n")
    return meta


def _frame_objects(i: int, t_s: float, sim: ScenarioRun, states: list[Any],
                   apps: dict[int, Appearance], walkers: list[Any],
                   other_states: list[Any] = ()) -> list[SceneObject]:  # type: ignore[assignment]
    objs = [SceneObject(tr.plan.vehicle_id, sim.vehicle(tr.plan.vehicle_id,
                                                        tr.plan.class_name).mesh,
                        apps[tr.plan.vehicle_id], float(st.x_m[i]), float(st.y_m[i]),
                        float(st.yaw_rad[i])) for tr, st in zip(sim.trajectories, states,
                                                                strict=True)]
    for k, w in enumerate(walkers):
        if isinstance(w, Walker):
            x, y, yaw = w.pose(t_s)
            objs.append(SceneObject(200 + k, pedestrian_mesh(), w.appearance, x, y, yaw))
        else:
            p0, v, app = w
            objs.append(SceneObject(200 + k, pedestrian_mesh(), app, float(p0[0] + v[0] * t_s),
                                    float(p0[1] + v[1] * t_s), float(np.arctan2(v[1], v[0]))))
    for tr, st in zip(sim.others, other_states, strict=True):
        oid = tr.plan.vehicle_id
        objs.append(SceneObject(oid, cyclist_mesh(), _rider(sim, oid), float(st.x_m[i]),
                                float(st.y_m[i]), float(st.yaw_rad[i])))
    return objs


def _rider(sim: ScenarioRun, object_id: int) -> Appearance:
    rng = np.random.default_rng([sim.seed, sim.scenario, sim.run, object_id, 8])
    return Appearance({"clothes": tuple(float(c) for c in rng.uniform(30, 220, 3))})


def _truth_rows(i: int, stamp: int, sim: ScenarioRun, states: list[Any],
                renderer: RoadsideRenderer, res: Any, users: list[RoadUser] = (),  # type: ignore[assignment]
                user_states: list[Any] = ()) -> list[str]:  # type: ignore[assignment]
    """Frame ``i``'s rows: the truth vehicles, then the pedestrians and cyclists ``users``."""
    objs = [(tr.plan.vehicle_id, sim.vehicle(tr.plan.vehicle_id, tr.plan.class_name), st)
            for tr, st in zip(sim.trajectories, states, strict=True)]
    boxes = [(vid, vc.name, (vc.width_m, vc.length_m, vc.height_m), st) for vid, vc, st in objs]
    boxes += [(u.object_id, u.name, u.size_m, st)
              for u, st in zip(users, user_states, strict=True)]
    xy = np.array([[st.x_m[i], st.y_m[i]] for *_, st in boxes])
    inside = renderer.in_image(xy)
    rows = []
    for k, (vid, name, (w, ln, h), st) in enumerate(boxes):
        rows.append(f"{i},{stamp},{vid},{name},{st.x_m[i]:.4f},{st.y_m[i]:.4f},"
                    f"{st.yaw_rad[i]:.6f},{w:.3f},{ln:.3f},{h:.3f},"
                    f"{st.speed_mps[i]:.4f},{st.vx_mps[i]:.4f},{st.vy_mps[i]:.4f},"
                    f"{st.yaw_rate_rps[i]:.5f},{int(inside[k])},"
                    f"{res.visible_fraction(vid):.4f}\n")
    return rows


def _run_meta(cfg: RunConfig, sim: ScenarioRun, first: int, uav_t0: int, light: Lighting,
              apps: dict[int, Appearance], topview: bool) -> dict[str, Any]:
    vehicles = []
    for tr in sim.trajectories:
        vc, p = sim.vehicle(tr.plan.vehicle_id, tr.plan.class_name), tr.plan
        m = p.path.movement
        vehicles.append({"vehicle_id": p.vehicle_id, "class": vc.name, "width_m": vc.width_m,
                         "length_m": vc.length_m, "height_m": vc.height_m,
                         "movement": m.name, "lane_in": m.lane_in, "lane_out": m.lane_out,
                         "v_des_mps": round(p.v_des_mps, 4),
                         "hold_until_s": None if p.hold_until_s is None else
                         (str(p.hold_until_s) if not np.isfinite(p.hold_until_s)
                          else round(p.hold_until_s, 4)),
                         "colours_bgr": {k: [round(c, 2) for c in v]
                                         for k, v in apps[p.vehicle_id].colours.items()}})
    files = ["bag", "truth.csv", "uav_tracks.csv", "calibration.yaml"] + \
        (["topview"] if topview else [])
    return {"format": RUN_FORMAT, "version": 1, "scenario": cfg.scenario, "run": cfg.run,
            "seed": cfg.seed, "fps": cfg.fps, "duration_s": cfg.duration_s,
            "start_s": cfg.start_s,
            "n_frames": cfg.n_frames, "first_stamp_ns": first, "uav_t0_stamp_ns": uav_t0,
            "uav_rate_hz": cfg.uav_rate_hz, "uav_view_m": [-cfg.uav_half_extent_m,
                                                           cfg.uav_half_extent_m] * 2,
            "image_topic": IMAGE_TOPIC, "camera_info_topic": INFO_TOPIC, "frame_id": FRAME_ID,
            "width": cfg.camera.width, "height": cfg.camera.height,
            "camera_model": "fisheye" if cfg.camera.fisheye else "pinhole",
            "lighting": {k: (list(v) if isinstance(v, tuple) else v)
                         for k, v in asdict(light).items()},
            "vehicles": vehicles, "files": files, "generator": cfg.to_dict()}
