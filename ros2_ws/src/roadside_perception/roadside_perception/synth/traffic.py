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
           "legal_movements", "build_traffic", "Walker", "walkers", "remove_overlaps"]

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
                  density: str | None = None, cyclists: bool = True) -> ScenarioRun:
    """Plans and simulates one random-traffic run over [-lead_s, duration_s + 1] seconds."""
    if scenario < TRAFFIC_SCENARIO or run < 1:
        raise ConfigError(f"traffic scenario {scenario!r} run {run!r}; expected scenario >= "
                          f"{TRAFFIC_SCENARIO} and run >= 1")
    if not 0 < duration_s <= 600:
        raise ConfigError(f"duration_s {duration_s!r}; expected in (0, 600]")
    if density is not None and density not in DENSITIES:
        raise ConfigError(f"density {density!r}; expected one of {DENSITIES!r}")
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
        for k in range(int(rng.integers(0, 4))):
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
    ``t_stop_s``, then standing."""

    p0_m: tuple[float, float]
    vel_mps: tuple[float, float]
    t_start_s: float
    t_stop_s: float
    appearance: Appearance

    def pose(self, t_s: float) -> tuple[float, float, float]:
        dt = float(np.clip(t_s, self.t_start_s, self.t_stop_s)) - self.t_start_s
        return (self.p0_m[0] + self.vel_mps[0] * dt, self.p0_m[1] + self.vel_mps[1] * dt,
                float(np.arctan2(self.vel_mps[1], self.vel_mps[0])))


def walkers(cfg: SceneConfig, rng: np.random.Generator, t0: float, t1: float) -> list[Walker]:
    """Sidewalk walkers (2-6) and crosswalk crossers (1-4) for one run, on the legs that exist
    (in each road's own frame, so they follow a skewed road too)."""
    def side(leg: str) -> float:
        return road_of(cfg, leg).half_width_m + cfg.curb_width_m + cfg.verge_m \
            + cfg.sidewalk_width_m / 2

    def world(leg: str, along: float, across: float, v_along: float, v_across: float
              ) -> tuple[tuple[float, float], tuple[float, float]]:
        p = from_road_frame(cfg, leg, along, across)
        q = from_road_frame(cfg, leg, along + v_along, across + v_across)
        return p, (q[0] - p[0], q[1] - p[1])

    out = []
    legs = cfg.legs
    for _ in range(int(rng.integers(2, 7))):
        leg = legs[int(rng.integers(len(legs)))]
        sgn = 1.0 if leg in "NE" else -1.0
        speed = float(rng.uniform(0.9, 1.7) * rng.choice([-1.0, 1.0]))
        along = sgn * float(rng.uniform(cfg.clearance_m(leg) + 3.0, 35.0))
        across = float(rng.choice([-1.0, 1.0])) * side(leg)
        p0, vel = world(leg, along, across, speed, 0.0)
        out.append(Walker(p0, vel, t0, t1, _clothes(rng)))
    if cfg.crosswalks:
        cross = sum(cfg.crosswalk_m) / 2
        for _ in range(int(rng.integers(1, 5))):
            leg = legs[int(rng.integers(len(legs)))]
            sgn = 1.0 if leg in "NE" else -1.0
            speed = float(rng.uniform(1.0, 1.6))
            start = float(rng.uniform(t0, t1 - 5.0))
            across = float(rng.choice([-1.0, 1.0])) * side(leg)
            along = sgn * cross + float(rng.uniform(-0.8, 0.8))
            p0, vel = world(leg, along, across, 0.0, -np.sign(across) * speed)
            out.append(Walker(p0, vel, start, start + 2 * side(leg) / speed, _clothes(rng)))
    return out


def _clothes(rng: np.random.Generator) -> Appearance:
    return Appearance({"clothes": tuple(float(c) for c in rng.uniform(30, 220, 3)),
                       "trousers": tuple(float(c) for c in rng.uniform(20, 160, 3))})
