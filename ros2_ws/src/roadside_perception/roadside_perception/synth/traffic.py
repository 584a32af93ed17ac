"""Diverse random traffic for the site twin: every legal movement, random departures, speeds,
gaps, stop-line holds, lane changes, densities from sparse to queued, plus cyclists and
pedestrians (road users with truth rows, never vehicle labels).

A traffic run is a pure function of ``(seed, scenario, run)`` (scenario >= ``TRAFFIC_SCENARIO``
so that its dataset names never collide with the paper's scenarios 1-4):

- Density (``DENSITIES``): how many vehicles over the run (``DENSITY_VEHICLES``); ``queued``
  adds a long red phase so queues form at the stop lines.
- Control: ``signal`` (two phases, east-west and north-south, with an all-red gap; a vehicle
  arriving on red holds at its stop line until its green), ``stop`` (every vehicle holds for
  a moment, then goes when the box is free of other legs) or ``free`` (no holds; the IDM's
  look-ahead makes vehicles yield to what is in their path).
- Movements (:func:`legal_movements`): each approach x left / straight / right / U where
  legal: lefts and U-turns from the inner lane, rights from the outer lane, straight in any
  lane; a U-turn needs a radius of at least ``U_MIN_RADIUS_M`` (two lanes per direction).
- Per vehicle: a catalogue vehicle (:mod:`.catalogue`, never one of the five flown ones), a
  movement, its time at the stop line, desired speed, lateral offset, sometimes a lane change
  on the approach, sometimes standing at the line for the whole run.
- Vehicles whose footprints would overlap (the IDM does not model every conflict of a busy
  unsignalised box) are removed, latest arrival first, and the rest simulated again, so no two
  footprints ever intersect.
- Cyclists ride the outer lane's right edge (ids ``CYCLIST_ID0``+, simulated with the traffic
  so cars queue behind them); pedestrians walk the sidewalks and cross at the crosswalks
  (:class:`Walker`). Neither is a truth vehicle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .catalogue import A_MAX_CLASS, CYCLIST_SIZE_M, random_vehicle
from .motion import V_MAX, Plan, Trajectory, simulate
from .paths import ENTRY_M, U_MIN_RADIUS_M, Movement, build_path, turn_kind
from .scenarios import ScenarioRun, _sat, _spread_queue
from .scene import SceneConfig, from_road_frame, lane_offset_m, road_of
from .vehicles import Appearance

__all__ = ["TRAFFIC_SCENARIO", "DENSITIES", "DENSITY_VEHICLES", "CONTROLS", "CYCLIST_ID0",
           "VRU_LAYOUTS", "CYCLISTS", "KERB_WAITERS", "KERB_WAIT_S", "kerbs", "legal_movements",
           "build_traffic", "Walker", "walkers", "sidewalk_stretches", "remove_overlaps"]

TRAFFIC_SCENARIO = 10
DENSITIES = ("sparse", "medium", "dense", "queued")
DENSITY_VEHICLES = {"sparse": (2, 5), "medium": (5, 9), "dense": (9, 14), "queued": (12, 18)}
CONTROLS = ("signal", "stop", "free")
KIND_WEIGHTS = {"straight": 0.42, "left": 0.24, "right": 0.24, "u": 0.10}
CYCLIST_ID0 = 150
SIM_DT_S = 0.04


def lanes_of(cfg: SceneConfig, leg: str) -> int:
    """Lanes per direction on ``leg``'s road."""
    return road_of(cfg, leg).lanes


