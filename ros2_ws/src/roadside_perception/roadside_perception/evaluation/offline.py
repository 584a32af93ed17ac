"""Offline evaluation of a bag against UAV ground truth (``bag_tool eval``); no rclpy.

Steps: resolve inputs (a synthetic run directory supplies ``bag/``, ``uav_tracks.csv``,
``calibration.yaml`` and ``run.json``'s ``uav_t0_stamp_ns``) -> predictions, either by running
detector + tracker through :class:`roadside_perception.pipeline.Perception` on the image topic
(batched, as fast as possible) or from recorded ``vehicle_states`` JSON (``detections=True``)
-> ground truth at the frame stamps with the training rules (:mod:`.truth`) -> time offset
(given, from ``run.json``, or estimated with ``ground_truth.align.estimate_uav_t0`` from the
predictions) -> per-frame matching and metrics (:mod:`.metrics`) -> ``metrics.json``,
``frames.csv``, ``matches.csv``, figures and ``report.md`` in ``out`` (:mod:`.report`; every
file replaced atomically, so rerunning into the same directory is safe).

When the model runs (not ``detections=True``), the detector's own per-frame output (the ground
detections the tracker is fed, before tracking) is matched to the same ground truth with the
same rules and reported under ``metrics["detector"]``: the tracker fuses yaw with the direction
of motion, so the tracked |Δψ| mostly measures the velocity heading (a detector with a constant
yaw still gets a small tracked |Δψ| on straight driving); the detector's |Δψ| is the model's own
heading accuracy. Its ids are per-frame indices, so it has no id switches or per-vehicle figures.

Road users (a tracks file with a ``class`` column: pedestrians and cyclists). The top-level
figures are the *vehicles'*: vehicle-category predictions (``object_class`` not bicycle /
pedestrian) against the vehicle tracks only, with the same visibility rules, so they are
computed exactly as on a vehicle-only run (and a vehicle prediction on a pedestrian is a false
positive). ``metrics["road_users"]`` adds, with gate ``EvalConfig.vru_gate_m`` (1 m):

- ``classes[c]`` for every VRU class ``c`` of the truth and for ``vru`` (any VRU class): the
  predictions of class ``c`` against the truth of class ``c`` (visibility decided with the
  vehicles, which occlude them), :func:`.metrics.summarize`'s figures (precision, recall,
  position / speed errors, id switches) and, for a model run, the detector's;
- ``vehicle_false_positives_on_vrus``: vehicle false positives within ``gate_m`` of a VRU
  (the phantom vehicles a vehicle-only model reports on pedestrians), of
  ``vehicle_false_positives``.
"""

from __future__ import annotations

import json
import logging
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from roadside_msgs_py import VRU_CLASSES, VehicleStateArray, is_vru

from ..bag.messages import STRING
from ..bag.reader import open_bag
from ..calibration import load_calibration
from ..errors import ConfigError, EvaluationError
from ..ground_truth.align import (
    GroundObservation,
    GroundTruthInterpolator,
    OffsetSearch,
    estimate_uav_t0,
)
from .frames import IMAGE_TYPES, FrameSource, find_topic, ordered_map, prefetch
from .matching import Objects
from .metrics import Frame, MatchRow, evaluate_frames, summarize
from .progress import Progress
from .truth import (
    EdgeConfig,
    RoadUserTruth,
    distance_to_border_m,
    exact_truth_frames,
    load_road_user_truth,
    truth_frames,
)

log = logging.getLogger(__name__)

