"""From a hovering UAV's top-view footage to the UAV track CSV that `make_dataset` reads.

  uav_extract extract FOOTAGE --top-view CAL.yaml --out DIR [--clean-plate IMG]
      FOOTAGE: a video file (anything OpenCV reads), an image directory or glob, or a bag
      (directory or .mcap) with --topic. CAL.yaml: the site calibration (its `top_view` maps the
      reference frame's pixels to F; the reference frame is frame 0 unless --reference-frame).
      Writes DIR/uav_tracks.csv (t_s on the footage's clock), stabilisation.csv (per-frame
      homography, residual, flag; an interrupted run resumes after its last line),
      background.png, summary.json, qa.png.
  uav_extract synth --out DIR [--scenario 2 --run 1 --duration-s 20 --fps 60 --centre-m X Y]
      A synthetic shaky hover video of a standard run with exact truth (truth.csv, hover.csv).
  uav_extract score TRACKS.csv TRUTH.csv
      Extraction errors against the truth of a synthetic video (JSON on stdout).

Exit status: 0 done, 1 a clear error (one line), 2 bad usage.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from ..errors import RoadsideError
from ..evaluation.progress import Progress

__all__ = ["main"]


class _Stages:
    """One progress line per pass (stabilise / background / vehicles) on stderr."""

    def __init__(self) -> None:
        self.bars: dict[str, Progress] = {}
        self.count = 0

    def __call__(self, stage: str, done: int, total: int | None) -> None:
        bar = self.bars.get(stage)
        if bar is None:
            for other in self.bars.values():
                other.done()
            self.bars = {stage: Progress(sys.stderr, total, f"uav_extract {stage}")}
            bar = self.bars[stage]
            self.count = 0
        bar.update(done - self.count)
        self.count = done

    def close(self) -> None:
        for bar in self.bars.values():
            bar.done()


def _extract(a: argparse.Namespace) -> int:
    from ..ground_truth.extraction import ExtractionConfig, extract_uav_tracks, load_top_view
    top = load_top_view(a.top_view)
    stages = _Stages()
    res = extract_uav_tracks(a.footage, top, a.out, topic=a.topic, fps=a.fps,
                             clean_plate=a.clean_plate,
                             cfg=ExtractionConfig(reference_frame=a.reference_frame,
                                                  traffic_side=a.traffic_side),
                             qa=not a.no_qa, progress=stages)
    stages.close()
    s = res.summary
    print(f"uav_extract: {res.n_frames} frames ({res.n_flagged} flagged, not used), "
          f"residual RMS {res.residual_px_rms:.3f} px (max {res.residual_px_max:.3f}), "
          f"{res.n_tracks} vehicles, {s['n_rows']} rows -> {res.tracks_csv}")
    if s.get("heading_by_traffic_side"):
        print(f"uav_extract: heading of tracks {s['heading_by_traffic_side']} (never moved) "
              f"from --traffic-side {a.traffic_side}")
    if res.unresolved_heading:
        print(f"uav_extract: WARNING: heading (front/back) unresolved for tracks "
              f"{res.unresolved_heading}: they never moved; check their yaw in qa.png",
              file=sys.stderr)
    if res.n_flagged:
        print(f"uav_extract: WARNING: {res.n_flagged} frames could not be registered "
              f"({s['flagged_reasons']}); see {Path(a.out) / 'stabilisation.csv'}",
              file=sys.stderr)
    return 0


def _synth(a: argparse.Namespace) -> int:
    from ..synth.uav_video import HoverConfig, render_uav_video
    hc = HoverConfig(width=a.width, height=a.height, fps=a.fps, duration_s=a.duration_s,
                     start_s=a.start_s, codec=a.codec, centre_m=tuple(a.centre_m),
                     m_per_px=a.m_per_px)
    bar = Progress(sys.stderr, hc.n_frames, "uav_extract synth")
    render_uav_video(a.scenario, a.run, a.seed, hc, a.out, progress=lambda i, n: bar.update(1))
    bar.done()
    print(f"uav_extract: synthetic hover video of s{a.scenario}_r{a.run} -> {a.out}")
    return 0


def _score(a: argparse.Namespace) -> int:
    from ..ground_truth.extraction.evaluate import evaluate_extraction
    print(json.dumps(evaluate_extraction(a.tracks, a.truth, a.gate_m), indent=1))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uav_extract", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("extract", help="footage -> uav_tracks.csv")
    e.add_argument("footage", help="video file, image directory or glob, or bag (with --topic)")
    e.add_argument("--top-view", required=True,
                   help="calibration YAML whose top_view maps the reference frame to F")
    e.add_argument("--out", required=True, type=Path, help="output directory (resumable)")
    e.add_argument("--topic", help="image topic when FOOTAGE is a bag")
    e.add_argument("--fps", type=float,
                   help="frame rate of an image sequence (default 60) or to override a video's")
    e.add_argument("--clean-plate",
                   help="the empty scene in reference pixels: makes parked vehicles foreground")
    e.add_argument("--reference-frame", type=int, default=0,
                   help="index of the frame the footage is stabilised to (default 0)")
    e.add_argument("--traffic-side", choices=("right", "left"),
                   help="front/back of a vehicle that never moved (and that no traffic "
                        "passed along its lane) from the side traffic keeps to: F's origin on "
                        "the driver's left in right-hand traffic (default: reported unresolved)")
    e.add_argument("--no-qa", action="store_true", help="skip qa.png")
    e.set_defaults(fn=_extract)
    s = sub.add_parser("synth", help="a synthetic shaky hover video with exact truth")
    s.add_argument("--out", required=True, type=Path)
    s.add_argument("--scenario", type=int, default=2, choices=(1, 2, 3, 4))
    s.add_argument("--run", type=int, default=1)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--duration-s", type=float, default=20.0)
    s.add_argument("--start-s", type=float, default=0.0, help="scenario time of frame 0")
    s.add_argument("--fps", type=float, default=60.0)
    s.add_argument("--width", type=int, default=1920)
    s.add_argument("--height", type=int, default=1080)
    s.add_argument("--m-per-px", type=float, default=0.05,
                   help="ground resolution at the nominal altitude (0.05: the paper's drone)")
    s.add_argument("--centre-m", type=float, nargs=2, default=(0.0, 0.0), metavar=("X", "Y"),
                   help="point of F at the view's centre (default 0 0: the intersection's "
                        "centre); e.g. over the roadside camera's field of view")
    s.add_argument("--codec", choices=("mjpg", "jpg"), default="mjpg",
                   help="MJPG video.avi or a JPEG sequence frames/")
    s.set_defaults(fn=_synth)
    c = sub.add_parser("score", help="score extracted tracks against synthetic truth")
    c.add_argument("tracks", help="uav_tracks.csv written by extract")
    c.add_argument("truth", help="truth.csv written by synth")
    c.add_argument("--gate-m", type=float, default=2.0)
    c.set_defaults(fn=_score)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    try:
        return int(a.fn(a))
    except RoadsideError as err:
        print(f"uav_extract: error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
