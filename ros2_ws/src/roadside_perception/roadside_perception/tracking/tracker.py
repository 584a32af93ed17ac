"""Multi-vehicle tracker on the ground plane (ROS-free).

``Tracker(config).update(stamp_ns, detections) -> list[Track]`` once per frame, in stamp order:

1. Time: ``dt_s = (stamp_ns − previous) * 1e-9`` from the integer stamps, so variable intervals
   and dropped frames are handled by the filters' F(dt), Q(dt). A stamp equal to the previous
   one raises :class:`TrackingError` (a repeated frame; callers drop it). An earlier stamp
   raises :class:`TrackingError` with ``on_time_backwards="raise"`` (default) or, with
   ``"reset"``, drops every track and starts over at that stamp (ids keep increasing).
2. Predict every track to the stamp; a confirmed track unmatched for more than ``max_coast_s``
   is deleted *before* association (so a long gap cannot revive it through an inflated gate).
   With a :class:`~.sensor.SensorModel` (``build_tracker(config, calibration)``), a track whose
   prediction lies outside the camera's FoV ∩ grid and that gets no detection in this frame is
   deleted at once (it left the view: publishing its extrapolation would be a ghost); each
   detection's R comes from the sensor model, times the tracker's online noise scale of the
   detection's category (``noise_scales``; ``noise_scale`` is the vehicles').
3. Associate (:mod:`.association`) in two stages: confirmed/coasting tracks first against all
   detections, then tentative tracks against the rest.
4. Matched: Kalman update, yaw resolved and smoothed (:mod:`.heading`), width/length = running
   median of the last ``size_window`` detections, score = exponential average. A tentative track
   with ``n_confirm`` hits (birth included) becomes confirmed; a coasting one confirmed again.
5. Unmatched: tentative tracks die after ``tentative_max_misses`` consecutive misses (default 2:
   one miss is survived); confirmed ones become ``coasting`` (state = prediction). Stopped /
   moving hysteresis (``stop_*``): a stopped track reports speed, velocity and yaw rate 0.
6. Births: every unmatched detection with ``score >= birth_min_score`` starts a tentative
   track, unless it lies within ``birth_min_separation_m`` of a confirmed/coasting track (two
   vehicles' centres cannot be that close; such a detection is an outlier of that track).

Road-user classes (``rp.road_users``): a detection's ``object_class`` (default ``car``) fixes
its track's *category* at birth, ``vehicle`` or ``vru`` (``unknown`` is its own category);
tracks and detections of different categories never associate, and a VRU track runs with
``TrackerConfig.for_vru()`` (constant velocity, its own noise, gate, birth separation and stop
speeds). Births: a detection is not born within ``birth_min_separation_m`` / the birth gate of
a held track of its own category, nor (any category) inside the footprint of a held vehicle
track (a pedestrian cannot stand inside a car: that detection is the car's). A pedestrian
track's yaw is its walking direction while it moves (held while standing): a pedestrian's
footprint has no heading. The reported class is the score-weighted vote of the track's
detections within its category. The online R scale (``meas_adapt_gain``) is kept per
category: a pedestrian detector's noise is not a car detector's, and a VRU must never change a
vehicle's track. ``vru_birth_min_score`` (ByteTrack's two thresholds, for VRUs): a VRU
detection below it starts no track and is offered, in a second association, only to the VRU
tracks the other detections left unmatched, so a detector run with a lower VRU threshold
(``GroundPlaneDetector(vru_conf_threshold=...)``) can keep a faint pedestrian's track alive
without phantoms of that score starting new ones.

Yaw rate: with ``heading_filter`` the heading Kalman filter's ω
(:class:`.heading.HeadingFilter`, any motion model); otherwise the ctrv filter's ω, and with
cv / imm an exponential average (``yaw_rate_alpha``) of the smoothed yaw's change per second.
``age`` counts frames since birth (birth frame = 1).
Detections are anything with float attributes ``x_m, y_m, width_m, length_m, yaw_rad, score``
and optionally ``object_class`` (``rp.detector.Detection``); those with ``score < min_score``
are ignored.
"""

