"""Benchmark (issue 15): tracker variants on the bundled model's real detections, replayed.

The accuracy gate (``tests/test_accuracy_gate.py``) and the model card's detector + tracker rows
run the bundled model over a clip and track its output. The model's output does not depend on
the tracker, so this script runs the model **once** per clip (``--export``: one detection CSV
per clip, ``rp.detection.write_detections_csv``, the exact floats it produced) and then replays
every tracker variant through exactly what ``bag_tool eval`` does (``run_eval`` with a
``Perception`` whose detector reads the CSV; the tracker from ``build_tracker`` with the
clip's calibration and the model's grid, as ``build_perception`` builds it). Variants are run
interleaved per clip. Printed per clip and variant: the accuracy gate's tracked figures
(precision, recall, position / size / yaw errors), the tracked |Δv| median / p95 and id
switches; for ``bags/sample`` and ``bags/turns`` a ``gate`` column says whether every tracked
floor of ``tests/test_accuracy_gate.py`` holds (the detector floors do not depend on the
tracker).

    # once (torch, the bundled model, one thread as the gate):
    python benchmarks/bench_tracker_replay.py --export --cache /tmp/replay \\
        bags/sample bags/turns data/runs/s1_r5 data/runs/s2_r5 data/runs/s4_r5
    # then any number of times (no inference):
    python benchmarks/bench_tracker_replay.py --cache /tmp/replay \\
        bags/sample bags/turns data/runs/s1_r5 ... --variants default ...

Variants: ``--variants NAME ...`` from :data:`VARIANTS` (TrackerConfig overrides).

``--warm-flow s1_r5=s1_r1,s1_r2,s1_r3,s1_r4``: each variant with a site flow prior is also
replayed on the clip with the prior learned first over the listed runs of the same site (a
node that ran through them, restarted between runs with its ``flow_prior_file``).
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from roadside_perception.calibration import load_calibration  # noqa: E402
from roadside_perception.detection import read_detections_csv, write_detections_csv  # noqa: E402
from roadside_perception.evaluation.offline import EvalConfig, resolve_inputs, run_eval  # noqa: E402
from roadside_perception.pipeline import Perception  # noqa: E402
from roadside_perception.tracking import TrackerConfig, build_tracker  # noqa: E402

#: the heading filter as it was before the online noise estimate (fixed R, no rate update)
_FIXED_R: dict[str, Any] = {"det_yaw_noise_adapt": False, "heading_rate_from_motion": False,
                            "det_yaw_std_rad": 0.05}
#: name -> TrackerConfig overrides (on top of on_time_backwards="reset", as build_perception)
VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    # before issue 15 session 8: the exponential yaw smoothing (heading_filter False)
    "yaw_smoothing": {"heading_filter": False},
    # the default heading filter without the velocity's turn rate as a yaw-rate measurement
    "heading_kf_adaptive_no_rate": {"heading_rate_from_motion": False},
    "heading_kf": {"heading_filter": True, **_FIXED_R},  # a 3-degree white detector's R
    "heading_kf_d0.12_nolag": {"heading_filter": True, **_FIXED_R, "det_yaw_std_rad": 0.12,
                               "motion_heading_lag_s": 0.0},
    "heading_kf_d0.12": {"heading_filter": True, **_FIXED_R, "det_yaw_std_rad": 0.12},  # lag 0.4 s
    # sigma_eff of bench_detector_yaw_noise.py on the gate clips (0.17 / 0.20), no lag
    "heading_kf_d0.17_nolag": {"heading_filter": True, **_FIXED_R, "det_yaw_std_rad": 0.17,
                               "motion_heading_lag_s": 0.0},
    "heading_kf_d0.20_nolag": {"heading_filter": True, **_FIXED_R, "det_yaw_std_rad": 0.20,
                               "motion_heading_lag_s": 0.0},
    "imm_ct": {"imm_modes": ("stationary", "cv", "ca", "ct")},
    "no_fusion": {"motion_yaw_fusion": False},
    "cv": {"motion_model": "cv"},
    "flow_prior": {"flow_prior": True},  # the site's velocity field (rp.tracking.flow)
    "no_flow_prior": {"flow_prior": False},
    # the smooth mode as nearly constant acceleration (low white jerk) in place of cv
    "imm_nca": {"imm_modes": ("stationary", "nca", "ca")},
    "imm_cv_nca": {"imm_modes": ("stationary", "cv", "nca", "ca")},  # beside cv
    # the path-aligned (CTRA-like) modes (rp.tracking.motion.path_aligned)
    "imm_path": {"imm_modes": ("stationary", "nctra", "ctra")},
    "imm_cv_ctra": {"imm_modes": ("stationary", "cv", "ctra")},
    "imm_lnca_ctra": {"imm_modes": ("stationary", "lnca", "ctra")},
    "imm_lnca_ca": {"imm_modes": ("stationary", "lnca", "ca")},
    "imm_cv_lnca_ctra": {"imm_modes": ("stationary", "cv", "lnca", "ctra")},
    # the heading filter without its velocity-lag model on a motion model whose velocity
    # turns with the path (no lag to model in turns)
    "imm_cv_ctra_heading_kf_d0.17_nolag": {"imm_modes": ("stationary", "cv", "ctra"),
                                           "heading_filter": True, **_FIXED_R,
                                           "det_yaw_std_rad": 0.17, "motion_heading_lag_s": 0.0},
    "imm_path_heading_kf_d0.17_nolag": {"imm_modes": ("stationary", "nctra", "ctra"),
                                        "heading_filter": True, **_FIXED_R,
                                        "det_yaw_std_rad": 0.17, "motion_heading_lag_s": 0.0},
}

FIGURES = (("precision", "prec", 3), ("recall", "rec", 3),
           ("position_error_m.median", "pos med", 3), ("position_error_m.p95", "pos p95", 3),
           ("size_error_m.median", "size med", 3), ("yaw_error_deg.median", "yaw med", 2),
           ("yaw_error_deg.p95", "yaw p95", 2), ("speed_error_mps.median", "dv med", 3),
           ("speed_error_mps.p95", "dv p95", 3), ("id_switches", "id sw", 0))


def _value(m: dict[str, Any], path: str) -> float | None:
    v: Any = m
    for k in path.split("."):
        if not isinstance(v, dict) or k not in v:
            return None
        v = v[k]
    return None if v is None else float(v)


def _model() -> Path:
    return Path(os.environ.get("RP_TEST_MODEL") or ROOT / "models" / "default.pt")


def export(clip: Path, csv_path: Path) -> None:
    """Run the bundled model (one thread, as the gate) over ``clip``; write its detections."""
    from roadside_perception.pipeline import build_perception

    cal = load_calibration(resolve_inputs(clip, None, None, None).calibration)
    perception = build_perception(_model(), site_id=cal.site_id, sensor_id="replay",
                                  frame_id=cal.frame_id, num_threads=1, calibration=cal)
    frames: list[tuple[int, list]] = []

    class Recorder:
        detect = perception.detect
        last_detections: list = []

        def process_detections(self, stamp_ns: int, dets: list) -> Any:
            frames.append((int(stamp_ns), list(dets)))
            self.last_detections = list(dets)
            return perception.process_detections(stamp_ns, dets)

    with tempfile.TemporaryDirectory() as tmp:
        run_eval(clip, Path(tmp), cfg=EvalConfig(figures=False, num_threads=1),
                 perception=Recorder())
    write_detections_csv(csv_path, frames)


class _Replay:
    """A detector that returns the recorded detections frame by frame (images unused)."""

    def __init__(self, frames: list[tuple[int, list]]) -> None:
        self._frames = [d for _, d in frames]
        self._i = 0

    def detect(self, images: list) -> list[list]:
        out = self._frames[self._i:self._i + len(images)]
        self._i += len(images)
        if len(out) != len(images):
            raise RuntimeError("the detection CSV has fewer frames than the clip")
        return out


class _Blank:
    """The detector during ``Perception.warm_up``: no detections (the recorded frames are
    the clip's, not the warm-up's blank images)."""

    def detect(self, images: list) -> list[list]:
        return [[] for _ in images]


class _ReplayPerception(Perception):
    """``Perception`` over a :class:`_Replay` detector whose warm-up (``run_eval`` warms the
    perception before its model pass) takes no recorded frame."""

    def warm_up(self, *args: Any, **kwargs: Any) -> Any:
        detector, self.detector = self.detector, _Blank()
        try:
            return super().warm_up(*args, **kwargs)
        finally:
            self.detector = detector


def replay(clip: Path, frames: list[tuple[int, list]], overrides: dict[str, Any],
           grid: Any, flow: Any = None) -> dict[str, Any]:
    """``run_eval`` of ``clip`` with its recorded detections through ``TrackerConfig(
    **overrides)``; ``flow``: a site flow prior (``rp.tracking.flow``) to start from."""
    cal = load_calibration(resolve_inputs(clip, None, None, None).calibration)
    cfg = TrackerConfig(on_time_backwards="reset", **overrides)
    tracker = build_tracker(cfg, cal, grid=grid)
    if flow is not None:
        tracker.flow = copy.deepcopy(flow)
    perception = _ReplayPerception(_Replay(frames), tracker,
                                   site_id=cal.site_id, sensor_id="replay", frame_id=cal.frame_id,
                                   geodetic_deg=getattr(cal, "geodetic_deg", None))
    with tempfile.TemporaryDirectory() as tmp:
        # one detection thread: the recorded frames are handed out in bag order
        return run_eval(clip, Path(tmp), cfg=EvalConfig(figures=False, detect_workers=1),
                        perception=perception), tracker


def warm_flow(clips: list[Path], cache: Path, overrides: dict[str, Any], grid: Any) -> Any:
    """The site flow prior a node running ``TrackerConfig(**overrides)`` has after ``clips``
    in turn (the prior carried from one to the next, restarted between clips through
    ``save_flow`` / ``load_flow`` as the node's ``flow_prior_file`` does); None if the
    variant has no flow prior."""
    from roadside_perception.tracking.flow import load_flow, save_flow

    flow = None
    for clip in clips:
        _, tracker = replay(clip, read_detections_csv(cache / f"{clip.name}.detections.csv"),
                            overrides, grid, flow)
        if tracker.flow is None:
            return None
        with tempfile.TemporaryDirectory() as tmp:
            save_flow(tracker.flow, Path(tmp) / "flow.json")
            load_flow(tracker.flow, Path(tmp) / "flow.json")
        flow = tracker.flow
    return flow


def gate_verdict(clip_name: str, metrics: dict[str, Any]) -> str:
    from test_accuracy_gate import FLOORS

    fails = []
    for f in FLOORS:
        if f.clip != clip_name or f.metric.startswith("detector."):
            continue
        v = _value(metrics, f.metric)
        if v is None or not (v >= f.value if f.op == ">=" else v <= f.value):
            fails.append(f"{f.metric} {v if v is None else round(v, 3)} {f.op} {f.value}")
    return "ok" if not fails else "FAIL: " + "; ".join(fails)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("clips", type=Path, nargs="+", help="run directories (bags/sample, ...)")
    p.add_argument("--cache", type=Path, required=True, help="folder of the detection CSVs")
    p.add_argument("--export", action="store_true", help="run the model first (once)")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--warm-flow", nargs="+", default=[], metavar="SUFFIX=RUN,...",
                   help="also replay each clip whose name ends with SUFFIX with the site flow "
                        "prior learned first over the comma-separated runs (clip folders "
                        "beside it), e.g. s1_r5=s1_r1,s1_r2,s1_r3,s1_r4 (warm_flow)")
    p.add_argument("--out", type=Path)
    args = p.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    grid = None
    lines = [f"bench_tracker_replay: model {_model().name}, load average "
             f"{os.getloadavg()[0]:.2f} at start", ""]
    head = "| clip | variant | " + " | ".join(h for _, h, _ in FIGURES) + " | gate |"
    lines += [head, "|" + "---|" * (len(FIGURES) + 3)]
    for clip in args.clips:
        csv_path = args.cache / f"{clip.name}.detections.csv"
        if args.export or not csv_path.exists():
            t0 = time.perf_counter()
            export(clip, csv_path)
            print(f"{clip}: detections exported in {time.perf_counter() - t0:.0f} s",
                  file=sys.stderr)
        if grid is None:
            from roadside_perception.geometry import GridBounds
            from roadside_perception.model.weights import load_checkpoint

            grid = GridBounds(**load_checkpoint(_model()).grid)
        frames = read_detections_csv(csv_path)
        warm_runs = [r for spec in args.warm_flow for suffix, _, runs in [spec.partition("=")]
                     if clip.name.endswith(suffix) for r in runs.split(",")]
        for run in warm_runs:  # the warm-up clips' detections, exported once as well
            warm_csv = args.cache / f"{run}.detections.csv"
            if not warm_csv.exists():
                export(clip.parent / run, warm_csv)
        for name in args.variants:
            flows = [("", None)]
            if warm_runs:
                flow = warm_flow([clip.parent / r for r in warm_runs], args.cache,
                                 VARIANTS[name], grid)
                if flow is not None:
                    flows.append((f", flow warmed on {'+'.join(warm_runs)}", flow))
            for label, flow in flows:
                m, _ = replay(clip, frames, VARIANTS[name], grid, flow)
                cells = [("-" if (v := _value(m, k)) is None else f"{v:.{d}f}")
                         for k, _, d in FIGURES]
                verdict = gate_verdict(clip.name, m) if clip.name in ("sample", "turns") else "-"
                lines.append(f"| {clip.name} | {name}{label} | " + " | ".join(cells)
                             + f" | {verdict} |")
                print(lines[-1], file=sys.stderr, flush=True)
    lines.append(f"\nload average at end {os.getloadavg()[0]:.2f}")
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
