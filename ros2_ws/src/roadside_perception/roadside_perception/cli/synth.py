"""Generate synthetic intersection runs (roadside bag + UAV tracks + truth) into OUT/s{S}_r{R}/.

Five vehicles (incl. a truck), four scenarios (1 straight crossings, 2 turns, 3 out-of-context
turns, 4 following/standing), five runs each, seen by a lamppost camera at the south-west
corner and a UAV above the centre. Runs already complete with the same settings are skipped
(use --force to regenerate); the same seed gives byte-identical files.

Site twin (diverse traffic, randomised catalogue and look; never the five flown vehicles):
  --traffic random draws every legal movement with random departures, speeds, gaps, holds,
  lane changes and densities (scenario number 10+, runs 1..N); --look random randomises sun,
  exposure, haze, noise, blur, JPEG quality and the ground; --distractors adds walking and
  crossing pedestrians and cyclists (truth rows with their class; never a vehicle label).

Sites as data: --site FILE (or a shipped site: synthetic-4way, t-junction, skewed-4way) takes
the layout, camera, frame rate, look and grid from a site file (rp.synth.site documents the
format); --calibration CAL replaces the camera and grid by a real calibration (intrinsics,
distortion, pose given or recovered from the homography): the twin of that camera.

Examples:
  synth --out runs/synth                                  # all 4 x 5 runs, 20 s each
  synth --out runs/t --site t-junction --traffic random --look random --runs 1-20
  synth --out runs/mine --site my_site.yaml --calibration my_calibration.yaml \
      --traffic random --look random --distractors --runs 1-80 --duration-s 30 --fps 2
  synth --out runs/twin --traffic random --look random --distractors --runs 1-80 \
      --duration-s 30 --fps 2                             # 80 twin runs, 60 frames each
  synth --out runs/twin_vru --traffic random --look random --distractors --vru-layout site \
      --runs 61-150 --duration-s 30 --fps 2               # pedestrians over every sidewalk
  synth --run-dir bags/sample --scenarios 1 --runs 5 --start-s 4 --duration-s 6   # flat
  synth --out /tmp/tiny --scenarios 2 --runs 1 --duration-s 0.5 --width 160 --height 120
  synth --run-dir /tmp/fe --scenarios 1 --runs 1 --duration-s 1 --fisheye --width 1280 \
      --height 960 --camera-height-m 10                  # pure equidistant fisheye site
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from ..calibration import load_calibration
from ..errors import ConfigError, RoadsideError
from ..synth.camera import CameraConfig
from ..synth.recorder import RunConfig, record_run, run_complete, run_dir_name
from ..synth.scenarios import RUNS, SCENARIOS
from ..synth.site import bundled_sites, load_site, resolve_site, with_calibration
from ..synth.traffic import DENSITIES, TRAFFIC_SCENARIO, VRU_LAYOUTS

log = logging.getLogger("synth")


class _Progress:
    """Periodic progress line on stderr: frames, frames/s, ETA."""

    def __init__(self, total_frames: int, period_s: float = 2.0) -> None:
        self.total, self.done, self.period = total_frames, 0, period_s
        self.t0 = self.last = time.monotonic()
        self.label = ""

    def frame(self, i: int, n: int) -> None:
        now = time.monotonic()
        if self.done == 0:
            self.t0 = self.last = now        # rate from the first frame on (setup excluded)
        self.done += 1
        if now - self.last >= self.period or (i == n and self.done == self.total):
            self.last = now
            rate = (self.done - 1) / (now - self.t0) if now > self.t0 else 0.0
            eta = (self.total - self.done) / rate if rate > 0 else float("inf")
            print(f"synth: {self.label} frame {i}/{n} | {self.done}/{self.total} frames, "
                  f"{rate:.1f} frames/s, ETA {eta:.0f} s", file=sys.stderr, flush=True)


def camera_config(width: int = 640, height: int = 480, fisheye: bool = False,
                  camera_height_m: float = 8.0,
                  fisheye_dist: Sequence[float] | None = None) -> CameraConfig:
    """The lamppost camera of the command line: ``--fisheye`` is the pure equidistant lens
    (coefficients 0 0 0 0) unless ``--fisheye-dist`` says otherwise."""
    base = CameraConfig()
    camera = replace(base, width=width, height=height, fisheye=fisheye,
                     position_m=(*base.position_m[:2], float(camera_height_m)))
    if fisheye:
        k = (0.0, 0.0, 0.0, 0.0) if fisheye_dist is None else tuple(fisheye_dist)
        if len(k) != 4:
            raise ConfigError(f"--fisheye-dist: expected 4 coefficients k1..k4, got "
                              f"{list(k)!r}")
        camera = replace(camera, dist_fisheye=tuple(float(v) for v in k))
    return camera


def run(out: Path | None = None, seed: int = 0, scenarios: Sequence[int] = SCENARIOS,
        runs: Sequence[int] = RUNS, duration_s: float = 20.0, fps: float = 10.0,
        start_s: float = 0.0,
        width: int = 640, height: int = 480, fisheye: bool = False, jpeg_quality: int = 90,
        topview: bool = False, distractors: bool = False, no_props: bool = False,
        force: bool = False, run_dir: Path | None = None,
        camera_height_m: float = 8.0, traffic: str = "paper", look: str = "standard",
        density: str | None = None, fisheye_dist: Sequence[float] | None = None,
        site: str | None = None, calibration: Path | None = None,
        vru_layout: str = "near") -> int:
    """Generate the requested runs into ``out/s{S}_r{R}`` (or the single run into
    ``run_dir``); returns the process exit status."""
    try:
        if (out is None) == (run_dir is None):
            raise ConfigError(f"give exactly one of out={out!r} and run_dir={run_dir!r}")
        if run_dir is not None and len(scenarios) * len(runs) != 1:
            raise ConfigError(f"run_dir={str(run_dir)!r} takes exactly one run; got scenarios "
                              f"{list(scenarios)!r} x runs {list(runs)!r}")
        camera = camera_config(width, height, fisheye, camera_height_m, fisheye_dist)
        extra: dict[str, object] = {}
        if calibration is not None and site is None:
            raise ConfigError("--calibration needs --site (the layout of the calibrated site)")
        if site is not None:
            given = {k: v for k, v in (("--width", width != 640), ("--height", height != 480),
                                       ("--fisheye", fisheye),
                                       ("--fisheye-dist", fisheye_dist is not None),
                                       ("--camera-height-m", camera_height_m != 8.0),
                                       ("--no-props", no_props)) if v}
            if given:
                raise ConfigError(f"{sorted(given)!r} with --site: set the camera and look in "
                                  "the site file instead")
            st = load_site(site)
            if calibration is not None:
                st = with_calibration(st, load_calibration(calibration))
            camera = st.camera
            no_props = not st.props
            extra = {"scene": st.scene, "grid_m": st.grid_m, "site_id": st.site_id}
            if fps == 10.0:
                fps = st.fps
        if traffic == "random" and tuple(scenarios) == SCENARIOS:
            scenarios = (TRAFFIC_SCENARIO,)
        cfgs = [RunConfig(s, r, seed=seed, duration_s=duration_s, fps=fps, start_s=start_s,
                          camera=camera,
                          jpeg_quality=jpeg_quality, topview=topview, distractors=distractors,
                          props=not no_props, traffic=traffic, look=look, density=density,
                          vru_layout=vru_layout, **extra)  # type: ignore[arg-type]
                for s in scenarios for r in runs]
        def where(c: RunConfig) -> Path:
            return run_dir if run_dir is not None else \
                Path(out or ".") / run_dir_name(c.scenario, c.run)

        todo = [c for c in cfgs if force or not run_complete(where(c), c)]
        for c in cfgs:
            if c not in todo:
                print(f"synth: {where(c)} complete, skipped", file=sys.stderr)
        prog = _Progress(sum(c.n_frames for c in todo))
        start = time.monotonic()
        for c in todo:
            prog.label = run_dir_name(c.scenario, c.run)
            record_run(c, where(c), progress=prog.frame)
    except RoadsideError as err:
        print(f"synth: error: {err}", file=sys.stderr)
        return 1
    elapsed = time.monotonic() - start
    print(f"synth: {len(todo)} run(s) generated, {len(cfgs) - len(todo)} skipped, "
          f"{prog.done} frames in {elapsed:.1f} s -> {run_dir or out}")
    return 0


def _run_numbers(text: str) -> list[int]:
    try:
        if "-" in text:
            a, b = (int(v) for v in text.split("-", 1))
            if a > b:
                raise ValueError
            return list(range(a, b + 1))
        return [int(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a run number or a range A-B "
                                         "with A <= B") from None


class _Flatten(argparse.Action):
    """``--runs 1 3-5`` -> [1, 3, 4, 5] (sorted, unique)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:
        setattr(namespace, self.dest, sorted({r for g in values for r in g}))  # type: ignore


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="synth", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--print-site", metavar="SITE",
                       help="print a site file (a shipped name or a path) to start your own "
                            "from, and exit")
    where.add_argument("--out", type=Path, help="output directory: runs go to OUT/s{S}_r{R}/")
    where.add_argument("--run-dir", type=Path,
                       help="write the single selected run directly into this directory")
    p.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    p.add_argument("--scenarios", type=int, nargs="+", default=list(SCENARIOS),
                   help="scenarios to generate (default: 1 2 3 4; with --traffic random: "
                        f"{TRAFFIC_SCENARIO}, any number >= {TRAFFIC_SCENARIO})")
    p.add_argument("--runs", type=_run_numbers, nargs="+", default=list(RUNS), action=_Flatten,
                   help="run numbers or ranges, e.g. 1 2 3 or 1-80 (default: 1 2 3 4 5)")
    p.add_argument("--traffic", choices=("paper", "random"), default="paper",
                   help="paper scenarios 1-4, or random diverse traffic (site twin)")
    p.add_argument("--look", choices=("standard", "random"), default="standard",
                   help="standard look, or randomised appearance per run (site twin)")
    p.add_argument("--density", choices=DENSITIES, default=None,
                   help="random traffic: fix the density (default: drawn per run)")
    p.add_argument("--duration-s", type=float, default=20.0, help="seconds per run (20)")
    p.add_argument("--fps", type=float, default=10.0, help="roadside frame rate (10)")
    p.add_argument("--start-s", type=float, default=0.0,
                   help="scenario time of the first frame, to skip the approach (0)")
    p.add_argument("--width", type=int, default=640, help="image width in pixels (640)")
    p.add_argument("--height", type=int, default=480, help="image height in pixels (480)")
    p.add_argument("--fisheye", action="store_true",
                   help="equidistant fisheye lens (cv2.fisheye, coefficients 0 0 0 0 unless "
                        "--fisheye-dist); its calibration.yaml has 17 WGS84 control points")
    p.add_argument("--fisheye-dist", type=float, nargs=4, metavar="K", default=None,
                   help="fisheye coefficients k1 k2 k3 k4 (default 0 0 0 0)")
    p.add_argument("--camera-height-m", type=float, default=8.0,
                   help="lamppost camera height, 5..30 m (8)")
    p.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality 1..100 (90)")
    p.add_argument("--topview", action="store_true", help="also write UAV frames (topview/)")
    p.add_argument("--distractors", action="store_true",
                   help="add walking pedestrians (random traffic: also crossing ones and "
                        "cyclists): truth rows with class pedestrian / bicycle, "
                        "never a vehicle label")
    p.add_argument("--vru-layout", choices=VRU_LAYOUTS, default="near",
                   help="random traffic with --distractors: 'near' (default) walkers 3-35 m "
                        "out along each leg, crossers waiting at the kerb; 'site' walkers and "
                        "groups of 2-4 on every sidewalk out to the grid, crossers who wait "
                        "0-4 s, 2-5 cyclists (training data); 'site_waits' the same 'site' "
                        "pedestrians plus 1-3 crossers waiting 8-30 s at kerbs drawn over "
                        "every crosswalk end")
    p.add_argument("--no-props", action="store_true", help="no signal poles or trees")
    p.add_argument("--site", default=None,
                   help=f"site file (layout, camera, look, grid) or a shipped site "
                        f"({', '.join(bundled_sites())})")
    p.add_argument("--calibration", type=Path, default=None,
                   help="with --site: render through this calibrated camera (site twin)")
    p.add_argument("--force", action="store_true", help="regenerate complete runs too")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


def main(argv: Sequence[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    if args.print_site is not None:
        try:
            sys.stdout.write(resolve_site(args.print_site).read_text(encoding="utf-8"))
        except RoadsideError as err:
            print(f"synth: error: {err}", file=sys.stderr)
            sys.exit(1)
        sys.exit(0)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    kw = vars(args)
    kw.pop("verbose")
    kw.pop("print_site")
    sys.exit(run(**kw))


if __name__ == "__main__":
    main()
