"""Inspect, evaluate, play and record roadside bags (rosbag2 MCAP/sqlite3 or bare .mcap).

Examples:
  ros2 run roadside_perception bag_tool info run/s1_r5/bag
  ros2 run roadside_perception bag_tool eval run/s1_r5 --model best.pt --out eval/s1_r5
  ros2 run roadside_perception bag_tool eval bags/sample --mode two_stage --out eval/coco
  ros2 run roadside_perception bag_tool eval live.mcap --gt uav.csv --calibration site.yaml \\
      --detections --out eval/live
  ros2 run roadside_perception bag_tool play run/s1_r5/bag --clock --rate 2 --loop
  ros2 run roadside_perception bag_tool record /camera/image_raw/compressed /vehicle_states \\
      --out live_run --duration-s 60
  ros2 run roadside_perception bag_tool record --all --compression zstd --max-bag-size 100000000 \\
      --out live_all

``info`` and ``eval`` never import rclpy; ``play`` and ``record`` load the ROS adapters lazily.
``eval`` BAG may be a synthetic run directory (defaults: ``uav_tracks.csv``, ``calibration.yaml``,
offset from ``run.json``). Errors print one line and exit 1.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path
from typing import Any

from ..errors import ConfigError, RoadsideError


def run_info(bag: Path, as_json: bool = False) -> int:
    """Print topics, types, counts, duration and rate of ``bag``."""
    from ..bag.reader import open_bag

    reader = open_bag(bag)
    topics = reader.topics()
    span = reader.time_range_ns()
    doc: dict[str, Any] = {
        "path": str(bag), "storage": reader.storage, "files": [str(f) for f in reader.files],
        "messages": sum(i.count for i in topics.values()),
        "start_ns": span[0] if span else None, "end_ns": span[1] if span else None,
        "duration_s": (span[1] - span[0]) * 1e-9 if span else 0.0,
        "topics": {t: {"type": i.msgtype, "count": i.count, "duration_s": i.duration_s,
                       "rate_hz": i.rate_hz, "serialization_format": i.serialization_format}
                   for t, i in topics.items()},
        "stopped_at": (reader.stopped_at.describe() if reader.stopped_at else None),
        "damaged": [d._asdict() for d in reader.damaged],
        "warnings": list(reader.warnings),   # each also logged once on stderr
    }
    if as_json:
        print(json.dumps(doc, indent=2))
        return 0
    print(f"bag:       {doc['path']} ({doc['storage']}, {len(reader.files)} file(s))")
    print(f"duration:  {doc['duration_s']:.3f} s, {doc['messages']} messages")
    if span:
        print(f"stamps:    {span[0]} .. {span[1]} ns")
    width = max([len(t) for t in topics] + [5])
    print(f"{'topic':<{width}}  {'type':<34} {'count':>7} {'rate':>9}  encoding")
    for t, i in topics.items():
        rate = f"{i.rate_hz:.2f} Hz" if i.rate_hz is not None else "-"
        stored = f" (stored as {i.stored_type})" if i.stored_type else ""
        print(f"{t:<{width}}  {i.msgtype:<34} {i.count:>7} {rate:>9}  "
              f"{i.serialization_format}{stored}")
    if reader.warnings:      # each was logged (stderr) when found
        print(f"{len(reader.warnings)} warning(s), see above")
    return 0


def run_eval_cmd(bag: Path, out: Path, gt: Path | None = None, calibration: Path | None = None,
                 model: Path | None = None, offset_ns: int | None = None,
                 detections: bool = False, topic: str | None = None, gate_m: float = 2.0,
                 edge_time_s: float = 1.0, edge_distance_m: float = 2.0, batch_size: int = 8,
                 max_frames: int | None = None, device: str = "cpu",
                 backend: str = "auto", threads: int | None = None,
                 conf_threshold: float = 0.25, offset_search_s: float = 10.0,
                 no_figures: bool = False, mode: str = "one_stage",
                 ground_method: str = "ray_corrected", imgsz: int | None = None,
                 oracle_boxes: bool = False, smooth: bool = False,
                 two_stage_classes: str = "vehicles", vru_gate_m: float = 1.0,
                 full_decode: bool = False) -> int:
    """``bag_tool eval``: see :func:`roadside_perception.evaluation.offline.run_eval`."""
    from ..evaluation.offline import EvalConfig, run_eval
    from ..evaluation.truth import EdgeConfig

    cfg = EvalConfig(gate_m=gate_m, edge=EdgeConfig(edge_time_s, edge_distance_m),
                     batch_size=batch_size, topic=topic, max_frames=max_frames,
                     device=device, backend=backend, num_threads=threads,
                     conf_threshold=conf_threshold, offset_search_s=offset_search_s,
                     figures=not no_figures, mode=mode, ground_method=ground_method,
                     imgsz=imgsz, oracle_boxes=oracle_boxes, smooth=smooth,
                     two_stage_classes=two_stage_classes, vru_gate_m=vru_gate_m,
                     reduced_decode=not full_decode)
    if model is None and not detections and not oracle_boxes:
        from ..model_paths import find_default_2d_model, find_default_model

        # the bundled default model (models/default.pt; two_stage: models/coco_yolov5n.pt)
        model = find_default_model() if mode == "one_stage" else find_default_2d_model()
        if model is None:
            raise ConfigError(f"eval needs --model: no default {mode} model in models/ "
                              "(see README)")
    m = run_eval(bag, out, gt=gt, calibration=calibration, model=model, offset_ns=offset_ns,
                 detections=detections, cfg=cfg, progress=sys.stderr)
    f = lambda v, d=3: "-" if v is None else f"{v:.{d}f}"  # noqa: E731
    print(f"frames {m['frames']}  precision {f(m['precision'])}  recall {f(m['recall'])}  "
          f"pos median {f(m['position_error_m']['median'])} m (misses at the gate: "
          f"{f(m['position_error_m_ungated']['median'])} m)  |dyaw| median "
          f"{f(m['yaw_error_deg']['median'], 2)} deg  |dv| median "
          f"{f(m['speed_error_mps']['median'])} m/s  id switches {m['id_switches']}")
    if "detector" in m:
        d = m["detector"]
        print(f"detector (before tracking): precision {f(d['precision'])}  recall "
              f"{f(d['recall'])}  pos median {f(d['position_error_m']['median'])} m (misses at "
              f"the gate: {f(d['position_error_m_ungated']['median'])} m)  |dyaw| median / p95 "
              f"{f(d['yaw_error_deg']['median'], 2)} / {f(d['yaw_error_deg']['p95'], 2)} deg")
    ru = m.get("road_users")
    for name, c in (ru or {}).get("classes", {}).items():
        print(f"{name} (gate {ru['gate_m']:g} m): precision {f(c['precision'])}  recall "
              f"{f(c['recall'])}  pos median {f(c['position_error_m']['median'])} m  |dv| "
              f"median {f(c['speed_error_mps']['median'])} m/s")
    if ru:
        print(f"vehicle false positives on pedestrians / cyclists: "
              f"{ru['vehicle_false_positives_on_vrus']} of {ru['vehicle_false_positives']}")
    failed = sum(m.get("decode_failures", {}).values())
    if failed:
        reasons = "; ".join(f"{n} x {r}" for r, n in m["decode_failures"].items())
        logging.getLogger("roadside_perception.bag_tool").warning(
            "%d frame(s) of %s could not be decoded and were skipped: %s", failed,
            m["inputs"]["topic"], reasons)
    if m.get("stopped_at") and "description" not in m["stopped_at"]:   # else logged already
        print(f"stopped early: {m['stopped_at']['reason']}")
    print(f"wrote {out / 'metrics.json'}, {out / 'frames.csv'}, {out / 'report.md'}")
    return 0


def run_tracks_cmd(out: Path, bag: Path | None = None, detections_csv: Path | None = None,
                   calibration: Path | None = None, model: Path | None = None,
                   smooth: bool = False, include_tentative: bool = False,
                   topic: str | None = None, max_frames: int | None = None,
                   device: str = "cpu", backend: str = "auto", threads: int | None = None,
                   conf_threshold: float = 0.25, batch_size: int = 8,
                   mode: str = "one_stage", ground_method: str = "ray_corrected",
                   imgsz: int | None = None, full_decode: bool = False) -> int:
    """``bag_tool tracks``: track states per vehicle as CSV (live or RTS-smoothed)."""
    from ..tracking import TrackerConfig
    from ..tracking.export import replay, write_tracks_csv

    if (bag is None) == (detections_csv is None):
        raise ConfigError("tracks needs exactly one input: a BAG (the model runs on its "
                          "images) or --detections-csv FILE (replayed without torch)")
    if detections_csv is not None:
        from ..calibration import load_calibration
        from ..detection import read_detections_csv

        frames = read_detections_csv(detections_csv)
        cal = load_calibration(calibration) if calibration is not None else None
        tracks = replay(frames, TrackerConfig(on_time_backwards="reset"), cal, smooth=smooth,
                        include_tentative=include_tentative)
        n_frames = len(frames)
    else:
        from ..evaluation.offline import EvalConfig, track_bag
        from ..model_paths import find_default_2d_model, find_default_model

        model = model or (find_default_model() if mode == "one_stage"
                          else find_default_2d_model())
        if model is None:
            raise ConfigError(f"tracks needs --model: no default {mode} model in models/ "
                              "(see README)")
        cfg = EvalConfig(batch_size=batch_size, topic=topic, max_frames=max_frames,
                         device=device, backend=backend, num_threads=threads,
                         conf_threshold=conf_threshold, mode=mode,
                         ground_method=ground_method, imgsz=imgsz,
                         reduced_decode=not full_decode)
        assert bag is not None
        tracks = track_bag(bag, calibration, model, cfg, smooth=smooth,
                           include_tentative=include_tentative, progress=sys.stderr)
        n_frames = len({t.stamp_ns for t in tracks})
    paths = write_tracks_csv(out, tracks)
    n_ids = len({t.track_id for t in tracks})
    print(f"{len(tracks)} track states of {n_ids} vehicles over {n_frames} frames"
          f"{' (RTS-smoothed)' if smooth else ''}; wrote {len(paths)} file(s) to {out}")
    return 0


def _foreground_tty(stream: Any) -> int | None:
    """The stream's fd when it is a terminal and we are its foreground job, else None.

    A background job (``bag_tool play ... &``) must not touch the terminal: changing its mode
    or reading it would stop the job (SIGTTOU / SIGTTIN).
    """
    import os

    try:
        if not stream.isatty():
            return None
        fd = stream.fileno()
        return fd if os.tcgetpgrp(fd) == os.getpgrp() else None
    except (OSError, ValueError, AttributeError):
        return None


def run(command: str, **kwargs: Any) -> int:
    """Dispatch one sub-command; RoadsideError -> one line on stderr, exit code 1."""
    try:
        if command == "info":
            return run_info(kwargs["bag"], kwargs.get("json", False))
        if command == "eval":
            return run_eval_cmd(**kwargs)
        if command == "tracks":
            return run_tracks_cmd(**kwargs)
        if command == "play":
            from ..ros.bag_play import run_play

            keyboard = (None if kwargs.get("disable_keyboard_controls")
                        else _foreground_tty(sys.stdin))
            companion = None
            if kwargs.get("mode") is not None:
                from ..ros.play_detector import PlayDetector

                companion = PlayDetector(kwargs["mode"], bag=kwargs["bag"],
                                         model=kwargs.get("model"),
                                         calibration=kwargs.get("calibration"),
                                         ground_method=kwargs.get("ground_method"),
                                         image_topic=kwargs.get("image_topic"),
                                         params_file=kwargs.get("params_file"),
                                         use_sim_time=kwargs.get("clock") is not None)
            elif any(kwargs.get(k) is not None for k in DETECTOR_OPTIONS):
                given = [k for k in DETECTOR_OPTIONS if kwargs.get(k) is not None]
                raise ConfigError(f"play: {', '.join('--' + k.replace('_', '-') for k in given)}"
                                  " configure the detector of --mode; add --mode one_stage or "
                                  "two_stage")
            return run_play(kwargs["bag"], rate=kwargs.get("rate", 1.0),
                            loop=kwargs.get("loop", False), topics=kwargs.get("topics"),
                            start_paused=kwargs.get("start_paused", False),
                            clock_hz=kwargs.get("clock"),
                            start_offset_s=kwargs.get("start_offset", 0.0),
                            duration_s=kwargs.get("duration"), remap=kwargs.get("remap") or (),
                            qos_profile_overrides_path=kwargs.get("qos_profile_overrides_path"),
                            restamp=kwargs.get("restamp", False), keyboard_fd=keyboard,
                            wait_for_subscribers_s=kwargs.get("wait_for_subscribers", 1.0),
                            companion=companion)
        if command == "record":
            from ..ros.bag_record import run_record

            return run_record([*kwargs.get("topics", []), *kwargs.get("more_topics", [])],
                              kwargs["out"], duration_s=kwargs.get("duration_s"),
                              max_messages=kwargs.get("max_messages"),
                              all_topics=kwargs.get("all_topics", False),
                              regex=kwargs.get("regex"), exclude=kwargs.get("exclude"),
                              include_hidden=kwargs.get("include_hidden", False),
                              storage=kwargs.get("storage", "mcap"),
                              compression=kwargs.get("compression"),
                              max_bag_size_bytes=kwargs.get("max_bag_size"),
                              max_bag_duration_s=kwargs.get("max_bag_duration"),
                              discovery_timeout_s=kwargs.get("discovery_timeout", 5.0),
                              overwrite=kwargs.get("overwrite", False))
    except RoadsideError as err:
        print(f"bag_tool {command}: {err}", file=sys.stderr)
        return 1
    print(f"bag_tool: unknown command {command!r}", file=sys.stderr)
    return 2


_PLAY_HELP = """Publish a bag's messages with the recorded timing, as `ros2 bag play` does.