def legal_movements(cfg: SceneConfig) -> tuple[Movement, ...]:
    """Every legal movement of the site (see the module docstring); a T-junction has no
    movement from or to its missing leg."""
    out: list[Movement] = []
    for frm in cfg.legs:
        n_in = lanes_of(cfg, frm)
        for to in cfg.legs:
            n_out = lanes_of(cfg, to)
            kind = turn_kind(Movement(frm, to), cfg)
            if kind == "straight":
                out += [Movement(frm, to, k, k) for k in range(min(n_in, n_out))]
            elif kind == "left":
                out += [Movement(frm, to, 0, j) for j in sorted({0, n_out - 1})]
            elif kind == "right":
                out.append(Movement(frm, to, n_in - 1, n_out - 1))
            elif (lane_offset_m(cfg, 0, frm) + lane_offset_m(cfg, n_in - 1, frm)) / 2 \
                    >= U_MIN_RADIUS_M:
                out.append(Movement(frm, to, 0, n_in - 1))
    return tuple(out)


@dataclass(frozen=True)
class _Signal:
    green_ew_s: float
    green_ns_s: float
    all_red_s: float
    offset_s: float

    @property
    def cycle_s(self) -> float:
        return self.green_ew_s + self.green_ns_s + 2 * self.all_red_s

    def green_start(self, leg: str, t: float) -> float | None:
        """None when ``leg`` has green at ``t``, else the start of its next green."""
        start = 0.0 if leg in "EW" else self.green_ew_s + self.all_red_s
        length = self.green_ew_s if leg in "EW" else self.green_ns_s
        c = self.cycle_s
        ph = (t - self.offset_s - start) % c
        if ph < length - 1.5:                 # not in the last 1.5 s (amber)
            return None
        return t + (c - ph)


def _plan(cfg: SceneConfig, rng: np.random.Generator, vid: int, m: Movement, cls: str,
          length: float, width: float, a_max: float, v: float, arrive: float,
          hold: float | None, t0: float, t1: float, lateral: float,
          lane_change: tuple[float, float, float] | None) -> Plan:
    path = build_path(cfg, m, lateral, float(rng.uniform(0.0, 0.08)),
                      float(rng.uniform(0, 2 * np.pi)), exit_m=60.0 + V_MAX * (t1 - t0),
                      lane_change=lane_change)
    front_stop = path.stop_s_m - 0.8
    if hold is not None and not np.isfinite(hold):
        s0, v0 = front_stop - length / 2, 0.0
    else:
        s0 = max(length, front_stop - length / 2 - v * (arrive - t0))
        v0 = float(np.clip(v * rng.uniform(0.85, 1.1), 3.0, V_MAX - 0.5))
    return Plan(vid, cls, length, width, path, v, s0, v0, a_max, hold)


def _pick_movement(moves: tuple[Movement, ...], rng: np.random.Generator,
                   big: bool, cfg: SceneConfig) -> Movement:
    kinds = [k for k in KIND_WEIGHTS if any(turn_kind(m, cfg) == k for m in moves)
             and not (big and k == "u")]
    p = np.array([KIND_WEIGHTS[k] for k in kinds])
    kind = kinds[int(rng.choice(len(kinds), p=p / p.sum()))]
    pool = [m for m in moves if turn_kind(m, cfg) == kind]
    return pool[int(rng.integers(len(pool)))]


