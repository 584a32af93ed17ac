"""Synthetic vehicle trajectories and noisy detections for tracker tests and benchmarks.

A trajectory is built from piecewise-constant (longitudinal acceleration, yaw rate) segments,
integrated with a 1 ms step (no side slip: velocity along the yaw) and sampled at the given
stamps. Frames are F conventions (x East, y North, yaw CCW from East, wrapped).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..detection import Detection
from ..geometry import angle_diff, wrap_angle

__all__ = ["Segment", "Truth", "Detection", "VehicleTruth", "trajectory", "stamps_ns",
           "noisy_detections", "intersection_traffic", "traffic_detections", "score_tracking"]

Array = NDArray[np.float64]


class Segment(NamedTuple):
    duration_s: float
    accel_mps2: float = 0.0
    yaw_rate_rps: float = 0.0


@dataclass(frozen=True)
class Truth:
    """Exact states at ``stamp_ns`` (all arrays shape (N,), float64 except stamps int64)."""

    stamp_ns: NDArray[np.int64]
    x_m: Array
    y_m: Array
    yaw_rad: Array
    speed_mps: Array
    vx_mps: Array
    vy_mps: Array
    yaw_rate_rps: Array
    width_m: float = 1.8
    length_m: float = 4.5


def stamps_ns(duration_s: float, rate_hz: float = 10.0, t0_ns: int = 1_000_000_000) -> NDArray[
        np.int64]:
    """Regular stamps from ``t0_ns`` covering ``duration_s`` (inclusive of t0)."""
    n = int(round(duration_s * rate_hz)) + 1
    return t0_ns + np.round(np.arange(n) * 1e9 / rate_hz).astype(np.int64)


def trajectory(segments: list[Segment], stamps: NDArray[np.int64], *, x0_m: float = 0.0,
               y0_m: float = 0.0, yaw0_rad: float = 0.0, speed0_mps: float = 10.0,
               t_start_ns: int | None = None) -> Truth:
    """Integrate ``segments`` from ``t_start_ns`` (default: first stamp); sample at ``stamps``.

    After the last segment the vehicle keeps its speed and yaw rate 0.
    """
    t0 = int(stamps[0]) if t_start_ns is None else t_start_ns
    t_end = (int(stamps[-1]) - t0) * 1e-9
    step = 1e-3
    n = int(np.ceil(t_end / step)) + 2
    t = np.arange(n) * step
    accel = np.zeros(n)
    omega = np.zeros(n)
    start = 0.0
    for seg in segments:
        sel = (t >= start) & (t < start + seg.duration_s)
        accel[sel], omega[sel] = seg.accel_mps2, seg.yaw_rate_rps
        start += seg.duration_s
    speed = np.maximum(speed0_mps + np.concatenate([[0.0], np.cumsum(accel[:-1]) * step]), 0.0)
    yaw = yaw0_rad + np.concatenate([[0.0], np.cumsum(omega[:-1]) * step])
    x = x0_m + np.concatenate([[0.0], np.cumsum(speed[:-1] * np.cos(yaw[:-1])) * step])
    y = y0_m + np.concatenate([[0.0], np.cumsum(speed[:-1] * np.sin(yaw[:-1])) * step])
    ts = (stamps.astype(np.int64) - t0) * 1e-9
    s = np.interp(ts, t, speed)
    psi = np.interp(ts, t, yaw)
    return Truth(stamp_ns=stamps.astype(np.int64), x_m=np.interp(ts, t, x),
                 y_m=np.interp(ts, t, y), yaw_rad=np.asarray(wrap_angle(psi)), speed_mps=s,
                 vx_mps=s * np.cos(psi), vy_mps=s * np.sin(psi),
                 yaw_rate_rps=np.interp(ts, t, omega))


def noisy_detections(truth: Truth, rng: np.random.Generator, *, pos_std_m: float = 0.3,
                     yaw_std_rad: float = np.deg2rad(3.0), size_std_m: float = 0.15,
                     flip_prob: float = 0.0, score: float = 0.9) -> list[Detection]:
    """One detection per truth sample: Gaussian noise, yaw flipped by π with ``flip_prob``."""
    out = []
    for i in range(len(truth.stamp_ns)):
        yaw = truth.yaw_rad[i] + rng.normal(0.0, yaw_std_rad)
        if rng.random() < flip_prob:
            yaw += np.pi
        out.append(Detection(
            x_m=float(truth.x_m[i] + rng.normal(0.0, pos_std_m)),
            y_m=float(truth.y_m[i] + rng.normal(0.0, pos_std_m)),
            width_m=float(max(truth.width_m + rng.normal(0.0, size_std_m), 0.1)),
            length_m=float(max(truth.length_m + rng.normal(0.0, size_std_m), 0.1)),
            yaw_rad=float(wrap_angle(yaw)), score=score))
    return out


# ---------------------------------------------------------------------------- intersection traffic
@dataclass(frozen=True)
class VehicleTruth:
    """One vehicle of :func:`intersection_traffic`: exact states at every frame stamp."""

    vehicle_id: int
    truth: Truth
    in_view: NDArray[np.bool_]  # (N,) centre inside the observed region at each stamp


def intersection_traffic(seed: int, n_vehicles: int = 74, rate_hz: float = 10.0,
                         wave_s: float = 30.0, region: object | None = None,
                         car_following: str = "acc", max_decel_mps2: float | None = 3.4,
                         ) -> tuple[NDArray[np.int64], list[VehicleTruth]]:
    """Real-style traffic at an unsignalised four-leg intersection, in waves of 8 vehicles.

    Each wave (``wave_s`` long, simulated by :func:`rp.synth.motion.simulate`: car
    following (``car_following``, below), curve speed limits, stop-line holds, jerk-limited
    acceleration) has two queues of up to three vehicles that stop at the line and pull
    away one after another (holds
    staggered by 2–4 s, so the followers stop behind the leader, creep up and stop again), and
    free-flowing vehicles from the other legs; movements are drawn from all twelve (straight,
    left and right turns), desired speeds 7–13 m/s. Waves follow each other on one clock.
    Each wave is simulated on its own and lasts ``wave_s + 15`` s, so it can meet a queue the
    previous wave left: a vehicle whose disc of half its width meets another, earlier kept
    vehicle's (true centres closer than the mean of their widths: the footprints overlap)
    while both are in view is dropped and further waves are drawn (two vehicles in one
    place are physically impossible and no tracker can tell them apart). ``region``
    (``contains((N, 2)) -> (N,) bool``, e.g. a :class:`SensorModel`) sets ``in_view``;
    None: everywhere. Returns the common stamps and one :class:`VehicleTruth` per vehicle
    (ids 1..n_vehicles).

    Realism (``benchmarks/bench_traffic_realism.py``): real routine stops peak near 0.25 g
    (Roenitz et al., "Characteristic vehicular deceleration for known hazards", stop signs)
    and stay mostly within AASHTO's 3.4 m/s² (Wang, Dixon, Li, Ogle, TRR 1937, 2005,
    in-vehicle GPS at stop signs); 5.9 m/s² is the mean only of forced stops 1.6 s before the
    line at a yellow onset (El-Shawarby et al., TRR 2018, 2007). The plain IDM traffic
    (``car_following="idm", max_decel_mps2=None``, the earlier benchmark) has 20 of 74
    vehicles braking harder than 3 m/s² in view, up to 6.4 m/s²: mostly near-collisions in
    the box (this generator has no right-of-way: a crossing vehicle enters the corridor and
    the other brakes at the 7 m/s² clip), partly the IDM's over-braking toward standing
    leaders. So by default the traffic uses the ACC car-following model (Treiber & Kesting,
    :mod:`rp.synth.motion`: stops near the comfortable deceleration) and a vehicle that
    brakes harder than ``max_decel_mps2`` (AASHTO's 3.4 m/s²) while in view is dropped like
    an overlapping one (a near-collision, absent from routine traffic), and further waves
    are drawn; None: keep every vehicle. (The rendered training / held-out runs keep the IDM
    and every vehicle: their golden digests are unchanged.)
    """
    from ..synth.motion import Plan, simulate
    from ..synth.paths import Movement, build_path
    from ..synth.scene import SceneConfig
    from ..synth.vehicles import vehicle_class

    cfg = SceneConfig()
    rng = np.random.default_rng([seed, 15])
    legs = ("N", "E", "S", "W")
    classes = ("sedan", "compact", "suv", "van", "sedan", "truck", "compact", "suv")
    a_max = {"truck": 1.0, "van": 1.4, "suv": 1.8, "sedan": 2.0, "compact": 2.0}
    waves: list[tuple[float, list]] = []  # type: ignore[type-arg]
    kept: list[tuple[NDArray[np.int64], Array, NDArray[np.bool_], float]] = []
    vid = 0
    while vid < n_vehicles:
        if len(waves) > 4 * n_vehicles:  # cannot happen with waves 30 s apart; no endless loop
            raise RuntimeError(f"intersection_traffic: only {vid} of {n_vehicles} vehicles "
                               f"fit without overlaps")
        plans: list[Plan] = []
        queue_legs = rng.choice(legs, size=2, replace=False)
        free_legs = [g for g in legs if g not in queue_legs]
        specs: list[tuple[str, float, float | None]] = []  # (leg, arrive_s, hold_until_s)
        for leg in queue_legs:
            hold = float(rng.uniform(2.0, 5.0))
            arrive = float(rng.uniform(6.0, 9.0))
            for k in range(int(rng.integers(2, 4))):
                specs.append((leg, arrive + 2.5 * k, arrive + hold))
                hold += float(rng.uniform(2.0, 4.0))
        for leg in free_legs:
            specs.append((leg, float(rng.uniform(6.0, 16.0)), None))
        for leg, arrive, hold in specs[:8]:
            if vid + len(plans) >= n_vehicles:
                break
            to = str(rng.choice([g for g in legs if g != leg]))
            lane = 0 if rng.random() < 0.7 else 1
            m = Movement(str(leg), to, lane, lane)
            vc = vehicle_class(classes[len(plans) % len(classes)])
            v = float(rng.uniform(7.0, 13.0))
            path = build_path(cfg, m, float(rng.uniform(-0.3, 0.3)), 0.05,
                              float(rng.uniform(0, 2 * np.pi)), exit_m=60.0 + 15.0 * wave_s)
            s0 = max(vc.length_m, path.stop_s_m - 0.8 - vc.length_m / 2 - v * arrive)
            plans.append(Plan(vid + len(plans) + 1, vc.name, vc.length_m, vc.width_m, path, v,
                              s0, v, a_max[vc.name], hold))
        plans = _spread(plans)
        t_w = len(waves) * wave_s
        accepted = []
        for tr in simulate(plans, 0.0, wave_s + 15.0, box_half_m=cfg.box_half_m + 0.5,
                           car_following=car_following):
            if vid >= n_vehicles:
                break
            # frame k of the common clock is at round(k * 1e9 / rate) ns (stamps_ns)
            k = np.arange(int(np.floor(t_w * rate_hz)), int(np.ceil((t_w + wave_s + 15.0)
                                                                    * rate_hz)) + 1)
            t = np.round(k * 1e9 / rate_hz).astype(np.int64) * 1e-9
            sel = (t >= t_w) & (t <= t_w + wave_s + 15.0)
            k = k[sel]
            st = tr.states(t[sel] - t_w)
            xy = np.column_stack([st.x_m, st.y_m])
            inside = (np.asarray(region.contains(xy), dtype=bool)  # type: ignore[attr-defined]
                      if region is not None else np.ones(len(xy), dtype=bool))
            if any(_footprints_meet(k, xy, inside, tr.plan.width_m, other) for other in kept):
                continue
            if max_decel_mps2 is not None and inside.any() and float(np.min(np.interp(
                    t[sel][inside] - t_w, tr.t_s, tr.a_mps2))) < -max_decel_mps2:
                continue
            kept.append((k, xy, inside, tr.plan.width_m))
            accepted.append((tr, k, st, inside))
            vid += 1
        waves.append((t_w, accepted))
    stamps = stamps_ns(len(waves) * wave_s + 15.0, rate_hz)
    out: list[VehicleTruth] = []
    for _, accepted in waves:
        for tr, k, st, inside in accepted:
            truth = Truth(stamp_ns=stamps[k], x_m=st.x_m, y_m=st.y_m, yaw_rad=st.yaw_rad,
                          speed_mps=st.speed_mps, vx_mps=st.vx_mps, vy_mps=st.vy_mps,
                          yaw_rate_rps=st.yaw_rate_rps, width_m=tr.plan.width_m,
                          length_m=tr.plan.length_m)
            out.append(VehicleTruth(len(out) + 1, truth, inside))
    return stamps, out


def _footprints_meet(k: NDArray[np.int64], xy: Array, inside: NDArray[np.bool_], width_m: float,
                     other: tuple[NDArray[np.int64], Array, NDArray[np.bool_], float]) -> bool:
    """True if two vehicles, both in view at a common frame, have centres closer than the
    mean of their widths there (each footprint contains the disc of half its width)."""
    k2, xy2, inside2, width2 = other
    _, a, b = np.intersect1d(k, k2, assume_unique=True, return_indices=True)
    both = inside[a] & inside2[b]
    if not both.any():
        return False
    d = np.hypot(*(xy[a[both]] - xy2[b[both]]).T)
    return bool(np.min(d) < 0.5 * (width_m + width2))


def _spread(plans: list) -> list:  # type: ignore[type-arg]
    """Vehicles starting in the same lane keep a safe gap (followers moved back)."""
    from ..synth.motion import Plan

    out = list(plans)
    order = sorted(range(len(out)), key=lambda i: -out[i].s0_m)
    last: dict[tuple[str, int], int] = {}
    for i in order:
        p = out[i]
        key = (p.path.movement.frm, p.path.movement.lane_in)
        if key in last:
            a = out[last[key]]
            need = (a.length_m + p.length_m) / 2 + 4.0 + 1.5 * p.v0_mps
            if a.s0_m - p.s0_m < need:
                p = Plan(p.vehicle_id, p.class_name, p.length_m, p.width_m, p.path, p.v_des_mps,
                         max(0.0, a.s0_m - need), p.v0_mps, p.a_max_mps2, p.hold_until_s)
                out[i] = p
        last[key] = i
    return out


def traffic_detections(stamps: NDArray[np.int64], vehicles: list[VehicleTruth],
                       rng: np.random.Generator, *, pos_std_m: float = 0.3,
                       yaw_std_rad: float = np.deg2rad(3.0), flip_prob: float = 0.05,
                       miss_prob: float = 0.05, size_std_m: float = 0.15,
                       score: float = 0.9) -> list[list[Detection]]:
    """Per stamp, one noisy detection per vehicle in view (missed with ``miss_prob``)."""
    index = {int(s): k for k, s in enumerate(stamps)}
    frames: list[list[Detection]] = [[] for _ in stamps]
    for veh in vehicles:
        tr = veh.truth
        for i, s in enumerate(tr.stamp_ns):
            if not veh.in_view[i] or rng.random() < miss_prob:
                continue
            yaw = tr.yaw_rad[i] + rng.normal(0.0, yaw_std_rad)
            if rng.random() < flip_prob:
                yaw += np.pi
            frames[index[int(s)]].append(Detection(
                x_m=float(tr.x_m[i] + rng.normal(0.0, pos_std_m)),
                y_m=float(tr.y_m[i] + rng.normal(0.0, pos_std_m)),
                width_m=float(max(tr.width_m + rng.normal(0.0, size_std_m), 0.1)),
                length_m=float(max(tr.length_m + rng.normal(0.0, size_std_m), 0.1)),
                yaw_rad=float(wrap_angle(yaw)), score=score))
    for f in frames:
        rng.shuffle(f)  # type: ignore[arg-type]
    return frames


def score_tracking(stamps: NDArray[np.int64], vehicles: list[VehicleTruth],
                   outputs: list[list[Any]], gate_m: float = 2.0,
                   stopped_below_mps: float = 0.05, min_stand_s: float = 2.0,
                   records: list[dict[str, float]] | None = None) -> dict[str, float]:
    """Scores of published tracks (``outputs[k]``: the tracks published at ``stamps[k]``,
    anything with ``track_id, x_m, y_m, speed_mps, yaw_rad``) against the truth.

    Per frame, published tracks and in-view vehicles are paired by minimum total centre
    distance within ``gate_m`` (Hungarian). Keys: ``speed_rmse``, ``speed_p95`` (|Δv|),
    ``stopped_mean_speed`` (mean reported speed of matched vehicles standing: truth speed <
    ``stopped_below_mps`` throughout a standstill of at least ``min_stand_s``, all its frames),
    ``rmse_first_s`` / ``rmse_settled`` (the first second after a track is first published /
    later), ``heading_p95_deg`` (|Δyaw|), ``rmse_low_accel`` / ``rmse_high_accel``
    (|a| < 0.5 / > 1.5 m/s²), ``ghost_frames_max`` / ``ghost_frames_mean`` (frames a vehicle's
    last track is still published after the vehicle left the view), ``id_switches``,
    ``fragmented`` (vehicles matched to more than one id), ``false_tracks`` (published
    unmatched track-frames while no vehicle left the view in the last 2 s), ``coverage``
    (matched / in-view vehicle frames), ``vehicles``.

    ``records``: if given, one dict per matched (vehicle, track) pair is appended, for error
    budgets (``benchmarks/bench_kinematics.py --breakdown``): ``vehicle``, ``row`` (index into
    the vehicle's truth), ``frame``, ``track_id``, ``dv``, ``dyaw`` (rad), ``accel``,
    ``young`` (first second), ``standing``, ``moving`` / ``coasting`` (the track's flags).
    """
    from scipy.optimize import linear_sum_assignment

    index = {int(s): k for k, s in enumerate(stamps)}
    per_frame: list[list[tuple[int, int]]] = [[] for _ in stamps]  # (vehicle idx, row idx)
    standing = []
    for v_i, veh in enumerate(vehicles):
        for r, s in enumerate(veh.truth.stamp_ns):
            if veh.in_view[r]:
                per_frame[index[int(s)]].append((v_i, r))
        slow = veh.truth.speed_mps < stopped_below_mps
        stand = np.zeros(len(slow), dtype=bool)
        i = 0
        while i < len(slow):
            j = i
            while j < len(slow) and slow[j]:
                j += 1
            if j > i and (veh.truth.stamp_ns[j - 1] - veh.truth.stamp_ns[i]) * 1e-9 >= min_stand_s:
                stand[i:j] = True
            i = j + 1 if j == i else j
        standing.append(stand)
    dv, dyaw, accel, stopped, young = [], [], [], [], []
    first_seen: dict[int, int] = {}
    ids: list[list[int]] = [[] for _ in vehicles]
    last_in_view = [int(veh.truth.stamp_ns[np.flatnonzero(veh.in_view)[-1]])
                    if veh.in_view.any() else -1 for veh in vehicles]
    # a vehicle leaves the view (and can leave a ghost) only if its truth goes on after that
    exits = [bool(veh.in_view.any()) and not bool(veh.in_view[-1]) for veh in vehicles]
    last_id: dict[int, int] = {}
    n_in_view = n_matched = false_tracks = 0
    published_ids: list[set[int]] = []
    for k, tracks in enumerate(outputs):
        pairs = per_frame[k]
        n_in_view += len(pairs)
        published_ids.append({int(t.track_id) for t in tracks})
        for t in tracks:
            first_seen.setdefault(int(t.track_id), int(stamps[k]))
        if not tracks:
            continue
        txy = np.array([[t.x_m, t.y_m] for t in tracks])
        matched_t: set[int] = set()
        if pairs:
            vxy = np.array([[vehicles[v].truth.x_m[r], vehicles[v].truth.y_m[r]]
                            for v, r in pairs])
            d = np.hypot(*(vxy[:, None, :] - txy[None, :, :]).transpose(2, 0, 1))
            rows, cols = linear_sum_assignment(np.where(d <= gate_m, d, 1e6))
            for a, b in zip(rows, cols, strict=True):
                if d[a, b] > gate_m:
                    continue
                v_i, r = pairs[a]
                t = tracks[b]
                tr = vehicles[v_i].truth
                matched_t.add(b)
                n_matched += 1
                dv.append(float(t.speed_mps) - float(tr.speed_mps[r]))
                young.append(int(stamps[k]) - first_seen[int(t.track_id)] < 1_000_000_000)
                dyaw.append(float(angle_diff(float(t.yaw_rad), float(tr.yaw_rad[r]))))
                lo, hi = max(r - 1, 0), min(r + 1, len(tr.speed_mps) - 1)
                dt = (int(tr.stamp_ns[hi]) - int(tr.stamp_ns[lo])) * 1e-9
                accel.append((tr.speed_mps[hi] - tr.speed_mps[lo]) / dt if dt > 0 else 0.0)
                if standing[v_i][r]:
                    stopped.append(float(t.speed_mps))
                if records is not None:
                    records.append({
                        "vehicle": v_i, "row": r, "frame": k, "track_id": int(t.track_id),
                        "dv": dv[-1], "dyaw": dyaw[-1], "accel": float(accel[-1]),
                        "young": young[-1], "standing": bool(standing[v_i][r]),
                        "moving": bool(getattr(t, "moving", True)),
                        "coasting": getattr(t, "status", None) == "coasting"})
                ids[v_i].append(int(t.track_id))
                last_id[v_i] = int(t.track_id)
        recent_exit = any(0 <= int(stamps[k]) - s <= 2_000_000_000 for s in last_in_view)
        if not recent_exit:
            false_tracks += len(tracks) - len(matched_t)
    ghosts = []
    for v_i, tid in last_id.items():
        if not exits[v_i]:
            continue
        after = [k for k, s in enumerate(stamps) if int(s) > last_in_view[v_i]]
        n = 0
        for k in after:
            if tid not in published_ids[k]:
                break
            n += 1
        ghosts.append(n)
    switches = sum(sum(1 for a, b in zip(x, x[1:], strict=False) if a != b) for x in ids)
    e = np.abs(np.array(dv)) if dv else np.zeros(1)
    acc = np.abs(np.array(accel)) if accel else np.zeros(1)
    low, high = acc < 0.5, acc > 1.5
    first = np.array(young, dtype=bool) if young else np.zeros(1, dtype=bool)
    rms = lambda a: float(np.sqrt(np.mean(np.square(a)))) if len(a) else float("nan")  # noqa: E731
    return {
        "speed_rmse": rms(e), "speed_p95": float(np.percentile(e, 95)),
        "stopped_mean_speed": float(np.mean(stopped)) if stopped else float("nan"),
        "heading_p95_deg": float(np.rad2deg(np.percentile(np.abs(dyaw), 95))) if dyaw
        else float("nan"),
        "rmse_low_accel": rms(e[low]), "rmse_high_accel": rms(e[high]),
        "rmse_first_s": rms(e[first]), "rmse_settled": rms(e[~first]),
        "ghost_frames_max": float(max(ghosts, default=0)),
        "ghost_frames_mean": float(np.mean(ghosts)) if ghosts else 0.0,
        "id_switches": float(switches),
        "fragmented": float(sum(1 for x in ids if len(set(x)) > 1)),
        "false_tracks": float(false_tracks),
        "coverage": n_matched / max(n_in_view, 1), "vehicles": float(len(vehicles)),
    }