Replay for the detector with simulated time (latency then measured against bag time):
  bag_tool play bags/sample/bag --clock --loop
  detector --ros-args -r __ns:=/camera -p use_sim_time:=true
  v2i_consumer --ros-args -r __ns:=/camera -p use_sim_time:=true

Keys (when stdin is a terminal): space pause/resume, right arrow (or s) publish the next
message while paused, up/down (or +/-) rate x1.1 / /1.1. ~/pause (std_msgs/Bool) pauses too.
A progress line shows the state, bag time, position, rate, loop and messages published.
"""


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number > 0")
    return value


_RECORD_HELP = """Record live topics into a rosbag2 directory, as `ros2 bag record` does.

  bag_tool record /camera/vehicle_states /camera/vehicles -o live
  bag_tool record --all --exclude '^/(rosout|parameter_events)$' -o all --compression zstd
  bag_tool record --regex '^/camera/' -o cam -b 100000000      # files of ~100 MB, one bag
Messages are written as received (raw CDR), stamped with the receive time (node clock).
`info`, `eval` and `play` read a split bag (NAME_0.mcap, NAME_1.mcap, ...) as one bag.
"""


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an integer >= 1")
    return value


def _non_negative(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number >= 0")
    return value


MODES = ("one_stage", "two_stage")
DETECTOR_OPTIONS = ("model", "calibration", "ground_method", "image_topic", "params_file")


def _mode_options(p: argparse.ArgumentParser) -> None:
    """--mode / --ground-method / --imgsz of a command that runs the pipeline on a bag."""
    p.add_argument("--mode", choices=MODES, default="one_stage",
                   help="one_stage: ground-plane model (default); two_stage: 2-D boxes + "
                        "homography (default model models/coco_yolov5n.pt)")
    p.add_argument("--ground-method", choices=("ray_corrected", "bottom_center"),
                   default="ray_corrected",
                   help="two_stage: box -> ground position (default ray_corrected)")
    p.add_argument("--imgsz", type=int,
                   help="two_stage: 2-D input size (default: the checkpoint's, else 640)")
    p.add_argument("--full-decode", action="store_true",
                   help="decode JPEG frames at full size (default: one_stage decodes a frame "
                        "at least twice the model's input size at 1/2, 1/4 or 1/8 scale, as "
                        "the detector node does; README 'Speed, threads and several cameras')")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bag_tool", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    i = sub.add_parser("info", help="topics, types, counts, duration, rate")
    i.add_argument("bag", type=Path)
    i.add_argument("--json", action="store_true", help="machine-readable output")
    e = sub.add_parser("eval", help="evaluate against UAV ground truth")
    e.add_argument("bag", type=Path, help="bag, .mcap or synthetic run directory")
    e.add_argument("--out", type=Path, required=True, help="output directory")
    e.add_argument("--gt", type=Path, help="UAV tracks CSV")
    e.add_argument("--calibration", type=Path, help="site calibration YAML")
    e.add_argument("--model", type=Path,
                   help="checkpoint (default: models/default.pt; unused with --detections)")
    e.add_argument("--offset-ns", type=int, help="uav_t0_stamp_ns (default: run.json/estimate)")
    e.add_argument("--detections", action="store_true",
                   help="evaluate recorded vehicle_states instead of running the model")
    e.add_argument("--topic", help="image (or vehicle_states) topic; default: auto-detect")
    e.add_argument("--gate-m", type=float, default=2.0, help="match gate [m] (default 2)")
    e.add_argument("--edge-time-s", type=float, default=1.0,
                   help="near FoV entry/exit: first/last seconds of a visible run (default 1)")
    e.add_argument("--edge-distance-m", type=float, default=2.0,
                   help="near FoV edge: distance to the FoV border [m] (default 2)")
    e.add_argument("--batch-size", type=int, default=8)
    e.add_argument("--max-frames", type=int)
    e.add_argument("--device", default="cpu")
    e.add_argument("--backend", choices=("auto", "torch", "onnxruntime"), default="auto",
                   help="inference backend (auto: onnxruntime on CPU, torch on CUDA)")
    e.add_argument("--threads", type=int,
                   help="CPU inference threads, one detection thread (default: onnxruntime "
                        "detects one batch per CPU at once, single-threaded sessions)")
    e.add_argument("--conf-threshold", type=float, default=0.25)
    e.add_argument("--offset-search-s", type=float, default=10.0,
                   help="half range of the offset search when no offset is known")
    e.add_argument("--no-figures", action="store_true")
    _mode_options(e)
    e.add_argument("--oracle-boxes", action="store_true",
                   help="two_stage on a synthetic run: the renderer's exact boxes (truth.csv) "
                        "instead of a detector (the geometric floor of the method)")
    e.add_argument("--two-stage-classes", choices=("vehicles", "road_users"), default="vehicles",
                   help="two_stage: COCO classes kept (default vehicles; road_users adds "
                        "person -> pedestrian and bicycle, riders merged into their bike)")
    e.add_argument("--vru-gate-m", type=float, default=1.0,
                   help="match gate of the per-class pedestrian / cyclist figures (1.0)")
    e.add_argument("--smooth", action="store_true",
                   help="evaluate fixed-interval (RTS) smoothed tracks instead of the live "
                        "ones (offline accuracy; needs a model run, not --detections)")
    tk = sub.add_parser("tracks", help="track states per vehicle as CSV (live or --smooth)",
                        description="Run the tracker (the node's, rp.tracking.build_tracker) "
                        "over a bag's images (model) or over a detection CSV (no torch; "
                        "columns stamp_ns,x_m,y_m,width_m,length_m,yaw_rad,score, a row with "
                        "only stamp_ns = a frame without detections) and write every track "
                        "state: --out FILE.csv (sorted by track_id, stamp_ns) or --out DIR "
                        "(track_<id>.csv per vehicle).")
    tk.add_argument("bag", type=Path, nargs="?", help="bag, .mcap or synthetic run directory")
    tk.add_argument("--detections-csv", type=Path, help="replay this detection CSV instead")
    tk.add_argument("--out", type=Path, required=True, help="FILE.csv or a directory")
    tk.add_argument("--calibration", type=Path,
                    help="site calibration (FoV-aware lifetime, per-detection noise); "
                         "required with a bag that is not a run directory")
    tk.add_argument("--model", type=Path,
                    help="checkpoint (default: the mode's bundled model, models/default.pt or "
                         "models/coco_yolov5n.pt)")
    _mode_options(tk)
    tk.add_argument("--smooth", action="store_true",
                    help="fixed-interval RTS smoothing of every track (offline)")
    tk.add_argument("--include-tentative", action="store_true")
    tk.add_argument("--topic", help="image topic; default: auto-detect")
    tk.add_argument("--max-frames", type=int)
    tk.add_argument("--device", default="cpu")
    tk.add_argument("--backend", choices=("auto", "torch", "onnxruntime"), default="auto")
    tk.add_argument("--threads", type=int)
    tk.add_argument("--conf-threshold", type=float, default=0.25)
    tk.add_argument("--batch-size", type=int, default=8)
    pl = sub.add_parser("play", help="publish a bag onto the ROS graph (rclpy), as ros2 bag play",
                        description=_PLAY_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    pl.add_argument("bag", type=Path, help="rosbag2 directory (mcap/sqlite3) or .mcap file")
    pl.add_argument("-r", "--rate", type=_positive, default=1.0,
                    help="playback speed factor, > 0 (default 1.0)")
    pl.add_argument("-l", "--loop", action="store_true",
                    help="restart at the beginning (of the --start-offset/--duration window) "
                         "at the end, forever; the detector resets its tracks on each loop")
    pl.add_argument("--topics", nargs="+", metavar="TOPIC",
                    help="play only these topics (bag names; default: all)")
    pl.add_argument("--clock", type=_positive, nargs="?", const=40.0, default=None,
                    metavar="HZ",
                    help="publish /clock (rosgraph_msgs/Clock) from bag time at HZ "
                         "(default 40 when given without a value) and before every message; "
                         "run the nodes with -p use_sim_time:=true")
    pl.add_argument("--start-offset", type=_non_negative, default=0.0, metavar="S",
                    help="start S seconds into the bag (default 0)")
    pl.add_argument("--duration", type=_positive, default=None, metavar="S",
                    help="play only S seconds of bag time from the start offset (default: to "
                         "the end)")
    pl.add_argument("-m", "--remap", nargs="+", metavar="FROM:=TO",
                    help="publish topic FROM under the name TO (rcl remapping rules)")
    pl.add_argument("--qos-profile-overrides-path", type=Path, metavar="YAML",
                    help="per-topic QoS in the ros2 bag play YAML form (topic: {reliability: "
                         "best_effort, depth: 5, ...}); default reliable, keep last 10")
    pl.add_argument("--restamp", action="store_true",
                    help="rewrite header.stamp to the current clock (the /clock time with "
                         "--clock, else the system clock): latency tests against wall time")
    pl.add_argument("-p", "--start-paused", action="store_true",
                    help="start paused (resume with space, or false on ~/pause)")
    pl.add_argument("--disable-keyboard-controls", action="store_true",
                    help="ignore the terminal's keys (they are only read when stdin is a TTY)")
    pl.add_argument("--wait-for-subscribers", type=_non_negative, default=1.0, metavar="S",
                    help="wait up to S seconds for a subscriber before the first message "
                         "(default 1)")
    det = pl.add_argument_group(
        "detector", "with --mode, a detector node in that mode runs in this process on the "
                    "played images (rp.ros.play_detector) and publishes its outputs in the "
                    "image topic's namespace, e.g. /camera/vehicle_states")
    det.add_argument("--mode", choices=MODES, default=None,
                     help="run the detector: one_stage (ground-plane model) | two_stage (2-D "
                          "boxes lifted to the ground; day-one: bundled COCO weights)")
    det.add_argument("--model", type=Path,
                     help="detector checkpoint (default: the mode's bundled model)")
    det.add_argument("--calibration", type=Path,
                     help="site calibration (default: calibration.yaml beside the bag, else "
                          "the one beside the model)")
    det.add_argument("--ground-method", choices=("ray_corrected", "bottom_center"),
                     help="two_stage: box -> ground position (default ray_corrected)")
    det.add_argument("--image-topic", metavar="TOPIC",
                     help="the image topic the detector reads (default: the bag's only one)")
    det.add_argument("--params-file", type=Path, metavar="YAML",
                     help="more detector parameters (ROS 2 params file, e.g. keyed /**)")
    r = sub.add_parser("record", help="record live topics into a bag (rclpy), as ros2 bag record",
                       description=_RECORD_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("topics", nargs="*", metavar="TOPIC",
                   help="/name or /name:pkg/msg/Type (same as --topics)")
    r.add_argument("--topics", dest="more_topics", nargs="+", metavar="TOPIC", default=[],
                   help="topics to record: /name or /name:pkg/msg/Type")
    r.add_argument("-a", "--all", dest="all_topics", action="store_true",
                   help="record every topic on the graph (also those appearing later; hidden "
                        "topics only with --include-hidden-topics)")
    r.add_argument("-e", "--regex", metavar="REGEX",
                   help="record every topic whose name matches REGEX (re.search; also those "
                        "appearing later)")
    r.add_argument("-x", "--exclude", metavar="REGEX",
                   help="leave out topics whose name matches REGEX (re.search)")
    r.add_argument("--include-hidden-topics", dest="include_hidden", action="store_true",
                   help="with --all/--regex, also record hidden topics (a name part starting "
                        "with _)")
    r.add_argument("-o", "--out", type=Path, required=True,
                   help="bag directory to write (must not exist unless --overwrite)")
    r.add_argument("-s", "--storage", choices=["mcap", "sqlite3"], default="mcap",
                   help="storage format (default mcap)")
    r.add_argument("--compression", choices=["zstd"], default=None,
                   help="zstd: MCAP chunk compression (sqlite3: each message, rosbag2 "
                        "compression_mode message)")
    r.add_argument("-b", "--max-bag-size", type=_positive_int, metavar="BYTES",
                   help="start a new file of the bag once the current one holds BYTES of "
                        "message records (uncompressed)")
    r.add_argument("-d", "--max-bag-duration", type=_positive, metavar="S",
                   help="start a new file of the bag once the current one spans S seconds")
    r.add_argument("--duration-s", type=_positive, metavar="S",
                   help="stop after S seconds (default: Ctrl-C)")
    r.add_argument("--max-messages", type=_positive_int, metavar="N",
                   help="stop after N messages (all topics together)")
    r.add_argument("--discovery-timeout", type=_positive, default=5.0, metavar="S",
                   help="wait up to S seconds for named topics to appear (default 5)")
    r.add_argument("--overwrite", action="store_true", help="replace an existing --out bag")
    return p


def main(argv: list[str] | None = None) -> None:
    args = vars(build_parser().parse_args(argv))
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(levelname)s: %(message)s")
    try:
        code = run(**args)
        sys.stdout.flush()
    except BrokenPipeError:
        # the reader of our output went away (`info --json | head`): stop quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        code = 0
    sys.exit(code)


if __name__ == "__main__":
    main()