def build_traffic(run: int, seed: int, duration_s: float, cfg: SceneConfig | None = None,
                  lead_s: float = 4.0, scenario: int = TRAFFIC_SCENARIO,
                  density: str | None = None, cyclists: bool = True,
                  vru_layout: str = "near") -> ScenarioRun:
    """Plans and simulates one random-traffic run over [-lead_s, duration_s + 1] seconds;
    with ``cyclists``, ``CYCLISTS[vru_layout]`` of them."""
    if scenario < TRAFFIC_SCENARIO or run < 1:
        raise ConfigError(f"traffic scenario {scenario!r} run {run!r}; expected scenario >= "
                          f"{TRAFFIC_SCENARIO} and run >= 1")
    if not 0 < duration_s <= 600:
        raise ConfigError(f"duration_s {duration_s!r}; expected in (0, 600]")
    if density is not None and density not in DENSITIES:
        raise ConfigError(f"density {density!r}; expected one of {DENSITIES!r}")
    if vru_layout not in VRU_LAYOUTS:
        raise ConfigError(f"vru_layout {vru_layout!r}; expected one of {VRU_LAYOUTS!r}")
    cfg = cfg or SceneConfig()
    rng = np.random.default_rng([seed, scenario, run, 21])
    t0, t1 = -float(lead_s), float(duration_s) + 1.0
    density = density or DENSITIES[int(rng.integers(len(DENSITIES)))]
    control = "signal" if density == "queued" else CONTROLS[int(rng.choice(3, p=[0.5, 0.3,
                                                                                 0.2]))]
    red_long = density == "queued"
    sig = _Signal(float(rng.uniform(14, 22) if red_long else rng.uniform(7, 14)),
                  float(rng.uniform(14, 22) if red_long else rng.uniform(7, 14)),
                  float(rng.uniform(1.5, 3.0)), float(rng.uniform(0, 40)))
    moves = legal_movements(cfg)
    lo, hi = DENSITY_VEHICLES[density]
    n_veh = int(rng.integers(lo, hi + 1))
    span = max(t1 - 1.0 - (t0 + 2.0), 1.0)
    plans: list[Plan] = []
    vehicles, apps, arrivals = {}, {}, {}
    standing_lanes: set[tuple[str, int]] = set()
    for k in range(n_veh):
        vid = k + 1
        cat = random_vehicle(rng)
        vc = cat.vclass
        big = vc.name in ("bus", "truck")
        m = _pick_movement(moves, rng, big, cfg)
        arrive = t0 + 2.0 + float(rng.uniform(0.0, span))
        v = float(rng.uniform(6.0, 14.0)) * (0.8 if big else 1.0)
        hold: float | None = None
        if control == "signal":
            g = sig.green_start(m.frm, arrive)
            hold = None if g is None else g + float(rng.uniform(0.2, 1.0))
        elif control == "stop":
            hold = arrive + float(rng.uniform(0.3, 2.0))
        lane_key = (m.frm, m.lane_in)
        if rng.random() < 0.06 and lane_key not in standing_lanes and turn_kind(m, cfg) != "u":
            hold = float("inf")
            standing_lanes.add(lane_key)
        lateral = float(rng.uniform(-0.35, 0.35)) * (0.3 if big else 1.0)
        lane_change = None
        n_lanes = lanes_of(cfg, m.frm)
        if n_lanes > 1 and hold != float("inf") and rng.random() < 0.2:
            others = [j for j in range(n_lanes) if j != m.lane_in]
            start = others[int(rng.integers(len(others)))]
            end_s = ENTRY_M - cfg.stop_line_m - float(rng.uniform(15.0, 40.0))
            lane_change = (lane_offset_m(cfg, m.lane_in, m.frm)
                           - lane_offset_m(cfg, start, m.frm), end_s,
                           float(rng.uniform(20.0, 35.0)))
        plans.append(_plan(cfg, rng, vid, m, vc.name, vc.length_m, vc.width_m,
                           A_MAX_CLASS[vc.name], v, arrive, hold, t0, t1, lateral, lane_change))
        vehicles[vid], apps[vid], arrivals[vid] = vc, cat.appearance, arrive
    if cyclists:
        w, ln = CYCLIST_SIZE_M
        rides = [m for m in moves if turn_kind(m, cfg) in ("straight", "right")
                 and m.lane_in == lanes_of(cfg, m.frm) - 1]
        lo_c, hi_c = CYCLISTS[vru_layout]
        for k in range(int(rng.integers(lo_c, hi_c + 1))):
            m = rides[int(rng.integers(len(rides)))]
            edge = -(road_of(cfg, m.frm).lane_width_m / 2 - 0.75)
            arrive = t0 + 2.0 + float(rng.uniform(0.0, span))
            vid = CYCLIST_ID0 + k
            plans.append(_plan(cfg, rng, vid, m, "cyclist", ln, w, 1.0,
                               float(rng.uniform(3.5, 7.0)), arrive, None, t0, t1, edge, None))
            arrivals[vid] = arrive
    plans = _spread_queue(plans)
    trajs = remove_overlaps(plans, t0, t1, cfg, arrivals)
    cars = tuple(tr for tr in trajs if tr.plan.vehicle_id < CYCLIST_ID0)
    others = tuple(tr for tr in trajs if tr.plan.vehicle_id >= CYCLIST_ID0)
    kept = {tr.plan.vehicle_id for tr in cars}
    return ScenarioRun(scenario, run, seed, cars, t0, t1,
                       vehicles={k: v for k, v in vehicles.items() if k in kept},
                       appearances={k: v for k, v in apps.items() if k in kept},
                       others=others,
                       info={"density": density, "control": control,
                             "n_planned": n_veh, "n_vehicles": len(cars),
                             "n_cyclists": len(others)})


