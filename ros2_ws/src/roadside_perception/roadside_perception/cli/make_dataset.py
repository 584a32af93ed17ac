"""Build the ground-plane training dataset from recorded runs (UAV tracks + roadside bag).

Each RUN_DIR holds bag/, uav_tracks.csv, calibration.yaml and run.json (scenario, run,
uav_t0_stamp_ns). The UAV tracks are smoothed (Savitzky-Golay, order 2, window 41), resampled at
every roadside frame stamp, filtered by field of view and occlusion, and written as DATASET/
(manifest.json, images/*.jpg copied byte for byte, labels/*.txt). Rerunning into the same
DATASET skips runs already complete with the same inputs and options.

Road users: a tracks file with a ``class`` column (synthetic runs rendered with --distractors)
has pedestrians and cyclists. By default only its vehicles are labelled (VRUs stay in the
images as background, never a vehicle label); --road-user-classes labels vehicles and VRUs
with their class (7th label token), for ``train --road-user-classes``.

Examples:
  make_dataset --runs synth_out/s1_r1 synth_out/s3_r2 --out DATASET --stride 2
  make_dataset --runs flown/s[124]_r[1-4] twin/s10_r* --out MIXED --train-all-scenarios 10
  make_dataset --runs twin/s10_r* --out ROAD_USERS --train-all-scenarios 10 --road-user-classes
  make_dataset --runs real/s*_r* --out DATASET --columns t=time,id=track,x=X,y=Y \\
      --position-unit top_px --yaw-unit deg --time-unit frame --fps 59.94 --figures
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from ..errors import RoadsideError
from ..ground_truth.dataset import DatasetConfig, Progress, SplitProtocol, build_dataset
from ..ground_truth.runs import IMAGE_TOPIC, LabelConfig
from ..ground_truth.smoothing import SmoothingConfig
from ..ground_truth.tracks import TrackFormat, parse_column_map
from ..ground_truth.visibility import VisibilityConfig


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated integers") from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="make_dataset", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=Path, nargs="+", required=True, metavar="RUN_DIR")
    p.add_argument("--out", type=Path, required=True, metavar="DATASET")
    p.add_argument("--stride", type=int, default=1, help="keep every N-th frame (default 1)")
    p.add_argument("--offset-ns", type=int, default=None,
                   help="uav_t0_stamp_ns for every run (overrides run.json)")
    p.add_argument("--occlusion-threshold", type=float, default=0.5,
                   help="drop a label when more than this fraction of its outline is covered")
    p.add_argument("--seed", type=int, default=0, help="seed of the train/val split")
    p.add_argument("--val-fraction", type=float, default=0.2)
    p.add_argument("--figures", action="store_true", help="also write DATASET/figures/")
    p.add_argument("--image-topic", default=IMAGE_TOPIC)
    p.add_argument("--columns", default="", help="CSV column mapping, e.g. t=time,id=track,x=X")
    p.add_argument("--time-unit", choices=("s", "ms", "frame"), default="s")
    p.add_argument("--fps", type=float, default=None, help="UAV frame rate for --time-unit frame")
    p.add_argument("--position-unit", choices=("m", "top_px"), default="m")
    p.add_argument("--yaw-unit", choices=("rad", "deg"), default="rad")
    p.add_argument("--top-yaw-clockwise", action="store_true",
                   help="top_px yaw is atan2(dv, du) (clockwise on screen)")
    p.add_argument("--vehicles", type=_ints, default=None,
                   help="only these vehicle ids (comma-separated); an id not in a CSV is an error")
    p.add_argument("--window", type=int, default=None,
                   help="Savitzky-Golay window in samples (odd); default: --window-s")
    p.add_argument("--window-s", type=float, default=41 / 60,
                   help="Savitzky-Golay window in seconds (default 41/60: the paper's 41 "
                        "samples at 60 Hz; 7 samples at 10 Hz)")
    p.add_argument("--polyorder", type=int, default=2, help="Savitzky-Golay order")
    p.add_argument("--size-norm-m", type=float, default=20.0)
    p.add_argument("--train-scenarios", type=_ints, default=(1, 2, 4))
    p.add_argument("--train-runs", type=_ints, default=(1, 2, 3, 4))
    p.add_argument("--test-in-runs", type=_ints, default=(5,))
    p.add_argument("--test-out-scenarios", type=_ints, default=(3,))
    p.add_argument("--train-all-scenarios", type=_ints, default=(),
                   help="scenarios whose every run goes to train/val (site-twin runs, e.g. 10)")
    p.add_argument("--road-user-classes", action="store_true",
                   help="label pedestrians and cyclists too, every label with its class")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


class _ProgressLine:
    """Prints a progress line with rate and ETA on stderr at most every ``period_s``."""

    def __init__(self, period_s: float = 2.0) -> None:
        self.period_s = period_s
        self.last = -1e9

    def __call__(self, p: Progress) -> None:
        now = time.monotonic()
        if now - self.last < self.period_s and p.frames_done != p.frames_total:
            return
        self.last = now
        rate = p.frames_done / p.elapsed_s if p.elapsed_s > 0 else 0.0
        total = p.frames_total or 0
        eta = (total - p.frames_done) / rate if rate > 0 and total else float("nan")
        print(f"[make_dataset] {p.run}: {p.frames_done}/{total} frames, {p.labels_done} labels, "
              f"{rate:.1f} frames/s, ETA {eta:.0f} s", file=sys.stderr, flush=True)


def run(runs: list[Path], out: Path, stride: int = 1, offset_ns: int | None = None,
        occlusion_threshold: float = 0.5, seed: int = 0, val_fraction: float = 0.2,
        figures: bool = False, image_topic: str = IMAGE_TOPIC, columns: str = "",
        time_unit: str = "s", fps: float | None = None, position_unit: str = "m",
        yaw_unit: str = "rad", top_yaw_clockwise: bool = False, window: int | None = None,
        window_s: float = 41 / 60, polyorder: int = 2, size_norm_m: float = 20.0,
        vehicles: tuple[int, ...] | None = None,
        train_scenarios: tuple[int, ...] = (1, 2, 4), train_runs: tuple[int, ...] = (1, 2, 3, 4),
        test_in_runs: tuple[int, ...] = (5,), test_out_scenarios: tuple[int, ...] = (3,),
        train_all_scenarios: tuple[int, ...] = (), road_user_classes: bool = False,
        verbose: bool = False) -> int:
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        fmt = TrackFormat(columns=parse_column_map(columns), time_unit=time_unit, fps=fps,
                          position_unit=position_unit, yaw_unit=yaw_unit,
                          top_yaw_clockwise=top_yaw_clockwise)
        smoothing = SmoothingConfig(window, polyorder, window_s=window_s)
        labels = LabelConfig(track_format=fmt, smoothing=smoothing,
                             visibility=VisibilityConfig(occlusion_threshold),
                             size_norm_m=size_norm_m, vehicle_ids=vehicles,
                             road_user_classes=road_user_classes)
        split = SplitProtocol(train_scenarios, train_runs, test_in_runs, test_out_scenarios,
                              val_fraction, train_all_scenarios)
        cfg = DatasetConfig(labels=labels, split=split, stride=stride, seed=seed,
                            image_topic=image_topic, offset_ns=offset_ns, figures=figures)
        report = build_dataset(runs, out, cfg, progress=_ProgressLine())
    except RoadsideError as err:
        print(f"make_dataset: error: {err}", file=sys.stderr)
        return 1
    built = sum(r.frames for r in report.runs if not r.skipped)
    rate = built / report.elapsed_s if report.elapsed_s > 0 else 0.0
    skipped = [r.name for r in report.runs if r.skipped]
    print(f"{report.out_dir}: {report.n_images} images, {report.n_labels} labels "
          f"({built} frames built, {rate:.1f} frames/s); splits {json.dumps(report.splits)}; "
          f"drops {json.dumps(report.drops)}" + (f"; reused {skipped}" if skipped else ""))
    return 0


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    sys.exit(run(**vars(args)))


if __name__ == "__main__":
    main()
