"""Benchmark: where the threads of ``bag_tool eval``'s model pass spend their time (stall profile).

``bench_eval.py`` says how far the evaluation's model pass is from bare batched inference;
this says why, thread by thread. For every thread of the pass it reads the kernel's
scheduler statistics (``/proc/thread-self/schedstat``, when the thread ends): time **on a
CPU**, time **runnable but waiting for a CPU** (more runnable threads than cores) and the
rest of its life **blocked** (waiting on a queue, a future or the GIL), as shares of the
pass's wall time; "cores busy" is the sum of the on-CPU times over the wall time (2.0 = both
cores of a 2-core box kept busy by this pass); minor page faults per frame over the pass
(``getrusage``: fresh memory the kernel maps and zeroes).

Variants, each in its own interpreter and interleaved over ``--repeats`` rounds:

- ``bare``: :meth:`GroundPlaneDetector.detect` on frames decoded beforehand at *full size*,
  batches of ``--batch-size``, as the evaluation's plan runs them
  (:func:`rp.evaluation.offline.detect_plan`: on onnxruntime one batch per CPU at once,
  single-threaded sessions; :func:`rp.evaluation.frames.ordered_map`), after two warm-up
  batches in each thread at once (as the evaluation's ``rp.pipeline.Perception.warm_up``):
  no bag reading, no JPEG decoding, no tracking (``bench_eval.py``'s best bare);
- ``eval``: :func:`rp.evaluation.offline.run_eval` (default config, figures off) of this
  checkout and of each ``--code REF`` (``git archive`` of the package sources on
  ``PYTHONPATH``), timed over its model pass (bag reading, JPEG decoding, detection,
  tracking; ``metrics.json`` ``timing.model_pass_*``).

Run from the repository root after ``source env.sh``::

    python benchmarks/bench_eval_threads.py --run /tmp/w13/s1_r5 --code main
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PKGS = ("ros2_ws/src/roadside_perception", "ros2_ws/src/roadside_msgs_py")


def _sched() -> tuple[float, float]:
    """(on-CPU, runnable-waiting) seconds of the calling thread so far."""
    with open("/proc/thread-self/schedstat") as f:
        on, wait = f.read().split()[:2]
    return int(on) * 1e-9, int(wait) * 1e-9


class ThreadLog:
    """Per-thread (on-CPU, runnable-waiting, lifetime) of every thread started while active,
    recorded when the thread's ``run`` returns; the main thread's over :meth:`main_span`."""

    def __init__(self) -> None:
        self.rows: list[tuple[str, float, float, float]] = []
        self.faults = 0  # minor page faults over the last main_span
        self._lock = threading.Lock()
        orig = threading.Thread.run
        log = self

        def run(thread: threading.Thread) -> None:
            t0, (c0, w0) = time.perf_counter(), _sched()
            try:
                orig(thread)
            finally:
                c1, w1 = _sched()
                with log._lock:
                    log.rows.append((thread.name, c1 - c0, w1 - w0, time.perf_counter() - t0))

        threading.Thread.run = run  # type: ignore[method-assign]

    def main_span(self, fn: Any, *args: Any, **kw: Any) -> Any:
        t0, (c0, w0) = time.perf_counter(), _sched()
        f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        try:
            return fn(*args, **kw)
        finally:
            c1, w1 = _sched()
            self.faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
            self.rows.append(("MainThread", c1 - c0, w1 - w0, time.perf_counter() - t0))


def worker(kind: str, run: Path, model: Path, frames: int, batch: int, out: Path) -> None:
    """In the variant's interpreter: one timed pass, its figures and thread rows as JSON."""
    from roadside_perception.evaluation import offline

    log = ThreadLog()
    cfg = offline.EvalConfig(batch_size=batch, max_frames=frames, figures=False)
    if kind == "bare":
        from roadside_perception.bag.reader import open_bag
        from roadside_perception.detector import GroundPlaneDetector
        from roadside_perception.evaluation.frames import (
            IMAGE_TYPES,
            FrameSource,
            find_topic,
            ordered_map,
        )

        workers, threads = offline.detect_plan(cfg)
        det = GroundPlaneDetector(model, num_threads=threads)
        reader = open_bag(run / "bag")
        src = FrameSource(reader, find_topic(reader, None, IMAGE_TYPES, "image"), frames)
        images = [im for _, ims in src.images(batch) for im in ims]
        for _ in ordered_map(det.detect, [images[:batch]] * (2 * workers), workers):
            pass  # warm-up
        log.rows.clear()

        def bare() -> None:
            for _ in ordered_map(det.detect, (images[i:i + batch]
                                              for i in range(0, len(images), batch)), workers):
                pass

        t0, c0 = time.perf_counter(), time.process_time()
        log.main_span(bare)
        wall, cpu, n = time.perf_counter() - t0, time.process_time() - c0, len(images)
    else:
        predict = offline._predict

        def timed(*args: Any, **kw: Any) -> Any:  # the model pass: only its threads
            log.rows.clear()
            return log.main_span(predict, *args, **kw)

        offline._predict = timed  # type: ignore[assignment]
        with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
            m = offline.run_eval(run, Path(tmp), model=model, cfg=cfg, progress=None)
        log.rows = [r for r in log.rows if r[0] != "MainThread"] + [
            r for r in log.rows if r[0] == "MainThread"][:1]
        wall, cpu = m["timing"]["model_pass_s"], m["timing"]["model_pass_cpu_s"]
        n = m["frames"]
    out.write_text(json.dumps({"frames": n, "wall_s": wall, "cpu_s": cpu,
                               "minor_faults": log.faults, "threads": log.rows}))