def _footprint(tr: Trajectory, st: object, k: int) -> tuple[np.ndarray, ...]:
    c, s = np.cos(st.yaw_rad[k]), np.sin(st.yaw_rad[k])  # type: ignore[attr-defined]
    return (np.array([st.x_m[k], st.y_m[k]]),  # type: ignore[attr-defined]
            np.array([[c, s], [-s, c]]), np.array([tr.plan.length_m / 2, tr.plan.width_m / 2]))


def _first_overlap(trajs: list[Trajectory], t: np.ndarray) -> tuple[int, int] | None:
    states = [tr.states(t) for tr in trajs]
    xy = np.stack([np.column_stack([st.x_m, st.y_m]) for st in states])      # (N, T, 2)
    reach = np.array([np.hypot(tr.plan.length_m, tr.plan.width_m) / 2 for tr in trajs])
    for a in range(len(trajs)):
        for b in range(a + 1, len(trajs)):
            d = np.linalg.norm(xy[a] - xy[b], axis=1)
            for k in np.flatnonzero(d < reach[a] + reach[b]):
                if _sat(_footprint(trajs[a], states[a], k), _footprint(trajs[b], states[b], k)):
                    return a, b
    return None


def remove_overlaps(plans: list[Plan], t0: float, t1: float, cfg: SceneConfig,
                    arrivals: dict[int, float], max_rounds: int = 12) -> list[Trajectory]:
    """Simulate; while two footprints intersect, drop the later arrival and simulate again."""
    plans = list(plans)
    t = np.arange(t0, t1, 0.2)
    for _ in range(max_rounds):
        trajs = simulate(plans, t0, t1, dt_s=SIM_DT_S, box_half_m=cfg.box_half_m + 0.5)
        hit = _first_overlap(trajs, t)
        if hit is None:
            return trajs
        a, b = (plans[i].vehicle_id for i in hit)
        drop = a if arrivals[a] > arrivals[b] else b
        plans = [p for p in plans if p.vehicle_id != drop]
    trajs = simulate(plans, t0, t1, dt_s=SIM_DT_S, box_half_m=cfg.box_half_m + 0.5)
    while (hit := _first_overlap(trajs, t)) is not None:        # rare: keep dropping
        drop_i = max(hit)
        plans.pop(drop_i)
        trajs.pop(drop_i)
    return trajs