from __future__ import annotations

import logging
import math
import statistics
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from roadside_msgs_py import TrackStatus

from ..errors import TrackingError
from ..geometry import angle_diff, wrap_angle
from ..road_users import ObjectClass, category, parse_class
from .association import associate_pairwise, pairwise_mahalanobis_sq
from .config import TrackerConfig
from .flow import FlowPrior, least_squares_velocity
from .heading import (
    DetectorYawNoise,
    HeadingFilter,
    YawProbe,
    align_to,
    fuse_motion_heading,
    is_moving,
    resolve_yaw,
)
from .motion import MotionFilter, make_motion_filter, predict_filters, update_filters
from .sensor import SensorModel
from .smoothing import HistoryEntry

__all__ = ["DetectionLike", "Track", "Tracker", "TrackStatus"]

log = logging.getLogger(__name__)

Array = NDArray[np.float64]
_NOISE_SCALE_MIN, _NOISE_SCALE_MAX = 0.25, 16.0
_DET_FIELDS = ("x_m", "y_m", "width_m", "length_m", "yaw_rad", "score")
_CLASSES = tuple(ObjectClass)  # detection array column 6: index into this tuple
_CLS = 6


def _det_category(det: Array) -> str:
    """"vehicle" or "vru" of one detection row (its class code in column ``_CLS``)."""
    return category(_CLASSES[int(det[_CLS])])


class DetectionLike(Protocol):
    x_m: float
    y_m: float
    width_m: float
    length_m: float
    yaw_rad: float
    score: float


@dataclass(frozen=True)
class Track:
    """Snapshot of one track at ``stamp_ns`` (F frame, SI units; see module docstring)."""

    track_id: int
    status: TrackStatus
    stamp_ns: int
    x_m: float
    y_m: float
    vx_mps: float
    vy_mps: float
    speed_mps: float
    speed_std_mps: float  # 1 σ of speed_mps (Jacobian of |v| applied to P_v)
    pos_std_m: float  # sqrt(trace(P_xy) / 2)
    yaw_rad: float
    yaw_rate_rps: float
    width_m: float
    length_m: float
    score: float
    age: int  # frames since birth, birth = 1
    hits: int  # matched frames, birth included
    time_since_update_s: float  # since the last matched detection
    moving: bool = True  # False: stopped (speed, velocity and yaw rate reported as 0)
    stationary_prob: float | None = None  # imm: probability of the stationary mode
    object_class: ObjectClass = ObjectClass.CAR  # score-weighted vote (module docstring)