def role(name: str) -> str:
    """A thread's role: its name without a pool's ``_N`` / ``-N`` suffix."""
    return re.sub(r"[_-]\d+$", "", name)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", type=Path, required=True, help="run directory (bag + truth)")
    p.add_argument("--model", type=Path, default=Path("models/default.pt"))
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--code", nargs="*", default=[], help="git refs whose eval to compare")
    p.add_argument("--repeats", type=int, default=3, help="rounds (each variant once a round)")
    p.add_argument("--worker", nargs=2, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.worker:
        worker(a.worker[0], a.run, a.model, a.frames, a.batch_size, Path(a.worker[1]))
        return 0
    print(f"# load average (1 min) before: {os.getloadavg()[0]:.2f}", flush=True)
    with tempfile.TemporaryDirectory(dir=REPO / "benchmarks") as tmp:  # cwd-based pausing
        model = Path(tmp) / a.model.name  # its ONNX cache lands in tmp
        shutil.copyfile(a.model, model)
        here = os.environ.get("PYTHONPATH", "")
        envs = {"bare": ("bare", here), "eval (this checkout)": ("eval", here)}
        for ref in a.code:
            d = Path(tmp) / f"code-{ref.replace('/', '_')}"
            d.mkdir()
            subprocess.run(f"git archive {ref} {' '.join(PKGS)} | tar -x -C {d}", shell=True,
                           check=True, cwd=REPO)
            envs[f"eval ({ref})"] = ("eval", os.pathsep.join([str(d / x) for x in PKGS]
                                                            + [here]))
        res: dict[str, list[dict[str, Any]]] = defaultdict(list)
        for k in range(a.repeats):
            for name, (kind, path) in envs.items():
                out = Path(tmp) / "out.json"
                subprocess.run([sys.executable, __file__, "--run", str(a.run), "--model",
                                str(model), "--frames", str(a.frames), "--batch-size",
                                str(a.batch_size), "--worker", kind, str(out)],
                               check=True, cwd=REPO, env={**os.environ, "PYTHONPATH": path},
                               stderr=subprocess.DEVNULL)
                r = json.loads(out.read_text())
                res[name].append(r)
                print(f"  repeat {k}: {name} {r['frames'] / r['wall_s']:.1f} frames/s "
                      f"(load {os.getloadavg()[0]:.2f})", flush=True)
    best = max(np.median([r["frames"] / r["wall_s"] for r in v]) for n, v in res.items()
               if n == "bare")
    print(f"{a.run}, {a.frames} frames, batch {a.batch_size}, medians of {a.repeats} "
          "interleaved rounds; per thread role (summed over its threads): on CPU / runnable, "
          "waiting for a CPU / blocked (queue, future or GIL), in % of the pass's wall time")
    print("| variant | frames/s | x bare | CPU core-ms / frame | cores busy | page faults / frame "
          "| thread: on CPU / runnable / blocked % |")
    print("|---|---|---|---|---|---|---|")
    for name, runs in res.items():
        fps = float(np.median([r["frames"] / r["wall_s"] for r in runs]))
        cms = float(np.median([r["cpu_s"] * 1e3 / r["frames"] for r in runs]))
        busy = float(np.median([sum(t[1] for t in r["threads"]) / r["wall_s"] for r in runs]))
        per: dict[str, list[tuple[float, float, float]]] = defaultdict(list)
        for r in runs:
            acc: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0, 0.0])
            for tname, on, wait, life in r["threads"]:
                x = acc[role(tname)]
                x[0] += on / r["wall_s"]
                x[1] += wait / r["wall_s"]
                x[2] += max(0.0, life - on - wait) / r["wall_s"]
            for rl, x in acc.items():
                per[rl].append((x[0], x[1], x[2]))
        cells = "; ".join(f"{rl} ({sum(1 for t in runs[0]['threads'] if role(t[0]) == rl)}) "
                          + " / ".join(f"{100 * float(np.median([v[i] for v in vals])):.0f}"
                                       for i in range(3))
                          for rl, vals in per.items())
        flt = float(np.median([r.get("minor_faults", np.nan) / r["frames"] for r in runs]))
        print(f"| {name} | {fps:.1f} | {fps / best:.2f} | {cms:.2f} | {busy:.2f} | {flt:.0f} | "
              f"{cells} |")
    print(f"# load average (1 min) after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