@dataclass(frozen=True, eq=False)
class Walker:
    """A pedestrian: at ``p0_m`` until ``t_start_s``, then walking at ``vel_mps`` until
    ``t_stop_s``; then standing there, or, with ``then``, the next part of the walk (a walker
    that starts where this one stops, at ``then.t_start_s >= t_stop_s``: a wait at the kerb,
    the crossing, the walk on). The appearance is the first part's."""

    p0_m: tuple[float, float]
    vel_mps: tuple[float, float]
    t_start_s: float
    t_stop_s: float
    appearance: Appearance
    then: Walker | None = None

    def __post_init__(self) -> None:
        nxt = self.then
        if nxt is None:
            return
        end = self.end_m
        if nxt.t_start_s < self.t_stop_s or np.hypot(nxt.p0_m[0] - end[0],
                                                     nxt.p0_m[1] - end[1]) > 1e-6:
            raise ConfigError(f"Walker: the next part starts at {nxt.p0_m!r} at "
                              f"t={nxt.t_start_s!r} s; expected where this part stops, {end!r}, "
                              f"at t >= {self.t_stop_s!r} s")

    @property
    def end_m(self) -> tuple[float, float]:
        """Where this part of the walk stops."""
        dt = self.t_stop_s - self.t_start_s
        return (self.p0_m[0] + self.vel_mps[0] * dt, self.p0_m[1] + self.vel_mps[1] * dt)

    def parts(self) -> list[Walker]:
        """This part and every ``then`` after it, in time order."""
        out, w = [], self
        while w is not None:
            out.append(w)
            w = w.then
        return out

    def pose(self, t_s: float) -> tuple[float, float, float]:
        if self.then is not None and t_s > self.t_stop_s:
            return self.then.pose(t_s)
        dt = float(np.clip(t_s, self.t_start_s, self.t_stop_s)) - self.t_start_s
        return (self.p0_m[0] + self.vel_mps[0] * dt, self.p0_m[1] + self.vel_mps[1] * dt,
                float(np.arctan2(self.vel_mps[1], self.vel_mps[0])))

    def track(self, t_s: np.ndarray) -> tuple[np.ndarray, ...]:
        """(x, y, yaw, vx, vy) at times ``t_s``: the poses :meth:`pose` gives, the velocity
        while walking (0 while standing). A waiting walker faces its next part's way."""
        t = np.asarray(t_s, dtype=np.float64)
        parts = self.parts()
        # part k applies from just after part k-1 stops up to its own t_stop_s (last: on)
        which = np.searchsorted(np.array([w.t_stop_s for w in parts[:-1]]), t, side="left")
        out = [np.zeros(t.shape) for _ in range(5)]
        for k, w in enumerate(parts):
            sel = which == k
            if not sel.any():
                continue
            p0, vel = np.asarray(w.p0_m, float), np.asarray(w.vel_mps, float)
            dt = np.clip(t[sel], w.t_start_s, w.t_stop_s) - w.t_start_s
            walking = (t[sel] >= w.t_start_s) & (t[sel] <= w.t_stop_s)
            for o, v in zip(out, (p0[0] + vel[0] * dt, p0[1] + vel[1] * dt,
                                  np.full(dt.shape, float(np.arctan2(vel[1], vel[0]))),
                                  vel[0] * walking, vel[1] * walking), strict=True):
                o[sel] = v
        return tuple(out)


#: pedestrian layouts of a random-traffic run (``walkers(layout=)``): "near" = the first
#: layout (walkers 3-35 m out along each leg, crossers waiting at the kerb from the start);
#: "site" = every sidewalk stretch out to the visible grid, groups, crossers who walk up, wait
#: a few seconds at most and walk on, and more cyclists (``CYCLISTS``); "site_waits" = the
#: same run's "site" pedestrians plus ``KERB_WAITERS`` crossers who wait long at a kerb
#: (``KERB_WAIT_S``), each at a crosswalk end drawn uniformly over every kerb of the site
VRU_LAYOUTS = ("near", "site", "site_waits")
#: cyclists per random-traffic run (inclusive range) by layout
CYCLISTS = {"near": (0, 3), "site": (2, 5), "site_waits": (2, 5)}
#: "site_waits": long kerb waiters per run (inclusive range) and their wait (s, uniform)
KERB_WAITERS = (1, 3)
KERB_WAIT_S = (8.0, 30.0)
#: group sizes of the site layout's sidewalk walkers and their probabilities
GROUP_SIZES = ((1, 0.55), (2, 0.25), (3, 0.12), (4, 0.08))
MAX_WALKERS = 55                  # renderer ids 200..254