class _TrackState:
    """Mutable per-track state (internal)."""

    def __init__(self, track_id: int, cfg: TrackerConfig, det: Array, stamp_ns: int,
                 R: Array | None = None,
                 velocity_prior: tuple[Array, Array] | None = None) -> None:
        self.track_id = track_id
        first_class = _CLASSES[int(det[_CLS])]
        self.category = category(first_class)
        self.cfg = cfg.for_vru(first_class) if self.category == "vru" else cfg
        cfg = self.cfg
        self.class_votes: dict[ObjectClass, float] = {first_class: float(det[5])}
        self.filter: MotionFilter = make_motion_filter(cfg, det[:2], float(det[4]), R,
                                                       velocity_prior)
        self.status = TrackStatus.CONFIRMED if cfg.n_confirm <= 1 else TrackStatus.TENTATIVE
        self.yaw = float(wrap_angle(det[4]))
        self.yaw_rate = 0.0
        self.heading = HeadingFilter(self.yaw, cfg.det_yaw_std_rad, cfg.init_yaw_rate_std_rps) \
            if cfg.heading_filter else None
        # recent matched detections for the detector-yaw noise estimate (heading filter only)
        self.yaw_probe = YawProbe() if self.heading is not None and cfg.det_yaw_noise_adapt \
            else None
        self.widths: deque[float] = deque([float(det[2])], maxlen=cfg.size_window)
        self.lengths: deque[float] = deque([float(det[3])], maxlen=cfg.size_window)
        self._size: tuple[float, float] | None = None  # medians of widths, lengths (cache)
        self.score = float(det[5])
        self.age = 1
        self.hits = 1
        self.misses = 0
        self.last_hit_ns = stamp_ns
        self.stopped = False
        self.outside = False  # the last prediction left the sensor's view
        # flow prior (tracking.flow): a vehicle's matched detections of its first
        # flow_learn_age_s, the birth first (None: done, or a VRU, which never feeds it)
        self.first_hits: list[tuple[int, float, float]] | None = (
            [(stamp_ns, float(det[0]), float(det[1]))] if self.category == "vehicle" else None)
        self._kin: tuple[Array, float, float] | None = None  # kinematics() cache

    def kinematics(self) -> tuple[Array, float, float]:
        """(velocity, speed, speed σ) of the motion filter, computed once per filter state:
        the tracker calls :meth:`moved` after every predict / update."""
        if self._kin is None:
            f = self.filter
            self._kin = (f.velocity_mps, f.speed_mps, f.speed_std_mps)
        return self._kin

    def moved(self) -> None:
        self._kin = None

    def add_size(self, width_m: float, length_m: float) -> None:
        self.widths.append(width_m)
        self.lengths.append(length_m)
        self._size = None

    @property
    def size_m(self) -> tuple[float, float]:
        """(median width, median length) over the size window; computed once per change
        (``statistics.median``: numpy's value, (a + b) / 2 of the middle two for an even
        count, without its ~20 µs per call)."""
        if self._size is None:
            self._size = (float(statistics.median(self.widths)),
                          float(statistics.median(self.lengths)))
        return self._size

    @property
    def object_class(self) -> ObjectClass:
        """The class with the largest score-weighted vote (ties: the first seen)."""
        return max(self.class_votes, key=self.class_votes.__getitem__)


def _detections_array(detections: Sequence[DetectionLike]) -> Array:
    """(N, 7) array ``[x, y, w, l, yaw, score, class]`` (class: index into ``_CLASSES``);
    TrackingError naming a bad entry."""
    out = np.empty((len(detections), 7))
    for i, det in enumerate(detections):
        for k, name in enumerate(_DET_FIELDS):
            value = getattr(det, name, None)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) \
                    or not math.isfinite(value):
                raise TrackingError(f"detections[{i}].{name}: expected a finite number, "
                                    f"got {value!r}")
            out[i, k] = value
        if out[i, 2] < 0 or out[i, 3] < 0:
            raise TrackingError(f"detections[{i}]: expected width_m, length_m >= 0, got "
                                f"{out[i, 2]!r}, {out[i, 3]!r}")
        if not 0.0 <= out[i, 5] <= 1.0:
            raise TrackingError(f"detections[{i}].score: expected a value in [0, 1], got "
                                f"{out[i, 5]!r}")
        try:
            out[i, _CLS] = _CLASSES.index(parse_class(getattr(det, "object_class", "car")))
        except ValueError as err:
            raise TrackingError(f"detections[{i}].{err}") from None
    return out