__all__ = ["EvalConfig", "EvalInputs", "resolve_inputs", "run_eval", "states_to_objects",
           "detections_to_objects", "road_user_summary"]


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation settings (CLI flags of ``bag_tool eval``)."""

    gate_m: float = 2.0
    edge: EdgeConfig = field(default_factory=EdgeConfig)
    batch_size: int = 8
    topic: str | None = None
    max_frames: int | None = None
    device: str = "cpu"
    backend: str = "auto"
    num_threads: int | None = None
    # batches detected at once, each in its own thread (None: see detect_plan)
    detect_workers: int | None = None
    conf_threshold: float = 0.25
    offset_search_s: float = 10.0
    figures: bool = True
    mode: str = "one_stage"  # or "two_stage" (2-D boxes -> ground, rp.ground_lift)
    ground_method: str = "ray_corrected"  # two_stage: or "bottom_center"
    imgsz: int | None = None  # two_stage: 2-D input size (None: the checkpoint's, else 640)
    oracle_boxes: bool = False  # two_stage: exact boxes from the run's truth.csv, no detector
    smooth: bool = False  # evaluate RTS-smoothed tracks (rp.tracking.smoothing), model runs only
    vru_gate_m: float = 1.0  # match gate of the per-class VRU figures (module docstring)
    two_stage_classes: str = "vehicles"  # two_stage: COCO classes kept, or "road_users"
    # one_stage: JPEG frames >= 2x the model's input decoded at a reduced DCT scale, as the node
    # does (rp.pipeline.Perception.jpeg_min_long_side_px); False: full size
    reduced_decode: bool = True

    def __post_init__(self) -> None:
        if not self.gate_m > 0:
            raise ConfigError(f"eval gate_m {self.gate_m!r}: expected > 0")
        if not self.vru_gate_m > 0:
            raise ConfigError(f"eval vru_gate_m {self.vru_gate_m!r}: expected > 0")
        if self.batch_size < 1:
            raise ConfigError(f"eval batch_size {self.batch_size!r}: expected >= 1")
        if self.detect_workers is not None and self.detect_workers < 1:
            raise ConfigError(f"eval detect_workers {self.detect_workers!r}: expected >= 1")
        if self.max_frames is not None and self.max_frames < 1:
            raise ConfigError(f"eval max_frames {self.max_frames!r}: expected >= 1")
        if self.mode not in ("one_stage", "two_stage"):
            raise ConfigError(f"eval mode {self.mode!r}: expected one_stage or two_stage")
        if self.ground_method not in ("bottom_center", "ray_corrected"):
            raise ConfigError(f"eval ground_method {self.ground_method!r}: expected "
                              "bottom_center or ray_corrected")


@dataclass(frozen=True)
class EvalInputs:
    bag: Path
    gt: Path
    calibration: Path
    offset_ns: int | None
    offset_source: str  # "given" | "run.json" | "estimate"
    truth_csv: Path | None = None


def resolve_inputs(bag: Path, gt: Path | None, calibration: Path | None,
                   offset_ns: int | None) -> EvalInputs:
    """Fill defaults from a synthetic run directory; EvaluationError names what is missing."""
    bag = Path(bag)
    run_dir = bag if (bag / "run.json").exists() or (bag / "uav_tracks.csv").exists() else None
    truth = None
    source = "given" if offset_ns is not None else "estimate"
    if run_dir is not None:
        bag = run_dir / "bag"
        gt = gt or run_dir / "uav_tracks.csv"
        calibration = calibration or run_dir / "calibration.yaml"
        truth = run_dir / "truth.csv" if (run_dir / "truth.csv").exists() else None
        if offset_ns is None and (run_dir / "run.json").exists():
            offset_ns, source = _run_json_offset(run_dir / "run.json"), "run.json"
    for name, p in (("--gt", gt), ("--calibration", calibration)):
        if p is None:
            raise EvaluationError(f"eval needs {name} (not a synthetic run directory: "
                                  f"{str(bag)!r} has no run.json / uav_tracks.csv)")
        if not Path(p).exists():
            raise EvaluationError(f"{name} file {str(p)!r} does not exist")
    assert gt is not None and calibration is not None
    return EvalInputs(bag, Path(gt), Path(calibration), offset_ns, source, truth)


def _run_json_offset(path: Path) -> int:
    try:
        return int(json.loads(path.read_text())["uav_t0_stamp_ns"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise EvaluationError(f"{str(path)!r}: key 'uav_t0_stamp_ns' unreadable ({err!r}); "
                              "expected an integer stamp in ns") from err


def _selected(obj: Any, classes: Sequence[str] | None) -> bool:
    """``classes`` None: a vehicle-category object (not bicycle / pedestrian); else its
    ``object_class`` is one of ``classes``."""
    c = str(getattr(obj, "object_class", "car"))
    return not is_vru(c) if classes is None else c in classes


def states_to_objects(arr: VehicleStateArray, cal: Any = None,
                      edge_distance_m: float = 0.0,
                      classes: Sequence[str] | None = None) -> Objects:
    """Predicted vehicles of one frame.

    With the calibration ``cal``: ``evaluated`` = centre inside the FoV and the detector grid,
    ``near_edge`` = within ``edge_distance_m`` of the FoV border or outside the FoV.
    By default states of vulnerable road users (``object_class`` bicycle / pedestrian) are left
    out (the vehicle figures); ``classes``: only the states of those classes.
    """
    v = [s for s in arr.vehicles if _selected(s, classes)]
    obj = Objects.build([s.track_id for s in v], [[s.x_m, s.y_m] for s in v] or np.zeros((0, 2)),
                        [s.yaw_rad for s in v], [s.width_m for s in v], [s.length_m for s in v],
                        [s.speed_mps for s in v])
    return _flag_region(obj, cal, edge_distance_m)


def detections_to_objects(detections: Sequence[Any], cal: Any = None,
                          edge_distance_m: float = 0.0,
                          classes: Sequence[str] | None = None) -> Objects:
    """Ground detections of one frame (objects with ``x_m, y_m, width_m, length_m, yaw_rad``):
    ids = indices in the list, no speed; ``evaluated`` / ``near_edge`` and ``classes`` as
    :func:`states_to_objects` (VRU detections left out by default likewise)."""
    d = [x for x in detections if _selected(x, classes)]
    obj = Objects.build(np.arange(len(d)), [[x.x_m, x.y_m] for x in d] or np.zeros((0, 2)),
                        [x.yaw_rad for x in d], [x.width_m for x in d], [x.length_m for x in d])
    return _flag_region(obj, cal, edge_distance_m)


def _flag_region(obj: Objects, cal: Any, edge_distance_m: float) -> Objects:
    if cal is not None and len(obj):
        fov = np.asarray(cal.in_fov(obj.xy_m), dtype=bool)
        near = (distance_to_border_m(obj.xy_m, cal.fov_polygon_m()) < edge_distance_m) | ~fov
        region = fov & np.asarray(cal.grid.contains(obj.xy_m), dtype=bool)
        obj = Objects(**{**obj.__dict__, "near_edge": near, "evaluated": region})
    return obj


def detect_plan(cfg: EvalConfig) -> tuple[int, int | None]:
    """(detection threads, inference threads of the model) for ``cfg``.

    Given ``detect_workers``: that many, with ``num_threads`` as given. Otherwise, on
    onnxruntime (CPU) without ``num_threads``: one detection thread per CPU
    (:func:`rp.model.export.default_threads`) on a single-threaded session each, which used
    the two cores of the development box better than one call on a two-thread session
    (onnxruntime's own threads scale poorly: ``benchmarks/results/quiet3``); else one
    thread with ``num_threads``.
    """
    if cfg.detect_workers is not None:
        return cfg.detect_workers, cfg.num_threads
    from ..detector import resolve_backend
    from ..model.export import default_threads

    if cfg.num_threads is None and resolve_backend(cfg.backend, cfg.device) == "onnxruntime":
        workers = default_threads()
        return (workers, 1) if workers > 1 else (1, None)
    return 1, cfg.num_threads


def _build_perception(model: Path, cal: Any, cfg: EvalConfig) -> Any:
    from ..pipeline import build_perception

    return build_perception(model, site_id=cal.site_id, sensor_id="bag_tool",
                            frame_id=cal.frame_id, device=cfg.device,
                            conf_threshold=cfg.conf_threshold, backend=cfg.backend,
                            num_threads=detect_plan(cfg)[1], mode=cfg.mode, calibration=cal,
                            ground_method=cfg.ground_method, imgsz=cfg.imgsz,
                            two_stage_classes=cfg.two_stage_classes,
                            reduced_decode=cfg.reduced_decode)


class _OracleRun:
    """Two-stage perception fed with the exact boxes of ``truth.csv`` (images unused)."""

    def __init__(self, truth_csv: Path, cal: Any, cfg: EvalConfig) -> None:
        from ..ground_lift import GroundLifter
        from ..ground_truth.boxes2d import OracleBoxes
        from ..pipeline import Perception
        from ..tracking import TrackerConfig, build_tracker

        self.oracle = OracleBoxes(truth_csv, cal)
        self.perception = Perception(self.oracle, build_tracker(TrackerConfig(
            on_time_backwards="reset"), cal), site_id=cal.site_id, sensor_id="bag_tool",
            frame_id=cal.frame_id, lifter=GroundLifter(cal, cfg.ground_method))

    def process_batch(self, stamps_ns: list[int], images: Any) -> list[VehicleStateArray]:
        return [self.perception.process_detections(s, self.oracle.boxes_at(s)) for s in stamps_ns]


def smoothed_arrays(preds: list[VehicleStateArray], tracker: Any) -> list[VehicleStateArray]:
    """``preds`` with every vehicle replaced by its RTS-smoothed state (same stamps)."""
    from ..pipeline import track_to_state
    from ..tracking.smoothing import smooth_history

    smoothed = smooth_history(tracker.history, tracker.config)
    return [replace(a, vehicles=tuple(track_to_state(t)  # type: ignore[arg-type]
                                      for t in smoothed.get(a.header.stamp_ns, [])))
            for a in preds]


#: Python's thread switch interval while the model pass runs (:func:`_predict`; default 5 ms)
SWITCH_INTERVAL_S = 0.001
_switch_lock = threading.Lock()
_switch_state: dict[str, Any] = {"users": 0, "saved": None}


@contextmanager
def short_switch_interval() -> Iterator[None]:
    """At most :data:`SWITCH_INTERVAL_S` as the interpreter's thread switch interval inside;
    the interval from before the first of overlapping uses (passes of evaluations run in
    several threads at once) is restored when the last of them ends."""
    with _switch_lock:
        if _switch_state["users"] == 0:
            _switch_state["saved"] = sys.getswitchinterval()
            sys.setswitchinterval(min(_switch_state["saved"], SWITCH_INTERVAL_S))
        _switch_state["users"] += 1
    try:
        yield
    finally:
        with _switch_lock:
            _switch_state["users"] -= 1
            if _switch_state["users"] == 0:
                sys.setswitchinterval(_switch_state["saved"])


def _split(perception: Any) -> bool:
    """Whether ``perception`` detects apart from tracking (:func:`_predict`)."""
    return callable(getattr(perception, "detect", None)) and \
        callable(getattr(perception, "process_detections", None)) and \
        hasattr(perception, "last_detections")


def _detect_threads(perception: Any, cfg: EvalConfig) -> int:
    """How many threads :func:`_predict` detects in at once."""
    return detect_plan(cfg)[0] if _split(perception) else 1


def _predict(src: FrameSource, perception: Any, cfg: EvalConfig, progress: TextIO | None
             ) -> tuple[list[VehicleStateArray], list[list[Any]] | None]:
    """Tracked states per frame and, when ``perception`` exposes ``detect``,
    ``process_detections`` and ``last_detections`` (:class:`rp.pipeline.Perception`), the ground
    detections the tracker got in each frame.

    With that split the model pass is a pipeline with bounded queues. With several detection
    threads (:func:`detect_plan`; onnxruntime on CPU): the bag read here -> each batch decoded
    *and* detected in one of the threads (:meth:`FrameSource.detected`; JPEG decoding and
    onnxruntime release the GIL; results in order; with a ``canvas_size``, the frames decoded
    straight onto the detector's letterbox canvases, ``detect_canvases``) and tracked in stamp
    order by the same threads (its ``then`` stage: whichever thread completes the next batch
    in order tracks it, one batch at a time), so that no third busy thread takes turns with
    the detection on the cores.
    With one (torch, CUDA): bag reading + decoding (one thread) -> batched detection (one
    thread) -> tracking here, so that decoding overlaps inference. Each stage runs a few
    batches ahead of the next. Other perceptions (tests' stand-ins) get ``process_batch`` or
    ``process`` on the decoded batches."""
    bar = Progress(progress, cfg.max_frames or src.info.count, "eval (model)")
    out: list[VehicleStateArray] = []
    split = _split(perception)
    dets_out: list[list[Any]] | None = [] if split else None
    side = getattr(perception, "jpeg_min_long_side_px", None)
    workers = _detect_threads(perception, cfg)
    decoded = None if split and workers > 1 else prefetch(src.images(cfg.batch_size, side))
    detected = None
    try:
        if dets_out is not None:
            def track(stamps: list[int], dets: list[Any]) -> list[tuple[Any, list[Any]]]:
                res = []
                for s, d in zip(stamps, dets, strict=True):
                    state = perception.process_detections(s, d)
                    res.append((state, list(perception.last_detections)))
                return res

            if decoded is None:  # each batch decoded, detected and tracked in one thread
                canvas = getattr(perception, "canvas_size", None)
                detected = src.detected(perception.detect if canvas is None
                                        else perception.detect_canvases, cfg.batch_size, side,
                                        workers, canvas, then=track)
            else:
                detected = prefetch(ordered_map(lambda b: (b[0], perception.detect(b[1])),
                                                decoded, workers), name="detect-prefetch")
            stream = detected if decoded is None else \
                ((stamps, track(stamps, dets)) for stamps, dets in detected)
            # the detection threads take turns on the GIL with the tracking for their Python
            # (post-processing, decode calls): a thread that wants it waits for the holder to
            # release it or for the switch interval (5 ms: ~10 % of a batch's detection,
            # with its core idle); a shorter interval while the pass runs (SWITCH_INTERVAL_S)
            with short_switch_interval():
                for stamps, tracked in stream:
                    for state, last in tracked:
                        out.append(state)
                        dets_out.append(last)
                    bar.update(len(stamps))
        else:
            assert decoded is not None
            batch_fn = getattr(perception, "process_batch", None)
            for stamps, images in decoded:
                if batch_fn is not None:
                    out.extend(batch_fn(stamps, images))
                else:
                    out.extend(perception.process(s, im)
                               for s, im in zip(stamps, images, strict=True))
                bar.update(len(stamps))
    finally:  # on an error: stop (and join) the detect stage first, then the decoder
        if detected is not None:
            detected.close()
        if decoded is not None:
            decoded.close()
    bar.done()
    return out, dets_out


def _check_overlap(stamps: np.ndarray, interp: GroundTruthInterpolator, gt: Path,
                   bag: Path) -> None:
    t0, t1 = interp.time_range_s()
    g0 = interp.uav_t0_stamp_ns + int(round(t0 * 1e9))
    g1 = interp.uav_t0_stamp_ns + int(round(t1 * 1e9))
    b0, b1 = int(stamps.min()), int(stamps.max())
    if g1 < b0 or g0 > b1:
        raise EvaluationError(
            f"ground truth {str(gt)!r} does not overlap the bag {str(bag)!r} in time: ground "
            f"truth covers stamps [{g0}, {g1}] ns (UAV t [{t0:.3f}, {t1:.3f}] s with "
            f"uav_t0_stamp_ns={interp.uav_t0_stamp_ns}), bag frames [{b0}, {b1}] ns "
            f"({(b1 - b0) * 1e-9:.3f} s); check --offset-ns")


def _estimate_offset(preds: list[VehicleStateArray], vehicles: Any, stamps: np.ndarray,
                     cfg: EvalConfig) -> tuple[int, dict[str, Any]]:
    obs = [GroundObservation(a.header.stamp_ns, np.array([[v.x_m, v.y_m] for v in a.vehicles]))
           for a in preds if a.vehicles]
    if not obs:
        raise EvaluationError("cannot estimate the UAV time offset: no predicted vehicle in any "
                              "frame; pass --offset-ns")
    t_first = min(float(v.segments[0].t_s[0]) for v in vehicles.values())
    center = int(stamps.min()) - int(round(t_first * 1e9))
    half = int(cfg.offset_search_s * 1e9)
    est = estimate_uav_t0(obs, vehicles, OffsetSearch(center_ns=center, half_range_ns=half,
                                                      gate_m=cfg.gate_m * 2))
    return est.uav_t0_stamp_ns, {"median_distance_m": est.median_distance_m,
                                 "n_points": est.n_points, "n_matched": est.n_matched,
                                 "search_center_ns": center, "search_half_range_s":
                                 cfg.offset_search_s}


def run_eval(bag: Path, out: Path, *, gt: Path | None = None, calibration: Path | None = None,
             model: Path | None = None, offset_ns: int | None = None, detections: bool = False,
             cfg: EvalConfig | None = None, perception: Any = None,
             progress: TextIO | None = None) -> dict[str, Any]:
    """Evaluate ``bag``; writes the outputs into ``out`` and returns the metrics dict."""
    from .report import write_outputs

    cfg = cfg or EvalConfig()
    t_start = time.perf_counter()
    timing: dict[str, float] = {}
    inp = resolve_inputs(bag, gt, calibration, offset_ns)
    cal = load_calibration(inp.calibration)
    reader = open_bag(inp.bag)
    dets: list[list[Any]] | None = None
    if detections:
        if cfg.smooth:
            raise EvaluationError("--smooth needs the detections behind each track: evaluate a "
                                  "model run (not --detections), or smooth offline with "
                                  "bag_tool tracks")
        src = FrameSource(reader, find_topic(reader, cfg.topic, (STRING,), "vehicle_states"),
                          cfg.max_frames)
        preds = list(src.vehicle_states())
    else:
        src = FrameSource(reader, find_topic(reader, cfg.topic, IMAGE_TYPES, "image"),
                          cfg.max_frames)
        if perception is None and cfg.oracle_boxes:
            if inp.truth_csv is None or cfg.mode != "two_stage":
                raise EvaluationError("oracle boxes need mode two_stage and a synthetic run "
                                      f"directory with truth.csv; got mode {cfg.mode!r}, bag "
                                      f"{str(bag)!r}")
            perception = _OracleRun(inp.truth_csv, cal, cfg)
        if perception is None:
            if model is None:
                raise EvaluationError("eval needs --model (or --detections to evaluate the "
                                      "recorded vehicle_states of a live run)")
            t0 = time.perf_counter()
            perception = _build_perception(Path(model), cal, cfg)
            timing["model_load_s"] = time.perf_counter() - t0
        warm_up = getattr(perception, "warm_up", None)
        if callable(warm_up):
            # first-use costs out of the model pass, as the node pays them before subscribing
            # (rp.pipeline.Perception.warm_up: the first inference of a full batch in each
            # detection thread at once, imports on first use; ~0.1-0.2 s, a tenth of a
            # 200-frame pass); the tracker is not touched
            t0 = time.perf_counter()
            warm_up((int(cal.camera.height), int(cal.camera.width)), batch=cfg.batch_size,
                    concurrent=_detect_threads(perception, cfg))
            timing["warm_up_s"] = time.perf_counter() - t0
        t0, c0 = time.perf_counter(), time.process_time()  # wall, and CPU of all threads
        tracker = getattr(getattr(perception, "perception", perception), "tracker", None)
        if cfg.smooth:
            if tracker is None:
                raise EvaluationError("--smooth: this perception has no tracker to smooth")
            tracker.record_history = True
        preds, dets = _predict(src, perception, cfg, progress)
        if cfg.smooth:
            preds = smoothed_arrays(preds, tracker)
        timing["model_pass_s"] = time.perf_counter() - t0
        timing["model_pass_cpu_s"] = time.process_time() - c0
        timing["model_pass_frames_per_s"] = len(preds) / max(timing["model_pass_s"], 1e-9)
    if not preds:
        skipped = dict(reader.skipped.get(src.info.topic, {}))
        why = "; ".join([f"{n} x {r}" for r, n in {**src.failed, **skipped}.items()]
                        + [w for w in reader.warnings if "stopped" in w or "damaged" in w][:1])
        raise EvaluationError(f"bag {str(inp.bag)!r}: no frame could be read from topic "
                              f"{src.info.topic!r} ({src.info.count} message(s); "
                              f"{why or 'no failure recorded'})")
    order = sorted(range(len(preds)), key=lambda i: preds[i].header.stamp_ns)
    preds = [preds[i] for i in order]
    dets = None if dets is None else [dets[i] for i in order]
    stamps = np.array([a.header.stamp_ns for a in preds], dtype=np.int64)
    road_truth = load_road_user_truth(inp.gt)
    vehicles, smoothing = road_truth.vehicles, road_truth.report
    offset, offset_info = inp.offset_ns, {}
    if offset is None:
        offset, offset_info = _estimate_offset(preds, vehicles, stamps, cfg)
    _check_overlap(stamps, GroundTruthInterpolator(vehicles, offset), inp.gt, inp.bag)
    truth = truth_frames(vehicles, cal, offset, stamps.tolist(), cfg.edge)
    frames = [Frame(i, int(s), states_to_objects(a, cal, cfg.edge.edge_distance_m), g)
              for i, (s, a, g) in enumerate(zip(stamps, preds, truth.objects, strict=True))]
    rows = evaluate_frames(frames, cfg.gate_m)
    metrics = summarize(rows, len(frames), cfg.gate_m)
    if dets is not None:
        det_frames = [f._replace(pred=detections_to_objects(d, cal, cfg.edge.edge_distance_m))
                      for f, d in zip(frames, dets, strict=True)]
        metrics["detector"] = _detector_summary(det_frames, cfg.gate_m)
    if road_truth.vrus:
        metrics["road_users"] = road_user_summary(road_truth, cal, offset, stamps.tolist(),
                                                  preds, dets, rows, cfg)
    metrics.update(_run_info(inp, cfg, reader, src, offset, offset_info, detections))
    metrics["truth_smoothing"] = smoothing.to_dict()
    if inp.truth_csv is not None:
        exact = exact_truth_frames(inp.truth_csv, stamps.tolist(), cal.grid)
        ex_frames = [f._replace(gt=g) for f, g in zip(frames, exact, strict=True)]
        metrics["exact_truth"] = summarize(evaluate_frames(ex_frames, cfg.gate_m), len(frames),
                                           cfg.gate_m)
    timing["total_before_outputs_s"] = time.perf_counter() - t_start
    metrics["timing"] = timing  # wall s; model pass frames/s = read + decode + detect + track
    write_outputs(Path(out), metrics, rows, frames, truth, vehicles, cal, src, preds, cfg)
    return metrics


def _only(obj: Objects, ids: set[int]) -> Objects:
    """``obj`` restricted to the objects whose id is in ``ids``."""
    keep = np.isin(obj.ids, sorted(ids))
    return Objects(**{k: v[keep] for k, v in obj.__dict__.items()})


def road_user_summary(truth: RoadUserTruth, cal: Any, offset_ns: int, stamps_ns: list[int],
                      preds: Sequence[VehicleStateArray], dets: Sequence[Sequence[Any]] | None,
                      vehicle_rows: Sequence[MatchRow], cfg: EvalConfig) -> dict[str, Any]:
    """``metrics["road_users"]`` (module docstring)."""
    joint = truth_frames({**truth.vehicles, **truth.vrus}, cal, offset_ns, stamps_ns, cfg.edge)
    present = sorted({str(truth.classes[v]) for v in truth.vrus})
    groups = {c: (c,) for c in present} | {"vru": tuple(sorted(VRU_CLASSES))}
    edge, gate = cfg.edge.edge_distance_m, cfg.vru_gate_m
    out: dict[str, Any] = {"gate_m": gate, "classes": {}}
    for name, cls in groups.items():
        ids = {v for v in truth.vrus if truth.classes[v] in cls}
        gts = [_only(g, ids) for g in joint.objects]
        frames = [Frame(i, int(s), states_to_objects(a, cal, edge, cls), g)
                  for i, (s, a, g) in enumerate(zip(stamps_ns, preds, gts, strict=True))]
        m = summarize(evaluate_frames(frames, gate), len(frames), gate)
        m.pop("coverage_per_vehicle")
        m["truth_tracks"] = len(ids)
        if dets is not None:
            m["detector"] = _detector_summary(
                [f._replace(pred=detections_to_objects(d, cal, edge, cls))
                 for f, d in zip(frames, dets, strict=True)], gate)
        out["classes"][name] = m
    vru_ids = set(truth.vrus)
    vru_xy = {int(s): g.xy_m[np.isin(g.ids, sorted(vru_ids))]
              for s, g in zip(stamps_ns, joint.objects, strict=True)}
    fps = [r for r in vehicle_rows if r.kind == "fp"]
    on_vru = sum(1 for r in fps if len(vru_xy[r.stamp_ns]) and float(np.min(np.hypot(
        vru_xy[r.stamp_ns][:, 0] - r.x_m, vru_xy[r.stamp_ns][:, 1] - r.y_m))) <= cfg.gate_m)
    out["vehicle_false_positives"] = len(fps)
    out["vehicle_false_positives_on_vrus"] = on_vru
    out["truth_smoothing"] = truth.vru_report.to_dict()
    return out


def _detector_summary(frames: Sequence[Frame], gate_m: float) -> dict[str, Any]:
    """:func:`summarize` of the per-frame ground detections, without the identity figures
    (detection ids are indices within a frame)."""
    out = summarize(evaluate_frames(frames, gate_m), len(frames), gate_m)
    for key in ("id_switches", "per_vehicle", "coverage_per_vehicle"):
        out.pop(key)
    return out


def _run_info(inp: EvalInputs, cfg: EvalConfig, reader: Any, src: FrameSource, offset: int,
              offset_info: dict[str, Any], detections: bool) -> dict[str, Any]:
    stopped = reader.stopped_at
    stopped_at = None
    if stopped is not None:
        stopped_at = stopped._asdict() | {"description": stopped.describe()}
    elif src.hit_max_frames:
        stopped_at = {"reason": f"max_frames={cfg.max_frames}"}
    return {
        "stopped_at": stopped_at,
        "decode_failures": dict(src.failed),
        "skipped_messages": {t: dict(c) for t, c in reader.skipped.items()},
        "damaged": [d._asdict() for d in reader.damaged],
        "bag_warnings": list(reader.warnings),
        "time_offset": {"uav_t0_stamp_ns": int(offset), "source": inp.offset_source,
                        **offset_info},
        "inputs": {"bag": str(inp.bag), "gt": str(inp.gt), "calibration": str(inp.calibration),
                   "topic": src.info.topic, "mode": "detections" if detections else "model",
                   "perception": (None if detections else
                                  {"mode": cfg.mode} if cfg.mode == "one_stage" else
                                  {"mode": cfg.mode, "ground_method": cfg.ground_method,
                                   "boxes": "oracle" if cfg.oracle_boxes else "detector"})},
        "config": {**asdict(cfg)},
    }


def track_bag(bag: Path, calibration: Path | None, model: Path, cfg: EvalConfig | None = None,
              *, smooth: bool = False, include_tentative: bool = False,
              progress: TextIO | None = None) -> list[Any]:
    """Run ``model`` + tracker over the images of ``bag``; every track state of every frame.

    ``bag`` may be a synthetic run directory (its ``bag`` and ``calibration.yaml``). Returns
    ``rp.tracking.Track`` snapshots (confirmed and coasting, plus tentative with
    ``include_tentative``), or the RTS-smoothed tracks with ``smooth``
    (:mod:`rp.tracking.smoothing`).
    """
    from ..tracking.smoothing import smooth_history

    cfg = cfg or EvalConfig()
    bag = Path(bag)
    if (bag / "bag").exists() and (bag / "calibration.yaml").exists():
        calibration = calibration or bag / "calibration.yaml"
        bag = bag / "bag"
    if calibration is None or not Path(calibration).exists():
        raise EvaluationError(f"tracks needs --calibration (the site calibration of "
                              f"{str(bag)!r}; got {calibration!r})")
    cal = load_calibration(Path(calibration))
    reader = open_bag(bag)
    src = FrameSource(reader, find_topic(reader, cfg.topic, IMAGE_TYPES, "image"),
                      cfg.max_frames)
    perception = _build_perception(Path(model), cal, cfg)
    perception.tracker.record_history = True
    _predict(src, perception, cfg, progress)
    history = perception.tracker.history
    if smooth:
        by_stamp = smooth_history(history, perception.tracker.config)
        return [t for s in sorted(by_stamp) for t in by_stamp[s]]
    return sorted((e.track for entries in history.values() for e in entries
                   if include_tentative or e.track.status != "tentative"),
                  key=lambda t: (t.stamp_ns, t.track_id))