def walkers(cfg: SceneConfig, rng: np.random.Generator, t0: float, t1: float,
            layout: str = "near",
            extent_m: tuple[float, float, float, float] | None = None) -> list[Walker]:
    """The pedestrians of one random-traffic run, on the legs that exist (in each road's own
    frame, so they follow a skewed road too).

    ``layout`` "near" (the default, the first layout): sidewalk walkers (2-6) 3-35 m out along
    each leg and crosswalk crossers (1-4) who stand at the kerb until they cross, then stand on
    the far side. "site": 4-10 walking units (a pedestrian, or a group of 2-4 walking together)
    placed uniformly over every sidewalk stretch from the crosswalk out to where it leaves
    ``extent_m`` = (x_min, x_max, y_min, y_max) (the detection grid, required) plus 3 m, near
    and far sidewalks alike, and 1-3 crossers who walk up to a crosswalk, wait 0-4 s, cross
    and walk on along the far sidewalk (nobody stands still for long anywhere).
    "site_waits": exactly the "site" pedestrians of the same ``rng`` state, then 1-3 kerb
    waiters (:func:`_kerb_waiters`: real crossers wait for their signal, up to most of a
    run), each at a crosswalk end drawn uniformly over every kerb, so that standing people
    are taught everywhere, not at a few corners (a place prior: the first layout's phantoms)."""
    if layout not in VRU_LAYOUTS:
        raise ConfigError(f"walkers: layout {layout!r}; expected one of {VRU_LAYOUTS!r}")
    if layout in ("site", "site_waits"):
        if extent_m is None:
            raise ConfigError(f"walkers: layout {layout!r} needs extent_m (x_min, x_max, "
                              "y_min, y_max), the area the camera's grid covers")
        out = _site_walkers(cfg, rng, t0, t1, extent_m)
        if layout == "site_waits":
            out += _kerb_waiters(cfg, rng, t0, t1)
            if len(out) > MAX_WALKERS:
                raise ConfigError(f"walkers: {len(out)} pedestrians; the renderer has ids "
                                  f"for {MAX_WALKERS}")
        return out

    out = []
    legs = cfg.legs
    for _ in range(int(rng.integers(2, 7))):
        leg = legs[int(rng.integers(len(legs)))]
        sgn = 1.0 if leg in "NE" else -1.0
        speed = float(rng.uniform(0.9, 1.7) * rng.choice([-1.0, 1.0]))
        along = sgn * float(rng.uniform(cfg.clearance_m(leg) + 3.0, 35.0))
        across = float(rng.choice([-1.0, 1.0])) * _sidewalk_m(cfg, leg)
        p0, vel = _world(cfg, leg, along, across, speed, 0.0)
        out.append(Walker(p0, vel, t0, t1, _clothes(rng)))
    if cfg.crosswalks:
        cross = sum(cfg.crosswalk_m) / 2
        for _ in range(int(rng.integers(1, 5))):
            leg = legs[int(rng.integers(len(legs)))]
            sgn = 1.0 if leg in "NE" else -1.0
            speed = float(rng.uniform(1.0, 1.6))
            start = float(rng.uniform(t0, t1 - 5.0))
            side = _sidewalk_m(cfg, leg)
            across = float(rng.choice([-1.0, 1.0])) * side
            along = sgn * cross + float(rng.uniform(-0.8, 0.8))
            p0, vel = _world(cfg, leg, along, across, 0.0, -np.sign(across) * speed)
            out.append(Walker(p0, vel, start, start + 2 * side / speed, _clothes(rng)))
    return out