class Tracker:
    """Gated Hungarian multi-vehicle Kalman tracker (see module docstring)."""

    def __init__(self, config: TrackerConfig | None = None,
                 sensor: SensorModel | None = None, *, record_history: bool = False,
                 history_s: float | None = None) -> None:
        self.config = config if config is not None else TrackerConfig()
        self.sensor = sensor
        # per track id, one HistoryEntry per live frame (rp.tracking.smoothing); entries older
        # than history_s before the newest stamp are dropped (None: kept for the whole run)
        self.record_history = record_history
        self.history_s = history_s
        self.history: dict[int, list[HistoryEntry]] = {}
        # adaptive factor on R per category (meas_adapt_gain; docstring): a pedestrian's
        # detection noise is not a car's, so VRU innovations never scale the vehicles' R
        self.noise_scales: dict[str, float] = {}
        # the detector's effective yaw noise per category (heading filter, det_yaw_noise_adapt;
        # tracking.heading.DetectorYawNoise), kept across reset() as noise_scales
        self.yaw_noise: dict[str, DetectorYawNoise] = {}
        c = self.config
        # the site's velocity field (flow_prior; tracking.flow), kept across reset()
        self.flow = FlowPrior(c.flow_cell_m, c.flow_min_samples, c.flow_memory,
                              c.flow_std_floor_mps, c.flow_yaw_tol_rad) if c.flow_prior else None
        self._tracks: list[_TrackState] = []
        self._next_id = 1
        self._last_ns: int | None = None

    @property
    def noise_scale(self) -> float:
        """The vehicles' adaptive R factor (:attr:`noise_scales`; 1 until adapted)."""
        return self.noise_scales.get("vehicle", 1.0)

    @property
    def last_stamp_ns(self) -> int | None:
        return self._last_ns

    def reset(self) -> None:
        """Drop all tracks and the time reference (track ids and the noise scale stay)."""
        self._tracks = []
        self._last_ns = None

    def tracks(self) -> list[Track]:
        """Snapshots of all live tracks at the last stamp, sorted by id."""
        if self._last_ns is None:
            return []
        return [self._snapshot(t, self._last_ns) for t in self._tracks]

    def update(self, stamp_ns: int, detections: Sequence[DetectionLike]) -> list[Track]:
        """Advance to ``stamp_ns`` with this frame's detections; all live tracks after it."""
        dt_s = self._advance_time(stamp_ns)
        dets = _detections_array(detections)
        dets = dets[dets[:, 5] >= self.config.min_score]
        if dt_s is not None:
            self._predict(stamp_ns, dt_s)
        R = self._measurement_covs(dets)
        matched, free = self._associate(dets, R)
        self._correct(matched, dets, R, stamp_ns, dt_s)
        measured = {t.track_id: (dets[j, :2].copy(), R[j].copy()) for t, j in matched}
        hit_ids = {t.track_id for t, _ in matched}
        for track in self._tracks:
            if track.track_id not in hit_ids:
                self._fuse_heading(track)  # coasting: keep yaw on the driven direction
        self._handle_misses(hit_ids)
        for track in self._tracks:
            self._update_stopped(track)
        for t, k in self._births(dets[free], stamp_ns, R[free]):
            measured[t.track_id] = (dets[free[k], :2].copy(), R[free[k]].copy())
        out = self.tracks()
        if self.record_history:
            self._record(stamp_ns, out, measured)
        return out

    def _record(self, stamp_ns: int, tracks: list[Track],
                measured: dict[int, tuple[Array, Array]]) -> None:
        for tr in tracks:
            z, R = measured.get(tr.track_id, (None, None))
            self.history.setdefault(tr.track_id, []).append(HistoryEntry(tr, z, R))
        if self.history_s is not None:
            cut = stamp_ns - int(round(self.history_s * 1e9))
            for tid in list(self.history):
                kept = [e for e in self.history[tid] if e.track.stamp_ns >= cut]
                if kept:
                    self.history[tid] = kept
                else:
                    del self.history[tid]

    # ---- steps -------------------------------------------------------------------------------
    def _advance_time(self, stamp_ns: int) -> float | None:
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, (int, np.integer)) \
                or stamp_ns < 0:
            raise TrackingError(f"stamp_ns: expected a non-negative integer (ns), got "
                                f"{stamp_ns!r}")
        stamp_ns = int(stamp_ns)
        last = self._last_ns
        if last is not None and stamp_ns == last:
            raise TrackingError(f"stamp_ns {stamp_ns!r} repeats the previous stamp; expected "
                                f"strictly increasing stamps (drop the repeated frame)")
        if last is not None and stamp_ns < last:
            back_s = (last - stamp_ns) * 1e-9
            if self.config.on_time_backwards == "raise":
                raise TrackingError(f"stamp_ns {stamp_ns!r} is {back_s:.3f} s before the "
                                    f"previous stamp {last!r}; expected increasing stamps "
                                    f"(call Tracker.reset() or use on_time_backwards='reset')")
            log.warning("time went backwards by %.3f s: dropping %d tracks", back_s,
                        len(self._tracks))
            self.reset()
            last = None
        self._last_ns = stamp_ns
        return None if last is None else (stamp_ns - last) * 1e-9

    def _predict(self, stamp_ns: int, dt_s: float) -> None:
        alive = []
        for t in self._tracks:
            max_coast_ns = round(t.cfg.max_coast_s * 1e9)
            if t.status != TrackStatus.TENTATIVE and stamp_ns - t.last_hit_ns > max_coast_ns:
                log.debug("track %d deleted after coasting", t.track_id)
                continue
            alive.append(t)
        predict_filters([t.filter for t in alive], dt_s)  # all tracks in one array pass
        for t in alive:
            t.moved()
            if t.heading is not None:
                t.heading.predict(dt_s, t.cfg.heading_yaw_accel_std_rps2, standing=t.stopped)
                t.yaw, t.yaw_rate = t.heading.yaw_rad, t.heading.yaw_rate_rps
            else:
                rate = t.filter.yaw_rate_rps
                t.yaw = float(wrap_angle(t.yaw + (t.yaw_rate if rate is None else rate) * dt_s))
            t.age += 1
        self._tracks = alive
        if self.sensor is not None and alive:  # one field-of-view test for all predictions
            inside = self.sensor.contains(np.array([t.filter.xy_m for t in alive]))
            for t, ok in zip(alive, inside, strict=True):
                t.outside = not bool(ok)
        else:
            for t in alive:
                t.outside = False

    def _below_birth_score(self, det: Array) -> bool:
        """A detection too faint to start a track of its category (``birth_min_score``, for
        VRUs ``vru_birth_min_score``): it may only continue one."""
        return bool(det[5] < self._birth_config(det).birth_min_score)

    def _birth_config(self, det: Array) -> TrackerConfig:
        """The settings a track born from ``det`` would run with (a VRU's by its class)."""
        cls = _CLASSES[int(det[_CLS])]
        return self.config.for_vru(cls) if category(cls) == "vru" else self.config

    def _measurement_covs(self, dets: Array) -> Array:
        """(N, 2, 2) R of each detection (:class:`SensorModel`, else ``meas_std_m² I``)."""
        if self.sensor is None:
            R = np.repeat((self.config.meas_std_m**2 * np.eye(2))[None], len(dets), axis=0)
        else:
            R = self.sensor.measurement_covs(dets[:, :2], dets[:, 5])
        scale = [self.noise_scales.get(_det_category(d), 1.0) for d in dets]
        return np.asarray(scale, dtype=np.float64).reshape(-1, 1, 1) * R

    def _adapt_noise(self, t: _TrackState, det: Array, R: Array) -> None:
        """Moment estimate of the R scale from one matched innovation (before the update)."""
        gain = self.config.meas_adapt_gain
        if gain == 0 or t.hits < self.config.n_confirm:
            return
        scale = self.noise_scales.get(t.category, 1.0)
        r = det[:2] - t.filter.xy_m
        model_R = np.trace(R) / scale
        observed = (float(r @ r) - float(np.trace(t.filter.pos_cov_m2))) / model_R
        target = min(max(observed, _NOISE_SCALE_MIN), _NOISE_SCALE_MAX)
        scale += gain * (target - scale)
        self.noise_scales[t.category] = min(max(scale, _NOISE_SCALE_MIN), _NOISE_SCALE_MAX)

    def _associate(self, dets: Array, R: Array
                   ) -> tuple[list[tuple[_TrackState, int]], list[int]]:
        free = list(range(len(dets)))
        matched: list[tuple[_TrackState, int]] = []
        stages = ([t for t in self._tracks if t.status != TrackStatus.TENTATIVE],
                  [t for t in self._tracks if t.status == TrackStatus.TENTATIVE])
        # a detection below its category's birth score can only continue a track: it is
        # offered to the tracks the others left unmatched (ByteTrack's second association)
        low = [self._below_birth_score(d) for d in dets]
        for group in stages:
            for second in (False, True):
                cand = [j for j in free if low[j] == second]
                if not group or not cand:
                    continue
                pred = np.array([t.filter.xy_m for t in group])
                P = np.array([t.filter.pos_cov_m2 for t in group])
                det_cat = [_det_category(dets[j]) for j in cand]
                allowed = np.array([[t.category == c for c in det_cat] for t in group])
                result = associate_pairwise(pred, P, dets[cand, :2], R[cand],
                                            np.array([t.cfg.gate_chi2 for t in group]),
                                            allowed)
                matched += [(group[i], cand[j]) for i, j in result.matches]
                taken = {cand[j] for _, j in result.matches}
                free = [j for j in free if j not in taken]
                hit = {i for i, _ in result.matches}
                group = [t for i, t in enumerate(group) if i not in hit]
        return matched, free

    def _det_yaw_std(self, t: _TrackState, det: Array, stamp_ns: int,
                     dt_s: float | None) -> float:
        """The heading filter's 1 σ of this detection's yaw: the category's online estimate
        (``det_yaw_noise_adapt``; fed with this detection once the track is confirmed),
        else ``det_yaw_std_rad``."""
        cfg = t.cfg
        if t.yaw_probe is None:
            return cfg.det_yaw_std_rad
        est = self.yaw_noise.get(t.category)
        if est is None:
            est = self.yaw_noise[t.category] = DetectorYawNoise(
                cfg.det_yaw_std_rad, cfg.det_yaw_noise_prior_samples, cfg.det_yaw_noise_memory,
                cfg.det_yaw_probe_window_s, cfg.det_yaw_probe_min_speed_mps,
                cfg.det_yaw_probe_max_turn_rps, cfg.yaw_gate_rad)
        if t.hits >= cfg.n_confirm and dt_s:
            est.observe(t.yaw_probe, stamp_ns * 1e-9, float(det[0]), float(det[1]),
                        float(det[4]), dt_s)
        return est.effective_std_rad

    def _fuse_heading(self, t: _TrackState) -> None:
        cfg = t.cfg
        v, speed, speed_std = t.kinematics()
        if not cfg.motion_yaw_fusion or not is_moving(
                speed, speed_std, cfg.heading_min_speed_mps, cfg.heading_min_speed_sigmas):
            return
        heading = float(np.arctan2(v[1], v[0]))
        if t.heading is not None:
            t.heading.face(heading)
            t.heading.update_heading(heading, math.hypot(speed_std / speed, cfg.sideslip_std_rad),
                                     cfg.motion_heading_lag_s)
            t.yaw, t.yaw_rate = t.heading.yaw_rad, t.heading.yaw_rate_rps
            return
        t.yaw = fuse_motion_heading(t.yaw, heading, speed_std / speed,
                                    cfg.yaw_std_rad, cfg.sideslip_std_rad)

    def _correct(self, matched: list[tuple[_TrackState, int]], dets: Array, R: Array,
                 stamp_ns: int, dt_s: float | None) -> None:
        """The matched tracks' updates: each detection's R (noise adaptation, robust
        inflation; from the predictions, in match order), every motion filter's update in one
        array pass (:func:`.motion.update_filters`), then each track's yaw, size, score."""
        if not matched:
            return
        Rs = np.array([self._matched_cov(t, dets[j], R[j]) for t, j in matched])
        update_filters([t.filter for t, _ in matched],
                       dets[[j for _, j in matched], :2], Rs)
        for t, j in matched:
            t.moved()
            self._after_update(t, dets[j], stamp_ns, dt_s)

    def _matched_cov(self, t: _TrackState, det: Array, R: Array) -> Array:
        """The R a matched detection updates its track with (before the update)."""
        cfg = t.cfg
        self._adapt_noise(t, det, R)
        if cfg.meas_robust_chi2 > 0 and t.hits >= cfg.n_confirm:
            # Huber-like: a matched detection far out in its gate gets a proportionally larger
            # R, so one outlier (a half-hidden vehicle) cannot pass for an acceleration
            r = det[:2] - t.filter.xy_m
            d2 = float(r @ np.linalg.solve(t.filter.pos_cov_m2 + R, r))
            if d2 > cfg.meas_robust_chi2:
                R = R * (d2 / cfg.meas_robust_chi2)
        return R

    def _after_update(self, t: _TrackState, det: Array, stamp_ns: int,
                      dt_s: float | None) -> None:
        cfg = t.cfg
        heading = None
        v, speed, speed_std = t.kinematics()
        if is_moving(speed, speed_std, cfg.heading_min_speed_mps,
                     cfg.heading_min_speed_sigmas):
            heading = float(np.arctan2(v[1], v[0]))
        old_yaw = t.yaw
        det_yaw = float(det[4])
        det_class = _CLASSES[int(det[_CLS])]
        t.class_votes[det_class] = t.class_votes.get(det_class, 0.0) + float(det[5])
        gated = (cfg.motion_yaw_fusion and heading is not None
                 and abs(angle_diff(align_to(det_yaw, heading), heading)) > cfg.yaw_gate_rad)
        if t.object_class == ObjectClass.PEDESTRIAN:
            # no heading in a pedestrian's footprint: the walking direction, held while standing
            if heading is not None:
                t.yaw = float(heading)
                if t.heading is not None:
                    t.heading.kf.x[:, 0] = (t.yaw, 0.0)
        elif t.heading is not None:
            t.heading.face(heading)
            if not gated:
                t.heading.update_yaw(det_yaw, t.heading.yaw_rad if heading is None else heading,
                                     self._det_yaw_std(t, det, stamp_ns, dt_s),
                                     cfg.det_yaw_huber)
            if heading is not None and cfg.heading_rate_from_motion:
                rate = t.filter.velocity_turn_rate()
                if rate is not None:
                    t.heading.update_rate(*rate)
            t.yaw, t.yaw_rate = t.heading.yaw_rad, t.heading.yaw_rate_rps
        elif not gated:
            t.yaw = resolve_yaw(t.yaw, det_yaw, heading, cfg.yaw_alpha)
        # else: a detector yaw far from the driven direction is an outlier (a half-hidden
        # vehicle); the yaw keeps its prediction and the motion fusion below
        if t.object_class != ObjectClass.PEDESTRIAN:
            self._fuse_heading(t)
        if dt_s and t.heading is None and t.filter.yaw_rate_rps is None:
            # change of the smoothed yaw since the last frame (a π flip is not a rotation)
            step = float(angle_diff(t.yaw, old_yaw - t.yaw_rate * dt_s))
            if abs(step) > 0.5 * math.pi:
                step = float(angle_diff(t.yaw, old_yaw - t.yaw_rate * dt_s + math.pi))
            t.yaw_rate += cfg.yaw_rate_alpha * (step / dt_s - t.yaw_rate)
        t.add_size(float(det[2]), float(det[3]))
        t.score += cfg.score_alpha * (float(det[5]) - t.score)
        t.hits += 1
        t.misses = 0
        t.last_hit_ns = stamp_ns
        if self.flow is not None and t.first_hits is not None:
            self._learn_flow(t, det, stamp_ns)
        if t.status == TrackStatus.COASTING or t.hits >= cfg.n_confirm:
            t.status = TrackStatus.CONFIRMED

    def _learn_flow(self, t: _TrackState, det: Array, stamp_ns: int) -> None:
        """Collect a vehicle track's detections over its first ``flow_learn_age_s``; then
        one sample of the site's flow: their least-squares velocity, at the birth cell."""
        assert self.flow is not None and t.first_hits is not None
        t.first_hits.append((stamp_ns, float(det[0]), float(det[1])))
        if stamp_ns - t.first_hits[0][0] < round(t.cfg.flow_learn_age_s * 1e9):
            return
        hits = np.array(t.first_hits)
        t.first_hits = None
        if t.hits < t.cfg.n_confirm:
            return
        v = least_squares_velocity((hits[:, 0] - hits[0, 0]) * 1e-9, hits[:, 1:])
        if v is not None:
            self.flow.add(hits[0, 1:], v)  # at the birth cell

    def _handle_misses(self, hit_ids: set[int]) -> None:
        alive = []
        for t in self._tracks:
            if t.track_id not in hit_ids:
                t.misses += 1
                if t.outside:
                    log.debug("track %d deleted: predicted outside the field of view and "
                              "not detected", t.track_id)
                    continue
                if t.status == TrackStatus.TENTATIVE:
                    if t.misses >= t.cfg.tentative_max_misses:
                        continue
                else:
                    t.status = TrackStatus.COASTING
            alive.append(t)
        self._tracks = alive

    def _update_stopped(self, t: _TrackState) -> None:
        """Stopped/moving hysteresis (config ``stop_*``; module docstring)."""
        cfg = t.cfg
        p = t.filter.stationary_prob
        if p is not None:
            if t.stopped and p < cfg.stop_exit_prob:
                t.stopped = False
            elif not t.stopped and p > cfg.stop_enter_prob:
                t.stopped = True
            return
        speed = t.kinematics()[1]
        if t.stopped and speed > cfg.stop_exit_speed_mps:
            t.stopped = False
        elif not t.stopped and speed < cfg.stop_enter_speed_mps:
            t.stopped = True

    def _births(self, dets: Array, stamp_ns: int, R: Array) -> list[tuple[_TrackState, int]]:
        cfg = self.config
        held = [t for t in self._tracks if t.status != TrackStatus.TENTATIVE]
        d2 = (pairwise_mahalanobis_sq(np.array([t.filter.xy_m for t in held]),
                                      np.array([t.filter.pos_cov_m2 for t in held]),
                                      dets[:, :2], R)
              if held and len(dets) else np.full((0, len(dets)), np.inf))
        xy = np.array([t.filter.xy_m for t in held]).reshape(-1, 2)
        born: list[tuple[_TrackState, int]] = []
        for k, det in enumerate(dets):
            if self._below_birth_score(det):
                continue
            if len(held) and self._held_outlier(det, held, xy, d2[:, k]):
                continue  # an outlier of a held track, not a new road user
            prior = None
            if self.flow is not None and _det_category(det) == "vehicle":
                prior = self.flow.prior(det[:2], float(det[4]))
            self._tracks.append(_TrackState(self._next_id, cfg, det, stamp_ns, R[k], prior))
            born.append((self._tracks[-1], k))
            self._next_id += 1
        return born

    def _held_outlier(self, det: Array, held: list[_TrackState], xy: Array, d2: Array) -> bool:
        """Birth suppression of one detection against the held tracks (module docstring)."""
        cat = _det_category(det)
        own = np.array([t.category == cat for t in held])
        cfg = self._birth_config(det)
        dist = np.hypot(*(xy - det[:2]).T)
        if np.any(own & ((dist < cfg.birth_min_separation_m) | (d2 < cfg.birth_gate_chi2))):
            return True
        for i, t in enumerate(held):
            if t.category == "vehicle" and not own[i]:
                d = det[:2] - xy[i]
                c, s_ = math.cos(t.yaw), math.sin(t.yaw)
                width_m, length_m = t.size_m
                if abs(d[0] * c + d[1] * s_) < 0.5 * length_m and \
                        abs(-d[0] * s_ + d[1] * c) < 0.5 * width_m:
                    return True
        return False

    def _snapshot(self, t: _TrackState, stamp_ns: int) -> Track:
        f = t.filter
        xy = f.xy_m
        v, speed, speed_std = t.kinematics()
        rate = f.yaw_rate_rps
        yaw_rate = float(t.yaw_rate if rate is None or t.heading is not None else rate)
        if t.stopped:
            v, speed, yaw_rate = np.zeros(2), 0.0, 0.0
        return Track(
            track_id=t.track_id, status=t.status, stamp_ns=stamp_ns,
            x_m=float(xy[0]), y_m=float(xy[1]), vx_mps=float(v[0]), vy_mps=float(v[1]),
            speed_mps=speed, speed_std_mps=speed_std, pos_std_m=f.pos_std_m,
            yaw_rad=t.yaw, yaw_rate_rps=yaw_rate,
            width_m=t.size_m[0], length_m=t.size_m[1],
            score=t.score, age=t.age, hits=t.hits,
            time_since_update_s=(stamp_ns - t.last_hit_ns) * 1e-9, moving=not t.stopped,
            stationary_prob=f.stationary_prob, object_class=t.object_class)