def _sidewalk_m(cfg: SceneConfig, leg: str) -> float:
    """Distance of ``leg``'s sidewalk centre lines from its road's centre line."""
    return road_of(cfg, leg).half_width_m + cfg.curb_width_m + cfg.verge_m \
        + cfg.sidewalk_width_m / 2


def _world(cfg: SceneConfig, leg: str, along: float, across: float, v_along: float,
           v_across: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """World position and velocity of a road-frame point and velocity on ``leg``'s road."""
    p = from_road_frame(cfg, leg, along, across)
    q = from_road_frame(cfg, leg, along + v_along, across + v_across)
    return p, (q[0] - p[0], q[1] - p[1])


def sidewalk_stretches(cfg: SceneConfig, extent_m: tuple[float, float, float, float],
                       margin_m: float = 3.0) -> list[tuple[str, float, float, float]]:
    """(leg, across, s_from, s_to) of every sidewalk stretch: ``across`` the sidewalk's
    centre line in ``leg``'s road frame, ``s_from..s_to`` the distance out along the leg from
    the crosswalk to the last point within ``extent_m`` grown by ``margin_m`` (stretches that
    never enter it are left out)."""
    x0, x1, y0, y1 = extent_m
    cross = sum(cfg.crosswalk_m) / 2
    s = np.arange(cross, 200.0, 0.25)
    out = []
    for leg in cfg.legs:
        sgn = 1.0 if leg in "NE" else -1.0
        for side in (-1.0, 1.0):
            across = side * _sidewalk_m(cfg, leg)
            xy = np.array([from_road_frame(cfg, leg, sgn * v, across) for v in s])
            inside = (xy[:, 0] >= x0 - margin_m) & (xy[:, 0] <= x1 + margin_m) \
                & (xy[:, 1] >= y0 - margin_m) & (xy[:, 1] <= y1 + margin_m)
            if inside.any():
                out.append((leg, across, cross, float(s[np.flatnonzero(inside)[-1]])))
    return out


def _site_walkers(cfg: SceneConfig, rng: np.random.Generator, t0: float, t1: float,
                  extent_m: tuple[float, float, float, float]) -> list[Walker]:
    stretches = sidewalk_stretches(cfg, extent_m)
    if not stretches:
        return []
    lengths = np.array([hi - lo for _, _, lo, hi in stretches])
    sizes = np.array([g for g, _ in GROUP_SIZES])
    p_size = np.array([p for _, p in GROUP_SIZES])
    out: list[Walker] = []
    for _ in range(int(rng.integers(4, 11))):
        leg, across, lo, hi = stretches[int(rng.choice(len(stretches), p=lengths / lengths.sum()))]
        sgn = 1.0 if leg in "NE" else -1.0
        n = int(sizes[int(rng.choice(len(sizes), p=p_size))])
        speed = float(rng.uniform(0.8, 1.7) * rng.choice([-1.0, 1.0]))
        tau = float(rng.uniform(t0, t1))                    # when the unit is at s_tau
        s_tau = float(rng.uniform(lo, hi))
        row_gap = float(rng.uniform(1.0, 1.4))
        lateral = float(rng.uniform(-0.45, 0.45))
        for j in range(n):
            row, col = divmod(j, 2)
            in_row = min(2, n - 2 * row)
            off = lateral if in_row == 1 else (col - 0.5) * 0.8   # side by side: 0.8 m apart
            s0 = s_tau - np.sign(speed) * row * row_gap - speed * (tau - t0)
            p0, vel = _world(cfg, leg, sgn * s0, across + off, sgn * speed, 0.0)
            out.append(Walker(p0, vel, t0, t1, _clothes(rng)))
    if cfg.crosswalks:
        for _ in range(int(rng.integers(1, 4))):
            leg = cfg.legs[int(rng.integers(len(cfg.legs)))]
            cross = sum(cfg.crosswalk_m) / 2 + float(rng.uniform(-0.8, 0.8))
            side = _sidewalk_m(cfg, leg)
            across = float(rng.choice([-1.0, 1.0])) * side
            speed = float(rng.uniform(1.0, 1.6))
            wait = 0.0 if rng.random() < 0.4 else float(rng.uniform(0.5, 4.0))
            t_cross = float(rng.uniform(t0 + wait, t1 - 2.0))
            t_kerb = t_cross - wait
            out.append(_crosser(cfg, leg, across, cross, speed, (t0, t_kerb, t_cross, t1),
                                _clothes(rng)))
    if len(out) > MAX_WALKERS:
        raise ConfigError(f"walkers: {len(out)} pedestrians; the renderer has ids for "
                          f"{MAX_WALKERS}")
    return out


def kerbs(cfg: SceneConfig) -> list[tuple[str, float]]:
    """(leg, across) of every crosswalk end: both sidewalks of each leg with a crosswalk."""
    return [(leg, side * _sidewalk_m(cfg, leg)) for leg in cfg.legs for side in (-1.0, 1.0)] \
        if cfg.crosswalks else []


def _kerb_waiters(cfg: SceneConfig, rng: np.random.Generator, t0: float,
                  t1: float) -> list[Walker]:
    """Crossers who wait long at a kerb: each at a crosswalk end of :func:`kerbs` (uniform),
    waiting ``KERB_WAIT_S`` before crossing at a time drawn over the run and up to half a wait
    after it (so some stand for the whole run, as at a long red); walked up the sidewalk
    before, walk on along the far sidewalk after (the site crossers' parts)."""
    ends = kerbs(cfg)
    if not ends:
        return []
    out: list[Walker] = []
    for _ in range(int(rng.integers(KERB_WAITERS[0], KERB_WAITERS[1] + 1))):
        leg, across = ends[int(rng.integers(len(ends)))]
        cross = sum(cfg.crosswalk_m) / 2 + float(rng.uniform(-0.8, 0.8))
        speed = float(rng.uniform(1.0, 1.6))
        wait = float(rng.uniform(*KERB_WAIT_S))
        t_cross = float(rng.uniform(t0 + 2.0, t1 + 0.5 * wait))
        t_kerb = max(t_cross - wait, t0)
        out.append(_crosser(cfg, leg, across, cross, speed, (t0, t_kerb, t_cross, t1),
                            _clothes(rng)))
    return out


def _crosser(cfg: SceneConfig, leg: str, across: float, cross: float, speed: float,
             times: tuple[float, float, float, float], app: Appearance) -> Walker:
    """A pedestrian who crosses ``leg`` at ``cross`` m along it, from the sidewalk at
    ``across``: walks up that sidewalk (from wherever it was at ``t0``) until ``t_kerb``, waits
    until ``t_cross``, crosses at ``speed`` and walks on outwards along the far sidewalk until
    ``t1``; ``times`` = (t0, t_kerb, t_cross, t1). One walk in three parts (`Walker.then`)."""
    t0, t_kerb, t_cross, t1 = times
    sgn = 1.0 if leg in "NE" else -1.0
    t_over = t_cross + 2 * abs(across) / speed
    p_a, v_a = _world(cfg, leg, sgn * (cross + speed * (t_kerb - t0)), across,
                      -sgn * speed, 0.0)
    p_c, v_c = _world(cfg, leg, sgn * cross, across, 0.0, -np.sign(across) * speed)
    p_o, v_o = _world(cfg, leg, sgn * cross, -across, sgn * speed, 0.0)
    on = Walker(p_o, v_o, t_over, max(t1, t_over), app)
    over = Walker(p_c, v_c, t_cross, t_over, app, then=on)
    return Walker(p_a, v_a, t0, t_kerb, app, then=over)


def _clothes(rng: np.random.Generator) -> Appearance:
    return Appearance({"clothes": tuple(float(c) for c in rng.uniform(30, 220, 3)),
                       "trousers": tuple(float(c) for c in rng.uniform(20, 160, 3))})
